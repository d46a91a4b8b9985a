//! A Walter fit goes to RADIANCE unchanged (issue 6, CLI item): `goniod fit walter` on a
//! synthetic scan of the simulator preset `frosted-glass` writes PARAMS.json, `--cal OUT.cal`
//! and `--ttree OUT.xml`; RADIANCE's own `bsdf2ttree -t3 [+forward] -f OUT.cal walter` (the
//! line the CLI prints) builds its tree from goniod's .cal. For a front-only fit and for a
//! fit with a back set:
//! - both files hold the same components and, cell by cell of the `-g 6` grid, the same
//!   values: within 1e-3 (`|goniod − radiance| ≤ 1e-3 · max(|radiance|, 1e-3)`) everywhere
//!   except where RADIANCE's random super-sampling enters (see [`CellAgreement`]; the
//!   sampling itself is pinned down cell by cell in `tests/interop_ttree_sampling.rs`);
//! - per direction pair, the median difference is at RADIANCE's print precision; a model
//!   with alpha_t 10% off is told apart;
//! - RADIANCE's library integrates both trees to the same hemispherical values (2e-3);
//! - RADIANCE's library evaluates goniod's tree at goniod's values (1e-3), and `checkBSDF`
//!   accepts it.

use crate::common;
use crate::fit_walter_support;
use crate::interop_xml_support;

use goniod::bsdf::ttree::{Node, Prune, Sampling, TensorTree, TreeOptions};
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Angles, Bsdf, Component, Dir, Hemisphere};
use goniod::fit::export;
use goniod::fit::walter::synth::{scan, ScanPlan};
use goniod::formats::material::{preset, Material};
use goniod::formats::pabopto::{write, WriteFormat, WriteHeader};
use goniod::formats::xml::{self, BlockData, Metadata, XmlBsdf};
use interop_xml_support::{
    check_against_radiance, check_bsdf_accepts, radiance_values, Query, Rng, Sphere,
};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The preset's parameters (a plain Walter material, the same set for both sides).
fn frosted_glass() -> (Material, WalterParams) {
    let m = preset("frosted-glass").expect("frosted-glass preset");
    let Material::Walter(w) = &m else {
        panic!("frosted-glass is not a Walter material: {m:?}")
    };
    let p = w.front.expect("front parameters");
    (m, p)
}

/// A noise-free pgII-like scan of the preset at `thetas` (incident theta, degrees; above 90
/// is a source on the back), as pab-opto BSDF files.
fn write_scan(dir: &Path, material: &Material, thetas: &[f64]) -> Vec<PathBuf> {
    let plan = ScanPlan {
        incident: thetas.iter().map(|&t| Angles::new(t, 0.0).dir()).collect(),
        along_deg: 1.0,
        peak_patch: Some((3.0, 0.2)),
        patch_eta: 1.5,
        seed: 29,
        ..ScanPlan::default()
    };
    let s = scan(material, &plan);
    let mut files = Vec::new();
    for (k, set) in s.sets.iter().enumerate() {
        let p = dir.join(format!("frosted-{k}.txt"));
        let mut f = std::fs::File::create(&p).unwrap();
        let h = WriteHeader {
            sample_name: Some("frosted-glass (simulated)".into()),
            format: WriteFormat::Bsdf,
        };
        write(set, &h, &mut f).unwrap();
        files.push(p);
    }
    files
}

fn read_xml(path: &Path) -> XmlBsdf {
    let text = std::fs::read_to_string(path).unwrap();
    xml::read(&text, &path.display().to_string()).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn fitted_walter_tree_matches_radiance_bsdf2ttree_of_the_cal() {
    let Some(rad) = common::radiance("fitted_walter_tree_matches_radiance_bsdf2ttree_of_the_cal")
    else {
        return;
    };
    fit_and_compare(&rad, &[0.0, 20.0, 40.0, 60.0], false);
}

/// With back incident directions the fit has a back set: the .cal's `walter` switches on the
/// sign of iz, the CLI prints `+forward` (bsdf2ttree's word for the source-on-−Z blocks) and
/// all four blocks must agree.
#[test]
fn fitted_two_sided_walter_tree_matches_radiance_bsdf2ttree_of_the_cal() {
    let Some(rad) =
        common::radiance("fitted_two_sided_walter_tree_matches_radiance_bsdf2ttree_of_the_cal")
    else {
        return;
    };
    fit_and_compare(
        &rad,
        &[0.0, 20.0, 40.0, 60.0, 180.0, 160.0, 140.0, 120.0],
        true,
    );
}

fn fit_and_compare(rad: &common::Radiance, thetas: &[f64], two_sided: bool) {
    let tmp = common::tempdir();
    let dir = tmp.path();
    let (material, truth) = frosted_glass();
    let files = write_scan(dir, &material, thetas);

    // 1. goniod fit walter, with all three outputs.
    let params = dir.join("PARAMS.json");
    let cal = dir.join("OUT.cal");
    let ours = dir.join("OUT.xml");
    let r = Command::new(common::goniod_bin())
        .args(["fit", "walter"])
        .args(&files)
        .arg("--out")
        .arg(&params)
        .arg("--cal")
        .arg(&cal)
        .arg("--ttree")
        .arg(&ours)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(
        r.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let flags: &[&str] = if two_sided { &["+forward"] } else { &[] };
    let line = format!(
        "bsdf2ttree -t3{} -f {} walter",
        flags.iter().map(|f| format!(" {f}")).collect::<String>(),
        cal.display()
    );
    assert!(
        stdout.contains(&line),
        "CLI did not print `{line}`: {stdout}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&params).unwrap()).unwrap();
    assert_eq!(v["fit"]["converged"], true, "{}", v["fit"]);
    let mut sides = vec!["front"];
    if two_sided {
        sides.push("back");
    } else {
        assert!(v["back"].is_null());
    }
    let mut fitted = WalterModel {
        front: None,
        back: None,
    };
    for side in sides {
        let p: WalterParams = serde_json::from_value(v[side].clone()).unwrap();
        let (which, err) = fit_walter_support::worst_relative(&truth, &p);
        assert!(
            err < 0.01,
            "{side} fit of frosted-glass: {which} off by {err}"
        );
        if side == "front" {
            fitted.front = Some(p);
        } else {
            fitted.back = Some(p);
        }
    }

    // 2. RADIANCE builds its own tree from goniod's .cal, exactly as the CLI says.
    let theirs = dir.join("radiance.xml");
    let t0 = std::time::Instant::now();
    let out = rad
        .cmd("bsdf2ttree")
        .current_dir(dir)
        .arg("-t3")
        .args(flags)
        .arg("-f")
        .arg(&cal)
        .arg("walter")
        .stdout(std::fs::File::create(&theirs).unwrap())
        .stderr(Stdio::piped())
        .output()
        .expect("run bsdf2ttree");
    assert!(
        out.status.success(),
        "bsdf2ttree failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("bsdf2ttree -t3 -g 6: {:.1} s", t0.elapsed().as_secs_f64());

    // 3. The two trees, both read by goniod: the same blocks, the same cells.
    let a = read_xml(&ours);
    let b = read_xml(&theirs);
    let mut ca = a.components();
    let mut cb = b.components();
    ca.sort_by_key(|c| format!("{c}"));
    cb.sort_by_key(|c| format!("{c}"));
    assert_eq!(ca, cb, "different components");
    assert_eq!(ca.len(), if two_sided { 4 } else { 2 });
    for &c in &ca {
        let (Some(BlockData::Tree(ta)), Some(BlockData::Tree(tb))) = (a.visible(c), b.visible(c))
        else {
            panic!("{c}: not a tree in both files")
        };
        let f = |i: Dir, o: Dir| fitted.eval(i, o);
        let cells = cell_agreement(ta, tb, &super_sampled(c, &f, 6), 6);
        eprintln!("{c}: {cells:?}");
        // Every clean cell within 1e-3, but for the rare cells whose steepness test RADIANCE's
        // noise tipped (at most 0.2% of the cells, `interop_ttree_sampling`).
        assert!(cells.clean_off * 500 <= cells.cells, "{c}: {cells:?}");
        // Most cells are clean (reflection: all but ~0.1%; transmission, where the lobe's
        // flanks cover much of the hemisphere at every incidence: ~40%).
        assert!(cells.clean * 10 > cells.cells * 3, "{c}: {cells:?}");
        assert!(cells.noisy_median < 0.01, "{c}: {cells:?}");
    }
    let pairs = pairs(40_000);
    let same = agreement(&a, &b, &pairs);
    eprintln!("goniod tree vs RADIANCE tree: {same:?}");
    assert!(
        same.nonzero > 10_000,
        "only {} non-zero values",
        same.nonzero
    );
    assert!(same.compared > 10_000, "{same:?}");
    assert!(same.median < 1e-3, "{same:?}");
    assert!(same.p90 < 0.02, "{same:?}");
    assert!(same.p99 < 0.1, "{same:?}");
    // Negative control: a tree of a model with alpha_t 10% off is told apart.
    let mut off = fitted.clone();
    for p in [&mut off.front, &mut off.back].into_iter().flatten() {
        p.alpha_t *= 1.1;
    }
    let off_tree = tree_of(&off);
    let wrong = agreement(&off_tree, &b, &pairs);
    eprintln!("perturbed model's tree vs RADIANCE tree: {wrong:?}");
    assert!(
        wrong.p90 > 5.0 * same.p90 && wrong.p99 > 3.0 * same.p99,
        "{wrong:?}"
    );

    // 4. Hemispherical values in RADIANCE's own library: RADIANCE's tree and goniod's tree
    //    integrate alike.
    let mut hemi_thetas = vec![0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0];
    if two_sided {
        hemi_thetas.extend([100.0, 130.0, 160.0, 180.0]);
    }
    let hemi: Vec<Query> = hemi_thetas
        .iter()
        .flat_map(|&t| {
            [Hemisphere::Reflection, Hemisphere::Transmission]
                .map(|h| Query::Hemi(Angles::new(t, 0.0), h))
        })
        .collect();
    let hr = radiance_values(rad, &theirs, &hemi, dir);
    let hg = radiance_values(rad, &ours, &hemi, dir);
    let mut worst_hemi = 0.0f64;
    for ((q, r), g) in hemi.iter().zip(&hr).zip(&hg) {
        worst_hemi = worst_hemi.max((r - g).abs());
        assert!(
            (r - g).abs() < 2e-3 && (r - g).abs() < 0.01 * r,
            "{q:?}: RADIANCE's tree {r}, goniod's tree {g}"
        );
    }
    eprintln!("hemispherical values: largest difference {worst_hemi:.2e}");

    // 5. RADIANCE's library evaluates goniod's tree at goniod's values (1e-3, the file is the
    //    same data for both readers), and checkBSDF accepts it.
    check_against_radiance(rad, &ours, &a, 82, dir);
    let report = check_bsdf_accepts(rad, &ours);
    assert!(report.contains("Tensor_Tree"), "{report}");
}

/// Cell-by-cell agreement of two pruned rank-3 trees at 2^g cells per dimension (every cell
/// of the used half), split by where RADIANCE's random super-sampling enters.
///
/// Where `bsdf2ttree` super-samples a cell (an outgoing neighbour differs by more than 35% of
/// the pair's mean) it stores a 64-sample random estimate of the cell's mean, goniod the mean
/// itself (`Sampling::Radiance`): those cells differ by RADIANCE's sampling noise (percent
/// level on lobe flanks), and a pruned node holding one inherits a share of it in its mean.
/// A cell is *clean* when neither tree's node around it holds a super-sampled cell: then both
/// trees hold the same function values and make the same pruning decision, so the two agree
/// within 1e-3 (`|goniod − radiance| ≤ 1e-3 · max(|radiance|, 1e-3)`) — except where the
/// noise tipped RADIANCE's steepness test of a neighbouring cell (rare; in
/// `tests/interop_ttree_sampling.rs`, which also shows the noisy cells are that noise and
/// nothing else, cell by cell against an estimate of RADIANCE's sampling sigma).
#[derive(Debug)]
struct CellAgreement {
    cells: usize,
    clean: usize,
    /// Clean cells not within 1e-3, and the worst of them.
    clean_off: usize,
    clean_worst: f64,
    /// Median and 99th percentile relative difference of the other cells.
    noisy_median: f64,
    noisy_p99: f64,
}

/// Which cells (rank-3 index `(k·n + a)·n + b`) goniod super-samples for `c`: where the tree
/// with super-sampling differs from the one without (unpruned, RADIANCE's sampling).
fn super_sampled(c: Component, f: &(dyn Fn(Dir, Dir) -> f64 + Sync), g: u32) -> Vec<bool> {
    let build = |ss: bool| {
        let o = TreeOptions {
            log2_res: g,
            supersample: ss,
            prune: Prune::None,
        };
        TensorTree::from_fn_sampled(3, c, &o, Sampling::Radiance, f).unwrap()
    };
    let (with, without) = (build(true), build(false));
    let n = 1usize << g;
    let mut v = vec![false; n * n * n];
    for (i, x) in v.iter_mut().enumerate() {
        let p = centre(n, i);
        *x = with.lookup(&p) != without.lookup(&p);
    }
    v
}

fn centre(n: usize, i: usize) -> [f64; 4] {
    let c = |k: usize| (k as f64 + 0.5) / n as f64;
    [c(i / n / n), c(i / n % n), c(i % n), 0.0]
}

/// The node (leaf value) of a rank-3 tree each finest cell lies in, as an id per cell.
fn regions(t: &TensorTree, g: u32) -> Vec<usize> {
    fn walk(
        node: &Node,
        lo: [usize; 3],
        size: usize,
        n: usize,
        next: &mut usize,
        out: &mut [usize],
    ) {
        match node {
            Node::Branch(ch) => {
                let h = size / 2;
                for (m, c) in ch.iter().enumerate() {
                    let l = [
                        lo[0] + (m & 1) * h,
                        lo[1] + ((m >> 1) & 1) * h,
                        lo[2] + ((m >> 2) & 1) * h,
                    ];
                    walk(c, l, h, n, next, out);
                }
            }
            Node::Leaf { log2, .. } => {
                let res = 1usize << log2;
                let step = size / res;
                for v in 0..res * res * res {
                    let (i, j, k) = (v / res / res, v / res % res, v % res);
                    for x in 0..step {
                        for y in 0..step {
                            for z in 0..step {
                                let (p, q, r) = (
                                    lo[0] + i * step + x,
                                    lo[1] + j * step + y,
                                    lo[2] + k * step + z,
                                );
                                out[(p * n + q) * n + r] = *next;
                            }
                        }
                    }
                    *next += 1;
                }
            }
        }
    }
    let n = 1usize << g;
    let mut out = vec![0; n * n * n];
    let mut next = 0;
    walk(t.root(), [0; 3], n, n, &mut next, &mut out);
    out
}

fn cell_agreement(a: &TensorTree, b: &TensorTree, ss: &[bool], g: u32) -> CellAgreement {
    let n = 1usize << g;
    let noisy_regions = |t: &TensorTree| {
        let r = regions(t, g);
        let mut noisy = vec![false; r.iter().max().map_or(0, |m| m + 1)];
        for (i, &id) in r.iter().enumerate() {
            noisy[id] |= ss[i];
        }
        (r, noisy)
    };
    let ((ra, na), (rb, nb)) = (noisy_regions(a), noisy_regions(b));
    let mut out = CellAgreement {
        cells: 0,
        clean: 0,
        clean_off: 0,
        clean_worst: 0.0,
        noisy_median: 0.0,
        noisy_p99: 0.0,
    };
    let mut noisy = Vec::new();
    for i in 0..n * n * n / 2 {
        let p = centre(n, i);
        let (u, v) = (a.lookup(&p), b.lookup(&p));
        let rel = (u - v).abs() / v.abs().max(1e-3);
        out.cells += 1;
        if !na[ra[i]] && !nb[rb[i]] {
            out.clean += 1;
            if rel > 1e-3 {
                out.clean_off += 1;
                out.clean_worst = out.clean_worst.max(rel);
            }
        } else {
            noisy.push(rel);
        }
    }
    noisy.sort_by(|p, q| p.total_cmp(q));
    if !noisy.is_empty() {
        let at = |f: f64| noisy[((noisy.len() - 1) as f64 * f) as usize];
        out.noisy_median = at(0.5);
        out.noisy_p99 = at(0.99);
    }
    out
}

/// Direction pairs over the whole sphere; every other pair near the lobes' peaks (mirror or
/// straight through, within a few degrees), so values are not all tails.
fn pairs(n: usize) -> Vec<(Dir, Dir)> {
    let mut rng = Rng(71);
    (0..n)
        .map(|k| {
            let i = rng.sphere();
            let o = if k % 2 == 0 {
                let mirror = Angles::new(
                    (i.theta + 12.0 * (rng.unit() - 0.5)).clamp(0.5, 179.5),
                    i.phi + 180.0 + 20.0 * (rng.unit() - 0.5),
                );
                if k % 4 == 0 {
                    mirror
                } else {
                    Angles::new(180.0 - mirror.theta, mirror.phi)
                }
            } else {
                rng.sphere()
            };
            (i.dir(), o.dir())
        })
        .collect()
}

/// goniod's TensorTree3 XML of a Walter model, as `goniod fit walter --ttree` writes it
/// (`-g 6`, RADIANCE's sampling and pruning).
fn tree_of(model: &WalterModel) -> XmlBsdf {
    let x = export::tensor_tree_xml(
        model as &dyn goniod::bsdf::Bsdf,
        &export::TreeSpec::radiance(3, 6),
        &Metadata::default(),
    )
    .unwrap();
    // Through the text form, as a file would be read.
    xml::read(&xml::to_string(&x), "perturbed").unwrap()
}

/// How closely two trees agree over `pairs`: relative differences (to the larger value) where
/// either is above 1e-3/sr, as a median and 90th percentile.
#[derive(Debug)]
struct Agreement {
    nonzero: usize,
    compared: usize,
    median: f64,
    p90: f64,
    p99: f64,
}

fn agreement(a: &XmlBsdf, b: &XmlBsdf, pairs: &[(Dir, Dir)]) -> Agreement {
    let mut rel = Vec::new();
    let mut nonzero = 0;
    for &(i, o) in pairs {
        let (x, y) = (a.eval(i, o), b.eval(i, o));
        if y > 0.0 {
            nonzero += 1;
        }
        let m = x.abs().max(y.abs());
        if m > 1e-3 {
            rel.push((x - y).abs() / m);
        }
    }
    rel.sort_by(|p, q| p.total_cmp(q));
    let at = |f: f64| rel[((rel.len() - 1) as f64 * f) as usize];
    Agreement {
        nonzero,
        compared: rel.len(),
        median: at(0.5),
        p90: at(0.9),
        p99: at(0.99),
    }
}
