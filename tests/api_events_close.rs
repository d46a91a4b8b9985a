//! `EventHub::close` against the real router on a loopback port: an open `/api/events` stream
//! ends, and the HTTP server's graceful shutdown then completes although the client never
//! hangs up. (The daemon calls `close()` when it is told to stop.)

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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_open_event_stream_ends_at_close_and_the_server_shuts_down() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("e.db")).await.unwrap();
    let config = Config::load_with_env(None, figment_env()).unwrap();
    let events = EventHub::default();
    let state = AppState {
        config: Arc::new(config),
        events: events.clone(),
        started: Instant::now(),
        store: store.clone(),
        queue: Queue::new(store.clone()),
        device: None,
        device_error: Some("no device in this test".into()),
        engine: None,
        engine_progress: None,
        instrument: InstrumentModel::nominal(),
        wake_workers: Arc::new(tokio::sync::Notify::new()),
    };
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
