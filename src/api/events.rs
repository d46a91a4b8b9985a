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

use axum::extract::State;
use axum::http::HeaderMap;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures::stream::Stream;
use serde::Serialize;
use std::collections::VecDeque;
use std::convert::Infallible;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, watch};

/// The kind of resource an event is about; also the SSE event name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum EventKind {
    Scan,
    Job,
    Device,
}

impl EventKind {
    pub fn as_str(self) -> &'static str {
        match self {
            EventKind::Scan => "scan",
            EventKind::Job => "job",
            EventKind::Device => "device",
        }
    }
}

/// One published event.
#[derive(Clone, Debug)]
pub struct ApiEvent {
    /// Position in the daemon's event sequence (the SSE `id:`).
    pub id: u64,
    pub kind: EventKind,
    pub data: serde_json::Value,
}

/// Events kept for clients that reconnect, by default.
pub const DEFAULT_REPLAY: usize = 1024;

/// What a new subscriber gets before the live events.
#[derive(Debug)]
pub enum Replay {
    /// Every event after the client's last one (possibly none).
    Events(Vec<ApiEvent>),
    /// The client's last id is not in the ring: it must read the REST views again.
    Reset { last: u64, oldest: u64 },
}

#[derive(Debug)]
struct Ring {
    next_id: u64,
    events: VecDeque<ApiEvent>,
    capacity: usize,
}

#[derive(Debug)]
struct Inner {
    tx: broadcast::Sender<ApiEvent>,
    ring: Mutex<Ring>,
    closed: watch::Sender<bool>,
}

/// The publishing side, cheap to clone into every producer.
#[derive(Clone, Debug)]
pub struct EventHub {
    inner: Arc<Inner>,
}

impl Default for EventHub {
    fn default() -> Self {
        EventHub::new(DEFAULT_REPLAY)
    }
}

/// The first id of this run: later runs of the daemon start higher, so an id a client kept
/// from an earlier run is recognised as foreign.
fn first_id() -> u64 {
    let ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0);
    ms.saturating_mul(1000).max(1)
}

impl EventHub {
    /// A hub that keeps the last `capacity` events for replay (and buffers as many per live
    /// subscriber).
    pub fn new(capacity: usize) -> EventHub {
        Self::starting_at(capacity, first_id())
    }

    /// As [`EventHub::new`] with an explicit first id (for tests).
    pub fn starting_at(capacity: usize, first: u64) -> EventHub {
        let capacity = capacity.max(16);
        let (tx, _) = broadcast::channel(capacity);
        let (closed, _) = watch::channel(false);
        EventHub {
            inner: Arc::new(Inner {
                tx,
                ring: Mutex::new(Ring {
                    next_id: first.max(1),
                    events: VecDeque::with_capacity(capacity),
                    capacity,
                }),
                closed,
            }),
        }
    }

    fn ring(&self) -> std::sync::MutexGuard<'_, Ring> {
        // A panic while holding the lock leaves the ring consistent (each step is one push or
        // pop), so a poisoned lock is still usable.
        self.inner
            .ring
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Publishes `data` (serialised now) with the next id and keeps it for replay.
    pub fn publish(&self, kind: EventKind, data: &impl Serialize) {
        let Ok(data) = serde_json::to_value(data) else {
            return;
        };
        let mut ring = self.ring();
        let ev = ApiEvent {
            id: ring.next_id,
            kind,
            data,
        };
        ring.next_id += 1;
        if ring.events.len() == ring.capacity {
            ring.events.pop_front();
        }
        ring.events.push_back(ev.clone());
        // Sent under the lock, so the live channel carries ids in the ring's order.
        let _ = self.inner.tx.send(ev);
    }

    /// A live subscription (no replay).
    pub fn subscribe(&self) -> broadcast::Receiver<ApiEvent> {
        self.inner.tx.subscribe()
    }

    /// A live subscription and what came after `last` (the client's `Last-Event-ID`), taken
    /// together so that no event is missed or sent twice.
    pub fn subscribe_after(&self, last: Option<u64>) -> (Replay, broadcast::Receiver<ApiEvent>) {
        let ring = self.ring();
        let rx = self.inner.tx.subscribe();
        let Some(last) = last else {
            return (Replay::Events(Vec::new()), rx);
        };
        let oldest = ring.events.front().map_or(ring.next_id, |e| e.id);
        // `last` must be an id this run gave out, no older than the ring's oldest minus one.
        if last + 1 < oldest || last >= ring.next_id {
            return (Replay::Reset { last, oldest }, rx);
        }
        let replay = ring
            .events
            .iter()
            .filter(|e| e.id > last)
            .cloned()
            .collect();
        (Replay::Events(replay), rx)
    }

    /// The id the next event will get.
    pub fn next_id(&self) -> u64 {
        self.ring().next_id
    }

    /// Ends every open event stream now, and every one opened later (daemon shutdown).
    pub fn close(&self) {
        self.inner.closed.send_replace(true);
    }

    /// True once [`EventHub::close`] was called.
    pub fn is_closed(&self) -> bool {
        *self.inner.closed.borrow()
    }

    fn closed(&self) -> watch::Receiver<bool> {
        self.inner.closed.subscribe()
    }
}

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

/// Resolves once the hub is closed (or gone).
async fn until_closed(mut closed: watch::Receiver<bool>) {
    loop {
        let now = *closed.borrow_and_update();
        if now || closed.changed().await.is_err() {
            return;
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use futures::StreamExt;

    fn ids(r: &Replay) -> Vec<u64> {
        match r {
            Replay::Events(v) => v.iter().map(|e| e.id).collect(),
            Replay::Reset { .. } => panic!("unexpected reset"),
        }
    }

    #[test]
    fn ids_increase_and_replay_follows_the_last_one() {
        let hub = EventHub::starting_at(16, 100);
        for i in 0..5 {
            hub.publish(EventKind::Job, &serde_json::json!({"n": i}));
        }
        assert_eq!(hub.next_id(), 105);
        assert_eq!(ids(&hub.subscribe_after(None).0), Vec::<u64>::new());
        assert_eq!(ids(&hub.subscribe_after(Some(102)).0), [103, 104]);
        assert_eq!(
            ids(&hub.subscribe_after(Some(99)).0),
            [100, 101, 102, 103, 104]
        );
        assert_eq!(ids(&hub.subscribe_after(Some(104)).0), Vec::<u64>::new());
        // From the future (another run of the daemon): reset.
        assert!(matches!(
            hub.subscribe_after(Some(105)).0,
            Replay::Reset { .. }
        ));
    }

    #[test]
    fn an_id_older_than_the_ring_gets_a_reset() {
        let hub = EventHub::starting_at(16, 1);
        for i in 0..40 {
            hub.publish(EventKind::Scan, &i);
        }
        // The ring holds 25..=40.
        assert_eq!(ids(&hub.subscribe_after(Some(24)).0).len(), 16);
        assert!(matches!(
            hub.subscribe_after(Some(23)).0,
            Replay::Reset {
                last: 23,
                oldest: 25
            }
        ));
    }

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
