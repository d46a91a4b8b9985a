//! A candidate's error at directions nobody measured, from its held-out errors.
//!
//! Held-out numbers exist at the measured incident directions (random samples held out:
//! how well the candidate reproduces a measured direction) and at up to five left-out
//! directions (how well it predicts a direction it never saw). At a scene direction within
//! [`NEAR_DEG`] of a measured one the first kind applies; farther away the second, inverse
//! distance weighted over the left-out directions of that component. Both are per-direction
//! numbers; a scene's summary is their `|cos θi|`-weighted RMS (rel_rms, log_rms) and their
//! maximum (hemi_err).

use super::error::{ErrorKind, ErrorSummary, IncidentError};
use crate::bsdf::{Component, Dir};

/// Scene directions this close to a measured direction count as measured, degrees.
pub const NEAR_DEG: f64 = 2.0;

/// The estimated numbers of one component at `d`; `None` without any held-out number for it.
pub fn at(entries: &[IncidentError], c: Component, d: Dir) -> Option<ErrorSummary> {
    let name = c.name();
    let mine: Vec<&IncidentError> = entries.iter().filter(|e| e.component == name).collect();
    let nearest_sample = mine
        .iter()
        .filter(|e| e.kind == ErrorKind::Samples)
        .map(|e| (e.dir().angle_to(d).to_degrees(), *e))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    let of = |e: &IncidentError| ErrorSummary {
        rel_rms: e.rel_rms,
        log_rms: e.log_rms,
        hemi_err: e.hemi_err,
    };
    if let Some((dist, e)) = nearest_sample {
        if dist <= NEAR_DEG {
            return Some(of(e));
        }
    }
    let dirs: Vec<&IncidentError> = mine
        .iter()
        .filter(|e| e.kind == ErrorKind::Direction)
        .copied()
        .collect();
    if dirs.is_empty() {
        return nearest_sample.map(|(_, e)| of(e));
    }
    let (mut w, mut r, mut l, mut h) = (0.0, 0.0, 0.0, 0.0);
    for e in dirs {
        let a = e.dir().angle_to(d).to_degrees().max(0.5);
        let wk = 1.0 / (a * a);
        w += wk;
        r += wk * e.rel_rms;
        l += wk * e.log_rms;
        h += wk * e.hemi_err;
    }
    Some(ErrorSummary {
        rel_rms: r / w,
        log_rms: l / w,
        hemi_err: h / w,
    })
}

/// The scene summary over `dirs` x `components` (pairs whose source side differs from the
/// direction's are skipped); `None` when no pair has a held-out number.
pub fn over(
    entries: &[IncidentError],
    dirs: &[Dir],
    components: &[Component],
) -> Option<ErrorSummary> {
    let (mut w, mut r2, mut l2, mut h) = (0.0, 0.0, 0.0, 0.0f64);
    for &d in dirs {
        for &c in components.iter().filter(|c| c.source == d.side()) {
            if let Some(e) = at(entries, c, d) {
                let wk = d.z().abs().max(1e-3);
                w += wk;
                r2 += wk * e.rel_rms * e.rel_rms;
                l2 += wk * e.log_rms * e.log_rms;
                h = h.max(e.hemi_err);
            }
        }
    }
    (w > 0.0).then(|| ErrorSummary {
        rel_rms: (r2 / w).sqrt(),
        log_rms: (l2 / w).sqrt(),
        hemi_err: h,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bsdf::{Angles, Hemisphere, Side};
    use crate::fit::compare::error::Sums;

    fn entry(theta: f64, kind: ErrorKind, rel: f64) -> IncidentError {
        let c = Component::new(Side::Front, Hemisphere::Transmission);
        let mut e =
            IncidentError::from_sums(Angles::new(theta, 0.0).dir(), c, kind, Sums::default());
        e.rel_rms = rel;
        e.log_rms = rel / 2.0;
        e.hemi_err = rel / 10.0;
        e
    }

    #[test]
    fn measured_directions_use_samples_and_gaps_use_left_out_errors() {
        let c = Component::new(Side::Front, Hemisphere::Transmission);
        let entries = [
            entry(0.0, ErrorKind::Samples, 0.05),
            entry(20.0, ErrorKind::Samples, 0.05),
            entry(20.0, ErrorKind::Direction, 0.4),
            entry(40.0, ErrorKind::Samples, 0.05),
        ];
        let at_measured = at(&entries, c, Angles::new(20.5, 0.0).dir()).unwrap();
        assert_eq!(at_measured.rel_rms, 0.05);
        let between = at(&entries, c, Angles::new(30.0, 0.0).dir()).unwrap();
        assert_eq!(between.rel_rms, 0.4);
        // Another component has no numbers; a back direction is skipped for a front component.
        let back = Component::new(Side::Back, Hemisphere::Reflection);
        assert!(at(&entries, back, Angles::new(150.0, 0.0).dir()).is_none());
        let dirs = [Angles::new(0.0, 0.0).dir(), Angles::new(30.0, 0.0).dir()];
        let s = over(&entries, &dirs, &[c]).unwrap();
        assert!(s.rel_rms > 0.05 && s.rel_rms < 0.4, "{s:?}");
        assert_eq!(s.hemi_err, 0.04);
    }
}
