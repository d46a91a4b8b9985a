//! What each job kind computes: the daemon's bridge from a queued job to the fitting core.
//!
//! Options use the CLI flag names of the matching `goniod fit` command (`{"restarts": 8,
//! "exclude-above": 80}`), so a job and a command line mean the same thing. They are checked
//! when the job is submitted ([`validate_options`]), so a typo is a 422, not a failed job.

use super::worker::{JobError, JobInput, JobRunner};
use crate::bsdf::Bsdf;
use crate::fit::export::tensor_tree_xml_text;
use crate::fit::walter::{self, FitOptions, Objective};
use crate::formats::xml::Metadata;
use crate::store::NewModel;
use serde::Deserialize;
use std::time::Instant;

/// The job kinds the API accepts.
pub const KINDS: [&str; 3] = ["walter", "ward", "compare"];

/// Options of a `walter` job: the flags of `goniod fit walter`.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct WalterJobOptions {
    pub exclude_above: Option<f64>,
    pub restarts: Option<usize>,
    pub seed: Option<u64>,
    pub objective: Option<Objective>,
    pub eta_i: Option<f64>,
    pub keep_outliers: Option<bool>,
    /// Resolution (log2 cells per dimension) of the TensorTree3 the model carries.
    pub ttree_res: Option<u32>,
}

impl WalterJobOptions {
    fn fit_options(&self) -> FitOptions {
        let d = FitOptions::default();
        FitOptions {
            exclude_above: self.exclude_above.unwrap_or(d.exclude_above),
            restarts: self.restarts.unwrap_or(d.restarts),
            seed: self.seed.unwrap_or(d.seed),
            objective: self.objective.unwrap_or(d.objective),
            eta_i: self.eta_i.unwrap_or(d.eta_i),
            reject_outliers: !self.keep_outliers.unwrap_or(false),
            ..d
        }
    }

    fn check(&self) -> Result<(), (String, String)> {
        if let Some(x) = self.exclude_above {
            if !(x.is_finite() && x > 0.0 && x <= 90.0) {
                return Err((
                    "options.exclude-above".into(),
                    "must be in (0, 90] degrees".into(),
                ));
            }
        }
        if let Some(r) = self.restarts {
            if r == 0 || r > 64 {
                return Err(("options.restarts".into(), "must be 1..=64".into()));
            }
        }
        if let Some(e) = self.eta_i {
            if !(e.is_finite() && e > 0.0) {
                return Err(("options.eta-i".into(), "must be > 0".into()));
            }
        }
        if let Some(g) = self.ttree_res {
            if !(3..=7).contains(&g) {
                return Err(("options.ttree-res".into(), "must be 3..=7".into()));
            }
        }
        Ok(())
    }
}

/// Checks a job's kind and options before it is queued; `Err((field, message))`.
pub fn validate_options(kind: &str, options: &serde_json::Value) -> Result<(), (String, String)> {
    if !options.is_object() {
        return Err(("options".into(), "must be a JSON object".into()));
    }
    match kind {
        "walter" => {
            let o: WalterJobOptions = serde_json::from_value(options.clone())
                .map_err(|e| ("options".to_string(), e.to_string()))?;
            o.check()
        }
        "ward" | "compare" => Ok(()),
        other => Err((
            "kind".into(),
            format!("unknown job kind {other:?}; expected one of {KINDS:?}"),
        )),
    }
}

/// Runs jobs with goniod's own fitting routes.
#[derive(Clone, Debug, Default)]
pub struct FitRunner {
    pub config_hash: Option<String>,
}

impl FitRunner {
    fn walter(
        &self,
        input: &JobInput,
        progress: &(dyn Fn(f64) + Send + Sync),
    ) -> Result<NewModel, JobError> {
        let opts: WalterJobOptions = serde_json::from_value(input.options.clone())
            .map_err(|e| JobError::permanent(format!("options: {e}")))?;
        let started = Instant::now();
        progress(0.05);
        let fit = walter::fit(&input.sets, &opts.fit_options())
            .map_err(|e| JobError::permanent(format!("Walter fit: {e}")))?;
        progress(0.7);
        let model = fit.model();
        let params = serde_json::to_string_pretty(&fit.params_file())
            .map_err(|e| JobError::permanent(e.to_string()))?;
        let meta = Metadata {
            name: input
                .sets
                .first()
                .and_then(|s| s.label.clone())
                .unwrap_or_default(),
            ..Metadata::default()
        };
        let xml = tensor_tree_xml_text(&model, 3, opts.ttree_res.unwrap_or(6), &meta)
            .map_err(|e| JobError::permanent(e.to_string()))?;
        progress(0.95);
        let summary = serde_json::json!({
            "components": model.components().iter().map(|c| c.name()).collect::<Vec<_>>(),
            "converged": fit.fit.converged,
            "warnings": fit.fit.warnings,
        });
        let metrics = serde_json::json!({
            "objective": fit.fit.objective,
            "metric": fit.fit.metric,
            "per_incident": fit.fit.per_incident,
        });
        Ok(NewModel {
            kind: "walter".into(),
            scan_ids: input.job.scan_ids.clone(),
            params_json: Some(params),
            summary_json: Some(summary.to_string()),
            xml: Some(xml.into_bytes()),
            metrics_json: Some(metrics.to_string()),
            seconds: Some(started.elapsed().as_secs_f64()),
            config_hash: self.config_hash.clone(),
        })
    }
}

impl JobRunner for FitRunner {
    fn compute(
        &self,
        input: &JobInput,
        progress: &(dyn Fn(f64) + Send + Sync),
    ) -> Result<NewModel, JobError> {
        match input.job.kind.as_str() {
            "walter" => self.walter(input, progress),
            k @ ("ward" | "compare") => Err(JobError::permanent(format!(
                "job kind {k:?} is not available in this build yet"
            ))),
            other => Err(JobError::permanent(format!("unknown job kind {other:?}"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_are_checked_with_cli_names() {
        assert!(validate_options("walter", &serde_json::json!({})).is_ok());
        assert!(validate_options(
            "walter",
            &serde_json::json!({"restarts": 8, "exclude-above": 80})
        )
        .is_ok());
        let e = validate_options("walter", &serde_json::json!({"restart": 8})).unwrap_err();
        assert!(e.1.contains("restart"), "{e:?}");
        let e = validate_options("walter", &serde_json::json!({"restarts": 0})).unwrap_err();
        assert_eq!(e.0, "options.restarts");
        let e = validate_options("fancy", &serde_json::json!({})).unwrap_err();
        assert_eq!(e.0, "kind");
        assert!(validate_options("walter", &serde_json::json!([1])).is_err());
    }
}
