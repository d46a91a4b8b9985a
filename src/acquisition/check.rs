//! The dry-run report of a plan: how many samples, how long, how many bytes, what is wrong and
//! what deserves a second look.
//!
//! `goniod plan check` and the API return this without touching the instrument. The duration
//! comes from the one duration model ([`super::duration`]), which also gives the queued and
//! the live ETA, so all of them agree for the same plan, instrument model and clock factor.

use super::duration::{DurationModel, LARGE_SCAN_BYTES, LONG_RUN_WALL_S};
use super::path;
use super::plan::ScanPlan;
use super::validate::{validate, Violation};
use serde::{Deserialize, Serialize};

/// Bytes the store spends per segment beyond its samples (row, key, page slack), measured
/// on `goniod bench store` databases.
pub const SEGMENT_OVERHEAD_BYTES: u64 = 200;

/// Database bytes per sample: the deflated, byte-transposed segment BLOB measured 33.9 bytes
/// per sample on gonio-sim scans (frosted glass, 12,926 samples), rounded up.
pub const BYTES_PER_SAMPLE: u64 = 36;

/// What `plan check` reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanReport {
    /// Samples the scan will store (coarse and peak passes).
    pub points: u64,
    /// Estimated run time in wall seconds: what the operator waits.
    pub duration_s: f64,
    /// The same run on the device's clock, seconds (motion, settling, sampling).
    pub device_s: f64,
    /// Device seconds per wall second the estimate assumed: 1 for an instrument, the
    /// configured `[device] speed` for the simulator.
    pub clock_factor: f64,
    /// Which instrument model the estimate used.
    pub instrument: String,
    /// Estimated database growth, bytes.
    pub bytes: u64,
    pub violations: Vec<Violation>,
    /// Things that do not stop the plan but deserve a look (a run longer than 8 h, more than
    /// 1 GB stored).
    #[serde(default)]
    pub warnings: Vec<Warning>,
}

/// A reason to look at a plan again that does not make it invalid.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Warning {
    /// The report figure it is about (`duration_s`, `bytes`).
    pub field: String,
    pub message: String,
}

/// Validates and costs a plan with `model`; `instrument` names the model in the report.
pub fn check(plan: &ScanPlan, model: DurationModel<'_>, instrument: &str) -> PlanReport {
    let mut report = PlanReport {
        points: 0,
        duration_s: 0.0,
        device_s: 0.0,
        clock_factor: model.clock_factor,
        instrument: instrument.to_string(),
        bytes: 0,
        violations: validate(plan, model.instrument),
        warnings: Vec::new(),
    };
    if !report.violations.is_empty() {
        return report;
    }
    let layouts = path::layout(plan, model.instrument);
    report.points = layouts.iter().map(|b| b.points()).sum();
    let segments: u64 = layouts.iter().map(|b| b.segments() as u64).sum();
    report.bytes = report.points * BYTES_PER_SAMPLE + segments * SEGMENT_OVERHEAD_BYTES;
    let t = model.plan(plan);
    report.duration_s = t.wall_s;
    report.device_s = t.device_s;
    if t.wall_s > LONG_RUN_WALL_S {
        report.warnings.push(Warning {
            field: "duration_s".into(),
            message: format!(
                "the run takes about {:.1} h at clock factor {}, more than {:.0} h: the lamp drifts over \
                 that long and the run outlasts a working day; consider splitting the plan",
                t.wall_s / 3600.0,
                model.clock_factor,
                LONG_RUN_WALL_S / 3600.0
            ),
        });
    }
    if report.bytes > LARGE_SCAN_BYTES {
        report.warnings.push(Warning {
            field: "bytes".into(),
            message: format!(
                "the scan stores about {:.1} GB, more than {:.0} GB; check the free space of the \
                 database's disk",
                report.bytes as f64 / 1e9,
                LARGE_SCAN_BYTES as f64 / 1e9
            ),
        });
    }
    report
}

#[cfg(test)]
mod tests {
    use super::super::kinematics::InstrumentModel;
    use super::super::plan::{PlanFormat, ScanPlan};
    use super::*;

    #[test]
    fn issue_plan_report() {
        let p = ScanPlan::parse(
            r#"{"incident": [{"theta": 0, "phi": 0}, {"theta": 30, "phi": 0}],
            "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 3.0,
            "step_deg": 0.2, "peak": {"radius_deg": 5.0, "step_deg": 0.1}}"#,
            PlanFormat::Json,
            "t",
        )
        .unwrap();
        let m = InstrumentModel::nominal();
        let r = check(&p, DurationModel::new(&m, 1.0), "nominal");
        assert!(r.violations.is_empty());
        assert!(r.warnings.is_empty());
        // Per block: ~1800 * sum of sin over 28 rings + a 101 x 101 patch.
        assert!(
            r.points > 4 * 40_000 && r.points < 4 * 60_000,
            "{}",
            r.points
        );
        // At 1 kHz the samples alone take points/1000 seconds.
        assert!(r.device_s > r.points as f64 / 1000.0, "{r:?}");
        assert!(r.duration_s > r.device_s, "{r:?}");
        assert!(r.bytes > r.points * BYTES_PER_SAMPLE);
        let json = serde_json::to_value(&r).unwrap();
        for k in [
            "points",
            "duration_s",
            "device_s",
            "clock_factor",
            "instrument",
            "bytes",
            "violations",
            "warnings",
        ] {
            assert!(json.get(k).is_some(), "{k}");
        }
    }

    /// A plan of many hours and gigabytes is still valid, with one warning for each.
    #[test]
    fn long_and_large_plans_are_warned_about_not_refused() {
        let p = ScanPlan::parse(
            r#"{"incident": {"theta": [0, 10, 20, 30, 40, 50, 60, 70], "phi": [0, 45, 90, 135]},
            "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 1.0,
            "step_deg": 0.04}"#,
            PlanFormat::Json,
            "t",
        )
        .unwrap();
        let m = InstrumentModel::simulator();
        let r = check(&p, DurationModel::new(&m, 1.0), "sim");
        assert!(r.violations.is_empty(), "{:?}", r.violations);
        assert!(
            r.duration_s > LONG_RUN_WALL_S && r.bytes > LARGE_SCAN_BYTES,
            "{r:?}"
        );
        let fields: Vec<&str> = r.warnings.iter().map(|w| w.field.as_str()).collect();
        assert_eq!(fields, ["duration_s", "bytes"]);
        assert!(r.warnings[0].message.contains("8 h"), "{:?}", r.warnings);
        // The same plan on a simulator fast enough to finish within the 8 h keeps the bytes
        // warning only.
        let fast = check(&p, DurationModel::new(&m, 1000.0), "sim");
        assert!(fast.duration_s < LONG_RUN_WALL_S, "{fast:?}");
        let fields: Vec<&str> = fast.warnings.iter().map(|w| w.field.as_str()).collect();
        assert_eq!(fields, ["bytes"]);
    }
}
