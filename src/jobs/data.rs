//! Turning stored scans into the measured sets the fits consume.
//!
//! Samples are grouped by incident direction and component across every segment of every
//! scan given (several scans make one data set: front and back, or a scan continued over days).
//! Samples flagged blind or saturated are left out: they are kept in the database but are not
//! measurements of the material.

use super::worker::JobError;
use crate::bsdf::measured::{IncidentSet, Sample};
use crate::bsdf::{Component, Dir};
use crate::store::codec::{FLAG_BLIND, FLAG_SATURATED};
use crate::store::{Store, StoreError};

fn store_err(e: StoreError) -> JobError {
    match e {
        StoreError::NoScan(id) => JobError::permanent(format!("scan {id} does not exist")),
        StoreError::Codec { .. } | StoreError::Json { .. } => JobError::permanent(e.to_string()),
        other => JobError::transient(other.to_string()),
    }
}

/// Loads the calibrated samples of `scans` as incident sets, in a stable order.
pub async fn load_sets(store: &Store, scans: &[i64]) -> Result<Vec<IncidentSet>, JobError> {
    if scans.is_empty() {
        return Err(JobError::permanent("the job names no scan"));
    }
    let mut sets: Vec<IncidentSet> = Vec::new();
    for &scan in scans {
        let rec = store.scan(scan).await.map_err(store_err)?;
        for seg in store.segments(scan, None).await.map_err(store_err)? {
            let incident = seg.incident.dir();
            let source = incident.side();
            let component = Component::new(source, seg.hemisphere);
            let key =
                |s: &IncidentSet| s.component == component && s.incident.angle_to(incident) < 1e-9;
            let idx = match sets.iter().position(key) {
                Some(i) => i,
                None => {
                    sets.push(IncidentSet {
                        incident,
                        component,
                        samples: Vec::new(),
                        label: Some(rec.material.clone()),
                    });
                    sets.len() - 1
                }
            };
            let want_side = component.detector();
            sets[idx].samples.extend(seg.samples.iter().filter_map(|s| {
                if s.flags & (FLAG_BLIND | FLAG_SATURATED) != 0 || !s.bsdf.is_finite() {
                    return None;
                }
                let o: Dir = s.outgoing.dir();
                (o.side() == want_side).then_some(Sample {
                    outgoing: o,
                    value: s.bsdf,
                })
            }));
        }
    }
    sets.retain(|s| !s.samples.is_empty());
    if sets.is_empty() {
        return Err(JobError::permanent(format!(
            "scan(s) {scans:?} hold no usable samples yet"
        )));
    }
    sets.sort_by(|a, b| {
        let (x, y) = (a.incident.angles(), b.incident.angles());
        (a.component, x.theta, x.phi)
            .partial_cmp(&(b.component, y.theta, y.phi))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    Ok(sets)
}
