//! `GET /api/events`: server-sent events named `scan`, `job` and `device`, numbered so that a
//! reconnecting client misses nothing.
//!
//! Each event's data is the JSON of the matching GET (`/api/scans/{id}`, `/api/jobs/{id}`,
//! `/api/device`), so a client can keep one stream open instead of polling. Every event gets
//! an id (the SSE `id:` field), increasing for the life of the daemon and across restarts: the
//! first id of a run is the start time in milliseconds times 1000. The hub keeps the most recent
//! events in a bounded ring; a client that reconnects with `Last-Event-ID` (browsers send it by
//! themselves) first gets every event after that id from the ring, then the live ones. When the
//! id is older than the ring (or from another run of the daemon), or a slow client fell behind
//! the live channel, it gets a `reset` event instead: its data says why, and the client should
//! read the REST views again.
//!
//! [`EventHub::close`] ends every open stream (and any opened later) at once, so the HTTP
//! server's graceful shutdown does not wait for browser tabs that never hang up.
//!
//! The hub itself lives in [`crate::events`], which the job workers use too; this module is
//! the HTTP side (the SSE frames and the handler).

use axum::extract::State;
use axum::http::HeaderMap;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures::stream::Stream;
use std::convert::Infallible;
use std::time::Duration;
use tokio::sync::broadcast;

use crate::events::{until_closed, ApiEvent, Replay};
/// The hub's types, where the handlers of `api/` have always found them.
pub use crate::events::{EventHub, EventKind};

fn frame(ev: &ApiEvent) -> Event {
    Event::default()
        .id(ev.id.to_string())
        .event(ev.kind.as_str())
        .data(ev.data.to_string())
}

fn reset(reason: &str, detail: serde_json::Value) -> Event {
    Event::default()
        .event("reset")
        .data(serde_json::json!({"reason": reason, "detail": detail}).to_string())
}

/// The SSE frames for a client whose last seen id is `last`: the replay (or a `reset`), then
/// live events until the hub closes.
pub fn sse_stream(
    hub: &EventHub,
    last: Option<u64>,
) -> impl Stream<Item = Result<Event, Infallible>> {
    let (replay, mut rx) = hub.subscribe_after(last);
    let closed = hub.closed();
    let already_closed = *closed.borrow();
    async_stream::stream! {
        if already_closed {
            return;
        }
        let closing = until_closed(closed);
        tokio::pin!(closing);
        match replay {
            Replay::Events(v) => {
                for ev in &v {
                    yield Ok(frame(ev));
                }
            }
            Replay::Reset { last, oldest } => {
                yield Ok(reset("unknown_last_event_id", serde_json::json!({"last": last, "oldest": oldest})));
            }
        }
        loop {
            tokio::select! {
                biased;
                _ = &mut closing => break,
                r = rx.recv() => match r {
                    Ok(ev) => yield Ok(frame(&ev)),
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        yield Ok(reset("lagged", serde_json::json!({"skipped": n})));
                    }
                    Err(broadcast::error::RecvError::Closed) => break,
                },
            }
        }
    }
}

/// The client's `Last-Event-ID`, if it is a number.
fn last_event_id(headers: &HeaderMap) -> Option<u64> {
    headers
        .get("last-event-id")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse().ok())
}

/// Server-sent events: `scan`, `job` and `device`, each with the JSON of the matching GET.
#[utoipa::path(get, path = "/api/events", tag = "events",
    params(("Last-Event-ID" = Option<u64>, Header, description = "id of the last event the client saw; the events after it are sent first (or a `reset` event when they are no longer kept)")),
    responses((status = 200, description = "text/event-stream; events named `scan`, `job` and `device` whose data are the JSON bodies of GET /api/scans/{id}, GET /api/jobs/{id} and GET /api/device, each with an `id:`; a `reset` event (data `{\"reason\": ...}`) means events were missed and the REST views must be read again", content_type = "text/event-stream")))]
pub async fn events(
    State(hub): State<EventHub>,
    headers: HeaderMap,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    Sse::new(sse_stream(&hub, last_event_id(&headers)))
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(15)))
}

/// The routes of the event stream.
pub fn router() -> axum::Router<super::AppState> {
    use axum::routing;
    axum::Router::new().route("/api/events", routing::get(events))
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures::StreamExt;

    #[tokio::test]
    async fn replay_then_live_without_gap_or_duplicate() {
        let hub = EventHub::starting_at(16, 1);
        hub.publish(EventKind::Job, &1);
        hub.publish(EventKind::Job, &2);
        let s = sse_stream(&hub, Some(1));
        hub.publish(EventKind::Job, &3);
        // Event 2 from the ring, 3 live; nothing else is pending.
        let mut s = Box::pin(s);
        for _ in 0..2 {
            assert!(s.next().await.is_some());
        }
        let more = tokio::time::timeout(Duration::from_millis(50), s.next()).await;
        assert!(more.is_err(), "no third frame: 2 was not sent twice");
    }

    #[tokio::test]
    async fn close_ends_streams_opened_before_and_after() {
        let hub = EventHub::starting_at(16, 1);
        let mut open = Box::pin(sse_stream(&hub, None));
        let h2 = hub.clone();
        let waiter = tokio::spawn(async move {
            // Pending until close(): nothing is published.
            open.next().await.is_none()
        });
        tokio::task::yield_now().await;
        h2.close();
        assert!(waiter.await.unwrap(), "the open stream ended");
        let later: Vec<_> = sse_stream(&hub, None).collect().await;
        assert!(later.is_empty());
        assert!(hub.is_closed());
    }
}
