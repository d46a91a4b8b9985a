//! Robust summaries over seeds and the instability rule (pure).
//!
//! Median and interquartile range rather than mean and standard deviation: a fit that fails on
//! one seed out of five should show as a wide IQR only if it fails often, and one wild value
//! must not move the centre. Quantiles interpolate linearly between order statistics (the
//! common "type 7" definition: `q(p)` at rank `p (n - 1)`), so small samples give the numbers a
//! spreadsheet or numpy would.

use serde::{Deserialize, Serialize};

/// Median and quartiles of one quantity over the seeds of one level.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    pub median: f64,
    pub q1: f64,
    pub q3: f64,
    /// `q3 - q1`.
    pub iqr: f64,
    /// Finite values the statistics are over.
    pub n: usize,
}

/// The `p` quantile (0..=1) of sorted, finite `v` (type 7).
pub fn quantile(sorted: &[f64], p: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        1 => sorted[0],
        n => {
            let r = p.clamp(0.0, 1.0) * (n - 1) as f64;
            let lo = r.floor() as usize;
            let hi = (lo + 1).min(n - 1);
            sorted[lo] + (r - lo as f64) * (sorted[hi] - sorted[lo])
        }
    }
}

/// Median and quartiles of the finite values of `values`; `None` if there are none.
pub fn stat(values: &[f64]) -> Option<Stat> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let (q1, median, q3) = (quantile(&v, 0.25), quantile(&v, 0.5), quantile(&v, 0.75));
    Some(Stat {
        median,
        q1,
        q3,
        iqr: q3 - q1,
        n: v.len(),
    })
}

/// Below this IQR a parameter is not called unstable, whatever its median: parameters are not
/// meaningful to better than ~1e-3 (the instrument's ~0.1 degree, i.e. ~0.002 rad, angular
/// resolution bounds the roughnesses), and a median near zero would otherwise flag rounding.
pub const ABS_FLOOR: f64 = 1e-3;

/// The same floor for errors against the reference: a spread of 0.005 in a relative error is
/// a sixth of the pgII's ~3% accuracy in value, below anything a measurement can show.
pub const ERROR_FLOOR: f64 = 5e-3;

/// The study's rule: unstable where the IQR exceeds half the median (and `floor`).
pub fn unstable(s: &Stat, floor: f64) -> bool {
    s.iqr > 0.5 * s.median.abs() && s.iqr > floor
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quartiles_of_known_inputs() {
        let s = stat(&[5.0, 1.0, 4.0, 2.0, 3.0]).unwrap();
        assert_eq!((s.q1, s.median, s.q3, s.iqr, s.n), (2.0, 3.0, 4.0, 2.0, 5));
        let s = stat(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!((s.q1, s.median, s.q3), (1.75, 2.5, 3.25));
        let s = stat(&[7.0]).unwrap();
        assert_eq!((s.median, s.iqr), (7.0, 0.0));
        // Non-finite values (a failed fit) are left out, not propagated.
        let s = stat(&[1.0, f64::NAN, 3.0, f64::INFINITY]).unwrap();
        assert_eq!((s.median, s.n), (2.0, 2));
        assert!(stat(&[f64::NAN]).is_none());
        assert!(stat(&[]).is_none());
    }

    #[test]
    fn the_flag_rule() {
        // Tight around 1: stable.
        assert!(!unstable(
            &stat(&[0.98, 1.0, 1.01, 0.99, 1.02]).unwrap(),
            ABS_FLOOR
        ));
        // IQR 2 against median 3: 2 > 1.5, unstable.
        assert!(unstable(
            &stat(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap(),
            ABS_FLOOR
        ));
        // Exactly half the median is still stable (strictly greater flags).
        let s = Stat {
            median: 2.0,
            q1: 1.5,
            q3: 2.5,
            iqr: 1.0,
            n: 5,
        };
        assert!(!unstable(&s, ABS_FLOOR));
        // A relative spread that is all rounding stays unflagged.
        assert!(!unstable(
            &stat(&[1e-5, 2e-4, 3e-4, 4e-4, 5e-4]).unwrap(),
            ABS_FLOOR
        ));
        // An error spread of 0.003 is below the error floor, though above the parameter one.
        let e = stat(&[0.001, 0.002, 0.004, 0.005, 0.006]).unwrap();
        assert!(unstable(&e, ABS_FLOOR) && !unstable(&e, ERROR_FLOOR));
    }
}
