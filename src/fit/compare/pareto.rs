//! The Pareto front of candidates: those no other candidate beats on both cost and error.

/// Indices of the points `(cost, error)` on the lower-left Pareto front (both minimised),
/// sorted by cost. A point is dominated when another is no worse on both and better on one.
/// Non-finite points are never on the front.
pub fn front(points: &[(f64, f64)]) -> Vec<usize> {
    let ok = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let mut idx: Vec<usize> = (0..points.len()).filter(|&k| ok(&points[k])).collect();
    idx.sort_by(|&a, &b| {
        let (pa, pb) = (points[a], points[b]);
        pa.0.total_cmp(&pb.0).then(pa.1.total_cmp(&pb.1))
    });
    let mut out = Vec::new();
    let mut best = f64::INFINITY;
    for k in idx {
        if points[k].1 < best {
            best = points[k].1;
            out.push(k);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dominated_points_are_left_out() {
        let p = [
            (1.0, 0.5),
            (2.0, 0.3),
            (3.0, 0.4),
            (4.0, 0.1),
            (0.5, 0.9),
            (5.0, f64::NAN),
        ];
        assert_eq!(front(&p), vec![4, 0, 1, 3]);
        // Equal cost: only the lower error is on the front.
        assert_eq!(front(&[(1.0, 0.5), (1.0, 0.2)]), vec![1]);
        assert!(front(&[]).is_empty());
    }
}
