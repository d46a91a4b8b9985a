//! The warnings of a Walter fit: fixed codes (PARAMS.json) and the checks that raise them.

use super::report::{PerIncident, SideDetail};
use super::*;
use serde::{Deserialize, Serialize};

/// Fixed warning codes of PARAMS.json.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum WarningCode {
    /// The eta ratio is within 2% of 1: the transmitted lobe is nearly a delta and alpha_t
    /// trades off against eta − 1.
    EtaNearOne,
    /// Only grazing incident directions (theta ≥ 70) were measured.
    GrazingOnly,
    /// Fewer than 3 incident directions on a side.
    FewIncident,
    /// A per-incident relative RMS error above 0.2: the model cannot represent the material.
    ModelMismatch,
    /// Samples far from the fit were excluded and the side refitted.
    Outliers,
    /// A hemisphere has no samples or no signal.
    EmptyHemisphere,
    /// No sample falls inside the fitted lobe's core: the peak lies between detector paths.
    PeakUnresolved,
    /// The final gradient test failed or the best two restarts disagree.
    NotConverged,
    /// A roughness at its bound.
    AlphaAtBound,
    /// The eta ratio at its upper bound (3).
    EtaAtBound,
    /// Samples with non-finite values or weights were skipped.
    NonFinite,
}

/// One warning: a fixed code and a sentence naming the problem.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitWarning {
    pub code: WarningCode,
    pub message: String,
}

impl Prepared {
    /// The warnings of a finished fit, each a fixed code and a sentence naming the problem,
    /// side by side in a fixed order: what was measured, how each component's search ended,
    /// parameters at their bounds, unresolved peaks, outliers; then the model mismatch.
    pub(super) fn warnings(
        &self,
        details: &[SideDetail],
        params: &[Option<WalterParams>; 2],
        per_incident: &[PerIncident],
    ) -> Vec<FitWarning> {
        let mut w = Warnings::default();
        if self.nonfinite > 0 {
            w.push(
                WarningCode::NonFinite,
                format!(
                    "{} samples with non-finite values or weights were skipped",
                    self.nonfinite
                ),
            );
        }
        for d in details {
            let s = side_index(d.side);
            let Some(p) = params[s] else { continue };
            let sd = &self.sides[s];
            self.coverage(&mut w, d, sd);
            convergence(&mut w, d, sd);
            bounds(&mut w, d, &p);
            peaks(&mut w, d, sd, &p);
            if d.outliers > 0 {
                w.push(
                    WarningCode::Outliers,
                    format!(
                        "{} of {} samples on the {} side deviate from the fit far beyond the \
                         noise (6 robust standard deviations) and were excluded before refitting",
                        d.outliers,
                        sd.len(),
                        d.side.as_str()
                    ),
                );
            }
        }
        mismatch(&mut w, per_incident);
        w.0
    }

    /// Too few incident directions, or only grazing ones, on a side.
    fn coverage(&self, w: &mut Warnings, d: &SideDetail, sd: &SideData) {
        let name = d.side.as_str();
        let mut incident: Vec<usize> = sd
            .refl_ranges
            .iter()
            .chain(&sd.trans_ranges)
            .map(|r| r.0)
            .collect();
        incident.sort();
        incident.dedup();
        if incident.len() < 3 {
            w.push(
                WarningCode::FewIncident,
                format!(
                    "only {} incident direction{} measured on the {name} side: the Fresnel split \
                     (f0r) and the angular behaviour of the lobes are extrapolated",
                    incident.len(),
                    if incident.len() == 1 { "" } else { "s" }
                ),
            );
        }
        let min_theta = incident
            .iter()
            .map(|&g| {
                let t = self.groups[g].incident.angles().theta;
                t.min(180.0 - t)
            })
            .fold(f64::INFINITY, f64::min);
        if min_theta >= 70.0 {
            w.push(
                WarningCode::GrazingOnly,
                format!(
                    "only grazing incidence measured on the {name} side (smallest theta_i \
                     {min_theta:.1} degrees): the fit is dominated by shadowing and Fresnel terms \
                     and extrapolates poorly toward normal incidence"
                ),
            );
        }
    }
}

/// The warnings collected so far, in the order they were raised.
#[derive(Default)]
struct Warnings(Vec<FitWarning>);

impl Warnings {
    fn push(&mut self, code: WarningCode, message: String) {
        self.0.push(FitWarning { code, message });
    }
}

/// Per component of a side: empty, or its search did not converge.
fn convergence(w: &mut Warnings, d: &SideDetail, sd: &SideData) {
    let name = d.side.as_str();
    for (c, kind, n) in [
        (&d.reflection, "reflection", sd.refl.len()),
        (&d.transmission, "transmission", sd.trans.len()),
    ] {
        if c.empty {
            w.push(
                WarningCode::EmptyHemisphere,
                if n == 0 {
                    format!("{name} {kind}: no samples measured; its weights are set to 0")
                } else {
                    format!(
                        "{name} {kind}: {n} samples but no signal the model can fit; its \
                         weights are set to 0 and its shape parameters are not determined"
                    )
                },
            );
        } else if !c.converged() {
            let why = if !c.restarts_agree {
                format!(
                    "the best two restarts disagree (objectives {:.6e} and {:.6e})",
                    c.restarts[0],
                    c.restarts.get(1).copied().unwrap_or(f64::NAN)
                )
            } else {
                format!(
                    "the final Newton step {:?} (log parameters) exceeds 1e-3",
                    c.newton_step
                )
            };
            w.push(
                WarningCode::NotConverged,
                format!("{name} {kind} did not converge: {why}"),
            );
        }
    }
}

/// Parameters that the data leave undetermined: eta near 1, roughness or eta at a bound.
fn bounds(w: &mut Warnings, d: &SideDetail, p: &WalterParams) {
    let name = d.side.as_str();
    if !d.transmission.empty && p.eta_o / p.eta_i < 1.02 {
        w.push(
            WarningCode::EtaNearOne,
            format!(
                "{name} transmission: eta ratio {:.4} is within 2% of 1; the lobe is nearly \
                 undeviated and alpha_t ({:.4}) trades off against eta - 1, only their \
                 combination is determined",
                p.eta_o / p.eta_i,
                p.alpha_t
            ),
        );
    }
    for (c, a, kind) in [
        (&d.reflection, p.alpha_r, "alpha_r"),
        (&d.transmission, p.alpha_t, "alpha_t"),
    ] {
        if !c.empty && (a <= ALPHA_MIN * 1.0001 || a >= ALPHA_MAX * 0.9999) {
            w.push(
                WarningCode::AlphaAtBound,
                format!("{name} {kind} = {a:.4} is at its bound [{ALPHA_MIN}, {ALPHA_MAX}]"),
            );
        }
    }
    if !d.transmission.empty && p.eta_o / p.eta_i >= 1.0 + ETA_M1_MAX * 0.9999 {
        w.push(
            WarningCode::EtaAtBound,
            format!(
                "{name} transmission: eta ratio {:.4} is at its upper bound {}; the \
                 transmitted light does not look refracted",
                p.eta_o / p.eta_i,
                1.0 + ETA_M1_MAX
            ),
        );
    }
}

/// Peak resolution: is any sample's half vector inside the fitted lobe's core?
fn peaks(w: &mut Warnings, d: &SideDetail, sd: &SideData, p: &WalterParams) {
    let name = d.side.as_str();
    if !d.reflection.empty && p.ksr > 0.0 {
        let min_h = sd
            .refl
            .par_iter()
            .filter(|q| q.wsa > 0.0)
            .map(|q| q.hz2.sqrt().min(1.0).acos())
            .reduce(|| f64::INFINITY, f64::min);
        if min_h > p.alpha_r {
            w.push(
                WarningCode::PeakUnresolved,
                format!(
                    "{name} reflection: the peak falls between measured paths (nearest \
                     half vector {:.2} degrees from the normal, fitted lobe {:.2} degrees \
                     wide); alpha_r {:.4} is not determined by the data",
                    min_h.to_degrees(),
                    p.alpha_r.atan().to_degrees(),
                    p.alpha_r
                ),
            );
        }
    }
    if !d.transmission.empty && p.kst > 0.0 {
        let eta = p.eta_o / p.eta_i;
        let min_h = sd
            .trans
            .par_iter()
            .filter(|q| q.wsa > 0.0)
            .map(|q| q.half_cos(eta).min(1.0).acos())
            .reduce(|| f64::INFINITY, f64::min);
        if min_h > p.alpha_t {
            w.push(
                WarningCode::PeakUnresolved,
                format!(
                    "{name} transmission: the peak falls between measured paths (nearest \
                     half vector {:.2} degrees from the normal, fitted lobe {:.2} degrees \
                     wide); alpha_t {:.4} is not determined by the data",
                    min_h.to_degrees(),
                    p.alpha_t.atan().to_degrees(),
                    p.alpha_t
                ),
            );
        }
    }
}

/// The worst incident direction the model cannot represent, if any.
fn mismatch(w: &mut Warnings, per_incident: &[PerIncident]) {
    let above = || per_incident.iter().filter(|p| p.rel_rms > MISMATCH_RMS);
    if let Some(worst) = above().max_by(|a, b| a.rel_rms.total_cmp(&b.rel_rms)) {
        w.push(
            WarningCode::ModelMismatch,
            format!(
                "model cannot represent this material: rel_rms {:.2} at theta_i {:.0} phi_i {:.0} \
                 ({} of {} incident directions above 0.2)",
                worst.rel_rms,
                worst.theta,
                worst.phi,
                above().count(),
                per_incident.len()
            ),
        );
    }
}
