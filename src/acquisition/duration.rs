//! The one duration model of a scan.
//!
//! Every figure goniod gives for how long a scan takes comes from here: `goniod plan check`,
//! `POST /api/plans/check`, the ETA of a queued scan and the live ETA of the running one.
//!
//! * **Device time.** The plan's segments are walked in the engine's order through the
//!   instrument's kinematics: the move to each segment's start (all axes at once, plus
//!   settling) and the sweep at its sampling rate. A block's peak patch is costed by its
//!   expectation over the hemisphere until the coarse pass has placed it, then where it is.
//!   This is time on the device's own clock and depends on nothing but the plan and the model.
//! * **Wall time.** The device clock runs at a fixed rate against the wall clock, the *clock
//!   factor*: 1 for an instrument, `[device] speed` for gonio-sim (speed 3 runs motion and
//!   sampling three times faster). Device time is divided by it; the host's own time per
//!   segment (commands and replies, the commit, progress), which no clock factor speeds up,
//!   is added as [`SEGMENT_HOST_WALL_S`] per segment.
//!
//! Homing and the dark calibration before the first segment are not included: they take a
//! few device seconds whatever the plan.

use super::kinematics::InstrumentModel;
use super::path::{self, BlockLayout, Segment};
use super::plan::ScanPlan;
use crate::bsdf::{Dir, Side};
use crate::config::{DeviceConfig, DeviceKind};
use crate::device::AxisPositions;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};

/// Wall time per segment besides the modelled motion and sampling: the lamp check, move and
/// sweep requests with their replies over the serial line, the segment's commit and the
/// progress update. Measured on gonio-sim runs of the daemon (docs/benchmarks.md, "Plan
/// duration"); part of the measured gap grows as the clock factor falls, so the figure is the
/// one at clock factor 3.
pub const SEGMENT_HOST_WALL_S: f64 = 0.02;

/// A run longer than this (wall seconds) gets a warning in the plan report: lamp drift over a
/// working day, and an operator who cannot watch it end.
pub const LONG_RUN_WALL_S: f64 = 8.0 * 3600.0;

/// A scan storing more than this (bytes, 1 GB = 10^9) gets a warning in the plan report.
pub const LARGE_SCAN_BYTES: u64 = 1_000_000_000;

/// The instrument model and the device clock's rate: everything a duration depends on.
#[derive(Clone, Copy, Debug)]
pub struct DurationModel<'a> {
    pub instrument: &'a InstrumentModel,
    /// Device seconds per wall second (see the module doc); finite and > 0.
    pub clock_factor: f64,
}

/// How long something takes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// On the device's clock, seconds: motion, settling and sampling.
    pub device_s: f64,
    /// Segments to measure (an unplaced peak patch counts with its expected rows).
    pub segments: f64,
    /// What the operator waits, seconds.
    pub wall_s: f64,
}

impl<'a> DurationModel<'a> {
    /// A model at `clock_factor` (anything not finite and positive is taken as 1).
    pub fn new(instrument: &'a InstrumentModel, clock_factor: f64) -> DurationModel<'a> {
        let clock_factor = if clock_factor.is_finite() && clock_factor > 0.0 {
            clock_factor
        } else {
            1.0
        };
        DurationModel {
            instrument,
            clock_factor,
        }
    }

    /// The whole plan, from the home position.
    pub fn plan(&self, plan: &ScanPlan) -> Estimate {
        let layouts = path::layout(plan, self.instrument);
        self.remaining(
            plan,
            &layouts,
            home_position(),
            &HashSet::new(),
            &HashMap::new(),
        )
    }

    /// What is left of a scan, from axis positions `from`: every segment not in `done`, in the
    /// engine's order. A block's peak patch is costed at its actual rows when they are known
    /// (`patches`, by block: the coarse pass has run), and otherwise by its expectation
    /// ([`expected_patch`]), which does not depend on where the patch will land.
    pub fn remaining(
        &self,
        plan: &ScanPlan,
        layouts: &[BlockLayout],
        from: AxisPositions,
        done: &HashSet<u32>,
        patches: &HashMap<u32, Vec<Segment>>,
    ) -> Estimate {
        let m = self.instrument;
        let mut t = 0.0;
        let mut n = 0.0;
        let mut at = from;
        for (k, b) in layouts.iter().enumerate() {
            for s in b.coarse.iter().filter(|s| !done.contains(&s.index)) {
                t += segment_time(at, s, m);
                n += 1.0;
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
                        n += 1.0;
                        at = s.end();
                    }
                }
                None => {
                    // The next block's start is included in the expectation (the move there
                    // depends on where the patch ends); its own first segment then starts in
                    // place.
                    let next = layouts[k + 1..]
                        .iter()
                        .find_map(|n| n.coarse.first())
                        .map(|s| s.start());
                    let (pt, pn) =
                        expected_patch(b, peak.step_deg, plan.theta_out_max_deg, at, next, m);
                    t += pt;
                    n += pn;
                    if let Some(s) = next {
                        at = s;
                    }
                }
            }
        }
        self.estimate(t, n)
    }

    /// Device seconds of work over `segments` segments, with its wall time.
    pub fn estimate(&self, device_s: f64, segments: f64) -> Estimate {
        Estimate {
            device_s,
            segments,
            wall_s: device_s / self.clock_factor + segments * SEGMENT_HOST_WALL_S,
        }
    }
}

/// The clock factor of the configured device: `[device] speed` for the simulator, 1 for an
/// instrument (whose clock is the wall clock).
pub fn clock_factor(device: &DeviceConfig) -> f64 {
    match device.kind {
        DeviceKind::Simulated => device.speed,
        DeviceKind::Serial | DeviceKind::Tcp => 1.0,
    }
}

/// The instrument model to plan with when no device can be asked, with a label saying which
/// it is: for a simulated device the model gonio-sim reports with its defaults (so the figure
/// is the daemon's), for hardware the nominal pgII figures.
pub fn offline_instrument(device: &DeviceConfig) -> (InstrumentModel, String) {
    match device.kind {
        DeviceKind::Simulated => (
            InstrumentModel::simulator(),
            "gonio-sim defaults (what the simulated device reports)".into(),
        ),
        DeviceKind::Serial | DeviceKind::Tcp => (
            InstrumentModel::nominal(),
            "nominal pgII figures (the device was not asked; see --instrument)".into(),
        ),
    }
}

/// The live ETA of a running scan: the model's wall time left, at the pace this run has kept
/// against the model so far (wall seconds taken per modelled wall second of work done). Before
/// any work is done, and at a pace that is not a number, it is the model's figure itself.
pub fn live_eta_s(remaining_wall_s: f64, worked_wall_s: f64, elapsed_wall_s: f64) -> f64 {
    let pace = elapsed_wall_s / worked_wall_s;
    let eta = if worked_wall_s > 0.0 && elapsed_wall_s > 0.0 && pace.is_finite() {
        remaining_wall_s * pace
    } else {
        remaining_wall_s
    };
    eta.max(0.0)
}

/// Device time the engine spends on one segment coming from axis positions `from`: the move
/// to its start (all axes at once, plus settling) and the sweep at its sampling rate.
pub fn segment_time(from: AxisPositions, seg: &Segment, instrument: &InstrumentModel) -> f64 {
    instrument.kinematics.move_time(from, seg.start()) + seg.sweep_time(seg.rate(instrument))
}

/// Where the instrument is after homing.
pub fn home_position() -> AxisPositions {
    AxisPositions::from_array([0.0; 4])
}

/// Candidate patch centres per block for [`expected_patch`].
const PATCH_CANDIDATES: usize = 48;

/// The expected cost of a block's peak patch before the coarse pass has found it, as (device
/// seconds, rows): the mean, over centres spread evenly by solid angle over the block's
/// detector hemisphere (within `theta_out_max_deg`), of the move from `from` to the patch, its
/// rows, and the move on to `next`. The peak of a material can be anywhere (a redirecting
/// film's beam, the sheen of a paper at grazing angles, the noise maximum of an opaque
/// sample's transmission), and the rows' speed and the travel to and from them depend on where
/// it is; costing it at the mirror direction alone comes out short on diffuse paper.
pub fn expected_patch(
    b: &BlockLayout,
    step_deg: f64,
    theta_out_max_deg: f64,
    from: AxisPositions,
    next: Option<AxisPositions>,
    m: &InstrumentModel,
) -> (f64, f64) {
    let side = path::detector_side(b.incident, b.hemisphere);
    let theta_max = theta_out_max_deg.clamp(1.0, 90.0);
    let cos_max = theta_max.to_radians().cos();
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut sum = 0.0;
    let mut rows_sum = 0.0;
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
        rows_sum += rows.len() as f64;
    }
    (
        sum / PATCH_CANDIDATES as f64,
        rows_sum / PATCH_CANDIDATES as f64,
    )
}

#[cfg(test)]
mod tests {
    use super::super::plan::{PlanFormat, ScanPlan};
    use super::*;

    fn plan(json: &str) -> ScanPlan {
        ScanPlan::parse(json, PlanFormat::Json, "t").unwrap()
    }

    /// The patch estimate does not depend on where the patch will land, lies between the
    /// cheapest and the dearest placement, and a placed patch is costed where it is.
    #[test]
    fn patch_cost_is_an_expectation_and_placed_patches_are_costed_exactly() {
        let p = plan(
            r#"{"incident": [{"theta": 20, "phi": 0}], "hemispheres": ["reflection"],
            "path_spacing_deg": 12, "step_deg": 1.0, "peak": {"radius_deg": 2, "step_deg": 0.2}}"#,
        );
        let m = InstrumentModel::nominal();
        let d = DurationModel::new(&m, 1.0);
        let l = path::layout(&p, &m);
        let b = &l[0];
        let from = b.coarse.last().unwrap().end();
        let (expected, _) = expected_patch(b, 0.2, p.theta_out_max_deg, from, None, &m);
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
        let total = d.remaining(&p, &l, home_position(), &done, &HashMap::new());
        assert_eq!(total, d.plan(&p));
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
        assert!((total.device_s - (coarse + expected)).abs() < 1e-9);
        let (rows, cost) = placed(crate::bsdf::Angles::new(60.0, 90.0));
        let n_rows = rows.len() as f64;
        let patches = HashMap::from([(b.block, rows)]);
        let with = d.remaining(&p, &l, home_position(), &done, &patches);
        assert!((with.device_s - (coarse + cost)).abs() < 1e-9);
        assert_eq!(with.segments, b.coarse.len() as f64 + n_rows);
        // Nothing left, nothing to cost.
        let all: HashSet<u32> = (0..b.first_peak_index + b.peak_rows).collect();
        assert_eq!(
            d.remaining(&p, &l, from, &all, &patches),
            Estimate::default()
        );
    }

    /// Wall time is device time over the clock factor plus the host's time per segment, which
    /// the clock factor does not touch.
    #[test]
    fn wall_time_is_device_time_over_the_clock_factor_plus_host_time() {
        let p = plan(
            r#"{"incident": [{"theta": 0, "phi": 0}, {"theta": 30, "phi": 0}],
            "hemispheres": ["reflection"], "path_spacing_deg": 6, "step_deg": 0.5}"#,
        );
        let m = InstrumentModel::simulator();
        let at1 = DurationModel::new(&m, 1.0).plan(&p);
        let at3 = DurationModel::new(&m, 3.0).plan(&p);
        assert_eq!(at1.device_s, at3.device_s);
        assert_eq!(at1.segments, at3.segments);
        let host = at1.segments * SEGMENT_HOST_WALL_S;
        assert!((at1.wall_s - (at1.device_s + host)).abs() < 1e-9);
        assert!(((at3.wall_s - host) - (at1.wall_s - host) / 3.0).abs() < 1e-9);
        // Nonsense clock factors fall back to real time.
        for bad in [0.0, -2.0, f64::NAN, f64::INFINITY] {
            assert_eq!(DurationModel::new(&m, bad).plan(&p), at1);
        }
    }

    #[test]
    fn live_eta_keeps_the_model_until_work_is_done_then_follows_the_pace() {
        assert_eq!(live_eta_s(100.0, 0.0, 5.0), 100.0);
        assert_eq!(live_eta_s(100.0, 10.0, 0.0), 100.0);
        // Twice as slow as modelled so far: twice the model's time left.
        assert_eq!(live_eta_s(100.0, 10.0, 20.0), 200.0);
        assert_eq!(live_eta_s(-1.0, 10.0, 20.0), 0.0);
    }
}
