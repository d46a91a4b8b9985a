//! Which incident direction to measure next.
//!
//! A full anisotropic material takes tens of hours on the instrument, so each direction saved
//! matters. The left-out errors say how badly a candidate predicts a direction it has not
//! seen, and that error grows with the distance to the nearest measured direction. The
//! expected error at an unmeasured direction `d` is therefore
//!
//! `e(d) = e_loo(d) · dist(d, nearest measured) / s`
//!
//! with `e_loo(d)` the left-out rel_rms interpolated to `d` (inverse distance weighted over
//! the left-out directions; the mean held-out sample error when none could be left out) and
//! `s` the median spacing between measured directions (the distance a left-out direction had
//! to its neighbours). Measuring `d` brings its error down to the measured level, so the
//! greedy choice is the scene direction with the largest `e(d)`; it then counts as measured
//! and the next one is chosen the same way.

use super::error::{ErrorKind, IncidentError};
use crate::bsdf::{Angles, Dir};
use serde::{Deserialize, Serialize};

/// One proposed direction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Suggestion {
    pub incident: Angles,
    /// The expected rel_rms there before measuring it.
    pub expected_rel_rms: f64,
    /// The nearest direction measured (or suggested earlier).
    pub nearest: Angles,
    pub distance_deg: f64,
    pub reason: String,
}

fn nearest(d: Dir, set: &[Dir]) -> Option<(Dir, f64)> {
    set.iter()
        .map(|&m| (m, m.angle_to(d).to_degrees()))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// Median distance from each measured direction to its nearest other one, degrees.
fn spacing(measured: &[Dir]) -> f64 {
    let mut v: Vec<f64> = measured
        .iter()
        .enumerate()
        .filter_map(|(k, &d)| {
            measured
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != k)
                .map(|(_, &m)| m.angle_to(d).to_degrees())
                .min_by(f64::total_cmp)
        })
        .filter(|x| *x > 1e-6)
        .collect();
    if v.is_empty() {
        return 10.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2].max(1e-3)
}

/// Proposes `count` directions among `candidates` (a scene's incident grid), given one
/// candidate model's held-out `entries` and the `measured` directions.
pub fn suggest(
    entries: &[IncidentError],
    measured: &[Dir],
    candidates: &[Dir],
    count: usize,
) -> Vec<Suggestion> {
    let loo: Vec<&IncidentError> = entries
        .iter()
        .filter(|e| e.kind == ErrorKind::Direction)
        .collect();
    let samples: Vec<f64> = entries
        .iter()
        .filter(|e| e.kind == ErrorKind::Samples && e.rel_rms.is_finite())
        .map(|e| e.rel_rms)
        .collect();
    let fallback = if samples.is_empty() {
        1.0
    } else {
        samples.iter().sum::<f64>() / samples.len() as f64
    };
    let e_loo = |d: Dir| -> f64 {
        if loo.is_empty() {
            return fallback;
        }
        let (mut w, mut s) = (0.0, 0.0);
        for e in &loo {
            let a = e.dir().angle_to(d).to_degrees().max(0.5);
            let wk = 1.0 / (a * a);
            w += wk;
            s += wk * e.rel_rms.min(1e6);
        }
        s / w
    };
    let s = spacing(measured);
    let mut have: Vec<Dir> = measured.to_vec();
    let mut out = Vec::new();
    for _ in 0..count {
        let best = candidates
            .iter()
            .filter_map(|&d| {
                let (n, dist) = nearest(d, &have)?;
                (dist > 1.0).then(|| (d, n, dist, e_loo(d) * dist / s))
            })
            .max_by(|a, b| a.3.total_cmp(&b.3).then(b.0.z().total_cmp(&a.0.z())));
        let Some((d, n, dist, e)) = best else { break };
        let reason = format!(
            "expected rel_rms {e:.3}: {dist:.1} deg from the nearest measured direction {} \
             (median spacing {s:.1} deg), left-out error there {:.3}",
            n.angles(),
            e_loo(d)
        );
        out.push(Suggestion {
            incident: d.angles(),
            expected_rel_rms: e,
            nearest: n.angles(),
            distance_deg: dist,
            reason,
        });
        have.push(d);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gap_is_filled_first() {
        let measured: Vec<Dir> = [0.0, 10.0, 20.0, 30.0, 60.0, 70.0]
            .iter()
            .map(|&t| Angles::new(t, 0.0).dir())
            .collect();
        let grid: Vec<Dir> = (0..=14)
            .map(|k| Angles::new(k as f64 * 5.0, 0.0).dir())
            .collect();
        let s = suggest(&[], &measured, &grid, 2);
        assert_eq!(s.len(), 2);
        assert!((s[0].incident.theta - 45.0).abs() < 1e-9, "{s:?}");
        assert!(
            s[1].incident.theta > 30.0 && s[1].incident.theta < 60.0,
            "{s:?}"
        );
    }
}
