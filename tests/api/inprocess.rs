//! The real router on a loopback port in this process, where the test holds the handles a
//! daemon keeps to itself: `EventHub::close` ends an open `/api/events` stream so the HTTP
//! server's graceful shutdown completes although the client never hangs up (the daemon calls
//! `close()` when it is told to stop); a database that cannot grow answers 507 naming the cause
//! and a locked one 503, with real SQLite errors; jobs stored before goniod recorded job times
//! get the best time known. SQLite only, by nature: the 507 and 503 answers come from SQLite's
//! own errors on a file, the job times from SQLite's migration history (the PostgreSQL schema
//! starts after it), and the event stream's end does not involve the database.

use futures::StreamExt;
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::api::events::{EventHub, EventKind};
use goniod::api::guard::ServerAddr;
use goniod::api::{self, AppState};
use goniod::config::Config;
use goniod::jobs::Queue;
use goniod::store::Store;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Bounds a step that must finish, so a regression fails instead of hanging the suite.
const HANG_GUARD: Duration = Duration::from_secs(60);

fn app_state(store: Store, events: EventHub) -> AppState {
    let config = Config::load_with_env(None, figment_env()).unwrap();
    AppState {
        config: Arc::new(config),
        events: events.clone(),
        started: Instant::now(),
        store: store.clone(),
        queue: Queue::new(store.clone()),
        device: None,
        device_error: Some("no device in this test".into()),
        device_availability: None,
        engine_degraded: None,
        engine: None,
        engine_progress: None,
        instrument: InstrumentModel::nominal(),
        wake_workers: Arc::new(tokio::sync::Notify::new()),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_open_event_stream_ends_at_close_and_the_server_shuts_down() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("e.db")).await.unwrap();
    let events = EventHub::default();
    let state = app_state(store, events.clone());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(async move {
        axum::serve(
            listener,
            api::router(state).into_make_service_with_connect_info::<ServerAddr>(),
        )
        .with_graceful_shutdown(async {
            let _ = stop_rx.await;
        })
        .await
    });

    let c = reqwest::Client::new();
    let r = c
        .get(format!("http://{addr}/api/events"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let mut body = r.bytes_stream();
    // One event arrives with its id, so the stream is live before it is closed.
    events.publish(EventKind::Device, &serde_json::json!({"state": "idle"}));
    let first = tokio::time::timeout(HANG_GUARD, body.next())
        .await
        .expect("the first event arrives")
        .unwrap()
        .unwrap();
    let text = String::from_utf8_lossy(&first);
    assert!(
        text.contains("id:") && text.contains("event: device"),
        "{text}"
    );

    // The server is asked to stop while the client is still attached: it waits for it...
    stop_tx.send(()).unwrap();
    // ...until the hub closes every stream.
    events.close();
    let end = tokio::time::timeout(HANG_GUARD, async {
        while let Some(chunk) = body.next().await {
            if chunk.is_err() {
                break;
            }
        }
    })
    .await;
    assert!(end.is_ok(), "the event stream did not end after close()");
    tokio::time::timeout(HANG_GUARD, server)
        .await
        .expect("graceful shutdown completed")
        .unwrap()
        .unwrap();
}

/// An environment provider that sets nothing, so the compiled-in defaults apply.
fn figment_env() -> figment::providers::Env {
    figment::providers::Env::prefixed("GONIOD_EVENTS_CLOSE_TEST_UNSET_")
}

/// Serves the router on a loopback port until the test ends; returns its base URL.
async fn serve(state: AppState) -> String {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        axum::serve(
            listener,
            api::router(state).into_make_service_with_connect_info::<ServerAddr>(),
        )
        .await
    });
    format!("http://{addr}")
}

fn small_plan() -> serde_json::Value {
    serde_json::json!({
        "incident": [{"theta": 0, "phi": 0}],
        "hemispheres": ["reflection"],
        "path_spacing_deg": 10.0,
        "step_deg": 2.0
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_database_answers_507_naming_the_cause() {
    use goniod::store::{NewScan, ScanSource};
    let dir = tempfile::tempdir().unwrap();
    // One connection, so the size limit set below holds for every statement of the API.
    let store = Store::open_with_connections(dir.path().join("full.db"), 1)
        .await
        .unwrap();
    let scan = store
        .create_scan(&NewScan {
            material: "m".into(),
            source: ScanSource::Import,
            plan_json: "{}".into(),
            state: "done".into(),
            total_samples: 0,
            config_hash: None,
            operator: None,
            seed: None,
            instrument: None,
        })
        .await
        .unwrap();
    // SQLite's own size limit: no page beyond the ones the file has now (+1), the way a full
    // disk refuses to grow it, with the same SQLITE_FULL.
    let pages: i64 = sqlx::query_scalar("PRAGMA page_count")
        .fetch_one(store.pool())
        .await
        .unwrap();
    // A PRAGMA takes no bound parameter; the value is a number read just above.
    sqlx::query(sqlx::AssertSqlSafe(format!(
        "PRAGMA max_page_count = {}",
        pages + 1
    )))
    .execute(store.pool())
    .await
    .unwrap();
    let base = serve(app_state(store.clone(), EventHub::default())).await;
    let c = reqwest::Client::new();
    let mut created = 0;
    let full = loop {
        let r = c
            .post(format!("{base}/api/jobs"))
            .json(&serde_json::json!({"scan": scan, "kind": "walter", "options": {"restarts": 1}}))
            .send()
            .await
            .unwrap();
        if r.status() == 201 {
            created += 1;
            assert!(created < 20_000, "the database never filled up");
            continue;
        }
        break r;
    };
    assert_eq!(full.status(), 507, "{:?}", full.text().await);
    let v: serde_json::Value = full.json().await.unwrap();
    assert_eq!(v["error"], "insufficient_storage", "{v}");
    assert!(
        v["message"].as_str().unwrap().contains("disk is full"),
        "{v}"
    );
    assert!(created > 0);
    // New scans fill the pages their own tables still have free, then say so the same way.
    let mut scans = 0;
    let r = loop {
        let r = c
            .post(format!("{base}/api/scans"))
            .json(&serde_json::json!({"material": "m2", "plan": small_plan()}))
            .send()
            .await
            .unwrap();
        if r.status() != 201 {
            break r;
        }
        scans += 1;
        assert!(scans < 20_000, "the scans never filled the database");
    };
    assert_eq!(r.status(), 507, "{:?}", r.text().await);
    // Reads still work, and nothing half-written shows: exactly the jobs that were answered 201.
    let jobs: Vec<serde_json::Value> = c
        .get(format!("{base}/api/jobs"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(jobs.len(), created);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_locked_database_answers_503_naming_the_cause() {
    use goniod::api::error::{ApiError, StorageCause};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("busy.db");
    let holder = Store::open(&path).await.unwrap();
    let waiter = Store::open_with_connections(&path, 1).await.unwrap();
    // The waiter gives up at once instead of after the store's busy timeout.
    sqlx::query("PRAGMA busy_timeout = 0")
        .execute(waiter.pool())
        .await
        .unwrap();
    let lock = holder.pool().begin_with("BEGIN IMMEDIATE").await.unwrap();
    let e = Queue::new(waiter.clone())
        .enqueue("walter", &[1], &serde_json::json!({}), 1)
        .await
        .unwrap_err();
    match &e {
        goniod::store::StoreError::Sql(s) => {
            assert_eq!(
                goniod::api::error::storage_cause(s),
                StorageCause::Busy,
                "{s}"
            )
        }
        other => panic!("not an SQL error: {other}"),
    }
    let api = ApiError::from_store(e);
    assert_eq!(api.status_code(), 503);
    assert!(api.to_string().contains("locked"), "{api}");
    drop(lock);
    // Once the lock is gone the same write succeeds.
    Queue::new(waiter)
        .enqueue("walter", &[1], &serde_json::json!({}), 1)
        .await
        .unwrap();
}

#[tokio::test]
async fn jobs_from_before_job_times_get_the_best_known_time() {
    // A database as the previous release left it: every migration before 0005_job_times.
    let dir = tempfile::tempdir().unwrap();
    let old = dir.path().join("migrations");
    std::fs::create_dir(&old).unwrap();
    let all = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations/sqlite");
    for e in std::fs::read_dir(&all).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.ends_with(".sql") && name.as_str() < "0005" {
            std::fs::copy(e.path(), old.join(&name)).unwrap();
        }
    }
    let path = dir.path().join("old.db");
    {
        let opts = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&path)
            .create_if_missing(true);
        let pool = sqlx::SqlitePool::connect_with(opts).await.unwrap();
        sqlx::migrate::Migrator::new(old.as_path())
            .await
            .unwrap()
            .run(&pool)
            .await
            .unwrap();
        for (state, updated) in [
            ("done", "2026-01-02T03:04:05.000Z"),
            ("failed", "2026-01-03T00:00:00.000Z"),
            ("queued", "2026-01-04T00:00:00.000Z"),
        ] {
            sqlx::query(
                "INSERT INTO jobs (kind, scan_ids_json, state, created_at, updated_at) VALUES ('walter', '[1]', ?, '2026-01-01T00:00:00.000Z', ?)",
            )
            .bind(state)
            .bind(updated)
            .execute(&pool)
            .await
            .unwrap();
        }
        pool.close().await;
    }
    // Opening it applies 0005; the views say what is known and nothing more.
    let store = Store::open(&path).await.unwrap();
    let jobs = Queue::new(store).list().await.unwrap();
    let times: Vec<_> = jobs
        .iter()
        .map(|j| {
            (
                j.state.as_str(),
                j.created_at.as_str(),
                j.started_at.as_deref(),
                j.finished_at.as_deref(),
            )
        })
        .collect();
    assert_eq!(
        times,
        [
            (
                "done",
                "2026-01-01T00:00:00.000Z",
                None,
                Some("2026-01-02T03:04:05.000Z")
            ),
            (
                "failed",
                "2026-01-01T00:00:00.000Z",
                None,
                Some("2026-01-03T00:00:00.000Z")
            ),
            ("queued", "2026-01-01T00:00:00.000Z", None, None),
        ]
    );
}
