//! The refracted lobe's microfacet tail (frosted glass, Walter GGX).

use goniod::bsdf::{Angles, Bsdf, Component, Dir, Hemisphere, Side};
use goniod::fit::metrics;
use goniod::fit::ward::{fit, WardOptions};
use goniod::formats::material;

struct Trans<T: Bsdf>(T);
impl<T: Bsdf> Bsdf for Trans<T> {
    fn eval(&self, i: Dir, o: Dir) -> f64 {
        if i.z() > 0.0 && o.z() < 0.0 {
            self.0.eval(i, o)
        } else {
            0.0
        }
    }
    fn components(&self) -> Vec<Component> {
        vec![Component::new(Side::Front, Hemisphere::Transmission)]
    }
    fn describe(&self) -> String {
        "t".into()
    }
}

/// The frosted-glass preset (Walter GGX transmission, alpha 0.3) scanned at 0, 20 and 40
/// degrees: with the tail ladder the model's log error (the log metric of `fit::metrics`) at
/// measured and unmeasured incidences stays well below what Gaussian peaks plus the
/// background grid give (tail lobes off), while the refracted peak keeps its height.
#[test]
fn ggx_tail_follows_in_log_domain() {
    use goniod::fit::ward::synth::{scan, ScanPlan};
    use goniod::fit::ward::LobeOptions;
    let truth = Trans(material::preset("frosted-glass").unwrap());
    let comp = Component::new(Side::Front, Hemisphere::Transmission);
    let plan = ScanPlan {
        step_deg: 0.3,
        noise: 0.03,
        additive_noise: 1e-4,
        ..ScanPlan::default()
    };
    let meas: Vec<Dir> = [0.0, 20.0, 40.0]
        .iter()
        .map(|&t| Angles::new(t, 0.0).dir())
        .collect();
    let unm: Vec<Dir> = [10.0, 30.0]
        .iter()
        .map(|&t| Angles::new(t, 90.0).dir())
        .collect();
    let sets: Vec<_> = meas
        .iter()
        .enumerate()
        .map(|(k, &i)| {
            let mut p = plan.clone();
            p.seed = 7 + k as u64;
            scan(&truth, i, comp, &p)
        })
        .collect();
    let score = |tails: usize| {
        let opts = WardOptions {
            lobes: LobeOptions {
                tail_widths: tails,
                ..LobeOptions::default()
            },
            ..WardOptions::default()
        };
        let (model, report) = fit(&sets, &opts).unwrap();
        let m = metrics::score(&truth, &model, &meas, 32).unwrap();
        let u = metrics::score(&truth, &model, &unm, 32).unwrap();
        // Peak height at 20 degrees: the truth's maximum along the plane of incidence.
        let i = meas[1];
        let (mut best, mut at) = (0.0, Dir::FRONT_NORMAL);
        for k in 0..900 {
            let a = Angles::new(k as f64 * 0.05, 180.0).dir();
            let o = Dir::from_unit(glam::DVec3::new(a.x(), a.y(), -a.z()));
            if truth.eval(i, o) > best {
                (best, at) = (truth.eval(i, o), o);
            }
        }
        let peak = model.eval(i, at) / best;
        eprintln!(
            "tail rungs {tails}: lobes {}, log_rms {:.4} / {:.4}, rel_rms {:.4} / {:.4}, peak ratio {peak:.3}",
            report.lobes, m.log_rms, u.log_rms, m.rel_rms, u.rel_rms
        );
        (m, u, peak)
    };
    let (m0, u0, _) = score(0);
    let (m1, u1, peak) = score(LobeOptions::default().tail_widths);
    assert!(m1.log_rms < 0.06 && u1.log_rms < 0.06, "{m1:?} {u1:?}");
    assert!(m1.log_rms < 0.6 * m0.log_rms, "{m1:?} vs {m0:?}");
    assert!(u1.log_rms < 0.6 * u0.log_rms, "{u1:?} vs {u0:?}");
    assert!(m1.rel_rms <= m0.rel_rms && u1.rel_rms <= u0.rel_rms);
    assert!((peak - 1.0).abs() < 0.05, "peak ratio {peak}");
}
