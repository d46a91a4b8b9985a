//! The OpenAPI document's prose and its data schemas beyond the handlers' own annotations.
//!
//! [`DocsAddon`] gives every operation a summary and a description (from [`OPERATIONS`], one
//! table a reader can scan), and registers the schemas of what the API reads inside opaque
//! bodies: the scan plan and the options of each job kind. Those schemas are derived
//! (`utoipa::ToSchema`) from the very types the parser deserialises, with
//! `additionalProperties: false` where the parser refuses unknown keys, so the document cannot
//! drift from what the daemon accepts.

use crate::acquisition::plan::ScanPlan;
use crate::jobs::fits::{CompareJobOptions, WalterJobOptions, WardJobOptions};
use utoipa::openapi::{OpenApi, RefOr, Schema};
use utoipa::{PartialSchema, ToSchema};

/// `(method, path, summary, description)` of every operation the router serves.
pub const OPERATIONS: &[(&str, &str, &str, &str)] = &[
    ("get", "/api/", "Index of the API",
     "Links to the OpenAPI document, the operator console, the event stream and every operation."),
    ("get", "/api/health", "Liveness and build",
     "`ok`, or `degraded` with the reasons (the database refuses writes, the device cannot be reached); version, git hash and uptime."),
    ("get", "/api/events", "Event stream",
     "Server-sent events `scan`, `job` and `device` carrying the JSON of the matching GET; numbered, with replay after `Last-Event-ID`."),
    ("get", "/api/device", "The instrument",
     "Identity, state, axes with their soft limits, detector ranges and lamp of the connected device, or why it cannot be reached."),
    ("post", "/api/device/home", "Home the axes",
     "Drives every axis to its reference position and closes the shutter; refused (409) while a scan runs."),
    ("post", "/api/device/stop", "Stop all motion",
     "Stops every axis at once; the answer is the device view after the stop."),
    ("post", "/api/plans/check", "Dry-run a plan",
     "Validates a scan plan (schema `ScanPlan`) against the instrument and costs it: points, duration, bytes, violations and warnings with their field paths. Nothing moves."),
    ("post", "/api/plans/parse", "Plan text to JSON",
     "Parses a plan written as TOML or JSON (as `goniod plan check FILE` reads it) and answers the JSON plan the other endpoints take."),
    ("get", "/api/scans/{id}/samples", "A scan's samples",
     "The committed segments of a scan after `since` (at most `max` per answer, `more` when others wait), each with its samples; the console's hemisphere plot reads it."),
    ("post", "/api/scans", "Queue a scan",
     "Checks the plan and queues it for the run engine; the answer is the new scan's id."),
    ("get", "/api/scans", "List scans",
     "Every scan with its state, progress, plan and provenance."),
    ("get", "/api/scans/{id}", "One scan",
     "State, progress (samples, ETA), plan, units and provenance of one scan."),
    ("post", "/api/scans/{id}/pause", "Pause a scan",
     "The scan stops at its next checkpoint and waits `paused`; committed segments are kept."),
    ("post", "/api/scans/{id}/resume", "Resume a scan",
     "A paused (or awaiting-operator) scan continues from its last checkpoint."),
    ("post", "/api/scans/{id}/abort", "Abort a scan",
     "Ends the scan for good with a reason; its data are kept."),
    ("get", "/api/scans/{id}/interruptions", "A scan's interruptions",
     "Every suspension of the scan (device lost, lamp drift, storage refusing writes) with its cause and duration."),
    ("get", "/api/scans/{id}/files", "A scan's export files",
     "The pab-opto files the scan exports to, one per incident direction and hemisphere, with their sizes."),
    ("get", "/api/scans/{id}/files/{name}", "One export file",
     "One pab-opto file of the scan, as `goniod export` writes it."),
    ("post", "/api/jobs", "Queue a job",
     "A `walter`, `ward` or `compare` job on one scan (`scan`) or several (`scans`). Options (schemas `WalterJobOptions`, `WardJobOptions`, `CompareJobOptions`) are checked first; a bad one is a 422 whose `field` names it (`options.restarts`)."),
    ("get", "/api/jobs", "List jobs",
     "Every job with its kind, state, progress (stage and fraction), attempts and the model it made."),
    ("get", "/api/jobs/{id}", "One job",
     "Kind, state, progress (the stage it is in and the fraction done, updated every few seconds while it runs), error and resulting model of one job."),
    ("get", "/api/jobs/{id}/report", "A compare job's report",
     "The report files of a compare job and the comparison itself (candidates with their errors, sizes and times)."),
    ("get", "/api/jobs/{id}/report/{file}", "One report file",
     "One file of a compare job's report: `candidates.json`, `.csv`, `.md`, an SVG chart, or a candidate's model file (`models/<name>`, the `file` of its row in `candidates.json`) as a download."),
    ("get", "/api/models", "List models",
     "Every model the jobs made, with its kind, metrics, size and units."),
    ("get", "/api/models/{id}", "One model",
     "Parameters, metrics, storage and provenance of one model."),
    ("get", "/api/models/{id}/xml", "A model's file",
     "The model as LBNL XML (tensor tree or Klems), or the Walter PARAMS.json."),
];

/// Adds summaries, descriptions and the plan and job-option schemas to the document.
pub struct DocsAddon;

/// The schemas registered beside the handlers' own: `(name, schema)` with the schemas they
/// reference.
pub fn data_schemas() -> Vec<(String, RefOr<Schema>)> {
    let mut out = Vec::new();
    fn add<T: ToSchema>(out: &mut Vec<(String, RefOr<Schema>)>) {
        out.push((T::name().into_owned(), <T as PartialSchema>::schema()));
        T::schemas(out);
    }
    add::<ScanPlan>(&mut out);
    add::<WalterJobOptions>(&mut out);
    add::<WardJobOptions>(&mut out);
    add::<CompareJobOptions>(&mut out);
    out
}

impl utoipa::Modify for DocsAddon {
    fn modify(&self, doc: &mut OpenApi) {
        let components = doc.components.get_or_insert_with(Default::default);
        for (name, schema) in data_schemas() {
            components.schemas.entry(name).or_insert(schema);
        }
        for (method, path, summary, description) in OPERATIONS {
            let Some(item) = doc.paths.paths.get_mut(*path) else {
                continue;
            };
            let op = match *method {
                "get" => item.get.as_mut(),
                "post" => item.post.as_mut(),
                _ => None,
            };
            if let Some(op) = op {
                if op.summary.as_deref().unwrap_or("").is_empty() {
                    op.summary = Some(summary.to_string());
                }
                if op.description.as_deref().unwrap_or("").is_empty() {
                    op.description = Some(description.to_string());
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use utoipa::OpenApi;

    #[test]
    fn every_operation_has_a_summary_and_a_description() {
        let doc = serde_json::to_value(super::super::ApiDoc::openapi()).unwrap();
        let paths = doc["paths"].as_object().unwrap();
        // The table names only operations that exist.
        for (method, path, _, _) in super::OPERATIONS {
            assert!(
                paths[*path][*method].is_object(),
                "{method} {path} is not served"
            );
        }
        for (path, item) in paths {
            for (method, op) in item.as_object().unwrap() {
                for key in ["summary", "description"] {
                    let text = op[key].as_str().unwrap_or("");
                    assert!(!text.is_empty(), "{method} {path} has no {key}");
                }
            }
        }
    }

    #[test]
    fn plan_and_option_schemas_refuse_unknown_keys() {
        let doc = serde_json::to_value(super::super::ApiDoc::openapi()).unwrap();
        let schemas = &doc["components"]["schemas"];
        for name in [
            "ScanPlan",
            "PeakRefinement",
            "DetectorSettings",
            "IncidentGrid",
            "WalterJobOptions",
            "WardJobOptions",
            "CompareJobOptions",
        ] {
            assert_eq!(
                schemas[name]["additionalProperties"],
                serde_json::json!(false),
                "{name}: {}",
                schemas[name]
            );
        }
        assert_eq!(
            schemas["NewScanBody"]["properties"]["plan"]["$ref"],
            "#/components/schemas/ScanPlan"
        );
    }
}
