//! `goniod bench ward`: inputs and truth metrics for the Ward-route benchmark against
//! RADIANCE (`bench/ward_vs_radiance.sh` runs both routes on the same files and times them).
//!
//! * `goniod bench ward generate --case CASE --dir DIR`: writes pgII-like synthetic
//!   pab-opto files of the case's truth (one measured component, since `pabopto2bsdf` takes
//!   one set at a time). Cases `frosted-glass` and `redirecting-film` scan the simulator's
//!   material presets (`goniod::formats::material::preset`): frosted-glass ~80,000 and
//!   redirecting-film ~45,000 points per file (the scan sizes the lab measures); `iso` and `aniso` scan analytic Gaussian peaks (`synth::PeakBsdf`; the
//!   aniso one is elongated 5 x 10 degrees, which the presets have no example of).
//! * `goniod bench ward score --case iso|aniso XML...`: truth metrics (`goniod::fit::metrics`)
//!   of each XML at the measured incident directions and at unmeasured ones between them.

use anyhow::{bail, Context, Result};
use goniod::bsdf::walter::{WalterModel, WalterParams};
use goniod::bsdf::{Angles, Bsdf, Component, Dir, Hemisphere, Side};
use goniod::fit::metrics;
use goniod::fit::ward::synth::{scan, PeakBsdf, ScanPlan};
use goniod::formats::material;
use goniod::formats::pabopto::{self, WriteHeader};
use goniod::formats::xml;
use std::path::PathBuf;
use std::sync::Arc;

mod battery;

/// Arguments of `goniod bench ward`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

#[derive(clap::Subcommand, Debug)]
pub enum Action {
    /// Write the case's synthetic pab-opto files.
    Generate {
        /// `frosted-glass` (6 incidences), `redirecting-film` (25 incidences), `iso` or `aniso`.
        #[arg(long)]
        case: String,
        #[arg(long)]
        dir: PathBuf,
        /// Along-path step, degrees (smaller: more points).
        #[arg(long)]
        step: Option<f64>,
    },
    /// Every battery case through goniod and RADIANCE, timed and scored (Markdown table).
    Battery(battery::Args),
    /// Truth metrics of XML files against the case's truth.
    Score {
        #[arg(long)]
        case: String,
        /// Shirley-Chiu grid size per hemisphere (as `goniod score --grid`). The default 32
        /// under-samples a narrow beam bent toward the horizon; the bench also reports 256.
        #[arg(long, default_value_t = metrics::DEFAULT_GRID)]
        grid: usize,
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
}

/// A truth restricted to one component (zero elsewhere), so that the scores of a
/// one-component model are not charged for the hemisphere nobody measured.
struct OneComponent {
    inner: Arc<dyn Bsdf>,
    component: Component,
}

impl Bsdf for OneComponent {
    fn eval(&self, incident: Dir, outgoing: Dir) -> f64 {
        let source = if incident.z() > 0.0 {
            Side::Front
        } else {
            Side::Back
        };
        if source != self.component.source
            || Hemisphere::of(incident, outgoing) != self.component.kind
        {
            return 0.0;
        }
        self.inner.eval(incident, outgoing)
    }
    fn components(&self) -> Vec<Component> {
        vec![self.component]
    }
    fn describe(&self) -> String {
        format!("{} ({} only)", self.inner.describe(), self.component)
    }
}

/// The direction of the truth's highest value in the detector hemisphere of `component`: a
/// 1-degree search refined to 0.05 degree (the presets have no closed-form peak direction;
/// a refracted Walter lobe's maximum is not the refracted ray).
fn find_peak(truth: &dyn Bsdf, incident: Dir, component: Component) -> Dir {
    let zs = component.detector().sign();
    let at = |t: f64, p: f64| {
        let a = Angles::new(t, p).dir();
        Dir::from_unit(glam::DVec3::new(a.x(), a.y(), zs * a.z()))
    };
    let (mut bt, mut bp, mut bv) = (0.0, 0.0, f64::NEG_INFINITY);
    for it in 0..85 {
        for ip in 0..360 {
            let (t, p) = (it as f64 + 0.5, ip as f64);
            let v = truth.eval(incident, at(t, p));
            if v > bv {
                (bt, bp, bv) = (t, p, v);
            }
        }
    }
    let (t0, p0) = (bt, bp);
    for it in -20..=20 {
        for ip in -40..=40 {
            let t = (t0 + 0.05 * it as f64).clamp(0.0, 89.9);
            let p = p0 + 0.05 * ip as f64;
            let v = truth.eval(incident, at(t, p));
            if v > bv {
                (bt, bp, bv) = (t, p, v);
            }
        }
    }
    at(bt, bp)
}

/// A benchmark case: its truth, component, measured incidences and sampling.
struct Case {
    truth: Arc<dyn Bsdf>,
    component: Component,
    measured: Vec<Angles>,
    unmeasured: Vec<Angles>,
    plan: ScanPlan,
    patch: (f64, f64),
}

fn case(name: &str, step: Option<f64>) -> Result<Case> {
    let six = [0.0, 15.0, 30.0, 45.0, 60.0, 75.0];
    let front = |kind| Component::new(Side::Front, kind);
    let preset = |name: &str, kind| -> Result<Arc<dyn Bsdf>> {
        Ok(Arc::new(OneComponent {
            inner: Arc::new(material::preset(name)?),
            component: front(kind),
        }))
    };
    let case = |truth: Arc<dyn Bsdf>,
                kind: Hemisphere,
                (measured, unmeasured): (Vec<Angles>, Vec<Angles>),
                step_deg: f64,
                patch: (f64, f64)| Case {
        truth,
        component: front(kind),
        measured,
        unmeasured,
        plan: lab_plan(step.unwrap_or(step_deg)),
        patch,
    };
    Ok(match name {
        // The simulator's frosted glass (Walter, alpha_t 0.3, refracted lobe), front
        // transmission, 6 incidences in one azimuth: isotropic. A 0.08-degree along-path
        // step gives ~80,000 points per file, the size of the lab's isotropic scans.
        "frosted-glass" => case(
            preset("frosted-glass", Hemisphere::Transmission)?,
            Hemisphere::Transmission,
            chain(&six),
            0.08,
            (9.0, 0.25),
        ),
        // The simulator's daylight-redirecting film: a 6-degree transmitted beam bent 35
        // degrees about +X for every azimuth; front transmission, normal + 3 rings x 8.
        "redirecting-film" => case(
            preset("redirecting-film", Hemisphere::Transmission)?,
            Hemisphere::Transmission,
            rings(),
            0.15,
            (10.0, 0.3),
        ),
        // An isotropic transmitted peak with RADIANCE's failure case (REFERENCE §5: sigma 8
        // degrees, 5.1/sr).
        "iso" => case(
            Arc::new(PeakBsdf {
                kd: 0.05,
                peak: 5.1,
                sigma_deg: 8.0,
                elongation: 1.0,
                kind: Hemisphere::Transmission,
                redirect_deg: 0.0,
            }),
            Hemisphere::Transmission,
            chain(&six),
            0.15,
            (9.0, 0.1),
        ),
        // A redirecting, elongated reflection lobe (daylight-redirecting film-like).
        "aniso" => case(
            Arc::new(PeakBsdf {
                kd: 0.1,
                peak: 6.0,
                sigma_deg: 5.0,
                elongation: 2.0,
                kind: Hemisphere::Reflection,
                redirect_deg: 15.0,
            }),
            Hemisphere::Reflection,
            rings(),
            0.6,
            (6.0, 0.25),
        ),
        other => match battery_case(other, step)? {
            Some(c) => c,
            None => bail!(
                "unknown case `{other}`: use frosted-glass, redirecting-film, iso, aniso or one of {}",
                battery::CASES.join(", ")
            ),
        },
    })
}

/// The pgII-like paths of the preset cases: 3% multiplicative noise over a 1e-4 floor,
/// 3 degrees blind around the source.
fn lab_plan(step_deg: f64) -> ScanPlan {
    ScanPlan {
        step_deg,
        noise: 0.03,
        additive_noise: 1e-4,
        blind_deg: 3.0,
        ..ScanPlan::default()
    }
}

/// Normal incidence and 3 rings (20, 40, 60 degrees) of 8 azimuths, with 4 unmeasured
/// incidences between them.
fn rings() -> (Vec<Angles>, Vec<Angles>) {
    let mut measured = vec![Angles::new(0.0, 0.0)];
    for &t in &[20.0, 40.0, 60.0] {
        for k in 0..8 {
            measured.push(Angles::new(t, 45.0 * k as f64));
        }
    }
    let unmeasured = vec![
        Angles::new(10.0, 22.5),
        Angles::new(30.0, 67.5),
        Angles::new(50.0, 202.5),
        Angles::new(30.0, 292.5),
    ];
    (measured, unmeasured)
}

/// A Walter material (the simulator's model) restricted to one component.
fn walter_truth(p: WalterParams, component: Component) -> Arc<dyn Bsdf> {
    Arc::new(OneComponent {
        inner: Arc::new(WalterModel::both_sides(p)),
        component,
    })
}

/// Incidences `thetas` at phi 0 and the unmeasured ones half way between them at phi 90.
fn chain(thetas: &[f64]) -> (Vec<Angles>, Vec<Angles>) {
    let measured = thetas.iter().map(|&t| Angles::new(t, 0.0)).collect();
    let unmeasured = thetas
        .windows(2)
        .map(|w| Angles::new(0.5 * (w[0] + w[1]), 90.0))
        .collect();
    (measured, unmeasured)
}

/// A Walter material on glass-like optics (eta 1.5 from air, f0t 0.04).
fn glass_like(kd: f64, ksr: f64, f0r: f64, alpha_r: f64, kst: f64, alpha_t: f64) -> WalterParams {
    WalterParams {
        kd,
        ksr,
        f0r,
        alpha_r,
        kst,
        eta_i: 1.0,
        eta_o: 1.5,
        f0t: 0.04,
        alpha_t,
    }
}

/// The materials of the battery that the presets above do not cover, each one component of
/// a Walter material (the simulator's model) or a Lambertian, scanned along pgII-like
/// paths 3 degrees apart.
fn battery_case(name: &str, step: Option<f64>) -> Result<Option<Case>> {
    let refl = Component::new(Side::Front, Hemisphere::Reflection);
    let trans = Component::new(Side::Front, Hemisphere::Transmission);
    let six = [0.0, 15.0, 30.0, 45.0, 60.0, 75.0];
    let noisy = |step_deg: f64| ScanPlan {
        noise: 0.01,
        ..lab_plan(step.unwrap_or(step_deg))
    };
    let walter = glass_like;
    let translucent = walter(0.35, 0.06, 0.04, 0.4, 0.45, 0.45);
    let glossy_dielectric = walter(0.02, 1.0, 0.04, 0.08, 0.9, 0.12);
    let (truth, component, (measured, unmeasured), plan, patch) = match name {
        // A pure Lambertian, noise-free: every stage of the route should be near exact.
        "lambertian" => (
            walter_truth(walter(0.75, 0.0, 0.04, 0.3, 0.0, 0.3), refl),
            refl,
            chain(&six),
            ScanPlan {
                step_deg: step.unwrap_or(0.15),
                ..ScanPlan::default()
            },
            (6.0, 0.5),
        ),
        // Matte paper: a Lambertian body with a weak broad sheen (the preset).
        "matte" => (
            Arc::new(OneComponent {
                inner: Arc::new(material::preset("diffuse-paper")?),
                component: refl,
            }) as Arc<dyn Bsdf>,
            refl,
            chain(&six),
            noisy(0.15),
            (8.0, 0.25),
        ),
        "translucent-r" => (
            walter_truth(translucent, refl),
            refl,
            chain(&[0.0, 25.0, 50.0, 70.0]),
            noisy(0.1),
            (8.0, 0.25),
        ),
        "translucent-t" => (
            walter_truth(translucent, trans),
            trans,
            chain(&[0.0, 25.0, 50.0, 70.0]),
            noisy(0.1),
            (8.0, 0.25),
        ),
        "glossy-dielectric-r" => (
            walter_truth(glossy_dielectric, refl),
            refl,
            chain(&six),
            noisy(0.15),
            (8.0, 0.1),
        ),
        "glossy-dielectric-t" => (
            walter_truth(glossy_dielectric, trans),
            trans,
            chain(&six),
            noisy(0.15),
            (8.0, 0.1),
        ),
        "glossy-metal" => (
            walter_truth(walter(0.02, 1.0, 0.9, 0.1, 0.0, 0.3), refl),
            refl,
            chain(&six),
            noisy(0.15),
            (8.0, 0.1),
        ),
        // Measured out to 80 degrees incidence: the horizon stresses lobes cut by it.
        "grazing" => (
            walter_truth(walter(0.5, 0.3, 0.04, 0.2, 0.0, 0.3), refl),
            refl,
            chain(&[0.0, 20.0, 40.0, 60.0, 70.0, 80.0]),
            noisy(0.15),
            (8.0, 0.2),
        ),
        _ => return Ok(None),
    };
    Ok(Some(Case {
        truth,
        component,
        measured,
        unmeasured,
        plan,
        patch,
    }))
}

/// Writes the case's pab-opto files into `dir`; returns their paths and the sample count.
fn generate(c: &Case, name: &str, dir: &std::path::Path) -> Result<(Vec<PathBuf>, usize)> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut total = 0;
    let mut files = Vec::new();
    for (k, a) in c.measured.iter().enumerate() {
        let inc = a.dir();
        let mut plan = c.plan.clone();
        plan.seed = 1000 + k as u64;
        let peak = find_peak(c.truth.as_ref(), inc, c.component);
        plan.patch = Some((peak, c.patch.0, c.patch.1));
        let mut set = scan(c.truth.as_ref(), inc, c.component, &plan);
        // pabopto2bsdf aborts on an outgoing theta of exactly 90; synth never makes one.
        set.label = Some(format!("bench-{name}"));
        let path = dir.join(format!("{name}_{k:02}.txt"));
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(&path)
                .with_context(|| format!("cannot write {}", path.display()))?,
        );
        pabopto::write(&set, &WriteHeader::default(), &mut f)?;
        total += set.samples.len();
        files.push(path);
    }
    Ok((files, total))
}

pub fn run(args: Args) -> Result<()> {
    match args.action {
        Action::Generate {
            case: name,
            dir,
            step,
        } => {
            let c = case(&name, step)?;
            let (files, total) = generate(&c, &name, &dir)?;
            println!(
                "wrote {} files, {} points ({} per file) to {}",
                files.len(),
                total,
                total / files.len().max(1),
                dir.display()
            );
            Ok(())
        }
        Action::Battery(a) => battery::run(a),
        Action::Score {
            case: name,
            grid,
            files,
        } => {
            let c = case(&name, None)?;
            let measured: Vec<Dir> = c.measured.iter().map(|a| a.dir()).collect();
            let unmeasured: Vec<Dir> = c.unmeasured.iter().map(|a| a.dir()).collect();
            let mut out = serde_json::Map::new();
            let n = files.len() as u64;
            let mut bar = super::progress::Progress::count("bench ward score", n, "files");
            for (k, f) in files.iter().enumerate() {
                bar.set_count(k as u64, n, &f.display().to_string());
                let text = std::fs::read_to_string(f)
                    .with_context(|| format!("cannot read {}", f.display()))?;
                let model = xml::read(&text, &f.display().to_string())?;
                let m = metrics::score_report(c.truth.as_ref(), &model, &measured, grid)?;
                let u = metrics::score_report(c.truth.as_ref(), &model, &unmeasured, grid)?;
                // Peak height at a measured incidence: the model's value at the truth's peak.
                let inc = c.measured[2].dir();
                let pd = find_peak(c.truth.as_ref(), inc, c.component);
                let peak_model = model.eval(inc, pd);
                let peak_truth = c.truth.eval(inc, pd);
                out.insert(
                    f.display().to_string(),
                    serde_json::json!({
                        "measured": m.scores,
                        "unmeasured": u.scores,
                        // Where each model fails: every incident direction's own numbers.
                        "per_incident": {"measured": m.per_incident, "unmeasured": u.per_incident},
                        "bytes": text.len(),
                        "grid": grid,
                        "peak": {"model": peak_model, "truth": peak_truth},
                    }),
                );
            }
            bar.set_count(n, n, "");
            bar.finish();
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cases_exist() {
        assert_eq!(case("iso", None).unwrap().measured.len(), 6);
        assert_eq!(case("aniso", None).unwrap().measured.len(), 25);
        assert_eq!(case("frosted-glass", None).unwrap().measured.len(), 6);
        assert_eq!(case("redirecting-film", None).unwrap().measured.len(), 25);
        assert!(case("x", None).is_err());
        let c = case("redirecting-film", None).unwrap();
        assert_eq!(c.truth.components(), vec![c.component]);
    }

    #[test]
    fn peak_search_finds_the_redirected_beam() {
        let c = case("redirecting-film", None).unwrap();
        let i = Angles::new(20.0, 90.0).dir();
        let lobe = goniod::bsdf::redirecting::RedirectingLobe {
            peak_weight: 0.6,
            width_deg: 6.0,
            tilt_deg: 35.0,
        };
        let p = find_peak(c.truth.as_ref(), i, c.component);
        assert!(p.angle_to(lobe.centre(i)).to_degrees() < 0.2);
        // Reflection is outside the case's component: zero.
        assert_eq!(c.truth.eval(i, i.mirrored()), 0.0);
    }
}
