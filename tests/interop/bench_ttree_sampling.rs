//! Measurement, not a test (ignored): time of a Walter tree build with goniod's own sampling
//! and with `Sampling::Radiance` (what `goniod fit walter --ttree`, the daemon's walter job
//! and the comparison's walter-tt3 candidates use), for the frosted-glass preset on both
//! sides (4 components), pruned at the 90th percentile.
//!
//! `cargo test --release --test bench_ttree_sampling -- --ignored --nocapture`

use goniod::bsdf::ttree::{Prune, Sampling, TensorTree, TreeOptions};
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Bsdf, Dir};

#[test]
#[ignore = "measurement: run with --ignored --nocapture"]
fn tree_build_time_by_sampling() {
    let p = WalterParams {
        kd: 0.02,
        ksr: 1.0,
        f0r: 0.04,
        alpha_r: 0.25,
        kst: 0.85,
        eta_i: 1.0,
        eta_o: 1.5,
        f0t: 0.04,
        alpha_t: 0.3,
    };
    let model = WalterModel::both_sides(p);
    for g in [5u32, 6, 7] {
        for sm in [Sampling::CellCentres, Sampling::Radiance] {
            let mut times = Vec::new();
            let mut values = 0;
            for _ in 0..3 {
                let t0 = std::time::Instant::now();
                values = 0;
                for c in model.components() {
                    let opts = TreeOptions {
                        log2_res: g,
                        supersample: true,
                        prune: Prune::Percentile(90.0),
                    };
                    let t = TensorTree::from_fn_sampled(3, c, &opts, sm, |i: Dir, o: Dir| {
                        model.eval(i, o)
                    })
                    .unwrap();
                    values += t.size().1;
                }
                times.push(t0.elapsed().as_secs_f64());
            }
            times.sort_by(f64::total_cmp);
            println!(
                "g {g} {sm:?}: median {:.2} s of 3 (min {:.2}, max {:.2}), {values} values",
                times[1], times[0], times[2]
            );
        }
    }
}
