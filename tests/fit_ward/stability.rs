//! Stability of the Ward route on awkward inputs: each case must give a finite,
//! energy-plausible model or a clear error, never a panic.

use goniod::bsdf::measured::IncidentSet;
use goniod::bsdf::{Angles, Bsdf, Component, Dir, Hemisphere, Side};
use goniod::fit::ward::synth::{scan, PeakBsdf, ScanPlan};
use goniod::fit::ward::{fit, WardModel, WardOptions};

fn truth() -> PeakBsdf {
    PeakBsdf {
        kd: 0.3,
        peak: 3.0,
        sigma_deg: 6.0,
        elongation: 1.0,
        kind: Hemisphere::Reflection,
        redirect_deg: 0.0,
    }
}

fn comp() -> Component {
    Component::new(Side::Front, Hemisphere::Reflection)
}

fn coarse() -> ScanPlan {
    ScanPlan {
        step_deg: 1.5,
        ..Default::default()
    }
}

fn sets_at(dirs: &[Angles], plan: &ScanPlan) -> Vec<IncidentSet> {
    let t = truth();
    dirs.iter()
        .map(|&a| scan(&t, a.dir(), comp(), plan))
        .collect()
}

/// Finite values everywhere and a hemispherical reflectance within `tol` of the truth's at
/// measured and unmeasured incident directions.
fn plausible(model: &WardModel, tol: f64) {
    plausible_for(model, &truth(), tol)
}

fn plausible_for(model: &WardModel, t: &PeakBsdf, tol: f64) {
    for &(th, ph) in &[
        (0.0, 0.0),
        (15.0, 30.0),
        (33.0, 100.0),
        (50.0, 250.0),
        (70.0, 10.0),
    ] {
        let inc = Angles::new(th, ph).dir();
        for &(ot, op) in &[(0.0, 0.0), (30.0, 180.0), (60.0, 77.0), (89.0, 300.0)] {
            let v = model.eval(inc, Angles::new(ot, op).dir());
            assert!(
                v.is_finite() && v >= 0.0,
                "value {v} at {th},{ph} -> {ot},{op}"
            );
        }
        let h = model.hemispherical(inc, Hemisphere::Reflection);
        let ht = t.hemispherical(inc, Hemisphere::Reflection);
        assert!(h.is_finite() && h < 1.2, "hemispherical {h}");
        assert!(
            (h / ht - 1.0).abs() < tol,
            "({th},{ph}): model {h} truth {ht}"
        );
    }
}

#[test]
fn three_incident_directions_only() {
    let s = sets_at(
        &[
            Angles::new(20.0, 0.0),
            Angles::new(40.0, 120.0),
            Angles::new(30.0, 240.0),
        ],
        &coarse(),
    );
    let (m, r) = fit(&s, &WardOptions::default()).unwrap();
    assert_eq!(r.meshes[0].2, "delaunay");
    // Outside the three-point hull the nearest hull point is used: keep the tolerance loose.
    plausible(&m, 0.35);
}

#[test]
fn no_normal_incidence_is_synthesised() {
    let s = sets_at(
        &[
            Angles::new(20.0, 0.0),
            Angles::new(40.0, 0.0),
            Angles::new(60.0, 0.0),
        ],
        &coarse(),
    );
    let (m, _) = fit(&s, &WardOptions::default()).unwrap();
    assert!(m.components[0].synthesised_normal);
    plausible(&m, 0.15);
}

#[test]
fn peak_narrower_than_sampling() {
    let t = PeakBsdf {
        sigma_deg: 0.3,
        peak: 200.0,
        ..truth()
    };
    let plan = ScanPlan {
        step_deg: 1.0,
        ..Default::default()
    };
    let s: Vec<_> = [0.0, 30.0, 60.0]
        .iter()
        .map(|&th| scan(&t, Angles::new(th, 0.0).dir(), comp(), &plan))
        .collect();
    let (m, _) = fit(&s, &WardOptions::default()).unwrap();
    for &th in &[0.0, 15.0, 30.0, 45.0] {
        let h = m.hemispherical(Angles::new(th, 0.0).dir(), Hemisphere::Reflection);
        assert!(h.is_finite() && h > 0.1 && h < 1.5, "theta {th}: {h}");
    }
}

#[test]
fn three_percent_noise() {
    // A dark material, so the additive detector noise makes some values negative.
    let t = PeakBsdf {
        kd: 0.02,
        ..truth()
    };
    let plan = ScanPlan {
        noise: 0.03,
        additive_noise: 2e-3,
        ..coarse()
    };
    let s: Vec<_> = [0.0, 25.0, 50.0, 75.0]
        .iter()
        .map(|&th| scan(&t, Angles::new(th, 0.0).dir(), comp(), &plan))
        .collect();
    assert!(
        s[0].samples.iter().any(|x| x.value < 0.0),
        "noise should make negatives"
    );
    let (m, r) = fit(&s, &WardOptions::default()).unwrap();
    for p in &r.per_incident {
        assert!(p.rel_rms.is_finite() && p.rel_rms < 0.2, "{p:?}");
    }
    plausible_for(&m, &t, 0.1);
}

#[test]
fn hemisphere_with_a_hole() {
    let plan = ScanPlan {
        hole: Some((Angles::new(45.0, 90.0).dir(), 15.0)),
        blind_deg: 4.0,
        ..coarse()
    };
    let s = sets_at(
        &[
            Angles::new(0.0, 0.0),
            Angles::new(30.0, 0.0),
            Angles::new(60.0, 0.0),
        ],
        &plan,
    );
    let (m, _) = fit(&s, &WardOptions::default()).unwrap();
    // The hole is wider than the fill-in, so some diffuse energy is missing there.
    plausible(&m, 0.15);
}

#[test]
fn identical_duplicate_files() {
    let a = [
        Angles::new(0.0, 0.0),
        Angles::new(30.0, 0.0),
        Angles::new(60.0, 0.0),
    ];
    let s = sets_at(&a, &coarse());
    let mut dup = s.clone();
    dup.push(s[1].clone());
    dup.push(s[1].clone());
    let (m1, _) = fit(&s, &WardOptions::default()).unwrap();
    let (m2, r2) = fit(&dup, &WardOptions::default()).unwrap();
    assert_eq!(m2.components[0].vertices.len(), 3);
    assert_eq!(r2.per_incident.len(), 3);
    for &(th, ot, op) in &[(10.0, 10.0, 180.0), (45.0, 40.0, 180.0), (45.0, 70.0, 30.0)] {
        let i = Angles::new(th, 0.0).dir();
        let o = Angles::new(ot, op).dir();
        let (v1, v2) = (m1.eval(i, o), m2.eval(i, o));
        assert!((v1 / v2 - 1.0).abs() < 0.02, "{v1} vs {v2}");
    }
    plausible(&m2, 0.15);
}

#[test]
fn incident_directions_on_one_great_circle() {
    // The plane phi = 0/180 through the normal: collinear in the projection.
    let a = [
        Angles::new(50.0, 180.0),
        Angles::new(20.0, 180.0),
        Angles::new(10.0, 0.0),
        Angles::new(40.0, 0.0),
        Angles::new(65.0, 0.0),
    ];
    let s = sets_at(&a, &coarse());
    let (m, r) = fit(&s, &WardOptions::default()).unwrap();
    assert_eq!(r.meshes[0].2, "line-chain", "{:?}", r.meshes);
    plausible(&m, 0.3);
    // A tilted great circle (not through the normal) is cocircular, not collinear.
    let b: Vec<Angles> = (0..6)
        .map(|k| {
            let t = k as f64 * 0.5;
            let v = glam::DVec3::new(t.cos(), t.sin(), 0.0) * 0.6
                + glam::DVec3::new(-t.sin() * 0.3, t.cos() * 0.3, 0.0)
                + glam::DVec3::Z * 0.9;
            Dir::new(v).unwrap().angles()
        })
        .collect();
    let s = sets_at(&b, &coarse());
    let (m, _) = fit(&s, &WardOptions::default()).unwrap();
    for &(th, ph) in &[(0.0, 0.0), (40.0, 90.0)] {
        let h = m.hemispherical(Angles::new(th, ph).dir(), Hemisphere::Reflection);
        assert!(h.is_finite() && h > 0.0 && h < 1.2);
    }
}

#[test]
fn regular_grid_does_not_depend_on_file_order() {
    let mut a = vec![Angles::new(0.0, 0.0)];
    for &t in &[20.0, 40.0, 60.0] {
        for k in 0..8 {
            a.push(Angles::new(t, 45.0 * k as f64));
        }
    }
    let s = sets_at(
        &a,
        &ScanPlan {
            step_deg: 2.0,
            ..Default::default()
        },
    );
    let mut r = s.clone();
    r.reverse();
    r.rotate_left(5);
    let (m1, _) = fit(&s, &WardOptions::default()).unwrap();
    let (m2, _) = fit(&r, &WardOptions::default()).unwrap();
    for &(th, ph) in &[(10.0, 22.5), (30.0, 67.5), (50.0, 200.0), (55.0, 301.0)] {
        let i = Angles::new(th, ph).dir();
        for &(ot, op) in &[(10.0, 200.0), (35.0, 250.0), (60.0, 10.0)] {
            let o = Angles::new(ot, op).dir();
            assert_eq!(m1.eval(i, o), m2.eval(i, o), "at {th},{ph} -> {ot},{op}");
        }
    }
    plausible(&m1, 0.1);
}

#[test]
fn bad_input_is_a_clear_error() {
    assert!(fit(&[], &WardOptions::default()).is_err());
    let mut s = sets_at(&[Angles::new(20.0, 0.0), Angles::new(40.0, 0.0)], &coarse());
    s[1].samples[3].value = f64::NAN;
    let e = fit(&s, &WardOptions::default()).unwrap_err().to_string();
    assert!(e.contains("sample 3"), "{e}");
    let mut s = sets_at(&[Angles::new(20.0, 0.0), Angles::new(40.0, 0.0)], &coarse());
    s[0].samples[0].outgoing = Angles::new(120.0, 0.0).dir();
    let e = fit(&s, &WardOptions::default()).unwrap_err().to_string();
    assert!(e.contains("detector hemisphere"), "{e}");
    let _ = Dir::FRONT_NORMAL;
}
