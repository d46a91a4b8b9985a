//! Measured data as the core sees it: samples grouped by incident direction and component.
//!
//! Readers (pab-opto, the store) produce [`IncidentSet`]s, fits consume them. Values are
//! always BSDF in 1/sr here; conversions from DSF, raw detector signal and so on happen in the
//! reader or the calibration that made the set.

use super::geom::{Component, Dir};
use serde::{Deserialize, Serialize};

/// One measured value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Direction toward the detector, away from the surface.
    pub outgoing: Dir,
    /// BSDF, 1/sr (photometric Y). May be slightly negative: detector noise is kept as measured.
    pub value: f64,
}

/// All samples measured for one incident direction in one component (one pab-opto file).
#[derive(Clone, Debug, PartialEq)]
pub struct IncidentSet {
    /// Direction toward the source, away from the surface.
    pub incident: Dir,
    /// Which of the four components the samples belong to.
    pub component: Component,
    pub samples: Vec<Sample>,
    /// Free-text label (pab-opto `#sample_name`), if any.
    pub label: Option<String>,
}

/// Summary counts for reports.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeasuredSummary {
    pub sets: usize,
    pub samples: usize,
}

impl IncidentSet {
    pub fn len(&self) -> usize {
        self.samples.len()
    }
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

/// Counts sets and samples.
pub fn summarise(sets: &[IncidentSet]) -> MeasuredSummary {
    MeasuredSummary {
        sets: sets.len(),
        samples: sets.iter().map(|s| s.samples.len()).sum(),
    }
}
