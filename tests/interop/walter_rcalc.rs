//! The Walter model (`goniod::bsdf::walter`) against RADIANCE's own `lib/WalterBSDF.cal`,
//! evaluated by `rcalc` (REFERENCE §4, issue 2 item 3).
//!
//! RADIANCE's function text is the oracle: for the file's own parameters the file is used as
//! shipped; for every other parameter set the nine `name : value;` lines are stripped from a
//! copy and goniod's definitions put in their place (an `-e 'kdinr:...'` would not override the
//! file's constants). `rcalc -od` writes binary doubles, so no printed-digit limit applies.
//!
//! Per parameter set: 16,000 random direction pairs, half reflection and half transmission,
//! a third of them near the specular or refracted peak so the lobes are exercised, not only
//! their tails; at least 10,000 of them must have a non-zero value. Compared where the value is at least 1e-12 and |i·h| ≥ 1e-6: relative
//! difference ≤ 1e-7.

use crate::common;

use glam::DVec3;
use goniod::bsdf::walter::{WalterModel, WalterParams};
use std::io::Write;
use std::process::Stdio;

/// The shared SplitMix64 stream, with the direction draws of this test.
use goniod::rng::SplitMix64 as Rng;
trait Draw {
    fn f(&mut self) -> f64;
    fn sphere(&mut self) -> DVec3;
    fn near(&mut self, c: DVec3, spread: f64) -> DVec3;
}
impl Draw for Rng {
    fn f(&mut self) -> f64 {
        self.unit()
    }
    fn sphere(&mut self) -> DVec3 {
        let z = 2.0 * self.f() - 1.0;
        let p = std::f64::consts::TAU * self.f();
        let s = (1.0 - z * z).max(0.0).sqrt();
        DVec3::new(s * p.cos(), s * p.sin(), z)
    }
    /// A unit vector within about `spread` radians of `c`.
    fn near(&mut self, c: DVec3, spread: f64) -> DVec3 {
        (c + spread * self.sphere() * self.f()).normalize()
    }
}

/// Refraction of the incident vector `i` (pointing away, toward the source) from eta_i into
/// eta_o, returned pointing away from the surface on the other side; `None` on total internal
/// reflection.
fn refracted(i: DVec3, eta_i: f64, eta_o: f64) -> Option<DVec3> {
    let n = if i.z > 0.0 { DVec3::Z } else { DVec3::NEG_Z };
    let eta = eta_i / eta_o;
    let c = i.dot(n);
    let k = 1.0 - eta * eta * (1.0 - c * c);
    (k > 0.0).then(|| (-eta * i + (eta * c - k.sqrt()) * n).normalize())
}

fn pairs(p: &WalterParams, n: usize, seed: u64) -> Vec<(DVec3, DVec3)> {
    let mut rng = Rng(seed);
    let mut v = Vec::with_capacity(n);
    while v.len() < n {
        let i = rng.sphere();
        if i.z.abs() < 1e-3 {
            continue;
        }
        let k = v.len();
        let reflect = k % 2 == 0;
        let o = match (k % 3, reflect) {
            // Near the peak.
            (0, true) => rng.near(DVec3::new(-i.x, -i.y, i.z), 3.0 * p.alpha_r.min(0.3)),
            (0, false) => match refracted(i, p.eta_i, p.eta_o) {
                Some(r) => rng.near(r, 3.0 * p.alpha_t.min(0.3)),
                None => rng.sphere(),
            },
            _ => rng.sphere(),
        };
        // Put o on the wanted side.
        let o = if (o.z * i.z > 0.0) == reflect {
            o
        } else {
            DVec3::new(o.x, o.y, -o.z)
        };
        if o.z.abs() < 1e-3 {
            continue;
        }
        v.push((i, o));
    }
    v
}

/// Evaluates `walter(ix..oz)` in `rcalc` with the given `.cal` text, binary double output.
fn rcalc(rad: &common::Radiance, cal: &str, pairs: &[(DVec3, DVec3)], tag: &str) -> Vec<f64> {
    let dir = common::tempdir();
    let cal_path = dir.path().join(format!("{tag}.cal"));
    std::fs::write(&cal_path, cal).unwrap();
    let mut child = rad
        .cmd("rcalc")
        .arg("-od")
        .arg("-f")
        .arg(&cal_path)
        .arg("-e")
        .arg("$1=walter($1,$2,$3,$4,$5,$6)")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run rcalc");
    let mut text = String::with_capacity(pairs.len() * 120);
    for (i, o) in pairs {
        // {:e} is Rust's shortest round-trip form: rcalc's strtod reads the exact doubles.
        text.push_str(&format!(
            "{:e} {:e} {:e} {:e} {:e} {:e}\n",
            i.x, i.y, i.z, o.x, o.y, o.z
        ));
    }
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || stdin.write_all(text.as_bytes()));
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    assert!(
        out.status.success(),
        "rcalc failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(out.stdout.len(), 8 * pairs.len(), "rcalc output length");
    out.stdout
        .chunks_exact(8)
        .map(|b| f64::from_ne_bytes(b.try_into().unwrap()))
        .collect()
}

/// `WalterBSDF.cal` with its nine parameter lines replaced by `p`.
fn radiance_cal_with(shipped: &str, p: &WalterParams) -> String {
    let mut out = p.cal_definitions("");
    let mut stripped = 0;
    for line in shipped.lines() {
        let name = line.split(':').next().unwrap_or("").trim();
        if WalterParams::CAL_NAMES.contains(&name) {
            stripped += 1;
            continue;
        }
        out.push_str(line);
        out.push('\n');
    }
    assert_eq!(stripped, 9, "WalterBSDF.cal layout changed");
    out
}

/// Half vector and i·h of a pair as the model defines them.
fn i_dot_h(p: &WalterParams, i: DVec3, o: DVec3) -> f64 {
    let h = if i.z * o.z > 0.0 {
        i + o
    } else {
        -(p.eta_i * i + p.eta_o * o)
    };
    i.dot(h) / h.length()
}

struct Stats {
    compared: usize,
    reflection: usize,
    transmission: usize,
    max_rel: f64,
}

fn compare(name: &str, p: &WalterParams, pairs: &[(DVec3, DVec3)], theirs: &[f64]) -> Stats {
    let mut s = Stats {
        compared: 0,
        reflection: 0,
        transmission: 0,
        max_rel: 0.0,
    };
    let mut worst = String::new();
    for (&(i, o), &r) in pairs.iter().zip(theirs) {
        let g = p.eval_vec(i, o);
        if r.abs().max(g.abs()) < 1e-12 || i_dot_h(p, i, o).abs() < 1e-6 {
            continue;
        }
        s.compared += 1;
        if i.z * o.z > 0.0 {
            s.reflection += 1;
        } else {
            s.transmission += 1;
        }
        let rel = (g - r).abs() / r.abs().max(g.abs());
        if rel > s.max_rel {
            s.max_rel = rel;
            worst = format!("i {i:?} o {o:?}: goniod {g:e} rcalc {r:e}");
        }
    }
    println!(
        "{name}: {} pairs compared ({} R, {} T), max relative difference {:.3e} ({worst})",
        s.compared, s.reflection, s.transmission, s.max_rel
    );
    assert!(
        s.compared >= 10_000,
        "{name}: only {} pairs had a value to compare",
        s.compared
    );
    assert!(
        s.max_rel <= 1e-7,
        "{name}: relative difference {:.3e} > 1e-7 at {worst}",
        s.max_rel
    );
    s
}

/// The parameters `WalterBSDF.cal` ships with.
fn file_defaults() -> WalterParams {
    WalterParams {
        kd: 0.0,
        ksr: 1.0,
        f0r: 0.277605834967475,
        alpha_r: 0.077419771872748,
        kst: 0.126221381019119,
        eta_i: 1.434228082595141,
        eta_o: 1.656368055960319,
        f0t: 0.2,
        alpha_t: 0.149990535073450,
    }
}

fn parameter_sets() -> Vec<(&'static str, WalterParams)> {
    vec![
        (
            "rough, ratio 1.5",
            WalterParams {
                kd: 0.2,
                ksr: 0.8,
                f0r: 0.04,
                alpha_r: 0.5,
                kst: 0.9,
                eta_i: 1.0,
                eta_o: 1.5,
                f0t: 0.04,
                alpha_t: 0.6,
            },
        ),
        (
            "smooth, ratio 1.05",
            WalterParams {
                kd: 0.01,
                ksr: 1.0,
                f0r: 0.1,
                alpha_r: 0.02,
                kst: 0.7,
                eta_i: 1.0,
                eta_o: 1.05,
                f0t: 0.02,
                alpha_t: 0.03,
            },
        ),
        (
            "mid, ratio 2.5",
            WalterParams {
                kd: 0.05,
                ksr: 0.5,
                f0r: 0.3,
                alpha_r: 0.15,
                kst: 0.4,
                eta_i: 1.2,
                eta_o: 3.0,
                f0t: 0.18,
                alpha_t: 0.25,
            },
        ),
        (
            "very rough, ratio 1.5 from 1.333/2",
            WalterParams {
                kd: 0.5,
                ksr: 0.3,
                f0r: 0.5,
                alpha_r: 0.9,
                kst: 0.2,
                eta_i: 1.3333333333333333,
                eta_o: 2.0,
                f0t: 0.3,
                alpha_t: 0.8,
            },
        ),
    ]
}

const PAIRS: usize = 16_000;

#[test]
fn walter_matches_radiance_walterbsdf_cal() {
    let Some(rad) = common::radiance("walter_matches_radiance_walterbsdf_cal") else {
        return;
    };
    let shipped = std::fs::read_to_string(rad.lib.join("WalterBSDF.cal")).expect("WalterBSDF.cal");

    // 1. The file as shipped, with its own constants.
    let d = file_defaults();
    let pr = pairs(&d, PAIRS, 1);
    let theirs = rcalc(&rad, &shipped, &pr, "shipped");
    let s = compare(
        "WalterBSDF.cal defaults (file as shipped)",
        &d,
        &pr,
        &theirs,
    );
    assert!(s.reflection > PAIRS / 3 && s.transmission > PAIRS / 10);

    // Negative control: the comparison notices a parameter off by one part in a million.
    let mut off = d;
    off.alpha_r *= 1.0 + 1e-6;
    let worst = pr
        .iter()
        .zip(&theirs)
        .filter(|(_, r)| r.abs() >= 1e-12)
        .map(|(&(i, o), &r)| (off.eval_vec(i, o) - r).abs() / r.abs())
        .fold(0.0f64, f64::max);
    assert!(
        worst > 1e-7,
        "a perturbed alpha_r went unnoticed ({worst:e})"
    );

    // The stripped copy with the defaults re-inserted is the same function.
    let again = rcalc(&rad, &radiance_cal_with(&shipped, &d), &pr, "defaults");
    assert_eq!(
        theirs, again,
        "stripping the parameter lines changed the function"
    );

    // 2. Other parameter sets through RADIANCE's function text.
    for (k, (name, p)) in parameter_sets().into_iter().enumerate() {
        let pr = pairs(&p, PAIRS, 100 + k as u64);
        let theirs = rcalc(&rad, &radiance_cal_with(&shipped, &p), &pr, "set");
        let s = compare(name, &p, &pr, &theirs);
        assert!(
            s.reflection > PAIRS / 3 && s.transmission > PAIRS / 10,
            "{name}: too few pairs compared ({} R, {} T)",
            s.reflection,
            s.transmission
        );
    }
}

/// goniod's own `.cal` export (`WalterModel::to_cal`), used to render fits in RADIANCE, evaluates
/// in rcalc to the same values as goniod: front and back parameter sets differ here.
#[test]
fn goniod_cal_export_matches_goniod() {
    let Some(rad) = common::radiance("goniod_cal_export_matches_goniod") else {
        return;
    };
    let sets = parameter_sets();
    let model = WalterModel {
        front: Some(sets[0].1),
        back: Some(sets[2].1),
    };
    let mut rng = Rng(77);
    let pr: Vec<(DVec3, DVec3)> = (0..4000)
        .map(|_| (rng.sphere(), rng.sphere()))
        .filter(|(i, o)| i.z.abs() > 1e-3 && o.z.abs() > 1e-3)
        .collect();
    let theirs = rcalc(&rad, &model.to_cal(), &pr, "export");
    let mut max_rel: f64 = 0.0;
    for (&(i, o), &r) in pr.iter().zip(&theirs) {
        let p = if i.z > 0.0 { &sets[0].1 } else { &sets[2].1 };
        let g = p.eval_vec(i, o);
        if r.abs().max(g.abs()) < 1e-12 || i_dot_h(p, i, o).abs() < 1e-6 {
            continue;
        }
        max_rel = max_rel.max((g - r).abs() / r.abs().max(g.abs()));
    }
    println!("goniod .cal export: max relative difference {max_rel:.3e}");
    assert!(max_rel <= 1e-7, "{max_rel:e}");
}
