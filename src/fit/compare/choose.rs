//! Choosing the smallest candidate that meets a scene's requirements, and saying why.

use super::error::ErrorSummary;
use super::scene::Scene;
use serde::{Deserialize, Serialize};

/// One requirement checked on one candidate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Check {
    /// The scene key (`max_rel_rms`, ...).
    pub key: String,
    pub limit: f64,
    pub value: f64,
    pub pass: bool,
    /// `limit - value`: slack when positive, the amount by which it fails when negative.
    pub margin: f64,
}

/// One candidate's row of the explanation table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub label: String,
    pub bytes: u64,
    pub error: ErrorSummary,
    pub checks: Vec<Check>,
    pub pass: bool,
}

/// What failed when nothing passed: the closest candidate's worst requirement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    pub candidate: String,
    pub key: String,
    pub limit: f64,
    pub value: f64,
    /// `value - limit` (> 0).
    pub excess: f64,
    /// `value / limit`.
    pub ratio: f64,
}

/// The choice and its explanation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Choice {
    pub scene: Option<String>,
    /// Every candidate, smallest first.
    pub rows: Vec<Row>,
    /// The smallest candidate meeting every requirement.
    pub chosen: Option<String>,
    pub failure: Option<Failure>,
}

/// A candidate as the chooser sees it: its label, storage and error over the scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluated {
    pub label: String,
    pub bytes: u64,
    pub error: ErrorSummary,
}

fn checks(scene: &Scene, e: &Evaluated) -> Vec<Check> {
    let mut v = Vec::new();
    let mut push = |key: &str, limit: Option<f64>, value: f64| {
        if let Some(limit) = limit {
            let pass = value <= limit;
            v.push(Check {
                key: key.into(),
                limit,
                value,
                pass,
                margin: limit - value,
            });
        }
    };
    push("max_rel_rms", scene.max_rel_rms, e.error.rel_rms);
    push("max_log_rms", scene.max_log_rms, e.error.log_rms);
    push("max_hemi_err", scene.max_hemi_err, e.error.hemi_err);
    push(
        "max_bytes",
        scene.max_bytes.map(|b| b as f64),
        e.bytes as f64,
    );
    v
}

/// Relative excess of a failed check (0 when it passes).
fn excess(c: &Check) -> f64 {
    if c.pass {
        0.0
    } else if c.limit > 0.0 {
        (c.value - c.limit) / c.limit
    } else {
        f64::INFINITY
    }
}

/// Picks the smallest candidate (by bytes; ties by lower rel_rms) meeting every requirement.
/// When none does, the failure names the candidate closest to passing (smallest worst relative
/// excess) and its worst requirement.
pub fn choose(scene: &Scene, candidates: &[Evaluated]) -> Choice {
    let mut rows: Vec<Row> = candidates
        .iter()
        .map(|e| {
            let checks = checks(scene, e);
            let pass = checks.iter().all(|c| c.pass) && e.error.rel_rms.is_finite();
            Row {
                label: e.label.clone(),
                bytes: e.bytes,
                error: e.error,
                checks,
                pass,
            }
        })
        .collect();
    rows.sort_by(|a, b| {
        a.bytes
            .cmp(&b.bytes)
            .then(a.error.rel_rms.total_cmp(&b.error.rel_rms))
    });
    let chosen = rows.iter().find(|r| r.pass).map(|r| r.label.clone());
    let failure = if chosen.is_some() {
        None
    } else {
        rows.iter()
            .filter_map(|r| {
                let worst = r
                    .checks
                    .iter()
                    .filter(|c| !c.pass)
                    .max_by(|a, b| excess(a).total_cmp(&excess(b)))?;
                Some((excess(worst), r, worst))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, r, c)| Failure {
                candidate: r.label.clone(),
                key: c.key.clone(),
                limit: c.limit,
                value: c.value,
                excess: c.value - c.limit,
                ratio: if c.limit > 0.0 {
                    c.value / c.limit
                } else {
                    f64::INFINITY
                },
            })
    };
    Choice {
        scene: scene.name.clone(),
        rows,
        chosen,
        failure,
    }
}

impl Failure {
    /// One sentence: which requirement failed, on which candidate, and by how much.
    pub fn sentence(&self) -> String {
        format!(
            "no candidate meets the scene: the closest, {}, fails {} = {} with {:.4} \
             (over by {:.4}, {:.2}x the limit)",
            self.candidate, self.key, self.limit, self.value, self.excess, self.ratio
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(label: &str, bytes: u64, rel: f64) -> Evaluated {
        Evaluated {
            label: label.into(),
            bytes,
            error: ErrorSummary {
                rel_rms: rel,
                log_rms: rel / 2.0,
                hemi_err: rel / 10.0,
            },
        }
    }

    #[test]
    fn smallest_passing_wins_and_failure_names_the_requirement() {
        let c = [
            ev("big", 1000, 0.05),
            ev("small", 10, 0.5),
            ev("mid", 100, 0.15),
        ];
        let s = Scene {
            max_rel_rms: Some(0.2),
            ..Scene::default()
        };
        let ch = choose(&s, &c);
        assert_eq!(ch.chosen.as_deref(), Some("mid"));
        assert_eq!(ch.rows[0].label, "small");
        assert!(!ch.rows[0].pass);
        let strict = Scene {
            max_rel_rms: Some(0.01),
            ..Scene::default()
        };
        let ch = choose(&strict, &c);
        assert!(ch.chosen.is_none());
        let f = ch.failure.unwrap();
        assert_eq!(
            (f.candidate.as_str(), f.key.as_str()),
            ("big", "max_rel_rms")
        );
        assert!((f.excess - 0.04).abs() < 1e-12);
        assert!(f.sentence().contains("max_rel_rms"));
    }
}
