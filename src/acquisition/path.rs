//! Detector paths: how a plan turns into sweep segments.
//!
//! For every (incident direction, hemisphere) *block* the detector sweeps rings of constant
//! outgoing polar angle, `path_spacing_deg` apart, sampling every `step_deg` of arc, in
//! alternating directions so the head never travels back around a full ring. Optionally a
//! dense patch of rows follows, centred on the peak found in the block's stored coarse
//! samples ([`super::peak`]). Every segment has a fixed global index and a point count known
//! before the scan starts, so progress has a true total and the simulator can make each sample
//! a pure function of (seed, segment, index).

use super::kinematics::InstrumentModel;
use super::plan::ScanPlan;
use crate::bsdf::{Angles, Dir, Hemisphere, Side};
use crate::device::{Axis, AxisPositions, DetectorPos, SamplePose, SweepSegment};
use serde::{Deserialize, Serialize};

/// Coarse pass or dense peak patch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pass {
    Coarse,
    Peak,
}

impl Pass {
    pub fn as_str(self) -> &'static str {
        match self {
            Pass::Coarse => "coarse",
            Pass::Peak => "peak",
        }
    }
    pub fn parse(s: &str) -> Option<Pass> {
        match s {
            "coarse" => Some(Pass::Coarse),
            "peak" => Some(Pass::Peak),
            _ => None,
        }
    }
}

/// One sweep: an arc of constant detector polar angle (angle from the lamp, lab frame),
/// travelled in detector axis space from `phi_from` to `phi_to` with `points` samples at the
/// DAQ rate. Constant-`det_theta` arcs are straight lines in axis space, which is what the
/// device sweeps (`device::SweepSegment`), and they are circles around the lamp, so the head
/// never crosses the beam.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// Global index in the scan, 0-based, stable across runs of the same plan.
    pub index: u32,
    /// Index of the (incident, hemisphere) block in [`ScanPlan::blocks`].
    pub block: u32,
    pub pass: Pass,
    /// Incident direction (toward the lamp), sample frame.
    pub incident: Angles,
    pub hemisphere: Hemisphere,
    /// Detector polar axis, degrees from the lamp direction.
    pub det_theta: f64,
    /// Detector azimuth axis at the first and the last sample, degrees.
    pub phi_from: f64,
    pub phi_to: f64,
    /// Number of samples, both ends included.
    pub points: u32,
}

impl Segment {
    /// The sample mount pose of this segment's block.
    pub fn pose(&self) -> SamplePose {
        SamplePose {
            theta: self.incident.theta,
            phi: self.incident.phi,
        }
    }
    /// Axis-space increment between samples, degrees (signed).
    pub fn phi_step(&self) -> f64 {
        if self.points < 2 {
            0.0
        } else {
            (self.phi_to - self.phi_from) / (self.points - 1) as f64
        }
    }
    /// Detector axes of sample `k`.
    pub fn detector(&self, k: u32) -> DetectorPos {
        DetectorPos {
            theta: self.det_theta,
            phi: self.phi_from + self.phi_step() * k as f64,
        }
    }
    /// Axis positions at the start of the sweep.
    pub fn start(&self) -> AxisPositions {
        AxisPositions {
            sample: self.pose(),
            detector: self.detector(0),
        }
    }
    /// Axis positions at the end of the sweep.
    pub fn end(&self) -> AxisPositions {
        AxisPositions {
            sample: self.pose(),
            detector: self.detector(self.points.saturating_sub(1)),
        }
    }
    /// Outgoing direction of sample `k` in the sample frame.
    pub fn outgoing(&self, k: u32) -> Dir {
        self.pose().to_sample(self.detector(k).lab_dir())
    }
    /// The device sweep for this segment at `rate_hz`: its speed puts exactly `points`
    /// samples on it (see `SweepSegment::sample_count`).
    pub fn sweep(&self, rate_hz: f64) -> SweepSegment {
        let step = self.phi_step().abs();
        SweepSegment {
            from: self.detector(0),
            to: self.detector(self.points.saturating_sub(1)),
            speed_deg_s: if step > 0.0 { step * rate_hz } else { 1.0 },
        }
    }
    /// The sampling rate of this sweep: the DAQ rate, lowered where the head would otherwise
    /// have to move faster than the azimuth axis can (small rings near the lamp or the pole).
    pub fn rate(&self, instrument: &InstrumentModel) -> f64 {
        let daq = instrument.daq_rate();
        let vmax = instrument.axis(Axis::DetPhi).vmax;
        let step = self.phi_step().abs();
        if vmax > 0.0 && step > 0.0 && step * daq > vmax {
            // A hair under the limit, so rounding never asks the device for more than vmax.
            vmax / step * (1.0 - 1e-6)
        } else {
            daq
        }
    }
    /// Time the sweep itself takes at `rate_hz`, seconds.
    pub fn sweep_time(&self, rate_hz: f64) -> f64 {
        self.points.saturating_sub(1) as f64 / rate_hz
    }
}

/// Wraps an azimuth into [0, 360).
pub fn wrap_phi(phi: f64) -> f64 {
    let p = phi.rem_euclid(360.0);
    if p >= 360.0 {
        0.0
    } else {
        p
    }
}

/// The side the detector sweeps for a block.
pub fn detector_side(incident: Angles, hemisphere: Hemisphere) -> Side {
    let source = incident.dir().side();
    match hemisphere {
        Hemisphere::Reflection => source,
        Hemisphere::Transmission => source.other(),
    }
}

/// Polar angle of `d` from the normal of `side`, degrees.
pub fn local_theta(side: Side, d: Dir) -> f64 {
    let a = d.angles();
    match side {
        Side::Front => a.theta,
        Side::Back => 180.0 - a.theta,
    }
}

/// The segments of one block and how many peak rows follow them.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockLayout {
    pub block: u32,
    pub incident: Angles,
    pub hemisphere: Hemisphere,
    pub coarse: Vec<Segment>,
    /// Global index of the first peak row (rows are consecutive); meaningful when `peak_rows > 0`.
    pub first_peak_index: u32,
    pub peak_rows: u32,
    pub peak_points_per_row: u32,
}

impl BlockLayout {
    /// Samples in the block, peak patch included.
    pub fn points(&self) -> u64 {
        self.coarse.iter().map(|s| s.points as u64).sum::<u64>()
            + self.peak_rows as u64 * self.peak_points_per_row as u64
    }
    /// Segment count, peak rows included.
    pub fn segments(&self) -> u32 {
        self.coarse.len() as u32 + self.peak_rows
    }
}

/// Number of rows (and points per row) of a peak patch: `2n + 1` with `n = round(r / step)`.
pub fn patch_size(radius_deg: f64, step_deg: f64) -> u32 {
    if !(radius_deg > 0.0 && step_deg > 0.0) {
        return 0;
    }
    2 * (radius_deg / step_deg).round().max(1.0) as u32 + 1
}

/// The arc of azimuths on the lab ring `det_theta` whose directions lie within `theta_max` of
/// the detector-side normal `n` (lab frame): `None` if empty, `(centre, half_width)` otherwise
/// (half width 180 for the full ring).
fn ring_arc(det_theta: f64, n: Dir, theta_max: f64) -> Option<(f64, f64)> {
    let (st, ct) = det_theta.to_radians().sin_cos();
    let rho = n.x().hypot(n.y());
    let c = theta_max.to_radians().cos();
    if rho * st < 1e-12 {
        return (ct * n.z() >= c).then_some((0.0, 180.0));
    }
    let q = (c - ct * n.z()) / (st * rho);
    if q <= -1.0 {
        Some((0.0, 180.0))
    } else if q >= 1.0 {
        None
    } else {
        Some((n.y().atan2(n.x()).to_degrees(), q.acos().to_degrees()))
    }
}

/// Shifts an azimuth interval by whole turns so it fits the detector azimuth soft limits
/// (the same directions, other axis positions); unchanged if no shift fits.
fn fit_phi(from: f64, to: f64, instrument: &InstrumentModel) -> (f64, f64) {
    let lim = instrument.axis(Axis::DetPhi);
    for shift in [0.0, -360.0, 360.0, -720.0] {
        let (a, b) = (from + shift, to + shift);
        if a.min(b) >= lim.min && a.max(b) <= lim.max {
            return (a, b);
        }
    }
    (from, to)
}

/// Lays out every block of a (valid) plan. Segment indices run through all blocks in order:
/// a block's coarse arcs, then its peak rows.
pub fn layout(plan: &ScanPlan, instrument: &InstrumentModel) -> Vec<BlockLayout> {
    let patch = plan
        .peak
        .map(|p| patch_size(p.radius_deg, p.step_deg))
        .unwrap_or(0);
    let spacing = plan.path_spacing_deg;
    let step = plan.step_deg;
    let mut next = 0u32;
    let mut out = Vec::new();
    for (b, (incident, hemisphere)) in plan.blocks().into_iter().enumerate() {
        let pose = SamplePose {
            theta: incident.theta,
            phi: incident.phi,
        };
        let normal = match detector_side(incident, hemisphere) {
            Side::Front => Dir::FRONT_NORMAL,
            Side::Back => Dir::BACK_NORMAL,
        };
        let n_lab = pose.to_lab(normal);
        let mut coarse = Vec::new();
        let mut k = 0u32;
        let sane = spacing > 0.0 && step > 0.0;
        loop {
            let t = spacing * (k as f64 + 0.5);
            if !sane || t >= 180.0 {
                break;
            }
            k += 1;
            if t <= instrument.shadow_deg {
                continue; // the whole ring is in the head's shadow
            }
            let Some((centre, half)) = ring_arc(t, n_lab, plan.theta_out_max_deg) else {
                continue;
            };
            let ring = t.to_radians().sin();
            let (from, to, points) = if half >= 180.0 {
                let n = ((360.0 * ring / step).ceil() as u32).max(2);
                (0.0, 360.0 - 360.0 / n as f64, n)
            } else {
                let n = ((2.0 * half * ring / step).ceil() as u32 + 1).max(2);
                let from = wrap_phi(centre - half);
                (from, from + 2.0 * half, n)
            };
            let (from, to) = fit_phi(from, to, instrument);
            // Alternate the sweep direction arc by arc (boustrophedon).
            let (from, to) = if coarse.len() % 2 == 0 {
                (from, to)
            } else {
                (to, from)
            };
            coarse.push(Segment {
                index: next,
                block: b as u32,
                pass: Pass::Coarse,
                incident,
                hemisphere,
                det_theta: t,
                phi_from: from,
                phi_to: to,
                points,
            });
            next += 1;
        }
        let first_peak_index = next;
        next += patch;
        out.push(BlockLayout {
            block: b as u32,
            incident,
            hemisphere,
            coarse,
            first_peak_index,
            peak_rows: patch,
            peak_points_per_row: patch,
        });
    }
    out
}

/// The rows of a peak patch centred on `centre` (a sample-frame direction).
///
/// The patch has a fixed number of rows and points whatever its centre, so the scan total is
/// known before the coarse pass. Rows are lab rings `step` apart in detector polar angle,
/// clamped to stay clear of the lamp's shadow and the far pole; along a row points are `step`
/// of arc apart (a row near the pole wraps the whole ring).
pub fn peak_rows(
    layout: &BlockLayout,
    centre: Dir,
    step_deg: f64,
    instrument: &InstrumentModel,
) -> Vec<Segment> {
    let pose = SamplePose {
        theta: layout.incident.theta,
        phi: layout.incident.phi,
    };
    let c = pose.to_lab(centre).angles();
    let m = layout.peak_points_per_row;
    let half = (layout.peak_rows / 2) as i64;
    let lo = (instrument.shadow_deg + step_deg).max(step_deg / 2.0);
    let hi = 180.0 - step_deg / 2.0;
    let mut rows = Vec::with_capacity(layout.peak_rows as usize);
    for (r, j) in (-half..=half).enumerate() {
        let t = (c.theta + j as f64 * step_deg).clamp(lo, hi);
        let mut dphi = step_deg / t.to_radians().sin().max(1e-9);
        if dphi * (m.saturating_sub(1)) as f64 >= 360.0 {
            dphi = 360.0 / m as f64;
        }
        let span = dphi * (m.saturating_sub(1)) as f64;
        let (from, _) = fit_phi(
            wrap_phi(c.phi - span / 2.0),
            wrap_phi(c.phi - span / 2.0) + span,
            instrument,
        );
        let (from, to) = if r % 2 == 0 {
            (from, from + span)
        } else {
            (from + span, from)
        };
        rows.push(Segment {
            index: layout.first_peak_index + r as u32,
            block: layout.block,
            pass: Pass::Peak,
            incident: layout.incident,
            hemisphere: layout.hemisphere,
            det_theta: t,
            phi_from: from,
            phi_to: to,
            points: m,
        });
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::super::plan::{PlanFormat, ScanPlan};
    use super::*;

    fn plan(json: &str) -> ScanPlan {
        ScanPlan::parse(json, PlanFormat::Json, "t").unwrap()
    }

    #[test]
    fn arcs_stay_on_the_detector_side_and_indices_are_consecutive() {
        let p = plan(
            r#"{"incident": [{"theta": 0, "phi": 0}, {"theta": 40, "phi": 30}, {"theta": 150, "phi": 0}],
            "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 5,
            "step_deg": 1, "peak": {"radius_deg": 2, "step_deg": 0.5}}"#,
        );
        let m = InstrumentModel::nominal();
        let l = layout(&p, &m);
        assert_eq!(l.len(), 6);
        let mut expect = 0;
        for b in &l {
            let side = detector_side(b.incident, b.hemisphere);
            assert!(!b.coarse.is_empty());
            for s in &b.coarse {
                assert_eq!(s.index, expect);
                expect += 1;
                assert_eq!(s.sweep(1000.0).sample_count(1000.0), s.points);
                assert!(m.kinematics.violation(s.start()).is_none(), "{s:?}");
                assert!(m.kinematics.violation(s.end()).is_none(), "{s:?}");
                for k in 0..s.points {
                    let o = s.outgoing(k);
                    assert_eq!(o.side(), side, "{s:?} k={k}");
                    assert!(local_theta(side, o) <= p.theta_out_max_deg + 1e-6);
                }
                // Neighbouring samples are at most step_deg of arc apart.
                let gap = s.outgoing(0).angle_to(s.outgoing(1)).to_degrees();
                assert!(gap <= 1.0 + 1e-9, "{gap}");
            }
            assert_eq!(b.first_peak_index, expect);
            expect += b.peak_rows;
            assert_eq!(b.peak_rows, 9);
        }
    }

    #[test]
    fn coarse_arcs_cover_the_hemisphere() {
        // Every direction of the hemisphere (within theta_max) is within a path spacing of a sample.
        let p = plan(
            r#"{"incident": [{"theta": 40, "phi": 30}], "hemispheres": ["transmission"],
            "path_spacing_deg": 4, "step_deg": 1}"#,
        );
        let l = &layout(&p, &InstrumentModel::nominal())[0];
        let dirs: Vec<Dir> = l
            .coarse
            .iter()
            .flat_map(|s| (0..s.points).map(move |k| s.outgoing(k)))
            .collect();
        for t in (5..80).step_by(7) {
            for ph in (0..360).step_by(17) {
                let d = Angles::new(180.0 - t as f64, ph as f64).dir();
                let best = dirs
                    .iter()
                    .map(|o| o.angle_to(d).to_degrees())
                    .fold(f64::MAX, f64::min);
                assert!(best < 2.5, "{t} {ph}: {best}");
            }
        }
    }

    #[test]
    fn peak_patch_has_fixed_size_and_is_centred() {
        let p = plan(
            r#"{"incident": [{"theta": 20, "phi": 0}], "hemispheres": ["transmission"],
            "path_spacing_deg": 3, "step_deg": 0.2, "peak": {"radius_deg": 1, "step_deg": 0.1}}"#,
        );
        let m = InstrumentModel::nominal();
        let l = &layout(&p, &m)[0];
        for centre in [Angles::new(150.0, 80.0), Angles::new(160.0, 180.0)] {
            let rows = peak_rows(l, centre.dir(), 0.1, &m);
            assert_eq!(rows.len() as u32, l.peak_rows);
            assert!(rows.iter().all(|r| r.points == l.peak_points_per_row));
            let mid = rows[rows.len() / 2];
            let c = mid.outgoing(mid.points / 2);
            assert!(
                c.angle_to(centre.dir()).to_degrees() < 0.05,
                "{:?} vs {centre}",
                c.angles()
            );
            for r in &rows {
                assert_eq!(r.sweep(1000.0).sample_count(1000.0), r.points);
            }
        }
    }
}
