//! The incident-cell cache of tree output (`fit::ward::output::CellFields`) is a speed-up
//! only: a rank-4 (and a rank-3) tree built with it is identical, value for value, to the
//! tree built by evaluating the model directly, and every incident cell was filled once.

use goniod::bsdf::ttree::Prune;
use goniod::bsdf::{Angles, Component, Hemisphere, Side};
use goniod::fit::ward::output::{tensor_trees, tensor_trees_uncached, CellFields};
use goniod::fit::ward::synth::{scan, PeakBsdf, ScanPlan};
use goniod::fit::ward::{fit, WardOptions};

fn small_aniso_model() -> goniod::fit::ward::WardModel {
    let truth = PeakBsdf {
        kd: 0.2,
        peak: 4.0,
        sigma_deg: 6.0,
        elongation: 1.5,
        kind: Hemisphere::Reflection,
        redirect_deg: 10.0,
    };
    let c = Component::new(Side::Front, Hemisphere::Reflection);
    let plan = ScanPlan {
        step_deg: 2.0,
        noise: 0.03,
        additive_noise: 1e-3,
        ..Default::default()
    };
    let mut sets = vec![scan(&truth, Angles::new(0.0, 0.0).dir(), c, &plan)];
    for k in 0..5 {
        let a = Angles::new(40.0, 72.0 * k as f64);
        sets.push(scan(&truth, a.dir(), c, &plan));
    }
    fit(&sets, &WardOptions::default()).unwrap().0
}

#[test]
fn cached_and_uncached_trees_are_identical() {
    let model = small_aniso_model();
    for (rank, res) in [(4, 4), (3, 5)] {
        let prune = Prune::Percentile(90.0);
        let a = tensor_trees(&model, rank, res, prune).unwrap();
        let b = tensor_trees_uncached(&model, rank, res, prune).unwrap();
        assert_eq!(a.len(), b.len());
        for ((ca, ta), (cb, tb)) in a.iter().zip(&b) {
            assert_eq!(ca, cb);
            assert_eq!(ta, tb, "rank {rank} -g {res}: trees differ");
        }
    }
    // Every incident cell of a rank-4 tree is the centre the builder asks for: all filled.
    let c = Component::new(Side::Front, Hemisphere::Reflection);
    let cells = CellFields::new(&model, c, 4, 3);
    let n = 8;
    for ix in 0..n {
        for iy in 0..n {
            let (dx, dy) = goniod::bsdf::shirley_chiu::square_to_disk(
                (ix as f64 + 0.5) / n as f64,
                (iy as f64 + 0.5) / n as f64,
            );
            let z = (1.0 - dx * dx - dy * dy).max(0.0).sqrt();
            let i = goniod::bsdf::Dir::from_xyz(-dx, -dy, z).unwrap();
            let o = Angles::new(30.0, 45.0).dir();
            let v = cells.eval(i, o);
            assert_eq!(v, goniod::bsdf::Bsdf::eval(&model, i, o));
        }
    }
    assert_eq!(cells.filled(), n * n);
}
