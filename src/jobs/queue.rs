//! The job queue: claim, lease with heartbeat, bounded retries with backoff.
//!
//! A claim is one `UPDATE ... RETURNING` inside `BEGIN IMMEDIATE`, so two workers (even in two
//! processes) can never take the same job. A running job holds a lease that its worker renews
//! by heartbeat; a lease that expires (the worker or the whole daemon died) makes the job
//! claimable again, and at start-up such jobs are put back in the queue explicitly. A failure
//! below `max_attempts` requeues the job after an exponential backoff with its error kept; at
//! the limit the job fails for good, error kept.
//!
//! The SQL lives in the store (`store/jobs.rs`); this is the workers' and the API's view of it.

pub use crate::store::{JobOutcome, JobView};
use crate::store::{JobRecord, Store, StoreError};

/// Queue operations over the store's `jobs` table.
#[derive(Clone, Debug)]
pub struct Queue {
    store: Store,
}

impl Queue {
    pub fn new(store: Store) -> Queue {
        Queue { store }
    }

    pub fn store(&self) -> &Store {
        &self.store
    }

    /// Adds a job; returns its id.
    pub async fn enqueue(
        &self,
        kind: &str,
        scans: &[i64],
        options: &serde_json::Value,
        max_attempts: i64,
    ) -> Result<i64, StoreError> {
        self.store
            .enqueue_job(kind, scans, options, max_attempts)
            .await
    }

    /// Claims the oldest claimable job for `owner` with a lease of `lease_s` seconds:
    /// a queued job past its backoff, or a running one whose lease has expired.
    pub async fn claim(&self, owner: &str, lease_s: f64) -> Result<Option<JobRecord>, StoreError> {
        self.store.claim_job(owner, lease_s, &[]).await
    }

    /// As [`Queue::claim`], of the given job kinds only (empty: any kind).
    pub async fn claim_of(
        &self,
        owner: &str,
        lease_s: f64,
        kinds: &[String],
    ) -> Result<Option<JobRecord>, StoreError> {
        self.store.claim_job(owner, lease_s, kinds).await
    }

    /// Renews a lease; false if the job is no longer ours (it expired and was taken over).
    pub async fn heartbeat(
        &self,
        id: i64,
        owner: &str,
        token: i64,
        lease_s: f64,
    ) -> Result<bool, StoreError> {
        self.store.heartbeat_job(id, owner, token, lease_s).await
    }

    /// Ends a run of a job we hold. A retryable failure below the attempt limit goes back to
    /// the queue after `backoff_s * 2^(attempts-1)` seconds; otherwise the job ends `failed`.
    /// Returns the job's new state.
    pub async fn finish(
        &self,
        id: i64,
        owner: &str,
        token: i64,
        outcome: &JobOutcome,
        backoff_s: f64,
    ) -> Result<String, StoreError> {
        self.store
            .finish_job(id, owner, token, outcome, backoff_s)
            .await
    }

    /// Puts a job we hold back in the queue without counting the attempt.
    pub async fn release(&self, id: i64, owner: &str, token: i64) -> Result<(), StoreError> {
        self.store.release_job(id, owner, token).await
    }

    /// At start-up: jobs whose lease expired while no daemon was running go back to the queue
    /// (their attempt still counts). Returns how many.
    pub async fn requeue_expired(&self) -> Result<u64, StoreError> {
        self.store.requeue_expired_jobs().await
    }

    /// One job as the API shows it.
    pub async fn get(&self, id: i64) -> Result<Option<JobView>, StoreError> {
        self.store.job(id).await
    }

    /// Every job, oldest first.
    pub async fn list(&self) -> Result<Vec<JobView>, StoreError> {
        self.store.jobs().await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::testing::{test_stores, TestStore};

    /// A queue on each database the tests can reach (SQLite always, PostgreSQL when
    /// configured).
    async fn queues(test: &str) -> Vec<(TestStore, Queue)> {
        test_stores(test)
            .await
            .into_iter()
            .map(|t| {
                let q = Queue::new(t.store.clone());
                (t, q)
            })
            .collect()
    }

    #[tokio::test]
    async fn job_views_carry_created_started_and_finished_times() {
        for (_t, q) in queues("job_views_carry_times").await {
            let id = q
                .enqueue("walter", &[1], &serde_json::json!({}), 2)
                .await
                .unwrap();
            let v = q.get(id).await.unwrap().unwrap();
            assert!(
                v.created_at.ends_with('Z') && v.created_at.contains('T'),
                "{v:?}"
            );
            assert_eq!(
                (v.started_at.as_deref(), v.finished_at.as_deref()),
                (None, None)
            );
            let j = q.claim("w", 60.0).await.unwrap().unwrap();
            let v = q.get(id).await.unwrap().unwrap();
            let first_start = v.started_at.clone().expect("started_at once claimed");
            assert!(first_start >= v.created_at, "{v:?}");
            assert!(v.finished_at.is_none());
            // A retryable failure requeues: still no finish time.
            let failed = JobOutcome::Failed {
                error: "x".into(),
                retry: true,
            };
            assert_eq!(
                q.finish(id, "w", j.lease_token, &failed, 0.0)
                    .await
                    .unwrap(),
                "queued"
            );
            assert!(q.get(id).await.unwrap().unwrap().finished_at.is_none());
            let j = q.claim("w", 60.0).await.unwrap().unwrap();
            assert_eq!(
                q.finish(id, "w", j.lease_token, &failed, 0.0)
                    .await
                    .unwrap(),
                "failed"
            );
            let v = q.get(id).await.unwrap().unwrap();
            let started = v.started_at.clone().unwrap();
            let finished = v.finished_at.clone().expect("finished_at once failed");
            assert!(started >= first_start && finished >= started, "{v:?}");
            // The JSON view names them as the API documents.
            let j = serde_json::to_value(&v).unwrap();
            for k in ["created_at", "started_at", "finished_at"] {
                assert!(j[k].is_string(), "{j}");
            }
            assert_eq!(q.list().await.unwrap()[0], v);
        }
    }

    #[tokio::test]
    async fn claims_in_order_and_never_twice() {
        for (_t, q) in queues("claims_in_order").await {
            let a = q
                .enqueue("walter", &[1], &serde_json::json!({}), 3)
                .await
                .unwrap();
            let b = q
                .enqueue("ward", &[1, 2], &serde_json::json!({"rank": 3}), 3)
                .await
                .unwrap();
            let x = q.claim("w1", 60.0).await.unwrap().unwrap();
            let y = q.claim("w2", 60.0).await.unwrap().unwrap();
            assert_eq!((x.id, y.id), (a, b));
            assert!(q.claim("w3", 60.0).await.unwrap().is_none());
            assert!(q.heartbeat(a, "w1", x.lease_token, 60.0).await.unwrap());
            assert!(!q.heartbeat(a, "w2", x.lease_token, 60.0).await.unwrap());
            assert!(!q.heartbeat(a, "w1", x.lease_token + 1, 60.0).await.unwrap());
            let model = q
                .store()
                .insert_model(&crate::store::NewModel {
                    kind: "walter".into(),
                    ..Default::default()
                })
                .await
                .unwrap();
            let st = q
                .finish(
                    a,
                    "w1",
                    x.lease_token,
                    &JobOutcome::Done { model_id: model },
                    0.0,
                )
                .await
                .unwrap();
            assert_eq!(st, "done");
        }
    }

    #[tokio::test]
    async fn claims_only_the_kinds_asked_for() {
        for (_t, q) in queues("claims_kinds").await {
            let walter = q
                .enqueue("walter", &[1], &serde_json::json!({}), 3)
                .await
                .unwrap();
            let ward = q
                .enqueue("ward", &[1], &serde_json::json!({}), 3)
                .await
                .unwrap();
            let kinds = ["ward".to_string(), "compare".to_string()];
            let j = q.claim_of("w", 60.0, &kinds).await.unwrap().unwrap();
            assert_eq!(j.id, ward);
            assert!(q.claim_of("w", 60.0, &kinds).await.unwrap().is_none());
            assert_eq!(q.claim("w", 60.0).await.unwrap().unwrap().id, walter);
        }
    }

    #[tokio::test]
    async fn a_late_result_from_a_lost_lease_is_refused_and_stores_no_model() {
        for (_t, q) in queues("late_result_refused").await {
            let id = q
                .enqueue("walter", &[1], &serde_json::json!({}), 3)
                .await
                .unwrap();
            // The first holder's lease expires; a second worker takes the job over.
            let first = q.claim("paused", 0.0).await.unwrap().unwrap();
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
            let second = q.claim("alive", 60.0).await.unwrap().unwrap();
            assert_eq!((second.id, second.attempts), (id, 2));
            assert!(second.lease_token > first.lease_token);
            let model = |name: &str| {
                JobOutcome::Produced(Box::new(crate::store::NewModel {
                    kind: name.into(),
                    ..Default::default()
                }))
            };
            // The paused worker comes back: no heartbeat, no result, no model.
            assert!(!q
                .heartbeat(id, "paused", first.lease_token, 60.0)
                .await
                .unwrap());
            assert_eq!(
                q.finish(id, "paused", first.lease_token, &model("late"), 0.0)
                    .await
                    .unwrap(),
                "lost"
            );
            assert!(q.store().model_views().await.unwrap().is_empty());
            // The holder's result is kept, once.
            assert_eq!(
                q.finish(id, "alive", second.lease_token, &model("kept"), 0.0)
                    .await
                    .unwrap(),
                "done"
            );
            assert_eq!(
                q.finish(id, "alive", second.lease_token, &model("again"), 0.0)
                    .await
                    .unwrap(),
                "lost"
            );
            let models = q.store().model_views().await.unwrap();
            assert_eq!(models.len(), 1);
            assert_eq!(models[0].kind, "kept");
            assert_eq!(q.get(id).await.unwrap().unwrap().model, Some(models[0].id));
        }
    }

    #[tokio::test]
    async fn retries_stop_at_the_limit_with_the_error_kept() {
        for (_t, q) in queues("retries_stop").await {
            let id = q
                .enqueue("walter", &[1], &serde_json::json!({}), 2)
                .await
                .unwrap();
            let j = q.claim("w", 60.0).await.unwrap().unwrap();
            let fail = JobOutcome::Failed {
                error: "boom 1".into(),
                retry: true,
            };
            assert_eq!(
                q.finish(j.id, "w", j.lease_token, &fail, 0.0)
                    .await
                    .unwrap(),
                "queued"
            );
            let j = q.claim("w", 60.0).await.unwrap().unwrap();
            assert_eq!(j.attempts, 2);
            let fail = JobOutcome::Failed {
                error: "boom 2".into(),
                retry: true,
            };
            assert_eq!(
                q.finish(j.id, "w", j.lease_token, &fail, 0.0)
                    .await
                    .unwrap(),
                "failed"
            );
            let v = q.get(id).await.unwrap().unwrap();
            assert_eq!(
                (v.state.as_str(), v.error.as_deref()),
                ("failed", Some("boom 2"))
            );
            assert!(q.claim("w", 60.0).await.unwrap().is_none());
        }
    }

    #[tokio::test]
    async fn backoff_holds_a_job_back() {
        for (_t, q) in queues("backoff_holds").await {
            q.enqueue("walter", &[1], &serde_json::json!({}), 5)
                .await
                .unwrap();
            let j = q.claim("w", 60.0).await.unwrap().unwrap();
            let fail = JobOutcome::Failed {
                error: "transient".into(),
                retry: true,
            };
            q.finish(j.id, "w", j.lease_token, &fail, 3600.0)
                .await
                .unwrap();
            assert!(q.claim("w", 60.0).await.unwrap().is_none());
        }
    }

    #[tokio::test]
    async fn expired_leases_are_requeued() {
        for (_t, q) in queues("expired_leases").await {
            let id = q
                .enqueue("walter", &[1], &serde_json::json!({}), 3)
                .await
                .unwrap();
            let dead = q.claim("dead", 0.0).await.unwrap().unwrap();
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
            assert_eq!(q.requeue_expired().await.unwrap(), 1);
            let v = q.get(id).await.unwrap().unwrap();
            assert_eq!(v.state, "queued");
            // The dead owner's late result is ignored.
            let j = q.claim("alive", 60.0).await.unwrap().unwrap();
            assert_eq!(
                q.finish(
                    j.id,
                    "dead",
                    dead.lease_token,
                    &JobOutcome::Failed {
                        error: "x".into(),
                        retry: false
                    },
                    0.0
                )
                .await
                .unwrap(),
                "lost"
            );
        }
    }
}
