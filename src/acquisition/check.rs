//! The dry-run report of a plan: how many samples, how long, how many bytes, and what is wrong.
//!
//! `goniod plan check` and the API return this without touching the instrument. The duration
//! walks the same segments the engine will run through the kinematic model, so it lands close
//! to the real (or simulated) run time.

use super::kinematics::InstrumentModel;
use super::path::{self, BlockLayout, Segment};
use super::plan::ScanPlan;
use super::validate::{validate, Violation};
use crate::device::AxisPositions;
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
    /// Estimated run time from the kinematic model, seconds.
    pub duration_s: f64,
    /// Estimated database growth, bytes.
    pub bytes: u64,
    pub violations: Vec<Violation>,
}

/// Validates and costs a plan.
pub fn check(plan: &ScanPlan, instrument: &InstrumentModel) -> PlanReport {
    let violations = validate(plan, instrument);
    if !violations.is_empty() {
        return PlanReport {
            points: 0,
            duration_s: 0.0,
            bytes: 0,
            violations,
        };
    }
    let layouts = path::layout(plan, instrument);
    let points: u64 = layouts.iter().map(|b| b.points()).sum();
    let segments: u64 = layouts.iter().map(|b| b.segments() as u64).sum();
    PlanReport {
        points,
        duration_s: duration(plan, &layouts, instrument),
        bytes: points * BYTES_PER_SAMPLE + segments * SEGMENT_OVERHEAD_BYTES,
        violations,
    }
}

/// Time the engine spends on one segment coming from axis positions `from`: the move to its
/// start (all axes at once, plus settling) and the sweep at the DAQ rate.
pub fn segment_time(from: AxisPositions, seg: &Segment, instrument: &InstrumentModel) -> f64 {
    instrument.kinematics.move_time(from, seg.start())
        + seg.sweep_time(seg.rate(instrument))
        + instrument.overhead_s
}

/// Where the instrument is after homing.
pub fn home_position() -> AxisPositions {
    AxisPositions::from_array([0.0; 4])
}

fn duration(plan: &ScanPlan, layouts: &[BlockLayout], m: &InstrumentModel) -> f64 {
    let mut t = 0.0;
    let mut at = home_position();
    for b in layouts {
        let mut segs: Vec<Segment> = b.coarse.clone();
        if let Some(p) = plan.peak {
            // The patch's position is unknown until the coarse pass; cost it at the mirror
            // (or straight-through) direction: it has the same size and nearly the same path.
            let centre = match b.hemisphere {
                crate::bsdf::Hemisphere::Reflection => b.incident.dir().mirrored(),
                crate::bsdf::Hemisphere::Transmission => b.incident.dir().reversed(),
            };
            segs.extend(path::peak_rows(b, centre, p.step_deg, m));
        }
        for s in &segs {
            t += segment_time(at, s, m);
            at = s.end();
        }
    }
    t
}

#[cfg(test)]
mod tests {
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
        let r = check(&p, &InstrumentModel::nominal());
        assert!(r.violations.is_empty());
        // Per block: ~1800 * sum of sin over 28 rings + a 101 x 101 patch.
        assert!(
            r.points > 4 * 40_000 && r.points < 4 * 60_000,
            "{}",
            r.points
        );
        // At 1 kHz the samples alone take points/1000 seconds.
        assert!(r.duration_s > r.points as f64 / 1000.0, "{r:?}");
        assert!(r.bytes > r.points * BYTES_PER_SAMPLE);
        let json = serde_json::to_value(&r).unwrap();
        for k in ["points", "duration_s", "bytes", "violations"] {
            assert!(json.get(k).is_some());
        }
    }
}
