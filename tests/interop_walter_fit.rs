//! A Walter fit goes to RADIANCE unchanged (issue 6, CLI item): `goniod fit walter` on a
//! synthetic scan of the simulator preset `frosted-glass` writes PARAMS.json, `--cal OUT.cal`
//! and `--ttree OUT.xml`; RADIANCE's own `bsdf2ttree -t3 -f OUT.cal walter` (the line the CLI
//! prints) builds its tree from goniod's .cal. Then:
//! - both files hold the same components, and the same function on the same `-g 6` grid:
//!   per direction pair the two trees agree to about 1% (median), not to 1e-3, because the two
//!   tools sample cells at slightly different positions (see [`Agreement`]); a model with
//!   alpha_t 10% off is told apart;
//! - RADIANCE's library integrates both trees to the same hemispherical values (5e-3);
//! - RADIANCE's library evaluates goniod's tree at goniod's values (1e-3), and `checkBSDF`
//!   accepts it.

mod common;
mod fit_walter_support;
mod interop_xml_support;

use goniod::bsdf::ttree::{TensorTree, TreeOptions};
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Angles, Bsdf, Dir, Hemisphere};
use goniod::fit::walter::synth::{scan, ScanPlan};
use goniod::formats::material::{preset, Material};
use goniod::formats::pabopto::{write, WriteFormat, WriteHeader};
use goniod::formats::xml::{self, Metadata, XmlBsdf};
use interop_xml_support::{
    check_against_radiance, check_bsdf_accepts, radiance_values, Query, Rng,
};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The preset's parameters (it is a plain Walter material).
fn frosted_glass() -> (Material, WalterParams) {
    let m = preset("frosted-glass").expect("frosted-glass preset");
    let Material::Walter(w) = &m else {
        panic!("frosted-glass is not a Walter material: {m:?}")
    };
    let p = w.front.expect("front parameters");
    (m, p)
}

/// A noise-free pgII-like scan of the preset at four front incident directions, as pab-opto
/// BSDF files.
fn write_scan(dir: &Path, material: &Material) -> Vec<PathBuf> {
    let plan = ScanPlan {
        incident: [0.0, 20.0, 40.0, 60.0]
            .iter()
            .map(|&t| Angles::new(t, 0.0).dir())
            .collect(),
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
    let tmp = common::tempdir();
    let dir = tmp.path();
    let (material, truth) = frosted_glass();
    let files = write_scan(dir, &material);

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
    let line = format!("bsdf2ttree -t3 -f {} walter", cal.display());
    assert!(
        stdout.contains(&line),
        "CLI did not print `{line}`: {stdout}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&params).unwrap()).unwrap();
    let fitted: WalterParams = serde_json::from_value(v["front"].clone()).unwrap();
    assert!(v["back"].is_null());
    assert_eq!(v["fit"]["converged"], true, "{}", v["fit"]);
    let (which, err) = fit_walter_support::worst_relative(&truth, &fitted);
    assert!(err < 0.01, "fit of frosted-glass: {which} off by {err}");

    // 2. RADIANCE builds its own tree from goniod's .cal, exactly as the CLI says.
    let theirs = dir.join("radiance.xml");
    let t0 = std::time::Instant::now();
    let out = rad
        .cmd("bsdf2ttree")
        .current_dir(dir)
        .args(["-t3", "-f"])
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

    // 3. The two trees, both read by goniod: same blocks, and the same function sampled on
    //    the same grid. Not the same cells to 1e-3: see `agreement`.
    let a = read_xml(&ours);
    let b = read_xml(&theirs);
    let mut ca = a.components();
    let mut cb = b.components();
    ca.sort_by_key(|c| format!("{c}"));
    cb.sort_by_key(|c| format!("{c}"));
    assert_eq!(ca, cb, "different components");
    let pairs = pairs(40_000);
    let same = agreement(&a, &b, &pairs);
    eprintln!("goniod tree vs RADIANCE tree: {same:?}");
    assert!(
        same.nonzero > 10_000,
        "only {} non-zero values",
        same.nonzero
    );
    assert!(same.compared > 10_000, "{same:?}");
    assert!(same.median < 0.03, "{same:?}");
    assert!(same.p90 < 0.10, "{same:?}");
    // Negative control: a tree of a model with alpha_t 10% off is told apart.
    let mut off = fitted;
    off.alpha_t *= 1.1;
    let off_tree = tree_of(&off);
    let wrong = agreement(&off_tree, &b, &pairs);
    eprintln!("perturbed model's tree vs RADIANCE tree: {wrong:?}");
    assert!(
        wrong.median > 2.0 * same.median && wrong.p90 > 1.5 * same.p90,
        "{wrong:?}"
    );

    // 4. Hemispherical values in RADIANCE's own library: RADIANCE's tree and goniod's tree
    //    integrate alike (the sampling differences average out).
    let hemi: Vec<Query> = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0]
        .iter()
        .flat_map(|&t| {
            [Hemisphere::Reflection, Hemisphere::Transmission]
                .map(|h| Query::Hemi(Angles::new(t, 0.0), h))
        })
        .collect();
    let hr = radiance_values(&rad, &theirs, &hemi, dir);
    let hg = radiance_values(&rad, &ours, &hemi, dir);
    let mut worst_hemi = 0.0f64;
    for ((q, r), g) in hemi.iter().zip(&hr).zip(&hg) {
        worst_hemi = worst_hemi.max((r - g).abs());
        assert!(
            (r - g).abs() < 5e-3 && (r - g).abs() < 0.02 * r,
            "{q:?}: RADIANCE's tree {r}, goniod's tree {g}"
        );
    }
    eprintln!("hemispherical values: largest difference {worst_hemi:.2e}");

    // 5. RADIANCE's library evaluates goniod's tree at goniod's values (1e-3, the file is the
    //    same data for both readers), and checkBSDF accepts it.
    check_against_radiance(&rad, &ours, &a, 82, dir);
    let report = check_bsdf_accepts(&rad, &ours);
    assert!(report.contains("Tensor_Tree"), "{report}");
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

/// goniod's TensorTree3 XML of a front-side Walter model, as `goniod fit walter --ttree`
/// writes it (`-g 6`).
fn tree_of(p: &WalterParams) -> XmlBsdf {
    let tmp = common::tempdir();
    let path = tmp.path().join("t.xml");
    let model = WalterModel {
        front: Some(*p),
        back: None,
    };
    goniod_tree(&model, &path);
    read_xml(&path)
}

fn goniod_tree(model: &WalterModel, path: &Path) {
    let opts = TreeOptions::default();
    let trees = model
        .components()
        .into_iter()
        .map(|c| {
            let t = TensorTree::from_fn_rank3(c, &opts, |i, o| model.eval(i, o)).unwrap();
            (c, t)
        })
        .collect();
    let x = XmlBsdf::new_ttree(&Metadata::default(), trees).unwrap();
    std::fs::write(path, xml::to_string(&x)).unwrap();
}

/// How closely two trees agree over `pairs`: relative differences (to the larger value) where
/// either is above 1e-3/sr, as a median and 90th percentile.
///
/// Why not 1e-3 per value: `bsdf2ttree -t3` does not sample the incident direction exactly in
/// the tree's plane (its incident vectors carry a small y offset, checked with a .cal that
/// returns `iy`), and it super-samples steep cells at its own pseudo-random positions, while
/// goniod samples every cell at its centre (and steep ones on an 8 × 8 sub-grid). On lobes a
/// few tenths of a degree matter at the percent level, so the two trees of one function differ
/// cell by cell (median ~2% on these peak-heavy pairs) while their integrals agree.
#[derive(Debug)]
struct Agreement {
    nonzero: usize,
    compared: usize,
    median: f64,
    p90: f64,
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
    }
}
