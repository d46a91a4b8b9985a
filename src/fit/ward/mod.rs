//! Ward et al. data-driven route: sparse, irregular pgII scans to a BSDF at any
//! incident direction (core layer, pure: no I/O, no async).
//!
//! The stages, one module each:
//!
//! * [`lobes`]: per incident direction, Gaussian lobes fitted to the samples (peaks fitted
//!   directly, the rest averaged on an equal-solid-angle grid), with a per-incident fit error.
//! * [`mesh`]: the incident directions as a chain in theta (isotropic), a spherical Delaunay
//!   triangulation (anisotropic), or a chain along a line (all on one great circle through the
//!   normal); symmetry from the phi coverage.
//! * [`transport`]: an exact transportation-problem solver for the plan along each mesh edge.
//! * [`interp`]: displacement interpolation at any incident direction; [`WardModel`]
//!   implements [`crate::bsdf::Bsdf`], so every output (tensor tree, Klems) is "sample the
//!   model".
//! * [`output`]: tensor trees (rank 3/4, chosen or automatic resolution) and Klems Full
//!   with stratified patch sampling, through the foundation's builders and XML writer.
//! * [`synth`]: pgII-like synthetic scans from an analytic BSDF, for tests and benchmarks.

pub mod field;
pub mod interp;
pub mod klems_out;
pub mod lobe;
pub mod lobes;
pub mod mesh;
pub mod output;
pub mod synth;
pub mod transport;

pub use interp::{ComponentModel, WardModel};
pub use lobes::{FitQuality, Lobe, LobeOptions, LobeSet};
pub use mesh::{Mesh, Symmetry};

use crate::bsdf::geom::{Angles, Component, Side};
use crate::bsdf::measured::IncidentSet;
use crate::fit::clock::{timed, Clock, NoClock};
use rayon::prelude::*;
use serde::Serialize;
use std::borrow::Cow;
use thiserror::Error;

/// Why the route could not build a model.
#[derive(Debug, Error)]
pub enum WardError {
    #[error("no measured incident sets given")]
    NoData,
    #[error("incident set at {incident} has no samples")]
    EmptySet { incident: Angles },
    #[error("incident set at {incident}, sample {index}: {why}")]
    BadSample {
        incident: Angles,
        index: usize,
        why: String,
    },
    #[error("component {component}: {why}")]
    Mesh { component: Component, why: String },
    #[error("component {component}, edge {a}-{b}: {source}")]
    Transport {
        component: Component,
        a: usize,
        b: usize,
        source: transport::TransportError,
    },
}

/// Options of the whole route.
#[derive(Clone, Debug, Default, Serialize)]
pub struct WardOptions {
    pub lobes: LobeOptions,
    /// Forced symmetry (`pabopto2bsdf -s`); `None` detects it from the phi coverage.
    pub symmetry: Option<Symmetry>,
    /// Weight of the image-neighbourhood term in the transport costs (REFERENCE §5; RADIANCE
    /// uses 0.1); 0 leaves costs at `angle^2 + (r_i - r_j)^2`.
    pub neighbourhood_cost: f64,
    /// Which incidences get a leave-one-out interpolation error.
    pub leave_one_out: LeaveOneOut,
}

/// Which measured incidences are predicted from the others to report the interpolation
/// error (see [`IncidentReport::interpolation`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum LeaveOneOut {
    /// None: the fit alone.
    #[default]
    Off,
    /// Interior incidences of isotropic chains: one transport each.
    Chains,
    /// Every interior incidence, anisotropic meshes too: one mesh and its transports each.
    All,
}

/// A stage's error against the measured samples of one incident direction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StageError {
    pub rel_rms: f64,
    pub log_rms: f64,
}

/// Fit quality of one incident direction.
#[derive(Clone, Debug, Serialize)]
pub struct IncidentReport {
    pub component: String,
    pub theta: f64,
    pub phi: f64,
    pub samples: usize,
    pub lobes: usize,
    pub peaks: usize,
    pub rel_rms: f64,
    pub log_rms: f64,
    pub measured_integral: f64,
    pub model_volume: f64,
    /// The background lobes against the cell means they stand for (relative to the set's
    /// RMS cell mean): zero when peaks and the constant part explain the data.
    pub background_rel_rms: f64,
    /// Constant (Lambertian) BSDF part, 1/sr.
    pub diffuse: f64,
    /// This incidence predicted from the others (the vertex left out of the mesh), against
    /// its own samples: the interpolation error at an unmeasured incidence. `None` at the
    /// ends of the measured range (that would be extrapolation) and where
    /// [`WardOptions::leave_one_out`] does not ask for it.
    pub interpolation: Option<StageError>,
}

/// What the route did and how long each stage took.
#[derive(Clone, Debug, Default, Serialize)]
pub struct FitReport {
    pub seconds_lobes: f64,
    pub seconds_mesh: f64,
    pub seconds_transport: f64,
    pub lobes: usize,
    pub edges: usize,
    pub per_incident: Vec<IncidentReport>,
    /// Per component: the symmetry used and the mesh kind.
    pub meshes: Vec<(String, String, String)>,
}

/// Runs lobes, mesh and transport on measured sets (any mix of components and sides).
/// Untimed: the report's stage seconds are 0 ([`fit_timed`] measures them).
pub fn fit(sets: &[IncidentSet], opts: &WardOptions) -> Result<(WardModel, FitReport), WardError> {
    fit_timed(sets, opts, &NoClock)
}

/// [`fit`], with the report's stage seconds measured by `clock`.
pub fn fit_timed(
    sets: &[IncidentSet],
    opts: &WardOptions,
    clock: &dyn Clock,
) -> Result<(WardModel, FitReport), WardError> {
    fit_reporting(sets, opts, clock, &|_, _, _, _| {})
}

/// How far [`fit_reporting`] is: in component `component.0` of `component.1`, `lobes` after
/// each of the component's measured sets (`done` of `total` sets), then `transport` once
/// before its leave-one-out, mesh and transport plans (`done` = `total` = 1).
pub type StageFn<'a> = dyn Fn(&str, (usize, usize), usize, usize) + Sync + 'a;

/// As [`fit_timed`], telling `stage` how far it is. Reports come one at a time, in order.
pub fn fit_reporting(
    sets: &[IncidentSet],
    opts: &WardOptions,
    clock: &dyn Clock,
    stage: &StageFn<'_>,
) -> Result<(WardModel, FitReport), WardError> {
    if sets.is_empty() {
        return Err(WardError::NoData);
    }
    let mut report = FitReport::default();
    let mut comps: Vec<Component> = sets.iter().map(|s| s.component).collect();
    comps.sort();
    comps.dedup();
    let mut models = Vec::new();
    let n_comps = comps.len();
    for (k_comp, component) in comps.into_iter().enumerate() {
        // Front-source sets are used as given (no copy of their samples).
        let group: Vec<Cow<'_, IncidentSet>> = sets
            .par_iter()
            .filter(|s| s.component == component)
            .map(canonical)
            .collect();
        let group = merge_duplicates(group);
        let at = (k_comp, n_comps);
        stage("lobes", at, 0, group.len());
        // The count and the report under one lock, so reports arrive in order.
        let lobes_done = std::sync::Mutex::new(0usize);
        let (fitted, lobe_s) = timed(clock, || {
            group
                .par_iter()
                .map(|s| {
                    let r = lobes::fit_lobes(s, &opts.lobes);
                    if let Ok(mut done) = lobes_done.lock() {
                        *done += 1;
                        stage("lobes", at, *done, group.len());
                    }
                    r
                })
                .collect::<Result<Vec<LobeSet>, WardError>>()
        });
        let fitted = fitted?;
        stage("transport", at, 1, 1);
        report.seconds_lobes += lobe_s;
        let loo = leave_one_out(component, &fitted, &group, opts);
        for ((ls, s), interpolation) in fitted.iter().zip(&group).zip(loo) {
            let a = uncanonical_dir(ls.incident, component.source).angles();
            report.per_incident.push(IncidentReport {
                component: component.name(),
                theta: a.theta,
                phi: a.phi,
                samples: s.samples.len(),
                lobes: ls.lobes.len(),
                peaks: ls.peaks,
                rel_rms: ls.error.rel_rms,
                log_rms: ls.error.log_rms,
                measured_integral: ls.error.measured_integral,
                model_volume: ls.error.model_volume,
                background_rel_rms: ls.error.background_rel_rms,
                diffuse: ls.diffuse,
                interpolation,
            });
            report.lobes += ls.lobes.len();
        }
        let cm = interp::ComponentModel::build(
            component,
            fitted,
            opts.symmetry,
            opts.neighbourhood_cost,
            &mut report,
            clock,
        )?;
        report.meshes.push((
            component.name(),
            format!("{:?}", cm.symmetry),
            cm.mesh.kind().to_string(),
        ));
        report.edges += cm.edge_count();
        models.push(cm);
    }
    Ok((WardModel::new(models), report))
}

/// Each interior incidence predicted by the mesh of the others and scored against its own
/// samples, as [`WardOptions::leave_one_out`] asks.
fn leave_one_out(
    component: Component,
    fitted: &[LobeSet],
    group: &[Cow<'_, IncidentSet>],
    opts: &WardOptions,
) -> Vec<Option<StageError>> {
    let n = fitted.len();
    let dirs: Vec<crate::bsdf::Dir> = fitted.iter().map(|v| v.incident).collect();
    let isotropic =
        opts.symmetry.unwrap_or_else(|| Symmetry::detect(&dirs).0) == Symmetry::Isotropic;
    let wanted = match opts.leave_one_out {
        LeaveOneOut::Off => false,
        LeaveOneOut::Chains => isotropic,
        LeaveOneOut::All => true,
    };
    if n < 3 || !wanted {
        return vec![None; n];
    }
    let theta: Vec<f64> = dirs.iter().map(|d| d.z().clamp(-1.0, 1.0).acos()).collect();
    let lo = theta.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = theta.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (0..n)
        .into_par_iter()
        .map(|k| {
            if theta[k] <= lo + 1e-9 || theta[k] >= hi - 1e-9 {
                return None;
            }
            // On a chain only the edge that spans the gap changes: its two ends are all the
            // interpolation at theta_k needs, so one transport stands in for a whole mesh.
            let rest: Vec<LobeSet> = if isotropic {
                let below = (0..n)
                    .filter(|&j| theta[j] < theta[k] - 1e-9)
                    .max_by(|&a, &b| theta[a].total_cmp(&theta[b]))?;
                let above = (0..n)
                    .filter(|&j| theta[j] > theta[k] + 1e-9)
                    .min_by(|&a, &b| theta[a].total_cmp(&theta[b]))?;
                // The lowest incidence too, where it is not `below`: without it a chain that
                // does not reach the normal synthesises one (a transport between a set and
                // its mirror image, the slowest kind).
                let lowest = (0..n).min_by(|&a, &b| theta[a].total_cmp(&theta[b]))?;
                let mut v = Vec::with_capacity(3);
                if lowest != below && lowest != k {
                    v.push(fitted[lowest].clone());
                }
                v.push(fitted[below].clone());
                v.push(fitted[above].clone());
                v
            } else {
                fitted
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != k)
                    .map(|(_, v)| v.clone())
                    .collect()
            };
            let symmetry = if isotropic {
                Some(Symmetry::Isotropic)
            } else {
                opts.symmetry
            };
            let mut scratch = FitReport::default();
            let cm = interp::ComponentModel::build(
                component,
                rest,
                symmetry,
                opts.neighbourhood_cost,
                &mut scratch,
                &NoClock,
            )
            .ok()?;
            let inc = group[k].incident;
            let (lobes, diffuse) = cm.lobes_at(inc);
            let field = field::LobeField::with_diffuse(lobes, diffuse);
            let (rel_rms, log_rms) =
                lobes::Prepared::new(&group[k], opts.lobes.background_res).error(&field);
            Some(StageError { rel_rms, log_rms })
        })
        .collect()
}

/// Moves a set whose source is on the back into the front frame (z negated on every vector),
/// so meshes and lobes are always built for a front source.
fn canonical(s: &IncidentSet) -> Cow<'_, IncidentSet> {
    if s.component.source == Side::Front {
        return Cow::Borrowed(s);
    }
    Cow::Owned(IncidentSet {
        incident: s.incident.flipped_z(),
        component: s.component,
        samples: s
            .samples
            .iter()
            .map(|x| crate::bsdf::measured::Sample {
                outgoing: x.outgoing.flipped_z(),
                value: x.value,
            })
            .collect(),
        label: s.label.clone(),
    })
}

/// The inverse of [`canonical`] for one direction.
pub(crate) fn uncanonical_dir(d: crate::bsdf::Dir, source: Side) -> crate::bsdf::Dir {
    match source {
        Side::Front => d,
        Side::Back => d.flipped_z(),
    }
}

/// Sorts sets into a canonical order (theta, then phi) and merges sets measured at the same
/// incident direction (duplicate files) into one, so the result never depends on file order.
fn merge_duplicates(mut group: Vec<Cow<'_, IncidentSet>>) -> Vec<Cow<'_, IncidentSet>> {
    let key = |s: &Cow<'_, IncidentSet>| {
        let a = s.incident.angles();
        let phi = if a.theta < 1e-6 { 0.0 } else { a.phi };
        ((a.theta * 1e6).round() as i64, (phi * 1e6).round() as i64)
    };
    group.sort_by_key(key);
    let mut out: Vec<Cow<'_, IncidentSet>> = Vec::new();
    for s in group {
        if let Some(last) = out.last_mut() {
            if last.incident.angle_to(s.incident) < 1e-6 {
                last.to_mut().samples.extend_from_slice(&s.samples);
                continue;
            }
        }
        out.push(s);
    }
    // Exactly repeated samples (the same file given twice) carry no new information; kept,
    // they would halve the background cells' standard errors and change the merges.
    // (A set per task, with a plain multiplicative hash: the default SipHash over a set's
    // samples, one set after another, was a sixth of a small fit's time.)
    out.par_iter_mut().for_each(|s| {
        if let Some(repeat) = repeats(&s.samples) {
            drop_marked(&mut s.to_mut().samples, &repeat);
        }
    });
    out
}

/// Which samples repeat an earlier one exactly (the same direction and value, bit for bit),
/// `None` when none does. A radix sort of (32-bit hash, index) pairs brings repeats together:
/// a hash set of a whole set's samples missed the cache on every insert. Samples sharing a
/// hash are told apart by their bits (a run of many, as in a set of identical samples, is
/// sorted, not scanned pairwise).
fn repeats(samples: &[crate::bsdf::measured::Sample]) -> Option<Vec<bool>> {
    let key = |k: u32| {
        let x = &samples[k as usize];
        let v = x.outgoing.vec();
        [
            v.x.to_bits(),
            v.y.to_bits(),
            v.z.to_bits(),
            x.value.to_bits(),
        ]
    };
    let mut order: Vec<(u32, u32)> = (0..samples.len() as u32)
        .map(|k| {
            let mut h = SampleHasher::default();
            for w in key(k) {
                std::hash::Hasher::write_u64(&mut h, w);
            }
            ((std::hash::Hasher::finish(&h) >> 32) as u32, k)
        })
        .collect();
    crate::sort::radix_sort(&mut order);
    let mut repeat = vec![false; samples.len()];
    let mut any = false;
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && order[end].0 == order[start].0 {
            end += 1;
        }
        let run = &mut order[start..end];
        if run.len() > 1 {
            // Equal samples adjacent, the first (lowest index) of each first.
            run.sort_unstable_by(|a, b| key(a.1).cmp(&key(b.1)).then(a.1.cmp(&b.1)));
            for pair in run.windows(2) {
                if key(pair[0].1) == key(pair[1].1) {
                    repeat[pair[1].1 as usize] = true;
                    any = true;
                }
            }
        }
        start = end;
    }
    any.then_some(repeat)
}

/// Drops the samples marked in `marked` (one flag per sample), keeping the order.
fn drop_marked(samples: &mut Vec<crate::bsdf::measured::Sample>, marked: &[bool]) {
    let mut k = 0;
    samples.retain(|_| {
        k += 1;
        !marked[k - 1]
    });
}

/// A fast hasher for the bit patterns of samples (no adversary: the keys are the caller's
/// own numbers): each word folded in by a multiply, the result avalanched.
#[derive(Default)]
struct SampleHasher(u64);

impl std::hash::Hasher for SampleHasher {
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut w = [0u8; 8];
            w[..chunk.len()].copy_from_slice(chunk);
            self.write_u64(u64::from_le_bytes(w));
        }
    }
    #[inline]
    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(23) ^ x).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    }
    #[inline]
    fn write_usize(&mut self, x: usize) {
        self.write_u64(x as u64);
    }
    #[inline]
    fn finish(&self) -> u64 {
        let mut h = self.0;
        h ^= h >> 33;
        h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
        h ^= h >> 33;
        h
    }
}

#[cfg(test)]
mod tests {
    use super::{drop_marked, repeats};
    use crate::bsdf::geom::Angles;
    use crate::bsdf::measured::Sample;

    /// The definition: keep a sample unless an earlier one has the same bits.
    fn reference(samples: &[Sample]) -> Vec<Sample> {
        let mut seen = std::collections::HashSet::new();
        samples
            .iter()
            .filter(|x| {
                let v = x.outgoing.vec();
                seen.insert([
                    v.x.to_bits(),
                    v.y.to_bits(),
                    v.z.to_bits(),
                    x.value.to_bits(),
                ])
            })
            .copied()
            .collect()
    }

    fn bits(s: &[Sample]) -> Vec<[u64; 4]> {
        s.iter()
            .map(|x| {
                let v = x.outgoing.vec();
                [
                    v.x.to_bits(),
                    v.y.to_bits(),
                    v.z.to_bits(),
                    x.value.to_bits(),
                ]
            })
            .collect()
    }

    #[test]
    fn repeats_are_dropped_first_kept_in_order() {
        let at = |t: f64, p: f64, v: f64| Sample {
            outgoing: Angles::new(t, p).dir(),
            value: v,
        };
        let ring: Vec<Sample> = (0..500)
            .map(|k| at(10.0 + (k % 7) as f64, k as f64 * 0.7, 0.1 * (k % 5) as f64))
            .collect();
        let cases: Vec<Vec<Sample>> = vec![
            vec![],
            vec![at(5.0, 0.0, 1.0)],
            // The same file twice, and a third time shuffled.
            ring.iter()
                .chain(&ring)
                .chain(ring.iter().rev())
                .copied()
                .collect(),
            // Same direction, other values (kept), and 0.0 against -0.0 (other bits, kept).
            vec![
                at(5.0, 0.0, 1.0),
                at(5.0, 0.0, 2.0),
                at(5.0, 0.0, 0.0),
                at(5.0, 0.0, -0.0),
                at(5.0, 0.0, 1.0),
            ],
            // Every sample the same.
            vec![at(30.0, 40.0, 0.5); 2000],
        ];
        for (k, case) in cases.into_iter().enumerate() {
            let want = reference(&case);
            let mut got = case.clone();
            if let Some(r) = repeats(&got) {
                drop_marked(&mut got, &r);
            }
            assert_eq!(bits(&got), bits(&want), "case {k}");
        }
    }
}
