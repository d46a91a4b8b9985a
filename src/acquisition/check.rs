//! The dry-run report of a plan: how many samples, how long, how many bytes, and what is wrong.
//!
//! `goniod plan check` and the API return this without touching the instrument. The duration
//! walks the same segments the engine will run through the kinematic model, so it lands close
//! to the real (or simulated) run time.

use super::kinematics::InstrumentModel;
use super::path::{self, BlockLayout, Segment};
use super::plan::ScanPlan;
use super::validate::{validate, Violation};
use crate::bsdf::{Dir, Side};
use crate::device::AxisPositions;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};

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
    remaining_time(
        plan,
        layouts,
        m,
        home_position(),
        &HashSet::new(),
        &HashMap::new(),
    )
}

/// Model time of what is left of a scan, from axis positions `from`: every segment not in
/// `done`, in the engine's order. A block's peak patch is costed at its actual rows when they
/// are known (`patches`, by block: the coarse pass has run), and otherwise by
/// [`expected_patch_time`], which does not depend on where the patch will land.
pub fn remaining_time(
    plan: &ScanPlan,
    layouts: &[BlockLayout],
    m: &InstrumentModel,
    from: AxisPositions,
    done: &HashSet<u32>,
    patches: &HashMap<u32, Vec<Segment>>,
) -> f64 {
    let mut t = 0.0;
    let mut at = from;
    for (k, b) in layouts.iter().enumerate() {
        for s in b.coarse.iter().filter(|s| !done.contains(&s.index)) {
            t += segment_time(at, s, m);
            at = s.end();
        }
        let rows_left = (0..b.peak_rows).any(|r| !done.contains(&(b.first_peak_index + r)));
        let Some(peak) = plan.peak.filter(|_| rows_left) else {
            continue;
        };
        match patches.get(&b.block) {
            Some(rows) => {
                for s in rows.iter().filter(|s| !done.contains(&s.index)) {
                    t += segment_time(at, s, m);
                    at = s.end();
                }
            }
            None => {
                // The next block's start is included in the expectation (the move there
                // depends on where the patch ends); its own first segment then starts in place.
                let next = layouts[k + 1..]
                    .iter()
                    .find_map(|n| n.coarse.first())
                    .map(|s| s.start());
                t += expected_patch_time(b, peak.step_deg, plan.theta_out_max_deg, at, next, m);
                if let Some(n) = next {
                    at = n;
                }
            }
        }
    }
    t
}

/// Candidate patch centres per block for [`expected_patch_time`].
const PATCH_CANDIDATES: usize = 48;

/// The expected cost of a block's peak patch before the coarse pass has found it: the mean,
/// over centres spread evenly by solid angle over the block's detector hemisphere (within
/// `theta_out_max_deg`), of the move from `from` to the patch, its rows, and the move on to
/// `next`. The peak of a material can be anywhere (a redirecting film's beam, the sheen of a
/// paper at grazing angles, the noise maximum of an opaque sample's transmission), and the
/// rows' speed and the travel to and from them depend on where it is; costing it at the mirror
/// direction was 19 % short on diffuse paper.
pub fn expected_patch_time(
    b: &BlockLayout,
    step_deg: f64,
    theta_out_max_deg: f64,
    from: AxisPositions,
    next: Option<AxisPositions>,
    m: &InstrumentModel,
) -> f64 {
    let side = path::detector_side(b.incident, b.hemisphere);
    let theta_max = theta_out_max_deg.clamp(1.0, 90.0);
    let cos_max = theta_max.to_radians().cos();
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut sum = 0.0;
    for k in 0..PATCH_CANDIDATES {
        // Equal solid angle per candidate: z uniform in [cos theta_max, 1].
        let z = 1.0 - (k as f64 + 0.5) / PATCH_CANDIDATES as f64 * (1.0 - cos_max);
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = golden * k as f64;
        let v = DVec3::new(r * phi.cos(), r * phi.sin(), z);
        let v = match side {
            Side::Front => v,
            Side::Back => DVec3::new(v.x, v.y, -v.z),
        };
        let Some(centre) = Dir::new(v) else { continue };
        let rows = path::peak_rows(b, centre, step_deg, m);
        let mut at = from;
        let mut t = 0.0;
        for s in &rows {
            t += segment_time(at, s, m);
            at = s.end();
        }
        if let Some(n) = next {
            t += m.kinematics.move_time(at, n);
        }
        sum += t;
    }
    sum / PATCH_CANDIDATES as f64
}

#[cfg(test)]
mod tests {
    use super::super::plan::{PlanFormat, ScanPlan};
    use super::*;

    /// The patch estimate does not depend on where the patch will land, lies between the
    /// cheapest and the dearest placement, and a placed patch is costed where it is.
    #[test]
    fn patch_cost_is_an_expectation_and_placed_patches_are_costed_exactly() {
        let p = ScanPlan::parse(
            r#"{"incident": [{"theta": 20, "phi": 0}], "hemispheres": ["reflection"],
            "path_spacing_deg": 12, "step_deg": 1.0, "peak": {"radius_deg": 2, "step_deg": 0.2}}"#,
            PlanFormat::Json,
            "t",
        )
        .unwrap();
        let m = InstrumentModel::nominal();
        let l = path::layout(&p, &m);
        let b = &l[0];
        let from = b.coarse.last().unwrap().end();
        let expected = expected_patch_time(b, 0.2, p.theta_out_max_deg, from, None, &m);
        let placed = |c: crate::bsdf::Angles| {
            let rows = path::peak_rows(b, c.dir(), 0.2, &m);
            let mut at = from;
            let mut t = 0.0;
            for s in &rows {
                t += segment_time(at, s, &m);
                at = s.end();
            }
            (rows, t)
        };
        let costs: Vec<f64> = [(5.0, 0.0), (20.0, 180.0), (60.0, 90.0), (80.0, 0.0)]
            .iter()
            .map(|&(t, ph)| placed(crate::bsdf::Angles::new(t, ph)).1)
            .collect();
        let lo = costs.iter().cloned().fold(f64::MAX, f64::min);
        let hi = costs.iter().cloned().fold(f64::MIN, f64::max);
        assert!(lo < expected && expected < hi, "{lo} {expected} {hi}");
        // Whole plan: coarse + expected patch; with the patch placed, coarse + its rows.
        let done = HashSet::new();
        let total = remaining_time(&p, &l, &m, home_position(), &done, &HashMap::new());
        let coarse: f64 = {
            let mut at = home_position();
            b.coarse
                .iter()
                .map(|s| {
                    let t = segment_time(at, s, &m);
                    at = s.end();
                    t
                })
                .sum()
        };
        assert!((total - (coarse + expected)).abs() < 1e-9);
        let (rows, cost) = placed(crate::bsdf::Angles::new(60.0, 90.0));
        let patches = HashMap::from([(b.block, rows)]);
        let with = remaining_time(&p, &l, &m, home_position(), &done, &patches);
        assert!((with - (coarse + cost)).abs() < 1e-9);
        // Nothing left, nothing to cost.
        let all: HashSet<u32> = (0..b.first_peak_index + b.peak_rows).collect();
        assert_eq!(remaining_time(&p, &l, &m, from, &all, &patches), 0.0);
    }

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
