//! goniod's `Sampling::Radiance` tree builder against `bsdf2ttree -f FILE.cal FUNC` itself
//! (issue 6: "a test checks the result against goniod's own tree within 1e-3").
//!
//! RADIANCE is the oracle: each test writes a .cal function, runs `bsdf2ttree` on it, reads
//! the XML with goniod's reader and compares every cell of every block with goniod's tree of
//! the same function (a Rust closure), at the cell's centre position.
//!
//! "Within 1e-3" means, per cell: `|goniod − radiance| ≤ 1e-3 · max(|radiance|, 1e-3)`
//! (relative to the value, an absolute floor of 1e-6/sr for tiny values). RADIANCE prints 4
//! significant digits (`%.3e`), so its own rounding is up to 5e-4 of the value.
//!
//! That holds for every cell RADIANCE evaluates once (at its centre). Cells it super-samples
//! (an outgoing neighbour differs by more than 35% of the pair's mean) hold a 64-sample random
//! estimate of the cell's mean; goniod computes that mean deterministically, so there the test
//! checks the difference against RADIANCE's own sampling error, estimated from the function
//! on each cell (see [`sampling_sigma`]).

use crate::common;

use goniod::bsdf::shirley_chiu::{dir_to_square, square_to_dir_on, square_to_disk};
use goniod::bsdf::ttree::{Prune, Sampling, TensorTree, TreeOptions};
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Bsdf, Component, Dir};
use goniod::formats::xml::{self, BlockData};
use std::path::Path;
use std::process::Stdio;

/// `bsdf2ttree ARGS -f probe.cal FUNC`, read back as (component, tree) pairs.
fn radiance_trees(
    rad: &common::Radiance,
    dir: &Path,
    cal: &str,
    func: &str,
    args: &[&str],
) -> Vec<(Component, TensorTree)> {
    let cal_path = dir.join(format!("{func}.cal"));
    std::fs::write(&cal_path, cal).unwrap();
    let out = rad
        .cmd("bsdf2ttree")
        .current_dir(dir)
        .args(args)
        .arg("-f")
        .arg(&cal_path)
        .arg(func)
        .stderr(Stdio::piped())
        .output()
        .expect("run bsdf2ttree");
    assert!(
        out.status.success(),
        "bsdf2ttree {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let x = xml::read(&text, func).unwrap_or_else(|e| panic!("{e}"));
    x.blocks()
        .iter()
        .filter(|b| b.is_visible())
        .map(|b| match &b.data {
            BlockData::Tree(t) => (b.component, t.clone()),
            BlockData::Klems(_) => panic!("bsdf2ttree wrote a Klems block"),
        })
        .collect()
}

/// Every cell centre of a rank-3 (incident half only) or rank-4 grid of 2^g per dimension.
fn cells(rank: usize, g: u32) -> Vec<[f64; 4]> {
    let n = 1usize << g;
    let c = |k: usize| (k as f64 + 0.5) / n as f64;
    let mut v = Vec::new();
    if rank == 3 {
        for k in 0..n / 2 {
            for a in 0..n {
                for b in 0..n {
                    v.push([c(k), c(a), c(b), 0.0]);
                }
            }
        }
    } else {
        for k in 0..n.pow(4) {
            v.push([c(k / n.pow(3)), c(k / n / n % n), c(k / n % n), c(k % n)]);
        }
    }
    v
}

fn within(g: f64, r: f64) -> bool {
    (g - r).abs() <= 1e-3 * r.abs().max(1e-3)
}

/// Worst `|g − r| / max(|r|, 1e-3)` over all cells, with the cell.
fn worst(a: &TensorTree, b: &TensorTree, g: u32) -> (f64, [f64; 4]) {
    cells(a.rank(), g)
        .into_iter()
        .map(|p| {
            let (x, y) = (a.lookup(&p), b.lookup(&p));
            ((x - y).abs() / y.abs().max(1e-3), p)
        })
        .fold((0.0, [0.0; 4]), |m, e| if e.0 > m.0 { e } else { m })
}

fn opts(g: u32, supersample: bool, prune: Prune) -> TreeOptions {
    TreeOptions {
        log2_res: g,
        supersample,
        prune,
    }
}

/// One coordinate of a direction pair.
type Coord = fn(Dir, Dir) -> f64;

/// .cal functions that return one coordinate of their arguments (plus 10, so every cell is
/// positive and no neighbour differs by 35%): the values are the exact vectors RADIANCE
/// evaluates, for all four blocks (`+forward` adds the source-on-−Z ones).
#[test]
fn bsdf2ttree_evaluates_the_vectors_goniod_evaluates() {
    let Some(rad) = common::radiance("bsdf2ttree_evaluates_the_vectors_goniod_evaluates") else {
        return;
    };
    let tmp = common::tempdir();
    let coords: [(&str, Coord); 6] = [
        ("ix", |i, _| i.x()),
        ("iy", |i, _| i.y()),
        ("iz", |i, _| i.z()),
        ("ox", |_, o| o.x()),
        ("oy", |_, o| o.y()),
        ("oz", |_, o| o.z()),
    ];
    for (rank, g, args) in [
        (3usize, 3u32, vec!["-t3", "-g", "3", "-t", "-1", "+forward"]),
        (4, 2, vec!["-t4", "-g", "2", "-t", "-1", "+forward"]),
    ] {
        for (name, f) in coords {
            let cal = format!("p(ix,iy,iz,ox,oy,oz) : 10 + {name};\n");
            let theirs = radiance_trees(&rad, tmp.path(), &cal, "p", &args);
            assert_eq!(theirs.len(), 4, "rank {rank} {name}: blocks");
            for (c, t) in &theirs {
                let ours = TensorTree::from_fn_sampled(
                    rank,
                    *c,
                    &opts(g, true, Prune::None),
                    Sampling::Radiance,
                    |i, o| 10.0 + f(i, o),
                )
                .unwrap();
                let (w, at) = worst(&ours, t, g);
                assert!(
                    w <= 1e-3,
                    "rank {rank} {c} {name}: off by {w:.2e} at {at:?}"
                );
                // goniod's own in-plane sampling is told apart (iy is 0 there, ±1/2^(g+1)
                // in RADIANCE), so the probe can fail.
                if rank == 3 && name == "iy" {
                    let plain =
                        TensorTree::from_fn_rank3(*c, &opts(g, true, Prune::None), |i, o| {
                            10.0 + f(i, o)
                        })
                        .unwrap();
                    assert!(worst(&plain, t, g).0 > 5e-3, "{c}: iy probe is blind");
                }
            }
        }
    }
}

/// A step of ratio X on one outgoing cell (square cell (6, 3) of 8, inside the +x wedge
/// where the .cal can compute square coordinates) with a ripple `1 + 0.2 frac(8 sx)^3`
/// everywhere, so super-sampled cells show. RADIANCE flags the cell and its four neighbours
/// when X exceeds 1.175/0.825 = 1.4242 (35% of the pair's mean), not below.
#[test]
fn super_sampling_threshold_matches_bsdf2ttree() {
    let Some(rad) = common::radiance("super_sampling_threshold_matches_bsdf2ttree") else {
        return;
    };
    let tmp = common::tempdir();
    let in_cell = |o: Dir| {
        let (sx, sy) = dir_to_square(o);
        o.x() > o.y().abs() && (sx * 8.0).floor() == 6.0 && (sy * 8.0).floor() == 3.0
    };
    let ripple = |o: Dir| {
        let (sx, _) = dir_to_square(o);
        let fr = sx * 8.0 - (sx * 8.0).floor();
        1.0 + 0.2 * fr.powi(3)
    };
    for (x, flagged) in [(1.4235, false), (1.4250, true)] {
        let cal = format!(
            "N : 8;\nrr(x,y) : sqrt(x*x+y*y);\nsqx(x,y) : (1 + rr(x,y))/2;\n\
             sqy(x,y) : (1 + rr(x,y)*atan2(y,x)/(PI/4))/2;\nfr(x) : x - floor(x);\n\
             abs(x) : if(x, x, -x);\ninw(x,y) : x - abs(y);\n\
             inc(x,y) : if(inw(x,y), if(floor(sqx(x,y)*N) - 5.5, if(6.5 - floor(sqx(x,y)*N), \
             if(floor(sqy(x,y)*N) - 2.5, if(3.5 - floor(sqy(x,y)*N), 1, 0), 0), 0), 0), 0);\n\
             st(ix,iy,iz,ox,oy,oz) : (1 + inc(ox,oy)*({x}-1))*(1 + 0.2*fr(sqx(ox,oy)*N)^3);\n"
        );
        let theirs = radiance_trees(
            &rad,
            tmp.path(),
            &cal,
            "st",
            &["-t3", "-g", "3", "-t", "-1"],
        );
        assert_eq!(theirs.len(), 2);
        for (c, t) in &theirs {
            let f = |_: Dir, o: Dir| if in_cell(o) { x } else { 1.0 } * ripple(o);
            let ours = TensorTree::from_fn_sampled(
                3,
                *c,
                &opts(3, true, Prune::None),
                Sampling::Radiance,
                f,
            )
            .unwrap();
            let centre = TensorTree::from_fn_sampled(
                3,
                *c,
                &opts(3, false, Prune::None),
                Sampling::Radiance,
                f,
            )
            .unwrap();
            let mut n_flagged = 0;
            for p in cells(3, 3) {
                let (g, r, z) = (ours.lookup(&p), t.lookup(&p), centre.lookup(&p));
                // The ripple's cell mean is 1.05 (x 1.05 on the step), its centre 1.025:
                // RADIANCE's 64-sample estimate of the mean lands within 0.01 of it.
                let ss_radiance = !within(z, r);
                let ss_goniod = g != z;
                assert_eq!(ss_radiance, ss_goniod, "X {x} {c} {p:?}: {g} {r} {z}");
                if ss_goniod {
                    n_flagged += 1;
                    assert!((g - r).abs() < 0.01 * r, "X {x} {c} {p:?}: {g} vs {r}");
                } else {
                    assert!(within(g, r), "X {x} {c} {p:?}: {g} vs {r}");
                }
            }
            // The cell and its 4 neighbours, in each of the 4 incident rows.
            assert_eq!(n_flagged, if flagged { 20 } else { 0 }, "X {x} {c}");
        }
    }
}

/// A Walter model with a front and a back set: the parameter sets differ, so the wrong
/// side's set would show.
fn two_sided() -> WalterModel {
    let front = WalterParams {
        kd: 0.08,
        ksr: 0.3,
        f0r: 0.05,
        alpha_r: 0.12,
        kst: 0.7,
        eta_i: 1.0,
        eta_o: 1.5,
        f0t: 0.04,
        alpha_t: 0.18,
    };
    let back = WalterParams {
        kd: 0.03,
        ksr: 0.6,
        alpha_r: 0.25,
        kst: 0.5,
        alpha_t: 0.3,
        eta_o: 1.3,
        ..front
    };
    WalterModel {
        front: Some(front),
        back: Some(back),
    }
}

/// The incident vector RADIANCE uses at fraction `(u, v)` of rank-3 incident cell `k` of `n`
/// (checked by [`bsdf2ttree_evaluates_the_vectors_goniod_evaluates`] at the centre).
fn incident3(k: usize, n: usize, u: f64, v: f64, sign: f64) -> Dir {
    let x = 2.0 * (k as f64 + u) / n as f64 - 1.0;
    let y = if k.is_multiple_of(2) { -v } else { v } / n as f64;
    Dir::from_xyz(x, y, sign * (1.0 - x * x - y * y).max(0.0).sqrt()).unwrap()
}

/// The incident vector RADIANCE uses at fraction `(u, v)` of rank-4 incident cell `(i, j)`
/// of `n`: the square point reversed (checked at the centre like [`incident3`]).
fn incident4(i: usize, j: usize, n: usize, u: f64, v: f64, sign: f64) -> Dir {
    let (dx, dy) = square_to_disk((i as f64 + u) / n as f64, (j as f64 + v) / n as f64);
    Dir::from_xyz(-dx, -dy, sign * (1.0 - dx * dx - dy * dy).max(0.0).sqrt()).unwrap()
}

/// Standard deviation of RADIANCE's super-sampled estimate of outgoing cell `(a, b)` at the
/// incident cell whose vectors `inc_at(u, v)` gives:
/// its 64 samples are spread 4 to each of the 16 half-cell orthants of the 4-D cell
/// (incident x, incident y, outgoing square x, y), randomly inside each (found by probing:
/// half-cell counts are always exactly 32 of 64, quarter-cell counts vary). So the variance
/// is at most `Σ_s σ_s² / (16² · 4)` with `σ_s²` the function's variance over orthant `s`
/// (estimated here on 2 × 2 × 4 × 4 points per orthant). Rank 4 has the same orthants, in
/// the incident square's x and y.
fn sampling_sigma(
    f: &dyn Fn(Dir, Dir) -> f64,
    inc_at: &dyn Fn(f64, f64) -> Dir,
    so: f64,
    n: usize,
    a: usize,
    b: usize,
) -> f64 {
    let mut var = 0.0;
    for s in 0..16 {
        let h = |bit: usize| ((s >> bit) & 1) as f64 * 0.5;
        let mut vals = Vec::with_capacity(64);
        for p in 0..2 {
            for q in 0..2 {
                let i = inc_at(h(0) + (p as f64 + 0.5) / 4.0, h(1) + (q as f64 + 0.5) / 4.0);
                for u in 0..4 {
                    for t in 0..4 {
                        let o = square_to_dir_on(
                            (a as f64 + h(2) + (u as f64 + 0.5) / 8.0) / n as f64,
                            (b as f64 + h(3) + (t as f64 + 0.5) / 8.0) / n as f64,
                            so,
                        );
                        vals.push(f(i, o).max(0.0));
                    }
                }
            }
        }
        let m = vals.iter().sum::<f64>() / vals.len() as f64;
        var += vals.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / vals.len() as f64;
    }
    (var / (256.0 * 4.0)).sqrt()
}

/// Per-cell agreement of goniod's tree and RADIANCE's on one component (unpruned).
#[derive(Debug, Default)]
struct CellAgreement {
    cells: usize,
    /// Cells both evaluate once: all within 1e-3 of each other.
    single: usize,
    worst_single: f64,
    /// Cells both super-sample: the difference in units of RADIANCE's sampling sigma.
    supersampled: usize,
    z_rms: f64,
    z_max: f64,
    /// Mean signed z, (goniod − RADIANCE)/sigma: near 0 without a bias.
    z_mean: f64,
    /// Super-sampled cells beyond 6 sigma.
    z_over_6: usize,
    /// Cells only one side super-samples. RADIANCE tests a cell against its earlier
    /// neighbours' *super-sampled* values (see `Sampling::Radiance`), which carry its random
    /// sampling noise, so near the 35% threshold the two trees can decide differently. Each
    /// such cell is checked to lie at the threshold.
    flipped: usize,
    worst_flipped: f64,
    /// Cells only one side super-sampled, with the same value all the same.
    flipped_within: usize,
}

/// RADIANCE's steepness ratio `|a − b| / ((a + b)/2)` (0 for two zeros).
fn ratio(a: f64, b: f64) -> f64 {
    if a + b > 0.0 {
        (a - b).abs() / (0.5 * (a + b))
    } else {
        0.0
    }
}

fn compare_cells(
    ours: &TensorTree,
    centre: &TensorTree,
    theirs: &TensorTree,
    f: &dyn Fn(Dir, Dir) -> f64,
    c: Component,
    g: u32,
) -> CellAgreement {
    let n = 1usize << g;
    let rank = ours.rank();
    let cc = |i: usize| (i as f64 + 0.5) / n as f64;
    // Incident cells: rank 3 the used half of dimension 0, rank 4 the whole square.
    let incident: Vec<(usize, usize)> = if rank == 3 {
        (0..n / 2).map(|k| (k, 0)).collect()
    } else {
        (0..n * n).map(|k| (k / n, k % n)).collect()
    };
    let (si, so) = (c.source.sign(), c.detector().sign());
    let mut r = CellAgreement::default();
    let mut z2 = 0.0;
    for &(k, j) in &incident {
        let at = |a: usize, b: usize| {
            if rank == 3 {
                [cc(k), cc(a), cc(b), 0.0]
            } else {
                [cc(k), cc(j), cc(a), cc(b)]
            }
        };
        let inc_at = |u: f64, v: f64| {
            if rank == 3 {
                incident3(k, n, u, v, si)
            } else {
                incident4(k, j, n, u, v, si)
            }
        };
        for a in 0..n {
            for b in 0..n {
                let p = at(a, b);
                let (x, y, z) = (ours.lookup(&p), theirs.lookup(&p), centre.lookup(&p));
                r.cells += 1;
                // The largest steepness ratio RADIANCE saw for this cell: its earlier
                // neighbours (outgoing row-major order) at RADIANCE's final values, the later
                // ones at their centre values.
                let mut seen = 0.0f64;
                // Whether an earlier neighbour was super-sampled (by either side), so the two
                // tests saw different inputs: goniod its deterministic mean, RADIANCE its
                // random estimate.
                let mut inputs_differ = false;
                // The same test on goniod's values: a steep cell whose mean equals its centre
                // value (a zero cell next to a lobe's edge) is still a super-sampled cell.
                let mut seen_goniod = 0.0f64;
                for (da, db) in [(-1i64, 0i64), (0, -1), (1, 0), (0, 1)] {
                    let (na, nb) = (a as i64 + da, b as i64 + db);
                    if na < 0 || nb < 0 || na >= n as i64 || nb >= n as i64 {
                        continue;
                    }
                    let q = at(na as usize, nb as usize);
                    let (u, ug) = if da + db < 0 {
                        let cq = centre.lookup(&q);
                        inputs_differ |= ours.lookup(&q) != cq || !within(cq, theirs.lookup(&q));
                        (theirs.lookup(&q), ours.lookup(&q))
                    } else {
                        (centre.lookup(&q), centre.lookup(&q))
                    };
                    seen = seen.max(ratio(z, u));
                    seen_goniod = seen_goniod.max(ratio(z, ug));
                }
                let goniod_ss = x != z || seen_goniod > 0.35;
                let radiance_ss = !within(z, y);
                // RADIANCE never super-samples a cell below the threshold (with a margin for
                // its 4-digit values).
                assert!(
                    !radiance_ss || seen > 0.35 - 2e-3,
                    "{c} cell ({k}, {j}, {a}, {b}): RADIANCE {y} differs from the centre value {z} \
                     at steepness {seen:.4}"
                );
                if !goniod_ss && !radiance_ss {
                    r.single += 1;
                    r.worst_single = r.worst_single.max((x - y).abs() / y.abs().max(1e-3));
                } else if goniod_ss && (radiance_ss || seen > 0.35 - 2e-3) {
                    // Both super-sampled (RADIANCE's estimate may land near the centre).
                    r.supersampled += 1;
                    // RADIANCE prints 4 digits: its rounding adds to the noise.
                    // (and differences below the 1e-6/sr floor of "within 1e-3" do not count).
                    let sigma = sampling_sigma(f, &inc_at, so, n, a, b) + 3e-4 * y.abs() + 1e-6;
                    let zs = (x - y).abs() / sigma;
                    z2 += zs * zs;
                    r.z_mean += (x - y) / sigma;
                    r.z_max = r.z_max.max(zs);
                    r.z_over_6 += usize::from(zs > 6.0);
                } else if within(x, y) {
                    // One side only, to no effect (a zero cell at a lobe's edge).
                    r.flipped_within += 1;
                } else {
                    // One side only: the two tests saw different earlier neighbours (a
                    // super-sampled one, whose values differ by RADIANCE's noise).
                    r.flipped += 1;
                    r.worst_flipped = r.worst_flipped.max((x - y).abs() / y.abs().max(1e-3));
                    assert!(
                        inputs_differ,
                        "{c} cell ({k}, {j}, {a}, {b}): goniod {x}, RADIANCE {y}, centre {z}, \
                         steepness {seen:.4}, with the same neighbours"
                    );
                }
            }
        }
    }
    r.z_rms = (z2 / r.supersampled.max(1) as f64).sqrt();
    r.z_mean /= r.supersampled.max(1) as f64;
    r
}

/// The .cal of the two-sided model (as `goniod fit walter --cal` writes it), through
/// `bsdf2ttree -t3 -g 5 +forward -t -1`: all four blocks; every singly evaluated cell within
/// 1e-3, every super-sampled one within RADIANCE's sampling noise.
#[test]
fn walter_cal_cells_match_bsdf2ttree() {
    let Some(rad) = common::radiance("walter_cal_cells_match_bsdf2ttree") else {
        return;
    };
    walter_cells(&rad, 3, 5);
}

/// The same for rank 4 (`-t4 -g 4`): RADIANCE averages a steep cell over its incident square
/// cell too.
#[test]
fn walter_cal_cells_match_bsdf2ttree_rank4() {
    let Some(rad) = common::radiance("walter_cal_cells_match_bsdf2ttree_rank4") else {
        return;
    };
    walter_cells(&rad, 4, 4);
}

fn walter_cells(rad: &common::Radiance, rank: usize, g: u32) {
    let tmp = common::tempdir();
    let model = two_sided();
    let (t, gs) = (format!("-t{rank}"), g.to_string());
    let theirs = radiance_trees(
        rad,
        tmp.path(),
        &model.to_cal(),
        "walter",
        &[&t, "-g", &gs, "+forward", "-t", "-1"],
    );
    let mut comps: Vec<Component> = theirs.iter().map(|(c, _)| *c).collect();
    comps.sort_by_key(|c| format!("{c}"));
    let mut want = model.components();
    want.sort_by_key(|c| format!("{c}"));
    assert_eq!(comps, want, "components");
    let f = |i: Dir, o: Dir| model.eval(i, o);
    for (c, t) in &theirs {
        let build = |ss: bool| {
            TensorTree::from_fn_sampled(rank, *c, &opts(g, ss, Prune::None), Sampling::Radiance, f)
                .unwrap()
        };
        let (ours, centre) = (build(true), build(false));
        let r = compare_cells(&ours, &centre, t, &f, *c, g);
        eprintln!("rank {rank} {c}: {r:?}");
        assert!(r.worst_single <= 1e-3, "{c}: {r:?}");
        // Rank 4 at -g 4 has coarser incident cells than rank 3 at -g 5 (a 16 × 16 square
        // against 32 rows): more flips, a heavier tail (the orthant sigma misses slivers of
        // the transmitted lobe near grazing: 11 of 35,000 cells beyond 6 sigma, the worst at
        // 25) and more of
        // goniod's quadrature bias (4 × 4 incident centres: mean z about −0.4; with 8 × 8 it
        // is −0.13).
        let (flips, z_max, bias) = if rank == 3 {
            (0.002, 6.0, 0.3)
        } else {
            (0.003, 30.0, 0.5)
        };
        assert!(r.z_over_6 * 1000 <= r.supersampled, "{c}: {r:?}");
        assert!(r.flipped as f64 <= flips * r.cells as f64, "{c}: {r:?}");
        assert!(r.single > r.cells / 3, "{c}: {r:?}");
        assert!(r.supersampled > 0, "{c}: no super-sampled cell: {r:?}");
        // Differences are RADIANCE's sampling noise: about one sigma on average (the
        // orthant bound overestimates it), never far out ...
        assert!(r.z_rms < 1.5 && r.z_max < z_max, "{c}: {r:?}");
        // ... and nearly without a bias (the mean of z has a standard error of
        // ~1/sqrt(cells)).
        assert!(r.z_mean.abs() < bias, "{c}: {r:?}");
        // goniod's own sampling is told apart on the same cells.
        let plain = TensorTree::from_fn_sampled(
            rank,
            *c,
            &opts(g, true, Prune::None),
            Sampling::CellCentres,
            f,
        )
        .unwrap();
        let old = cells(rank, g)
            .iter()
            .filter(|p| within(centre.lookup(p), t.lookup(p)))
            .map(|p| (plain.lookup(p) - t.lookup(p)).abs() / t.lookup(p).abs().max(1e-3))
            .fold(0.0f64, f64::max);
        if rank == 3 {
            assert!(old > 1e-2, "{c}: old sampling not told apart: {old:.2e}");
        }
    }
}

/// Pruning alone: goniod's `Prune::Percentile(p)` on RADIANCE's own unpruned values gives
/// RADIANCE's pruned tree (`bsdf2ttree -t p`, default 90, through `rttree_reduce`), cell by
/// cell within 1e-3, for all four blocks and percentiles 75, 90 and 99 — but for nodes whose
/// m lies within 1% of the threshold, where the 4-digit values goniod reads can tip the
/// decision (at -t 90 the trees are identical in shape on all four blocks). This pins down
/// rttree_reduce's threshold: the percentile of m over all finest blocks (the unused half's
/// zeros included), rounded up to the next multiple of 1/75.
#[test]
fn percentile_pruning_matches_rttree_reduce() {
    let Some(rad) = common::radiance("percentile_pruning_matches_rttree_reduce") else {
        return;
    };
    let tmp = common::tempdir();
    let model = two_sided();
    let g = 5u32;
    let n = 1usize << g;
    let cal = model.to_cal();
    let full = radiance_trees(
        &rad,
        tmp.path(),
        &cal,
        "walter",
        &["-t3", "-g", "5", "+forward", "-t", "-1"],
    );
    for pct in [75.0, 90.0, 99.0] {
        let ps = format!("{pct}");
        let pruned = radiance_trees(
            &rad,
            tmp.path(),
            &cal,
            "walter",
            &["-t3", "-g", "5", "+forward", "-t", &ps],
        );
        assert_eq!(full.len(), 4);
        assert_eq!(full.len(), pruned.len());
        for ((c, u), (c2, p)) in full.iter().zip(&pruned) {
            assert_eq!(c, c2);
            // RADIANCE's unpruned values, looked up by cell (the builder's vectors map back
            // to their own cell: incident row from x, outgoing square unrotated).
            let by_cell = |i: Dir, o: Dir| {
                let k = (((i.x() + 1.0) / 2.0) * n as f64).floor();
                let (sx, sy) = dir_to_square(o);
                u.lookup(&[(k + 0.5) / n as f64, sx, sy, 0.0])
            };
            let ours = TensorTree::from_fn_sampled(
                3,
                *c,
                &opts(g, false, Prune::Percentile(pct)),
                Sampling::Radiance,
                by_cell,
            )
            .unwrap();
            // Every cell within 1e-3, except in a node whose m sits on the threshold: goniod
            // sees RADIANCE's values to 4 digits (`%.3e`), rttree_reduce the unrounded ones,
            // which moves m by ~0.5% (its max − min spans only a few printed digits).
            let mut off = 0;
            let mut worst_off = 0.0f64;
            for q in cells(3, g) {
                let (x, y) = (ours.lookup(&q), p.lookup(&q));
                if within(x, y) {
                    continue;
                }
                off += 1;
                worst_off = worst_off.max((x - y).abs() / y.abs().max(1e-3));
                let near = [2usize, 4, 8, 16].iter().any(|&sz| {
                    let m75 = node_m(u, n, &q, sz) * 75.0;
                    (m75 - m75.round()).abs() < 0.01 * m75
                });
                assert!(
                    near,
                    "-t {pct} {c}: {x} vs {y} at {q:?}, no node at the threshold"
                );
            }
            eprintln!(
                "-t {pct} {c}: leaves goniod {:?} RADIANCE {:?}, {off} cells off, worst {worst_off:.2e}",
                ours.size(),
                p.size()
            );
            assert!(off * 200 <= n * n * n / 2, "-t {pct} {c}: {off} cells off");
            assert!(p.size().1 < u.size().1, "-t {pct} {c}: nothing pruned");
            // Nearly the same nodes are pruned.
            let (a, b) = (ours.size().0 as f64, p.size().0 as f64);
            assert!((a - b).abs() <= 0.01 * b, "-t {pct} {c}: {a} vs {b} leaves");
        }
    }
}

/// rttree_reduce's m = sqrt((max − min)/(sqrt(mean) + 0.03)) of the size-`sz` node around
/// cell centre `q` of the unpruned rank-3 tree `u` (2^g = `n` cells per dimension).
fn node_m(u: &TensorTree, n: usize, q: &[f64; 4], sz: usize) -> f64 {
    let cell = |x: f64| ((x * n as f64).floor() as usize) & !(sz - 1);
    let (k0, a0, b0) = (cell(q[0]), cell(q[1]), cell(q[2]));
    let c = |i: usize| (i as f64 + 0.5) / n as f64;
    let (mut mx, mut mn, mut sum) = (f64::MIN, f64::MAX, 0.0);
    for dk in 0..sz {
        for da in 0..sz {
            for db in 0..sz {
                let v = u.lookup(&[c(k0 + dk), c(a0 + da), c(b0 + db), 0.0]);
                mx = mx.max(v);
                mn = mn.min(v);
                sum += v;
            }
        }
    }
    let mean = sum / (sz * sz * sz) as f64;
    ((mx - mn) / (mean.max(0.0).sqrt() + 0.03)).sqrt()
}
