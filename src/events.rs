//! The daemon's event hub: numbered events about scans, jobs and the device, published by the
//! run engine's wrapper, the job workers and the API, and read by `GET /api/events`
//! (`api/events.rs`).
//!
//! Each event's data is the JSON of the matching GET (`/api/scans/{id}`, `/api/jobs/{id}`,
//! `/api/device`). Every event gets an id, increasing for the life of the daemon and across
//! restarts: the first id of a run is the start time in milliseconds times 1000. The hub keeps
//! the most recent events in a bounded ring, so a subscriber that names the last id it saw gets
//! every later event from the ring, then the live ones; an id older than the ring (or from
//! another run of the daemon) gets a [`Replay::Reset`] instead.
//!
//! [`EventHub::close`] ends every open subscription's stream (and any opened later) at once, so
//! the HTTP server's graceful shutdown does not wait for browser tabs that never hang up.
//!
//! The hub is a shell module of its own, beside `jobs/` and `api/`, so producers (workers)
//! depend on it without depending on the HTTP layer.

use serde::Serialize;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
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

    /// A receiver that sees the hub close.
    pub fn closed(&self) -> watch::Receiver<bool> {
        self.inner.closed.subscribe()
    }
}

/// Resolves once the hub is closed (or gone).
pub async fn until_closed(mut closed: watch::Receiver<bool>) {
    loop {
        let now = *closed.borrow_and_update();
        if now || closed.changed().await.is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
