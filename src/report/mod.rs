//! Reports (shell layer): a comparison's tables (CSV, Markdown) and charts (SVG), rendered
//! into strings; the CLI and the daemon decide where they go.
//!
//! * [`tables`]: `candidates.csv` and `candidates.md`, the same columns, one row per
//!   candidate plus the measured data's own size;
//! * [`charts`]: error against compute time, error against storage (Pareto front marked),
//!   per-incident errors, and the hemisphere map of one incident direction.

pub mod charts;
pub mod numbers;
pub mod stability_charts;
pub mod tables;

use crate::fit::compare::Comparison;

/// Every chart of a comparison as `(file name, SVG text)`; the hemisphere map only when its
/// data is given.
pub fn chart_files(
    c: &Comparison,
    map: Option<&crate::fit::compare::map::HemiMap>,
) -> Result<Vec<(String, String)>, charts::ChartError> {
    let mut v = vec![
        ("error_vs_time.svg".to_string(), charts::error_vs_time(c)?),
        (
            "error_vs_storage.svg".to_string(),
            charts::error_vs_storage(c)?,
        ),
        ("per_incident.svg".to_string(), charts::per_incident(c)?),
    ];
    if let Some(m) = map {
        v.push(("hemisphere_map.svg".to_string(), charts::hemisphere_map(m)?));
    }
    Ok(v)
}

/// Every file of a comparison's report as `(file name, text)`: `candidates.json`,
/// `candidates.csv`, `candidates.md` and the charts. The CLI writes them into its output
/// directory; the daemon stores them with the compare job's model.
pub fn report_files(
    c: &Comparison,
    map: Option<&crate::fit::compare::map::HemiMap>,
) -> Result<Vec<(String, String)>, ReportError> {
    // For people: angles at 0.001 degree, other figures at nine significant digits.
    let mut value = serde_json::to_value(c).map_err(|e| ReportError::Json(e.to_string()))?;
    numbers::tidy_json(&mut value);
    let json =
        serde_json::to_string_pretty(&value).map_err(|e| ReportError::Json(e.to_string()))? + "\n";
    let mut v = vec![
        ("candidates.json".to_string(), json),
        ("candidates.csv".to_string(), tables::csv(c)),
        ("candidates.md".to_string(), tables::markdown(c)),
    ];
    v.extend(chart_files(c, map)?);
    Ok(v)
}

/// Why a report could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("serialising candidates.json: {0}")]
    Json(String),
    #[error(transparent)]
    Chart(#[from] charts::ChartError),
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::{Angles, Component, Hemisphere, Side};
    use crate::fit::compare::candidates::Method;
    use crate::fit::compare::error::{ErrorKind, ErrorSummary, IncidentError, Sums};
    use crate::fit::compare::{Candidate, HeldoutInfo, MeasuredSize};

    fn candidate(label: &str, method: Method, seconds: f64, bytes: u64, rel: f64) -> Candidate {
        let e = ErrorSummary {
            rel_rms: rel,
            log_rms: rel / 2.0,
            hemi_err: rel / 10.0,
        };
        let c = Component::new(Side::Front, Hemisphere::Transmission);
        let per = [0.0, 30.0]
            .iter()
            .map(|&t| {
                let s = Sums {
                    sq_err: rel * rel,
                    sq_ref: 1.0,
                    sq_log: 0.0,
                    weight: 1.0,
                    hemi_diff: 0.0,
                };
                IncidentError::from_sums(Angles::new(t, 0.0).dir(), c, ErrorKind::Truth, s)
            })
            .collect();
        Candidate {
            label: label.into(),
            method,
            format: "TensorTree3".into(),
            resolution: Some(4),
            file: format!("models/{label}.xml"),
            fit_seconds: seconds,
            output_seconds: 0.0,
            seconds,
            peak_bytes: Some(1000),
            bytes,
            gzip_bytes: bytes / 3,
            error: e,
            error_source: "truth".into(),
            truth_error: Some(e),
            heldout_error: None,
            heldout_samples_error: None,
            heldout_directions_error: None,
            per_incident: per,
        }
    }

    fn comparison() -> Comparison {
        Comparison {
            version: 1,
            material: Some("test".into()),
            truth: Some("frosted-glass".into()),
            error_source: "truth".into(),
            measured: MeasuredSize {
                sets: 2,
                samples: 100,
                incident: vec![Angles::new(0.0, 0.0), Angles::new(30.0, 0.0)],
                components: vec!["front-transmission".into()],
                pabopto_bytes: 5000,
                pabopto_gzip_bytes: 2000,
                stored_blob_bytes: Some(800),
            },
            units: "1/sr".into(),
            heldout: HeldoutInfo::default(),
            candidates: vec![
                candidate("a", Method::Walter, 0.1, 1000, 0.5),
                candidate("b", Method::Ward, 1.0, 50_000, 0.1),
                candidate("c", Method::Ward, 2.0, 100_000, 0.2),
            ],
            failed: vec![],
            pareto_time: vec!["a".into(), "b".into()],
            pareto_storage: vec!["a".into(), "b".into()],
        }
    }

    #[test]
    fn tables_have_one_row_per_candidate_plus_measured() {
        let c = comparison();
        let csv = tables::csv(&c);
        // header + 3 candidates + pab-opto + stored
        assert_eq!(csv.lines().count(), 6, "{csv}");
        assert!(csv
            .lines()
            .all(|l| l.split(',').count() == tables::COLUMNS.len()));
        let md = tables::markdown(&c);
        assert_eq!(md.lines().filter(|l| l.starts_with("| ")).count(), 6);
        assert!(csv.contains("time+storage"));
    }

    #[test]
    fn every_chart_renders() {
        let files = report_files(&comparison(), None).unwrap();
        let names: Vec<&str> = files.iter().map(|f| f.0.as_str()).collect();
        assert!(names.contains(&"error_vs_time.svg") && names.contains(&"per_incident.svg"));
        for (n, t) in &files {
            if n.ends_with(".svg") {
                assert!(
                    t.starts_with("<svg") && t.trim_end().ends_with("</svg>"),
                    "{n}"
                );
                assert_eq!(
                    t.matches(r#"r="6""#).count() >= 3,
                    n.starts_with("error_vs"),
                    "{n}"
                );
            }
        }
    }
}
