//! Reports (shell layer): a comparison's tables (CSV, Markdown) and charts (SVG), rendered
//! into strings; the CLI and the daemon decide where they go.
//!
//! * [`tables`]: `candidates.csv` and `candidates.md`, the same columns, one row per
//!   candidate plus the measured data's own size;
//! * [`charts`]: error against compute time, error against storage (Pareto front marked),
//!   per-incident errors, and the hemisphere map of one incident direction.

pub mod charts;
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
    let json =
        serde_json::to_string_pretty(c).map_err(|e| ReportError::Json(e.to_string()))? + "\n";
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
