//! Helpers for the XML / tensor-tree interop tests: a deterministic RNG, batches of direction
//! pairs evaluated by RADIANCE (`pyradiance.bsdf`) in one Python process per file, and the
//! comparison with goniod's own evaluation.
#![allow(dead_code)]

use crate::common::Radiance;
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Angles, Bsdf, Component, Dir, Hemisphere};
use goniod::formats::xml::{BlockData, XmlBsdf};
use std::fmt::Write as _;
use std::path::Path;

/// RADIANCE perturbs values by up to ~3e-4 and stores floats: compare at 1e-3 relative.
pub const REL: f64 = 1e-3;
/// Absolute floor for near-zero values.
pub const ABS: f64 = 1e-6;

/// The shared SplitMix64 stream (`goniod::rng`), for test directions.
pub use goniod::rng::SplitMix64 as Rng;

/// Directions drawn from a [`Rng`].
pub trait Sphere {
    /// Uniform on the whole sphere, as angles in degrees.
    fn sphere(&mut self) -> Angles;
}

impl Sphere for Rng {
    fn sphere(&mut self) -> Angles {
        let z = 2.0 * self.unit() - 1.0;
        Angles::new(z.acos().to_degrees(), 360.0 * self.unit())
    }
}

/// One query for RADIANCE.
#[derive(Clone, Copy, Debug)]
pub enum Query {
    /// BSDF Y for (incident, outgoing).
    Eval(Angles, Angles),
    /// Hemispherical reflectance or transmittance for an incident direction.
    Hemi(Angles, Hemisphere),
}

const SCRIPT: &str = r#"
import sys
import pyradiance.bsdf as B
sd = B.load_file(sys.argv[1])
RF = B.SAMPLE_R | B.SAMPLE_DF | B.SAMPLE_SP
TF = B.SAMPLE_T | B.SAMPLE_DF | B.SAMPLE_SP
out = []
for line in open(sys.argv[2]):
    w = line.split()
    if not w:
        continue
    if w[0] == 'q':
        ti, pi, to, po = map(float, w[1:5])
        out.append(repr(float(B.query(sd, ti, pi, to, po)[1])))
    else:
        t, p = float(w[1]), float(w[2])
        out.append(repr(float(B.direct_hemi(sd, t, p, RF if w[0] == 'r' else TF))))
open(sys.argv[3], 'w').write('\n'.join(out) + '\n')
"#;

/// Evaluates the queries in RADIANCE for the file at `xml`, in one Python process.
pub fn radiance_values(rad: &Radiance, xml: &Path, queries: &[Query], dir: &Path) -> Vec<f64> {
    let mut text = String::new();
    for q in queries {
        match q {
            Query::Eval(i, o) => {
                let _ = writeln!(
                    text,
                    "q {:.17} {:.17} {:.17} {:.17}",
                    i.theta, i.phi, o.theta, o.phi
                );
            }
            Query::Hemi(i, k) => {
                let c = if *k == Hemisphere::Reflection {
                    'r'
                } else {
                    't'
                };
                let _ = writeln!(text, "{c} {:.17} {:.17}", i.theta, i.phi);
            }
        }
    }
    let script = dir.join("query.py");
    let input = dir.join("queries.txt");
    let output = dir.join("values.txt");
    std::fs::write(&script, SCRIPT).unwrap();
    std::fs::write(&input, text).unwrap();
    let st = rad
        .python()
        .arg(&script)
        .arg(xml)
        .arg(&input)
        .arg(&output)
        .status()
        .expect("run python");
    assert!(st.success(), "pyradiance failed on {}", xml.display());
    let vals: Vec<f64> = std::fs::read_to_string(&output)
        .unwrap()
        .lines()
        .map(|l| l.trim().parse().unwrap())
        .collect();
    assert_eq!(vals.len(), queries.len());
    vals
}

/// goniod's value for a query.
pub fn goniod_value(model: &dyn Bsdf, q: &Query) -> f64 {
    match q {
        Query::Eval(i, o) => model.eval(i.dir(), o.dir()),
        Query::Hemi(i, k) => model.hemispherical(i.dir(), *k),
    }
}

/// `n` random pairs over the whole sphere plus, per side, hemispherical queries at normal
/// incidence and at `n_hemi` random incident directions.
pub fn standard_queries(seed: u64, n: usize, n_hemi: usize) -> Vec<Query> {
    let mut rng = Rng(seed);
    let mut q: Vec<Query> = (0..n)
        .map(|_| Query::Eval(rng.sphere(), rng.sphere()))
        .collect();
    // Exact normal incidence on both sides (a special case of the rank-3 tree lookup).
    for _ in 0..25 {
        q.push(Query::Eval(Angles::new(0.0, 0.0), rng.sphere()));
        q.push(Query::Eval(Angles::new(180.0, 0.0), rng.sphere()));
    }
    let mut inc = vec![Angles::new(0.0, 0.0), Angles::new(180.0, 0.0)];
    inc.extend((0..n_hemi).map(|_| rng.sphere()));
    for i in inc {
        q.push(Query::Hemi(i, Hemisphere::Reflection));
        q.push(Query::Hemi(i, Hemisphere::Transmission));
    }
    q
}

/// Compares goniod with RADIANCE: relative tolerance `rel` with an absolute floor `abs`.
/// Returns a report of the worst mismatches (empty when all agree).
pub fn compare(
    model: &dyn Bsdf,
    queries: &[Query],
    rad: &[f64],
    rel: f64,
    abs: f64,
) -> Vec<String> {
    let mut bad = Vec::new();
    for (q, &r) in queries.iter().zip(rad) {
        let g = goniod_value(model, q);
        if (g - r).abs() > rel * g.abs().max(r.abs()) + abs {
            bad.push(format!("{q:?}: goniod {g:.9e} radiance {r:.9e}"));
        }
    }
    bad
}

/// Hemispherical queries only.
pub fn is_hemi(q: &Query) -> bool {
    matches!(q, Query::Hemi(..))
}

/// A direction from angles (shorthand).
pub fn dir(theta: f64, phi: f64) -> Dir {
    Angles::new(theta, phi).dir()
}

/// Compares goniod's evaluation of `model` with RADIANCE's of the file at `path` on 2,000
/// random pairs over the whole sphere and hemispherical values for both sides; panics with
/// the worst mismatches.
pub fn check_against_radiance(rad: &Radiance, path: &Path, model: &XmlBsdf, seed: u64, tmp: &Path) {
    let all = standard_queries(seed, 2000, 10);
    let values_all = radiance_values(rad, path, &all, tmp);
    // RADIANCE's direct_hemi returns 0 for a rank-3 tree's missing transmission direction even
    // though its own query answers those pairs by reciprocity (rank 4 it integrates); goniod
    // integrates what it evaluates.
    // Those few queries are checked for that known behaviour and left out of the comparison.
    let mut queries = Vec::new();
    let mut values = Vec::new();
    for (q, v) in all.iter().zip(&values_all) {
        if let Query::Hemi(i, Hemisphere::Transmission) = q {
            let c = Component::new(i.dir().side(), Hemisphere::Transmission);
            let tree = matches!(&model.blocks()[0].data, BlockData::Tree(t) if t.rank() == 3);
            if tree && model.visible(c).is_none() {
                assert_eq!(*v, 0.0, "RADIANCE now integrates reciprocal trees: {q:?}");
                assert!(goniod_value(model, q) > 0.0 || model.components().len() < 2);
                continue;
            }
        }
        // Exact normal incidence answered by reciprocity puts the normal on the outgoing side,
        // exactly on the corner of four tree cells: which cell wins depends on the last bit of
        // the vector's x and y (RADIANCE rounds them differently), so it is not a test.
        if let Query::Eval(i, o) = q {
            let c = Component::of(i.dir(), o.dir());
            let tree = matches!(&model.blocks()[0].data, BlockData::Tree(_));
            if tree && (i.theta == 0.0 || i.theta == 180.0) && model.visible(c).is_none() {
                continue;
            }
        }
        queries.push(*q);
        values.push(*v);
    }
    let bad = compare(model, &queries, &values, REL, ABS);
    let nonzero = queries
        .iter()
        .zip(&values)
        .filter(|(q, v)| !is_hemi(q) && **v > 0.0)
        .count();
    assert!(
        nonzero > 200,
        "{}: only {nonzero} non-zero values: a vacuous comparison",
        path.display()
    );
    assert!(
        bad.is_empty(),
        "{}: {} of {} queries disagree, e.g.\n{}",
        path.display(),
        bad.len(),
        queries.len(),
        bad.iter().take(12).cloned().collect::<Vec<_>>().join("\n")
    );
}

/// A Walter model with different parameters on the two sides.
pub fn walter() -> WalterModel {
    let front = WalterParams {
        kd: 0.25,
        ksr: 0.6,
        f0r: 0.04,
        alpha_r: 0.25,
        kst: 0.5,
        eta_i: 1.0,
        eta_o: 1.5,
        f0t: 0.04,
        alpha_t: 0.3,
    };
    let back = WalterParams {
        kd: 0.1,
        alpha_r: 0.4,
        alpha_t: 0.35,
        ..front
    };
    WalterModel {
        front: Some(front),
        back: Some(back),
    }
}

/// Runs `checkBSDF` on a file and returns its report, failing on an error.
pub fn check_bsdf_accepts(rad: &Radiance, path: &Path) -> String {
    let out = rad
        .cmd("checkBSDF")
        .arg(path)
        .output()
        .expect("run checkBSDF");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "checkBSDF rejected {}: {stderr}",
        path.display()
    );
    assert!(
        !stderr.to_lowercase().contains("error"),
        "checkBSDF complained: {stderr}"
    );
    stdout
}
