//! Plan validation: every problem at once, each tied to the field that causes it.
//!
//! Validation runs before anything moves (in `plan check`, on API submission and again when a
//! run starts), so a plan that would leave the soft limits or divide by a zero spacing never
//! reaches the instrument. Field paths follow the plan's own shape (`incident[1].theta`,
//! `peak.step_deg`) so an operator can find the line to fix.

use super::kinematics::InstrumentModel;
use super::path;
use super::plan::{RangeSetting, ScanPlan};
use crate::device::Axis;
use serde::{Deserialize, Serialize};

/// One problem with a plan.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Violation {
    /// Path of the offending field, e.g. `incident[1].theta`.
    pub field: String,
    pub message: String,
}

impl Violation {
    fn new(field: impl Into<String>, message: impl Into<String>) -> Violation {
        Violation {
            field: field.into(),
            message: message.into(),
        }
    }
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

/// Largest segment count a plan may have; beyond this it is almost certainly a typo
/// (e.g. a step of 0.0001 degrees) and would fill the disk.
const MAX_POINTS: u64 = 2_000_000_000;

/// Checks `plan` against itself and the instrument's soft limits.
pub fn validate(plan: &ScanPlan, instrument: &InstrumentModel) -> Vec<Violation> {
    let mut v = Vec::new();
    check_incident(&mut v, plan, instrument);
    check_hemispheres(&mut v, plan);
    check_sampling(&mut v, plan);
    check_detector(&mut v, plan, instrument);
    // Only lay out paths once the numbers they depend on are sane.
    if v.is_empty() {
        check_paths(&mut v, plan, instrument);
    }
    v
}

/// The incident directions: present, finite, not grazing, within the sample axes, no repeats.
fn check_incident(v: &mut Vec<Violation>, plan: &ScanPlan, instrument: &InstrumentModel) {
    let dirs = plan.incident.directions();
    if dirs.is_empty() {
        v.push(Violation::new("incident", "no incident directions"));
    }
    if let super::plan::IncidentSpec::Grid(g) = &plan.incident {
        if g.theta.is_empty() {
            v.push(Violation::new("incident.theta", "empty list"));
        }
        if g.phi.is_empty() {
            v.push(Violation::new("incident.phi", "empty list"));
        }
    }
    let mut seen_fields = std::collections::HashSet::new();
    for (i, a) in dirs.iter().enumerate() {
        let tf = plan.incident.field_of(i, "theta");
        let pf = plan.incident.field_of(i, "phi");
        if !a.theta.is_finite() {
            push_once(v, &mut seen_fields, &tf, "must be a finite number".into());
        } else if a.theta == 90.0 {
            push_once(
                v,
                &mut seen_fields,
                &tf,
                "exactly 90 degrees is grazing incidence: use [0, 90) for the front or (90, 180] for the back".into(),
            );
        } else if !(0.0..=180.0).contains(&a.theta) {
            push_once(
                v,
                &mut seen_fields,
                &tf,
                format!("{} is outside [0, 90) u (90, 180]", a.theta),
            );
        } else if !instrument.axis(Axis::SampleTheta).allows(a.theta) {
            push_once(
                v,
                &mut seen_fields,
                &tf,
                format!(
                    "{} is beyond the sample axis soft limits [{}, {}]",
                    a.theta,
                    instrument.axis(Axis::SampleTheta).min,
                    instrument.axis(Axis::SampleTheta).max
                ),
            );
        }
        if !a.phi.is_finite() {
            push_once(v, &mut seen_fields, &pf, "must be a finite number".into());
        } else if !(0.0..360.0).contains(&a.phi) {
            push_once(
                v,
                &mut seen_fields,
                &pf,
                format!("{} is outside [0, 360)", a.phi),
            );
        } else if !instrument.axis(Axis::SamplePhi).allows(a.phi) {
            push_once(
                v,
                &mut seen_fields,
                &pf,
                format!(
                    "{} is beyond the sample phi axis soft limits [{}, {}]",
                    a.phi,
                    instrument.axis(Axis::SamplePhi).min,
                    instrument.axis(Axis::SamplePhi).max
                ),
            );
        }
    }
    for i in 0..dirs.len() {
        for j in 0..i {
            if dirs[i] == dirs[j] {
                v.push(Violation::new(
                    plan.incident.field_of(i, "theta"),
                    format!("incident direction {} repeats entry {j}", dirs[i]),
                ));
                break;
            }
        }
    }
}

/// The hemispheres: at least one, none twice.
fn check_hemispheres(v: &mut Vec<Violation>, plan: &ScanPlan) {
    if plan.hemispheres.is_empty() {
        v.push(Violation::new("hemispheres", "no hemispheres"));
    }
    for (i, h) in plan.hemispheres.iter().enumerate() {
        if plan.hemispheres[..i].contains(h) {
            v.push(Violation::new(
                format!("hemispheres[{i}]"),
                format!("{} listed twice", h.as_str()),
            ));
        }
    }
}

/// Path spacing, step, outgoing theta limit and the peak patch.
fn check_sampling(v: &mut Vec<Violation>, plan: &ScanPlan) {
    positive(v, "path_spacing_deg", plan.path_spacing_deg, 45.0);
    positive(v, "step_deg", plan.step_deg, 10.0);
    if !(plan.theta_out_max_deg > 0.0 && plan.theta_out_max_deg < 90.0) {
        v.push(Violation::new(
            "theta_out_max_deg",
            format!(
                "{} must lie in (0, 90): 90 itself is grazing and pabopto2bsdf rejects it",
                plan.theta_out_max_deg
            ),
        ));
    } else if plan.path_spacing_deg > 0.0 && plan.path_spacing_deg / 2.0 > plan.theta_out_max_deg {
        v.push(Violation::new(
            "path_spacing_deg",
            "first path would lie beyond theta_out_max_deg",
        ));
    }
    if let Some(p) = plan.peak {
        positive(v, "peak.radius_deg", p.radius_deg, 30.0);
        positive(v, "peak.step_deg", p.step_deg, 10.0);
        if p.step_deg > 0.0 && p.radius_deg > 0.0 && p.step_deg >= p.radius_deg {
            v.push(Violation::new(
                "peak.step_deg",
                format!(
                    "{} is not finer than the patch radius {}",
                    p.step_deg, p.radius_deg
                ),
            ));
        }
    }
}

/// Integration time and a fixed range the detector has.
fn check_detector(v: &mut Vec<Violation>, plan: &ScanPlan, instrument: &InstrumentModel) {
    let d = plan.detector;
    if !(d.integration_ms.is_finite() && d.integration_ms > 0.0 && d.integration_ms <= 10_000.0) {
        v.push(Violation::new(
            "detector.integration_ms",
            format!("{} must lie in (0, 10000]", d.integration_ms),
        ));
    }
    if let RangeSetting::Fixed(r) = d.range {
        if r >= instrument.ranges {
            v.push(Violation::new(
                "detector.range",
                format!(
                    "range {r} does not exist: the detector has ranges 0-{}",
                    instrument.ranges.saturating_sub(1)
                ),
            ));
        }
    }
}

/// The laid-out paths: a bounded sample count, at least one path per block, and every
/// segment's ends inside the soft limits of every axis.
fn check_paths(v: &mut Vec<Violation>, plan: &ScanPlan, instrument: &InstrumentModel) {
    let layouts = path::layout(plan, instrument);
    let points: u64 = layouts.iter().map(|b| b.points()).sum();
    if points > MAX_POINTS {
        v.push(Violation::new(
            "step_deg",
            format!("the plan has {points} samples, more than {MAX_POINTS}"),
        ));
    }
    for b in &layouts {
        if b.coarse.is_empty() {
            v.push(Violation::new(
                "path_spacing_deg",
                format!(
                    "no detector path for incident {} {}: spacing too coarse for theta_out_max_deg",
                    b.incident,
                    b.hemisphere.as_str()
                ),
            ));
            continue;
        }
        let bad = b.coarse.iter().find_map(|s| {
            [s.start(), s.end()]
                .into_iter()
                .find_map(|p| instrument.kinematics.violation(p))
                .map(|axis| (s, axis))
        });
        if let Some((s, axis)) = bad {
            let (field, what) = match axis {
                Axis::SampleTheta => (
                    plan.incident
                        .field_of((b.block as usize) / plan.hemispheres.len().max(1), "theta"),
                    "sample theta",
                ),
                Axis::SamplePhi => (
                    plan.incident
                        .field_of((b.block as usize) / plan.hemispheres.len().max(1), "phi"),
                    "sample phi",
                ),
                Axis::DetTheta => ("theta_out_max_deg".to_string(), "detector theta"),
                Axis::DetPhi => ("theta_out_max_deg".to_string(), "detector phi"),
            };
            let l = instrument.axis(axis);
            v.push(Violation::new(
                field,
                format!(
                    "incident {} {}: segment {} needs the {what} axis beyond its soft limits [{}, {}]",
                    b.incident,
                    b.hemisphere.as_str(),
                    s.index,
                    l.min,
                    l.max
                ),
            ));
        }
    }
}

fn push_once(
    v: &mut Vec<Violation>,
    seen: &mut std::collections::HashSet<String>,
    field: &str,
    message: String,
) {
    // A grid repeats each theta for every phi: report the field once.
    if seen.insert(field.to_string()) {
        v.push(Violation::new(field, message));
    }
}

fn positive(v: &mut Vec<Violation>, field: &str, value: f64, max: f64) {
    if !value.is_finite() || value <= 0.0 {
        v.push(Violation::new(
            field,
            format!("{value} must be a positive number of degrees"),
        ));
    } else if value > max {
        v.push(Violation::new(
            field,
            format!("{value} is larger than the maximum {max}"),
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::super::plan::{PlanFormat, ScanPlan};
    use super::*;

    fn check(json: &str) -> Vec<Violation> {
        let p = ScanPlan::parse(json, PlanFormat::Json, "t").unwrap();
        validate(&p, &InstrumentModel::nominal())
    }

    fn fields(v: &[Violation]) -> Vec<&str> {
        v.iter().map(|x| x.field.as_str()).collect()
    }

    #[test]
    fn good_plan_has_no_violations() {
        let v = check(
            r#"{"incident": [{"theta": 0, "phi": 0}, {"theta": 30, "phi": 0}],
            "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 3.0,
            "step_deg": 0.2, "peak": {"radius_deg": 5.0, "step_deg": 0.1}}"#,
        );
        assert!(v.is_empty(), "{v:?}");
    }

    #[test]
    fn every_bad_field_is_named() {
        let v = check(
            r#"{"incident": [{"theta": 0, "phi": 0}, {"theta": 90, "phi": 0},
            {"theta": 200, "phi": 400}], "hemispheres": [], "path_spacing_deg": 0,
            "step_deg": -1, "peak": {"radius_deg": 1, "step_deg": 2},
            "detector": {"range": 99, "integration_ms": 0}}"#,
        );
        let f = fields(&v);
        for want in [
            "incident[1].theta",
            "incident[2].theta",
            "incident[2].phi",
            "hemispheres",
            "path_spacing_deg",
            "step_deg",
            "peak.step_deg",
            "detector.range",
            "detector.integration_ms",
        ] {
            assert!(f.contains(&want), "missing {want} in {v:?}");
        }
        assert!(!f.contains(&"incident[0].theta"));
    }

    #[test]
    fn empty_and_duplicate_lists() {
        let v = check(
            r#"{"incident": [], "hemispheres": ["reflection", "reflection"],
            "path_spacing_deg": 3, "step_deg": 0.2}"#,
        );
        assert_eq!(fields(&v), vec!["incident", "hemispheres[1]"]);
        let v = check(
            r#"{"incident": {"theta": [0, 90], "phi": []}, "hemispheres": ["reflection"],
            "path_spacing_deg": 3, "step_deg": 0.2}"#,
        );
        assert_eq!(fields(&v), vec!["incident", "incident.phi"]);
        let v = check(
            r#"{"incident": {"theta": [0, 90], "phi": [0, 10]}, "hemispheres": ["reflection"],
            "path_spacing_deg": 3, "step_deg": 0.2}"#,
        );
        assert_eq!(fields(&v), vec!["incident.theta[1]"]);
    }

    #[test]
    fn soft_limits_are_checked() {
        let p = ScanPlan::parse(
            r#"{"incident": [{"theta": 20, "phi": 0}, {"theta": 60, "phi": 0}],
            "hemispheres": ["reflection"], "path_spacing_deg": 3, "step_deg": 0.2}"#,
            PlanFormat::Json,
            "t",
        )
        .unwrap();
        let mut m = InstrumentModel::nominal();
        m.kinematics.axes[0].max = 45.0;
        m.kinematics.axes[2].max = 80.0;
        let v = validate(&p, &m);
        assert_eq!(fields(&v), vec!["incident[1].theta"]);
        m.kinematics.axes[0].max = 180.0;
        let v = validate(&p, &m);
        assert!(!v.is_empty());
        assert!(v.iter().all(|x| x.field == "theta_out_max_deg"), "{v:?}");
    }
}
