//! Workers: claim a job, load its scans, run the CPU-bound part on a bounded blocking pool
//! while a heartbeat renews the lease, and record the outcome.
//!
//! Fits never run on the async runtime's threads, so the API stays responsive during a fit;
//! the pool is bounded by the worker count so two cores are not oversubscribed.
//!
//! A database that cannot be reached (PostgreSQL restarting, a network cut) is waited out:
//! claims are retried with exponential backoff (logged once per outage, and once when it
//! ends), and a finished job's outcome is retried the same way until the database takes it
//! or says the lease was lost.

use super::queue::{JobOutcome, Queue};
use crate::backoff::Backoff;
use crate::bsdf::measured::IncidentSet;
use crate::events::{EventHub, EventKind};
use crate::store::{JobRecord, NewModel, Store};
use futures::future::BoxFuture;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{watch, Notify};

/// Waits between two attempts while the database cannot be reached.
const OUTAGE_RETRY: Backoff = Backoff::new(Duration::from_millis(250), Duration::from_secs(8));

/// Why a job run failed, and whether trying again may help.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct JobError {
    pub message: String,
    /// True for transient failures (database busy, I/O); false for bad input or options.
    pub retry: bool,
}

impl JobError {
    pub fn permanent(message: impl Into<String>) -> JobError {
        JobError {
            message: message.into(),
            retry: false,
        }
    }
    pub fn transient(message: impl Into<String>) -> JobError {
        JobError {
            message: message.into(),
            retry: true,
        }
    }
}

/// What a job computes from.
#[derive(Clone, Debug)]
pub struct JobInput {
    pub job: JobRecord,
    pub options: serde_json::Value,
    /// The scans' calibrated samples, grouped by incident direction and component.
    pub sets: Vec<IncidentSet>,
    /// What the sets' values are in: `1/sr` or `relative units` (from the scans' records).
    pub units: String,
    /// Whether a scan was imported from raw detector values (Mountain exports): the fits
    /// weigh samples by the noise model then, as `fit walter` does.
    pub raw: bool,
}

/// Loads the measured sets of the given scans.
pub type Loader = Arc<
    dyn Fn(Store, Vec<i64>) -> BoxFuture<'static, Result<Vec<IncidentSet>, JobError>> + Send + Sync,
>;

/// How a running job reports its progress: the fraction done (0..1, never going back), the
/// stage it is in (`fitting`) and where in that stage, when it counts something (`3 of 8
/// incidences`; empty otherwise). Cheap to call often: the worker records the latest report
/// a few times a second at most.
pub type Progress<'a> = dyn Fn(f64, &str, &str) + Send + Sync + 'a;

/// The CPU-bound part of a job; runs on a blocking thread.
pub trait JobRunner: Send + Sync + 'static {
    /// Computes the model for `input`, reporting progress as it goes.
    fn compute(&self, input: &JobInput, progress: &Progress<'_>) -> Result<NewModel, JobError>;
}

/// Longest time between two records of a running job's stage: its `seconds` move at least
/// this often in the REST view and the console, also in a stage that counts nothing.
pub const STAGE_REFRESH: Duration = Duration::from_secs(2);
/// Shortest time between two records, so a stage that counts fast does not flood the store.
const STAGE_COALESCE: Duration = Duration::from_millis(250);

/// One progress report of a job thread.
#[derive(Clone, Debug)]
struct Report {
    fraction: f64,
    stage: String,
    detail: String,
}

/// Worker settings.
#[derive(Clone, Debug)]
pub struct WorkerConfig {
    pub workers: usize,
    pub lease_s: f64,
    pub backoff_s: f64,
    /// Idle poll interval when no job is claimable (enqueues also wake the workers).
    pub poll: Duration,
    /// Prefix of lease owner names; host name and process id make them unique across the
    /// hosts that share a database.
    pub owner_prefix: String,
    /// The job kinds these workers take (empty: every kind).
    pub kinds: Vec<String>,
}

impl Default for WorkerConfig {
    fn default() -> Self {
        WorkerConfig {
            workers: 2,
            lease_s: 30.0,
            backoff_s: 2.0,
            poll: Duration::from_millis(500),
            owner_prefix: format!(
                "goniod-{}-{}",
                crate::store::notify::hostname(),
                std::process::id()
            ),
            kinds: Vec::new(),
        }
    }
}

/// Running workers; dropping the shutdown sender (or sending `true`) stops them.
pub struct Workers {
    pub handles: Vec<tokio::task::JoinHandle<()>>,
    pub wake: Arc<Notify>,
}

/// Starts `cfg.workers` workers.
pub fn spawn_workers(
    queue: Queue,
    runner: Arc<dyn JobRunner>,
    loader: Loader,
    events: EventHub,
    cfg: WorkerConfig,
    shutdown: watch::Receiver<bool>,
) -> Workers {
    let wake = Arc::new(Notify::new());
    let handles = (0..cfg.workers)
        .map(|n| {
            let owner = format!("{}-w{n}", cfg.owner_prefix);
            tokio::spawn(worker_loop(
                queue.clone(),
                runner.clone(),
                loader.clone(),
                events.clone(),
                cfg.clone(),
                owner,
                wake.clone(),
                shutdown.clone(),
            ))
        })
        .collect();
    Workers { handles, wake }
}

#[allow(clippy::too_many_arguments)]
async fn worker_loop(
    queue: Queue,
    runner: Arc<dyn JobRunner>,
    loader: Loader,
    events: EventHub,
    cfg: WorkerConfig,
    owner: String,
    wake: Arc<Notify>,
    mut shutdown: watch::Receiver<bool>,
) {
    // Since when, and how long the next wait is, while claims fail.
    let mut outage: Option<(Instant, Duration)> = None;
    loop {
        if *shutdown.borrow() {
            return;
        }
        let job = match queue.claim_of(&owner, cfg.lease_s, &cfg.kinds).await {
            Ok(j) => {
                if let Some((since, _)) = outage.take() {
                    tracing::info!(%owner, lasted_s = since.elapsed().as_secs_f64(), "the database answers again; claiming jobs");
                }
                j
            }
            Err(e) => {
                let delay = match &mut outage {
                    None => {
                        tracing::warn!(%owner, error = %e, "claiming a job failed; retrying with backoff until the database answers");
                        outage = Some((Instant::now(), OUTAGE_RETRY.first));
                        OUTAGE_RETRY.first
                    }
                    Some((_, d)) => {
                        *d = OUTAGE_RETRY.after(*d);
                        *d
                    }
                };
                tokio::select! {
                    _ = tokio::time::sleep(delay) => {},
                    _ = shutdown.changed() => {},
                }
                continue;
            }
        };
        let Some(job) = job else {
            tokio::select! {
                _ = wake.notified() => {},
                _ = tokio::time::sleep(cfg.poll) => {},
                _ = shutdown.changed() => {},
            }
            continue;
        };
        let id = job.id;
        let token = job.lease_token;
        tracing::info!(job = id, kind = %job.kind, %owner, attempt = job.attempts, "job started");
        publish(&queue, &events, id).await;
        let outcome = tokio::select! {
            o = run_one(&queue, &runner, &loader, &events, &cfg, &owner, job) => o,
            _ = wait_true(&mut shutdown) => {
                // Shutting down mid-job: give the job back so the next start runs it.
                if let Err(e) = queue.release(id, &owner, token).await {
                    tracing::warn!(job = id, error = %e, "releasing the job failed; its lease will expire");
                }
                tracing::info!(job = id, "job released at shutdown");
                return;
            }
        };
        match finish_durably(&queue, id, &owner, token, &outcome, cfg.backoff_s, &shutdown).await {
            Ok(state) if state == "lost" => tracing::warn!(
                job = id,
                "the job's lease was lost before it finished (another worker holds it): result dropped"
            ),
            Ok(state) => tracing::info!(job = id, %state, "job finished"),
            Err(e) => tracing::error!(job = id, error = %e, "recording the job outcome failed"),
        }
        publish(&queue, &events, id).await;
    }
}

/// Records a job's outcome, retrying with backoff while the database cannot be reached (the
/// lease's fencing token decides, once it can, whether the result still counts).
async fn finish_durably(
    queue: &Queue,
    id: i64,
    owner: &str,
    token: i64,
    outcome: &JobOutcome,
    backoff_s: f64,
    shutdown: &watch::Receiver<bool>,
) -> Result<String, crate::store::StoreError> {
    let mut delay = OUTAGE_RETRY.first;
    let mut logged = false;
    loop {
        match queue.finish(id, owner, token, outcome, backoff_s).await {
            Err(e) if e.is_transient() && !*shutdown.borrow() => {
                if !logged {
                    tracing::warn!(job = id, error = %e, "recording the job's outcome failed; retrying with backoff until the database answers");
                    logged = true;
                }
                tokio::time::sleep(delay).await;
                delay = OUTAGE_RETRY.after(delay);
            }
            r => return r,
        }
    }
}

/// Nice value of fit threads: batch work, below the API and acquisition.
pub const FIT_NICE: i32 = 10;
/// Nice value of the API's runtime threads: below acquisition (nice 0), above fits. Serving
/// status to hundreds of clients must not delay the run engine's next command to the device.
pub const API_NICE: i32 = 4;

/// Starts rayon's global pool with the fits' data-parallel threads at background priority
/// (see [`lower_thread_priority`]): the daemon and `goniod worker` both call it first, so
/// acquisition and the API keep their share of the cores. A pool already started is kept.
pub fn init_fit_threads() {
    let _ = rayon::ThreadPoolBuilder::new()
        .thread_name(|i| format!("goniod-fit-{i}"))
        .start_handler(|_| lower_thread_priority())
        .build_global();
}

/// Lowers the calling thread's scheduling priority (Linux: per-thread nice 10). Fits are
/// batch work; on two cores the run engine and the API must not wait behind them.
pub fn lower_thread_priority() {
    set_thread_nice(FIT_NICE);
}

/// Sets the calling thread's nice value (Linux; a no-op elsewhere). Threads inherit it from
/// the thread that creates them, and without privileges it can only go up.
pub fn set_thread_nice(nice: i32) {
    #[cfg(target_os = "linux")]
    // SAFETY: gettid and setpriority have no memory-safety preconditions; failure is harmless.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        let _ = libc::setpriority(libc::PRIO_PROCESS, tid, nice);
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

async fn wait_true(rx: &mut watch::Receiver<bool>) {
    while !*rx.borrow() {
        if rx.changed().await.is_err() {
            return;
        }
    }
}

async fn publish(queue: &Queue, events: &EventHub, id: i64) {
    if let Ok(Some(v)) = queue.get(id).await {
        events.publish(EventKind::Job, &v);
    }
}

async fn run_one(
    queue: &Queue,
    runner: &Arc<dyn JobRunner>,
    loader: &Loader,
    events: &EventHub,
    cfg: &WorkerConfig,
    owner: &str,
    job: JobRecord,
) -> JobOutcome {
    let id = job.id;
    let token = job.lease_token;
    // Heartbeat: renew the lease at a third of its length while the job runs.
    let hb_queue = queue.clone();
    let hb_owner = owner.to_string();
    let lease_s = cfg.lease_s;
    let heartbeat = tokio::spawn(async move {
        let period = Duration::from_secs_f64((lease_s / 3.0).max(0.05));
        loop {
            tokio::time::sleep(period).await;
            match hb_queue.heartbeat(id, &hb_owner, token, lease_s).await {
                Ok(true) => {}
                Ok(false) => return,
                Err(e) => tracing::warn!(job = id, error = %e, "heartbeat failed"),
            }
        }
    });
    let outcome = compute(queue, runner, loader, events, owner, job).await;
    heartbeat.abort();
    outcome
}

async fn compute(
    queue: &Queue,
    runner: &Arc<dyn JobRunner>,
    loader: &Loader,
    events: &EventHub,
    owner: &str,
    job: JobRecord,
) -> JobOutcome {
    let id = job.id;
    let input = match job_input(queue, loader, job).await {
        Ok(i) => i,
        Err(outcome) => return outcome,
    };
    // Progress goes from the job thread to the database through a channel that keeps only
    // the latest report.
    let (ptx, prx) = watch::channel(None::<Report>);
    let task = match run_on_thread(runner.clone(), input, ptx) {
        Ok(t) => t,
        Err(outcome) => return outcome,
    };
    let progress = tokio::spawn(record_stages(
        queue.clone(),
        events.clone(),
        owner.to_string(),
        id,
        prx,
    ));
    let result = task.await;
    let _ = progress.await;
    match result {
        // Stored with the job's end, in one transaction, only while the lease holds.
        Ok(Ok(model)) => JobOutcome::Produced(Box::new(model)),
        Ok(Err(e)) => JobOutcome::Failed {
            error: e.message,
            retry: e.retry,
        },
        Err(why) => JobOutcome::Failed {
            error: format!("the job's worker thread failed: {why}"),
            retry: false,
        },
    }
}

/// What the job computes from: its options, its scans' samples (through the loader), their
/// units and whether any was imported raw. A failure is the job's outcome.
async fn job_input(queue: &Queue, loader: &Loader, job: JobRecord) -> Result<JobInput, JobOutcome> {
    let options: serde_json::Value =
        serde_json::from_str(&job.options_json).map_err(|e| JobOutcome::Failed {
            error: format!("options are not valid JSON: {e}"),
            retry: false,
        })?;
    let sets = loader(queue.store().clone(), job.scan_ids.clone())
        .await
        .map_err(|e| JobOutcome::Failed {
            error: e.message,
            retry: e.retry,
        })?;
    // A job named scans that the loader found; their units only label the outputs, so a
    // store error here is not worth failing the job for.
    let units = queue
        .store()
        .units_of(&job.scan_ids)
        .await
        .unwrap_or_else(|_| crate::formats::pabopto::calibration::ABSOLUTE_UNITS.to_string());
    let raw = queue
        .store()
        .any_raw_import(&job.scan_ids)
        .await
        .unwrap_or(false);
    Ok(JobInput {
        job,
        options,
        sets,
        units,
        raw,
    })
}

/// The runner's result, or why the job thread gave none.
type ThreadResult = Result<Result<NewModel, JobError>, String>;

/// Runs the job on a thread of its own (not the runtime's blocking pool, whose threads also
/// serve device I/O) at background priority, so acquisition and the API keep their share of
/// the cores. The future resolves to the runner's result, or why the thread gave none.
fn run_on_thread(
    runner: Arc<dyn JobRunner>,
    input: JobInput,
    progress: watch::Sender<Option<Report>>,
) -> Result<impl std::future::Future<Output = ThreadResult>, JobOutcome> {
    let id = input.job.id;
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    std::thread::Builder::new()
        .name(format!("goniod-job-{id}"))
        .spawn(move || {
            lower_thread_priority();
            let report = move |fraction: f64, stage: &str, detail: &str| {
                progress.send_replace(Some(Report {
                    fraction,
                    stage: stage.to_string(),
                    detail: detail.to_string(),
                }));
            };
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                runner.compute(&input, &report)
            }));
            let _ = done_tx.send(r);
        })
        .map_err(|e| JobOutcome::Failed {
            error: format!("cannot start a job thread: {e}"),
            retry: true,
        })?;
    Ok(async move {
        match done_rx.await {
            Ok(Ok(r)) => Ok(r),
            Ok(Err(_)) => Err("the job panicked".to_string()),
            Err(_) => Err("the job thread ended without a result".to_string()),
        }
    })
}

/// Records a job's latest progress report and publishes the job: at every new report (at
/// most every [`STAGE_COALESCE`]) and at least every [`STAGE_REFRESH`], so the time spent in
/// the current stage moves even where the stage counts nothing. Ends when the job thread
/// drops its sender.
async fn record_stages(
    queue: Queue,
    events: EventHub,
    owner: String,
    id: i64,
    mut rx: watch::Receiver<Option<Report>>,
) {
    let mut current: Option<(String, std::time::Instant)> = None;
    loop {
        tokio::select! {
            r = rx.changed() => if r.is_err() { return },
            _ = tokio::time::sleep(STAGE_REFRESH) => {},
        }
        let Some(r) = rx.borrow_and_update().clone() else {
            continue;
        };
        let since = match &current {
            Some((name, t)) if *name == r.stage => *t,
            _ => {
                let now = std::time::Instant::now();
                current = Some((r.stage.clone(), now));
                now
            }
        };
        let stage = crate::store::JobStage {
            name: r.stage,
            detail: (!r.detail.is_empty()).then_some(r.detail),
            seconds: (since.elapsed().as_secs_f64() * 10.0).round() / 10.0,
        };
        if let Err(e) = queue
            .store()
            .set_job_stage(id, &owner, r.fraction, &stage)
            .await
        {
            tracing::warn!(job = id, error = %e, "recording the job's progress failed");
        }
        publish(&queue, &events, id).await;
        tokio::time::sleep(STAGE_COALESCE).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    struct Recorder {
        seen: Mutex<Vec<i64>>,
    }

    impl JobRunner for Recorder {
        fn compute(&self, input: &JobInput, progress: &Progress<'_>) -> Result<NewModel, JobError> {
            self.seen.lock().unwrap().push(input.job.id);
            progress(0.5, "recording", "");
            std::thread::sleep(Duration::from_millis(2));
            if input.job.kind == "bad" {
                return Err(JobError::permanent("bad kind"));
            }
            Ok(NewModel {
                kind: input.job.kind.clone(),
                scan_ids: input.job.scan_ids.clone(),
                ..Default::default()
            })
        }
    }

    fn empty_loader() -> Loader {
        Arc::new(|_s, _ids| Box::pin(async { Ok(Vec::new()) }))
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn many_jobs_many_workers_each_runs_once() {
        for t in crate::store::testing::test_stores("many_jobs_many_workers_each_runs_once").await {
            let store = t.store.clone();
            let q = Queue::new(store);
            let mut ids = Vec::new();
            for k in 0..40 {
                let kind = if k % 10 == 3 { "bad" } else { "walter" };
                ids.push(
                    q.enqueue(kind, &[], &serde_json::json!({}), 1)
                        .await
                        .unwrap(),
                );
            }
            let rec = Arc::new(Recorder {
                seen: Mutex::new(Vec::new()),
            });
            let (tx, rx) = watch::channel(false);
            let cfg = WorkerConfig {
                workers: 4,
                poll: Duration::from_millis(10),
                ..Default::default()
            };
            let w = spawn_workers(
                q.clone(),
                rec.clone(),
                empty_loader(),
                EventHub::default(),
                cfg,
                rx,
            );
            let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
            loop {
                let all = q.list().await.unwrap();
                if all.iter().all(|j| j.state == "done" || j.state == "failed") {
                    break;
                }
                assert!(
                    tokio::time::Instant::now() < deadline,
                    "jobs did not finish"
                );
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            tx.send(true).unwrap();
            for h in w.handles {
                h.await.unwrap();
            }
            let mut seen = rec.seen.lock().unwrap().clone();
            seen.sort();
            assert_eq!(seen, ids, "every job ran exactly once");
            let all = q.list().await.unwrap();
            assert_eq!(all.iter().filter(|j| j.state == "failed").count(), 4);
            assert!(all
                .iter()
                .filter(|j| j.state == "done")
                .all(|j| j.model.is_some() && j.progress == 1.0));
            assert!(all
                .iter()
                .filter(|j| j.state == "failed")
                .all(|j| j.error.as_deref() == Some("bad kind")));
        }
    }
}
