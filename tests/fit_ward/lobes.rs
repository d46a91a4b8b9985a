//! Lobe fitting and interpolation accuracy on synthetic pgII-like scans.

use goniod::bsdf::{Angles, Bsdf, Component, Dir, Hemisphere, Side};
use goniod::fit::ward::synth::{scan, PeakBsdf, ScanPlan};
use goniod::fit::ward::{fit, mesh::stereographic, WardOptions};

fn front(kind: Hemisphere) -> Component {
    Component::new(Side::Front, kind)
}

/// Peak value and FWHM (degrees) of `f` along the great circle through `peak` in the plane
/// spanned by `peak` and `axis`, searched within +-`span` degrees at 0.01-degree steps.
fn cut(f: impl Fn(Dir) -> f64, peak: Dir, axis: glam::DVec3, span: f64) -> (f64, f64) {
    let p = peak.vec();
    let e = (axis - axis.dot(p) * p).normalize();
    let n = (span / 0.01) as i64;
    let vals: Vec<(f64, f64)> = (-n..=n)
        .map(|k| {
            let a = (k as f64 * 0.01).to_radians();
            let d = Dir::from_unit((p * a.cos() + e * a.sin()).normalize());
            (k as f64 * 0.01, f(d))
        })
        .collect();
    let (imax, &(_, vmax)) = vals
        .iter()
        .enumerate()
        .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
        .unwrap();
    let half = vmax / 2.0;
    let left = vals[..imax].iter().rev().find(|v| v.1 < half).map(|v| v.0);
    let right = vals[imax..].iter().find(|v| v.1 < half).map(|v| v.0);
    let fwhm = match (left, right) {
        (Some(l), Some(r)) => r - l,
        _ => f64::NAN,
    };
    (vmax, fwhm)
}

fn check_peak(sigma_deg: f64, peak: f64, plan: ScanPlan) {
    check_peak_elongated(sigma_deg, 1.0, peak, plan)
}

fn check_peak_elongated(sigma_deg: f64, elongation: f64, peak: f64, plan: ScanPlan) {
    let truth = PeakBsdf {
        kd: 0.15,
        peak,
        sigma_deg,
        elongation,
        kind: Hemisphere::Reflection,
        redirect_deg: 0.0,
    };
    let comp = front(Hemisphere::Reflection);
    let incs: Vec<Dir> = [10.0, 30.0, 50.0]
        .iter()
        .map(|&t| Angles::new(t, 0.0).dir())
        .collect();
    let sets: Vec<_> = incs
        .iter()
        .map(|&i| {
            let mut p = plan.clone();
            if let Some((_, h, s)) = p.patch {
                p.patch = Some((truth.peak_dir(i), h, s));
            }
            scan(&truth, i, comp, &p)
        })
        .collect();
    let (model, report) = fit(&sets, &WardOptions::default()).unwrap();
    let inc = incs[1];
    let pd = truth.peak_dir(inc);
    for axis in [glam::DVec3::X, glam::DVec3::Y] {
        let span = 4.0 * sigma_deg * elongation;
        let (tv, tw) = cut(|o| truth.eval(inc, o), pd, axis, span);
        let (mv, mw) = cut(|o| model.eval(inc, o), pd, axis, span);
        eprintln!(
            "sigma {sigma_deg}: truth peak {tv:.4} fwhm {tw:.3}; model {mv:.4} {mw:.3}; lobes {:?}",
            report
                .per_incident
                .iter()
                .map(|r| (r.lobes, r.peaks, r.rel_rms))
                .collect::<Vec<_>>()
        );
        assert!((mv / tv - 1.0).abs() < 0.05, "peak {mv} vs truth {tv}");
        assert!((mw / tw - 1.0).abs() < 0.10, "fwhm {mw} vs truth {tw}");
    }
}

#[test]
fn narrow_peak_on_dense_patch_keeps_height_and_width() {
    // sigma 1.5 degrees: FWHM 3.5 degrees, sampled at 0.2 degrees in the peak patch.
    check_peak(
        1.5,
        40.0,
        ScanPlan {
            step_deg: 1.0,
            patch: Some((Dir::FRONT_NORMAL, 6.0, 0.2)),
            ..Default::default()
        },
    );
}

#[test]
fn broad_peak_on_paths_only_keeps_height_and_width() {
    // RADIANCE's failure case (REFERENCE §5): sigma 8 degrees, 5.1/sr, paths only; the
    // along-path step (1 degree) and the path spacing (3 degrees) are below FWHM / 3 = 6.3.
    check_peak(
        8.0,
        5.1,
        ScanPlan {
            step_deg: 1.0,
            ..Default::default()
        },
    );
}

#[test]
fn elongated_peak_keeps_height_and_both_widths() {
    for (sigma, el) in [(3.0, 2.0), (2.0, 1.5), (4.0, 2.5)] {
        check_peak_elongated(
            sigma,
            el,
            10.0,
            ScanPlan {
                step_deg: 0.5,
                patch: Some((Dir::FRONT_NORMAL, 4.0 * sigma * el, 0.25)),
                ..Default::default()
            },
        );
    }
}

#[test]
fn noisy_peak_keeps_height_and_width() {
    check_peak(
        3.0,
        10.0,
        ScanPlan {
            step_deg: 0.5,
            patch: Some((Dir::FRONT_NORMAL, 10.0, 0.25)),
            noise: 0.03,
            additive_noise: 1e-3,
            ..Default::default()
        },
    );
}

fn hemi(model: &dyn Bsdf, inc: Dir, kind: Hemisphere) -> f64 {
    model.hemispherical(inc, kind)
}

#[test]
fn edge_interpolation_blends_hemispherical_integrals() {
    let truth = PeakBsdf {
        kd: 0.2,
        peak: 6.0,
        sigma_deg: 4.0,
        elongation: 1.5,
        kind: Hemisphere::Transmission,
        redirect_deg: 10.0,
    };
    let comp = front(Hemisphere::Transmission);
    let plan = ScanPlan {
        step_deg: 1.0,
        ..Default::default()
    };
    let thetas = [0.0, 20.0, 40.0, 60.0];
    let sets: Vec<_> = thetas
        .iter()
        .map(|&t| scan(&truth, Angles::new(t, 0.0).dir(), comp, &plan))
        .collect();
    let (model, _) = fit(&sets, &WardOptions::default()).unwrap();
    let k = Hemisphere::Transmission;
    for w in thetas.windows(2) {
        for &t in &[0.25, 0.5, 0.75] {
            let th = w[0] + t * (w[1] - w[0]);
            let mid = hemi(&model, Angles::new(th, 0.0).dir(), k);
            let blend = (1.0 - t) * hemi(&model, Angles::new(w[0], 0.0).dir(), k)
                + t * hemi(&model, Angles::new(w[1], 0.0).dir(), k);
            assert!(
                (mid / blend - 1.0).abs() < 0.01,
                "theta {th}: {mid} vs blend {blend}"
            );
        }
    }
    // Rotated in phi (isotropic chain): the same value.
    let a = hemi(&model, Angles::new(30.0, 0.0).dir(), k);
    let b = hemi(&model, Angles::new(30.0, 133.0).dir(), k);
    assert!((a / b - 1.0).abs() < 1e-3, "{a} vs {b}");
}

#[test]
fn triangle_interpolation_blends_hemispherical_integrals() {
    let truth = PeakBsdf {
        kd: 0.25,
        peak: 4.0,
        sigma_deg: 5.0,
        elongation: 2.0,
        kind: Hemisphere::Reflection,
        redirect_deg: 8.0,
    };
    let comp = front(Hemisphere::Reflection);
    let plan = ScanPlan {
        step_deg: 1.5,
        ..Default::default()
    };
    let mut incs = vec![Dir::FRONT_NORMAL];
    for &t in &[25.0, 50.0] {
        for k in 0..6 {
            incs.push(Angles::new(t, 60.0 * k as f64).dir());
        }
    }
    let sets: Vec<_> = incs.iter().map(|&i| scan(&truth, i, comp, &plan)).collect();
    let (model, report) = fit(&sets, &WardOptions::default()).unwrap();
    assert_eq!(report.meshes[0].2, "delaunay");
    let cm = &model.components[0];
    for &(t, p) in &[(12.0, 20.0), (37.0, 95.0), (30.0, 200.0), (45.0, 290.0)] {
        let q = Angles::new(t, p).dir();
        let loc = cm.mesh.locate(stereographic(q));
        assert_eq!(loc.outside, 0.0);
        let mid = hemi(&model, q, Hemisphere::Reflection);
        let blend: f64 = loc
            .weights
            .iter()
            .map(|&(v, w)| w * hemi(&model, cm.vertices[v].incident, Hemisphere::Reflection))
            .sum();
        assert!(
            (mid / blend - 1.0).abs() < 0.01,
            "({t}, {p}): {mid} vs blend {blend}"
        );
    }
}
