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
        self.store.claim_job(owner, lease_s).await
    }

    /// Renews a lease; false if the job is no longer ours (it expired and was taken over).
    pub async fn heartbeat(&self, id: i64, owner: &str, lease_s: f64) -> Result<bool, StoreError> {
        self.store.heartbeat_job(id, owner, lease_s).await
    }

    /// Records progress (0..1) of a job we hold.
    pub async fn set_progress(
        &self,
        id: i64,
        owner: &str,
        progress: f64,
    ) -> Result<(), StoreError> {
        self.store.set_job_progress(id, owner, progress).await
    }

    /// Ends a run of a job we hold. A retryable failure below the attempt limit goes back to
    /// the queue after `backoff_s * 2^(attempts-1)` seconds; otherwise the job ends `failed`.
    /// Returns the job's new state.
    pub async fn finish(
        &self,
        id: i64,
        owner: &str,
        outcome: &JobOutcome,
        backoff_s: f64,
    ) -> Result<String, StoreError> {
        self.store.finish_job(id, owner, outcome, backoff_s).await
    }

    /// Puts a job we hold back in the queue without counting the attempt.
    pub async fn release(&self, id: i64, owner: &str) -> Result<(), StoreError> {
        self.store.release_job(id, owner).await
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

    async fn queue() -> (tempfile::TempDir, Queue) {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path().join("q.db")).await.unwrap();
        (dir, Queue::new(s))
    }

    #[tokio::test]
    async fn job_views_carry_created_started_and_finished_times() {
        let (_d, q) = queue().await;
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
        q.claim("w", 60.0).await.unwrap().unwrap();
        let v = q.get(id).await.unwrap().unwrap();
        let first_start = v.started_at.clone().expect("started_at once claimed");
        assert!(first_start >= v.created_at, "{v:?}");
        assert!(v.finished_at.is_none());
        // A retryable failure requeues: still no finish time.
        let failed = JobOutcome::Failed {
            error: "x".into(),
            retry: true,
        };
        assert_eq!(q.finish(id, "w", &failed, 0.0).await.unwrap(), "queued");
        assert!(q.get(id).await.unwrap().unwrap().finished_at.is_none());
        q.claim("w", 60.0).await.unwrap().unwrap();
        assert_eq!(q.finish(id, "w", &failed, 0.0).await.unwrap(), "failed");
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

    #[tokio::test]
    async fn claims_in_order_and_never_twice() {
        let (_d, q) = queue().await;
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
        assert!(q.heartbeat(a, "w1", 60.0).await.unwrap());
        assert!(!q.heartbeat(a, "w2", 60.0).await.unwrap());
        let st = q
            .finish(a, "w1", &JobOutcome::Done { model_id: 7 }, 0.0)
            .await;
        // model 7 does not exist: the foreign key may refuse it; either way nothing half-written.
        if let Ok(s) = st {
            assert_eq!(s, "done");
        }
    }

    #[tokio::test]
    async fn retries_stop_at_the_limit_with_the_error_kept() {
        let (_d, q) = queue().await;
        let id = q
            .enqueue("walter", &[1], &serde_json::json!({}), 2)
            .await
            .unwrap();
        let j = q.claim("w", 60.0).await.unwrap().unwrap();
        let fail = JobOutcome::Failed {
            error: "boom 1".into(),
            retry: true,
        };
        assert_eq!(q.finish(j.id, "w", &fail, 0.0).await.unwrap(), "queued");
        let j = q.claim("w", 60.0).await.unwrap().unwrap();
        assert_eq!(j.attempts, 2);
        let fail = JobOutcome::Failed {
            error: "boom 2".into(),
            retry: true,
        };
        assert_eq!(q.finish(j.id, "w", &fail, 0.0).await.unwrap(), "failed");
        let v = q.get(id).await.unwrap().unwrap();
        assert_eq!(
            (v.state.as_str(), v.error.as_deref()),
            ("failed", Some("boom 2"))
        );
        assert!(q.claim("w", 60.0).await.unwrap().is_none());
    }

    #[tokio::test]
    async fn backoff_holds_a_job_back() {
        let (_d, q) = queue().await;
        q.enqueue("walter", &[1], &serde_json::json!({}), 5)
            .await
            .unwrap();
        let j = q.claim("w", 60.0).await.unwrap().unwrap();
        let fail = JobOutcome::Failed {
            error: "transient".into(),
            retry: true,
        };
        q.finish(j.id, "w", &fail, 3600.0).await.unwrap();
        assert!(q.claim("w", 60.0).await.unwrap().is_none());
    }

    #[tokio::test]
    async fn expired_leases_are_requeued() {
        let (_d, q) = queue().await;
        let id = q
            .enqueue("walter", &[1], &serde_json::json!({}), 3)
            .await
            .unwrap();
        q.claim("dead", 0.0).await.unwrap().unwrap();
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
