//! The shared reading and preparation path (`store::pabopto_io::read_files`, the parallel
//! `fit::walter::weights_for`, `goniod fit walter`) against the straightforward computation it
//! replaces, written out here: files read one after another with a plain line parser, each
//! set's solid-angle weights from a plain Voronoi construction (spade's sorted bulk load, cells
//! one after another). Samples agree bit for bit. The weights come from goniod's own
//! triangulation (`bsdf::solid_angle`), built in another insertion order: the Voronoi cells are
//! the same, but where four sites are
//! cocircular (rings, regular peak patches) the two triangulations pick different diagonals,
//! so a cell's vertices are computed from different triangles and its area sums them in
//! another order: the weights agree to rounding ([`close_weights`]), and so do the fitted
//! parameters.

use crate::common;
use crate::fit_walter_support;

use fit_walter_support::*;
use goniod::bsdf::measured::IncidentSet;
use goniod::bsdf::{Angles, Dir, Side};
use goniod::fit::walter::{fit_weighted, weights_for, FitOptions, Prepared};
use goniod::formats::pabopto::{write, ReadOptions, WriteFormat, WriteHeader};
use goniod::store::pabopto_io::read_files;
use spade::{DelaunayTriangulation, HasPosition, Point2, Triangulation};
use std::f64::consts::{PI, SQRT_2};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

// ---------------------------------------------------------------------------------------------
// Reference reader: one file at a time, every line split and parsed as written.

/// One file as the reference reads it: incident, outgoing directions, BSDF values.
type RefSet = (Dir, Vec<Dir>, Vec<f64>);

/// (incident, outgoing directions, BSDF values) of one pab-opto file in plain RADIANCE
/// coordinates; handles the header keys the fixtures use (`#format`, `#intheta`, `#inphi`,
/// `#upphi`) and DSF or BSDF values.
fn reference_read(path: &Path) -> RefSet {
    let text = std::fs::read_to_string(path).unwrap();
    let (mut dsf, mut upphi, mut theta, mut phi) = (false, 0.0, f64::NAN, f64::NAN);
    let mut out = Vec::new();
    let mut vals = Vec::new();
    for line in text.lines() {
        if let Some(h) = line.strip_prefix('#') {
            let mut w = h.split_whitespace();
            match (w.next(), w.next_back()) {
                (Some("format:"), Some(f)) => dsf = f == "DSF",
                (Some("upphi"), Some(v)) => upphi = v.parse().unwrap(),
                (Some("intheta"), Some(v)) => theta = v.parse().unwrap(),
                (Some("inphi"), Some(v)) => phi = v.parse().unwrap(),
                _ => {}
            }
            continue;
        }
        let nums: Vec<f64> = line
            .split_whitespace()
            .map(|w| w.parse().unwrap())
            .collect();
        if nums.is_empty() || nums[0] == 90.0 {
            continue;
        }
        let o = Angles::new(nums[0], nums[1] + 90.0 - upphi).dir();
        out.push(o);
        vals.push(if dsf { nums[2] / o.z().abs() } else { nums[2] });
    }
    (Angles::new(theta, phi + 90.0 - upphi).dir(), out, vals)
}

// ---------------------------------------------------------------------------------------------
// Reference weights: Voronoi cells after the Lambert equal-area projection, clipped to the
// horizon disk, exact duplicates sharing a cell, capped at 25 x the median (the method of
// `bsdf::solid_angle`, computed one cell after another).

#[derive(Clone, Copy)]
struct Site(Point2<f64>);
impl HasPosition for Site {
    type Scalar = f64;
    fn position(&self) -> Point2<f64> {
        self.0
    }
}

fn project(d: Dir) -> Point2<f64> {
    let s = (2.0 / (1.0 + d.z().abs().min(1.0))).sqrt();
    let fix = |v: f64| if v.abs() < 1e-30 { 0.0 } else { v };
    Point2::new(fix(d.x() * s), fix(d.y() * s))
}

/// Signed area of triangle (origin, a, b) inside the disk of radius r.
fn triangle_disk(a: (f64, f64), b: (f64, f64), r: f64) -> f64 {
    let d = (b.0 - a.0, b.1 - a.1);
    let qa = d.0 * d.0 + d.1 * d.1;
    let qb = 2.0 * (a.0 * d.0 + a.1 * d.1);
    let qc = a.0 * a.0 + a.1 * a.1 - r * r;
    let mut cuts = vec![0.0];
    if qa > 0.0 {
        let disc = qb * qb - 4.0 * qa * qc;
        if disc > 0.0 {
            let sq = disc.sqrt();
            for t in [(-qb - sq) / (2.0 * qa), (-qb + sq) / (2.0 * qa)] {
                if t > 0.0 && t < 1.0 {
                    cuts.push(t);
                }
            }
        }
    }
    cuts.push(1.0);
    let at = |t: f64| (a.0 + t * d.0, a.1 + t * d.1);
    let mut s = 0.0;
    for w in cuts.windows(2) {
        if w[1] <= w[0] {
            continue;
        }
        let (p, q, m) = (at(w[0]), at(w[1]), at(0.5 * (w[0] + w[1])));
        let cross = p.0 * q.1 - p.1 * q.0;
        if m.0 * m.0 + m.1 * m.1 <= r * r {
            s += 0.5 * cross;
        } else {
            s += 0.5 * r * r * cross.atan2(p.0 * q.0 + p.1 * q.1);
        }
    }
    s
}

fn cell_area(poly: &[(f64, f64)]) -> f64 {
    let r = SQRT_2;
    let n = poly.len();
    if poly.iter().all(|&(x, y)| x * x + y * y <= r * r) {
        let mut s = 0.0;
        for k in 0..n {
            let ((x0, y0), (x1, y1)) = (poly[k], poly[(k + 1) % n]);
            s += x0 * y1 - x1 * y0;
        }
        return 0.5 * s.abs();
    }
    let mut s = 0.0;
    for k in 0..n {
        s += triangle_disk(poly[k], poly[(k + 1) % n], r);
    }
    s.abs()
}

fn reference_weights(dirs: &[Dir]) -> Vec<f64> {
    let pts: Vec<Point2<f64>> = dirs.iter().map(|&d| project(d)).collect();
    let mut order: Vec<usize> = (0..pts.len()).collect();
    order.sort_by(|&a, &b| {
        (pts[a].x, pts[a].y)
            .partial_cmp(&(pts[b].x, pts[b].y))
            .unwrap()
    });
    let mut unique_of = vec![0; pts.len()];
    let mut sites = Vec::new();
    let mut mult: Vec<u32> = Vec::new();
    for (n, &k) in order.iter().enumerate() {
        if n == 0 || pts[order[n - 1]] != pts[k] {
            sites.push(Site(pts[k]));
            mult.push(0);
        }
        unique_of[k] = sites.len() - 1;
        *mult.last_mut().unwrap() += 1;
    }
    let n_real = sites.len();
    for g in 0..64 {
        let a = 2.0 * PI * (g as f64 + 0.5) / 64.0;
        sites.push(Site(Point2::new(
            10.0 * SQRT_2 * a.cos(),
            10.0 * SQRT_2 * a.sin(),
        )));
    }
    let tri = DelaunayTriangulation::<Site>::bulk_load_stable(sites).unwrap();
    let mut area = Vec::with_capacity(n_real);
    for v in tri.vertices().take(n_real) {
        let poly: Vec<(f64, f64)> = v
            .out_edges()
            .map(|e| {
                let c = e.face().as_inner().unwrap().circumcenter();
                (c.x, c.y)
            })
            .collect();
        area.push(cell_area(&poly));
    }
    let mut sorted = area.clone();
    sorted.sort_by(f64::total_cmp);
    let cap = 25.0 * sorted[sorted.len() / 2];
    unique_of
        .iter()
        .map(|&u| area[u].min(cap) / mult[u] as f64)
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Fixtures.

/// The Walter test materials as pab-opto files: front incidences 0-60 degrees, R and T,
/// with noise; one material also as DSF with CRLF line ends and repeated samples.
fn fixture_files(dir: &Path) -> Vec<Vec<PathBuf>> {
    let mut all = Vec::new();
    for (m, (name, p)) in materials().iter().enumerate() {
        let mut pl = plan(front(&[0.0, 20.0, 40.0, 60.0]), p.eta_o, 0.03, 7 + m as u64);
        pl.along_deg = 1.0;
        let s = synth(p, &pl);
        let format = if m == 2 {
            WriteFormat::Dsf
        } else {
            WriteFormat::Bsdf
        };
        let mut files = Vec::new();
        for (k, set) in s.sets.iter().enumerate() {
            let path = dir.join(format!("{name}-{k}.txt"));
            let mut set = set.clone();
            if m == 2 {
                // Exact repeats share a cell.
                let extra: Vec<_> = set.samples.iter().step_by(17).copied().collect();
                set.samples.extend(extra);
            }
            let h = WriteHeader {
                sample_name: Some((*name).into()),
                format,
            };
            let mut text = Vec::new();
            write(&set, &h, &mut text).unwrap();
            if m == 2 {
                let t = String::from_utf8(text).unwrap().replace('\n', "\r\n");
                text = t.into_bytes();
            }
            std::fs::File::create(&path)
                .unwrap()
                .write_all(&text)
                .unwrap();
            files.push(path);
        }
        all.push(files);
    }
    all
}

/// The reference path: files one at a time, weights one set at a time.
fn reference_sets(files: &[PathBuf]) -> (Vec<RefSet>, Vec<Vec<f64>>) {
    let read: Vec<_> = files.iter().map(|f| reference_read(f)).collect();
    let weights = read.iter().map(|(_, o, _)| reference_weights(o)).collect();
    (read, weights)
}

fn bits(w: &[Vec<f64>]) -> Vec<Vec<u64>> {
    w.iter()
        .map(|s| s.iter().map(|x| x.to_bits()).collect())
        .collect()
}

fn same_sets(new: &[IncidentSet], reference: &[RefSet]) {
    assert_eq!(new.len(), reference.len());
    for (k, (s, (i, o, v))) in new.iter().zip(reference).enumerate() {
        assert_eq!(s.incident, *i, "set {k}");
        assert_eq!(s.samples.len(), o.len(), "set {k}");
        for (j, x) in s.samples.iter().enumerate() {
            assert_eq!(x.outgoing, o[j], "set {k} sample {j}");
            assert_eq!(x.value.to_bits(), v[j].to_bits(), "set {k} sample {j}");
        }
    }
}

/// Weights agree to rounding: each within `rel` relative (or 1e-15 sr absolute, for cells
/// cut down to nothing by the horizon). Returns the largest absolute and relative differences.
fn close_weights(new: &[f64], reference: &[f64], rel_tol: f64, what: &str) -> (f64, f64) {
    assert_eq!(new.len(), reference.len(), "{what}");
    let (mut abs, mut rel) = (0.0f64, 0.0f64);
    for (j, (a, b)) in new.iter().zip(reference).enumerate() {
        let d = (a - b).abs();
        assert!(
            d <= 1e-15 || d <= rel_tol * b.abs(),
            "{what} sample {j}: {a} vs reference {b}"
        );
        abs = abs.max(d);
        rel = rel.max(d / b.abs().max(f64::MIN_POSITIVE));
    }
    (abs, rel)
}

#[test]
fn shared_reader_and_weights_equal_the_reference_on_the_fixtures() {
    let dir = common::tempdir();
    for files in fixture_files(dir.path()) {
        let (reference, ref_w) = reference_sets(&files);
        let read = read_files(&files, &ReadOptions::default()).unwrap();
        let sets: Vec<IncidentSet> = read.into_iter().map(|r| r.data.set).collect();
        same_sets(&sets, &reference);
        let w = weights_for(&sets).unwrap();
        for (k, (a, b)) in w.iter().zip(&ref_w).enumerate() {
            // pgII-like sampling: within 1e-12 relative.
            let (abs, rel) = close_weights(a, b, 1e-12, &format!("{} set {k}", files[0].display()));
            println!(
                "{} set {k}: max diff {abs:.1e} sr, {rel:.1e} relative",
                files[0].display()
            );
        }
        // The weights of a parallel run are those of a run on one thread.
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| weights_for(&sets).unwrap());
        assert_eq!(bits(&w), bits(&one));

        // Prepared samples: the objective of a model and the variable-projection profile are
        // sums over every prepared sample and its weight.
        let opts = FitOptions::default();
        let new_prep = Prepared::new(&sets, &w, &opts).unwrap();
        let ref_prep = Prepared::new(&sets, &ref_w, &opts).unwrap();
        assert_eq!(new_prep.samples(), ref_prep.samples());
        for (ar, at, eta) in [(0.1, 0.2, 1.5), (0.3, 0.05, 1.1), (0.02, 0.6, 2.4)] {
            let (a, _) = new_prep.profile(Side::Front, ar, at, eta);
            let (b, _) = ref_prep.profile(Side::Front, ar, at, eta);
            assert!((a - b).abs() <= 1e-12 * b, "profile {a} vs {b}");
        }
    }
}

/// Generated awkward sampling: a single path, clusters of near-duplicates, the pole, points
/// just inside the horizon, one lonely sample beside a gap (the cap), many exact repeats.
#[test]
fn parallel_weights_equal_the_reference_on_generated_sets() {
    let mut seed = 0x2545_F491_4F6C_DD1Du64;
    let mut rnd = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut sets = Vec::new();
    for case in 0..24 {
        let n = 50 + (rnd() * 4000.0) as usize;
        let mut dirs: Vec<Dir> = Vec::with_capacity(n);
        for k in 0..n {
            let d = match case % 6 {
                0 => Angles::new(89.999 * rnd(), 360.0 * rnd()).dir(),
                1 => Angles::new(30.0 + 1e-7 * rnd(), 40.0 + 1e-7 * rnd()).dir(),
                2 => Angles::new(88.0 * k as f64 / n as f64, 17.0).dir(),
                3 if k > 0 && rnd() < 0.4 => dirs[(rnd() * k as f64) as usize],
                4 if k == 0 => Angles::new(80.0, 0.0).dir(),
                4 => Angles::new(35.0 * rnd(), 360.0 * rnd()).dir(),
                _ => Angles::new(90.0 - 1e-6 * rnd(), 360.0 * rnd()).dir(),
            };
            dirs.push(d);
        }
        if case % 4 == 3 {
            dirs.iter_mut().for_each(|d| *d = d.flipped_z());
        }
        let set = IncidentSet {
            incident: Angles::new(20.0, 0.0).dir(),
            component: goniod::bsdf::Component::new(
                Side::Front,
                goniod::bsdf::Hemisphere::Reflection,
            ),
            samples: dirs
                .iter()
                .map(|&outgoing| goniod::bsdf::measured::Sample {
                    outgoing,
                    value: 1.0,
                })
                .collect(),
            label: None,
        };
        sets.push(set);
    }
    let w = weights_for(&sets).unwrap();
    for (k, (s, w)) in sets.iter().zip(&w).enumerate() {
        let dirs: Vec<Dir> = s.samples.iter().map(|x| x.outgoing).collect();
        let r = reference_weights(&dirs);
        // Samples all within 1e-6 degree of the horizon lie on one circle of the projection:
        // every triangle is a sliver whose circumcentre is ill-conditioned, and both
        // constructions round at up to ~4e-9 there. Elsewhere ~1e-12, but the last bits vary
        // from run to run (parallel evaluation order): up to 1.0e-11 was seen, so 1e-10.
        let horizon_ring = matches!(k % 6, 3 | 5);
        let tol = if horizon_ring { 1e-8 } else { 1e-10 };
        let (abs, rel) = close_weights(w, &r, tol, &format!("case {k}"));
        println!(
            "case {k}: {} samples, max diff {abs:.1e} sr, {rel:.1e} relative",
            dirs.len()
        );
    }
}

/// `goniod fit walter` on the files writes the parameters the reference path's fit gives.
#[test]
fn fit_walter_from_files_matches_the_reference_fit() {
    let dir = common::tempdir();
    let files = fixture_files(dir.path()).swap_remove(0);
    let (reference, ref_w) = reference_sets(&files);
    let sets: Vec<IncidentSet> = read_files(&files, &ReadOptions::default())
        .unwrap()
        .into_iter()
        .map(|r| r.data.set)
        .collect();
    same_sets(&sets, &reference);
    let opts = FitOptions {
        restarts: 2,
        seed: 5,
        ..FitOptions::default()
    };
    let want = fit_weighted(&sets, &ref_w, &opts).unwrap();
    let out = dir.path().join("PARAMS.json");
    let r = Command::new(common::goniod_bin())
        .args(["fit", "walter"])
        .args(&files)
        .arg("--out")
        .arg(&out)
        .args(["--restarts", "2", "--seed", "5"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let got: goniod::fit::walter::ParamsFile =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert!(got.back.is_none() && want.back.is_none());
    assert_eq!(got.fit.samples, want.fit.samples);
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
    assert!(rel(got.fit.objective, want.fit.objective) < 1e-12);
    // The weights differ by rounding; the local searches stop where their tolerances say,
    // so the parameters agree to about the searches' own precision.
    let (g, w) = (got.front.unwrap(), want.front.unwrap());
    for (name, a, b) in [
        ("kd", g.kd, w.kd),
        ("ksr", g.ksr, w.ksr),
        ("f0r", g.f0r, w.f0r),
        ("alpha_r", g.alpha_r, w.alpha_r),
        ("kst", g.kst, w.kst),
        ("eta_o", g.eta_o, w.eta_o),
        ("alpha_t", g.alpha_t, w.alpha_t),
    ] {
        println!("{name}: {a} vs reference {b} ({:.1e} relative)", rel(a, b));
        assert!(rel(a, b) < 1e-8, "{name}: {a} vs reference {b}");
    }
}
