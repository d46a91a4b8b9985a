//! Multi-start finds the global minimum where one local start from the default guess lands in
//! a worse local minimum (issue 6, "Must show").

use crate::fit_walter_support;

use fit_walter_support::*;
use goniod::bsdf::walter::WalterModel;
use goniod::bsdf::{Bsdf, Component, Dir, Hemisphere, Side};
use goniod::fit::walter::component::{DEFAULT_ALPHA, DEFAULT_ETA};
use goniod::fit::walter::search::minimise_1d;
use goniod::fit::walter::synth::scan;
use goniod::fit::walter::{FitOptions, Prepared};

/// Two reflection lobes: a narrow one carrying most of the L2 energy and a broad one.
struct TwoLobes(WalterModel, WalterModel);

impl Bsdf for TwoLobes {
    fn eval(&self, i: Dir, o: Dir) -> f64 {
        self.0.eval(i, o) + self.1.eval(i, o)
    }
    fn components(&self) -> Vec<Component> {
        self.0.components()
    }
    fn describe(&self) -> String {
        "two lobes".into()
    }
}

#[test]
fn multistart_beats_a_single_default_start() {
    // The profile objective over alpha_r has two basins: the narrow lobe's (global, near 0.02)
    // and the broad lobe's (near 0.4), which is downhill from the default guess 0.2.
    let narrow = WalterModel::both_sides(params(0.0, 0.2, 0.04, 0.02, 0.0, 1.5, 0.3));
    let broad = WalterModel::both_sides(params(0.0, 5.0, 0.04, 0.5, 0.0, 1.5, 0.3));
    let truth = TwoLobes(narrow, broad);
    let mut pl = plan(front(&[10.0, 30.0, 50.0]), 1.5, 0.0, 29);
    pl.hemispheres = vec![Hemisphere::Reflection];
    let s = scan(&truth, &pl);
    let opts = FitOptions::default();
    let mut prep = Prepared::new(&s.sets, &s.weights, &opts).unwrap();

    // One bounded local search from the default guess on all samples.
    let mut obj = |u: f64| {
        prep.profile(Side::Front, u.exp(), DEFAULT_ALPHA, DEFAULT_ETA)
            .0
    };
    let single = minimise_1d(
        &mut obj,
        DEFAULT_ALPHA.ln(),
        0.1,
        0.0015f64.ln(),
        0.0,
        1e-8,
        200,
    );
    let single_alpha = single.x[0].exp();

    let fit = prep.fit();
    let p = fit.front.unwrap();
    let (multi, _) = prep.profile(Side::Front, p.alpha_r, DEFAULT_ALPHA, DEFAULT_ETA);
    eprintln!(
        "single start: alpha_r {single_alpha:.4} objective {:.6e}; multi-start: alpha_r {:.4} objective {multi:.6e}; restarts {:?}",
        single.f, p.alpha_r, fit.details[0].reflection.restarts
    );
    assert!(
        single_alpha > 0.2,
        "the single start should find the broad lobe: {single_alpha}"
    );
    assert!(
        p.alpha_r < 0.06,
        "multi-start should find the narrow lobe: {}",
        p.alpha_r
    );
    assert!(multi < 0.95 * single.f, "{multi} vs {}", single.f);
    // The restarts saw both basins.
    let r = &fit.details[0].reflection.restarts;
    assert!(r.len() >= 2 && r[r.len() - 1] > 1.05 * r[0], "{r:?}");
}
