//! `GET /api/events`: server-sent events named `scan`, `job` and `device`.
//!
//! Each event's data is the JSON of the matching GET (`/api/scans/{id}`, `/api/jobs/{id}`,
//! `/api/device`), so a client can keep one stream open instead of polling. Producers publish
//! into a broadcast channel; a slow client that falls behind skips ahead (it is told with a
//! `lagged` event) rather than slowing the producers.

use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures::stream::Stream;
use serde::Serialize;
use std::convert::Infallible;
use std::time::Duration;
use tokio::sync::broadcast;
use tokio_stream::wrappers::errors::BroadcastStreamRecvError;
use tokio_stream::wrappers::BroadcastStream;
use tokio_stream::StreamExt;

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
    pub kind: EventKind,
    pub data: serde_json::Value,
}

/// The publishing side, cheap to clone into every producer.
#[derive(Clone, Debug)]
pub struct EventHub {
    tx: broadcast::Sender<ApiEvent>,
    /// Set once at shutdown: every open stream ends, so the HTTP server can stop.
    closed: std::sync::Arc<tokio::sync::watch::Sender<bool>>,
}

impl Default for EventHub {
    fn default() -> Self {
        EventHub::new(1024)
    }
}

impl EventHub {
    pub fn new(capacity: usize) -> EventHub {
        let (tx, _) = broadcast::channel(capacity.max(16));
        let (closed, _) = tokio::sync::watch::channel(false);
        EventHub {
            tx,
            closed: std::sync::Arc::new(closed),
        }
    }

    /// Ends every open event stream (and every one opened later).
    pub fn close(&self) {
        self.closed.send_replace(true);
    }

    /// A stream of SSE frames for one client, ending when the hub is closed.
    pub fn stream(&self) -> impl Stream<Item = Result<Event, Infallible>> {
        let mut closed = self.closed.subscribe();
        let ended = async move {
            let _ = closed.wait_for(|c| *c).await;
        };
        futures::StreamExt::take_until(sse_stream(self.subscribe()), ended)
    }

    /// Publishes `data` (serialised now); a hub with no subscribers drops it.
    pub fn publish(&self, kind: EventKind, data: &impl Serialize) {
        if let Ok(data) = serde_json::to_value(data) {
            let _ = self.tx.send(ApiEvent { kind, data });
        }
    }

    pub fn subscribe(&self) -> broadcast::Receiver<ApiEvent> {
        self.tx.subscribe()
    }
}

/// Turns a subscription into SSE frames.
pub fn sse_stream(
    rx: broadcast::Receiver<ApiEvent>,
) -> impl Stream<Item = Result<Event, Infallible>> {
    BroadcastStream::new(rx).map(|item| {
        Ok(match item {
            Ok(ev) => Event::default()
                .event(ev.kind.as_str())
                .data(ev.data.to_string()),
            Err(BroadcastStreamRecvError::Lagged(n)) => Event::default()
                .event("lagged")
                .data(format!("{{\"skipped\":{n}}}")),
        })
    })
}

/// Server-sent events: `scan`, `job` and `device`, each with the JSON of the matching GET.
#[utoipa::path(get, path = "/api/events", tag = "events",
    responses((status = 200, description = "text/event-stream; events named `scan`, `job` and `device` whose data are the JSON bodies of GET /api/scans/{id}, GET /api/jobs/{id} and GET /api/device", content_type = "text/event-stream")))]
pub async fn events(
    State(hub): State<EventHub>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    Sse::new(hub.stream()).keep_alive(KeepAlive::new().interval(Duration::from_secs(15)))
}

#[cfg(test)]
mod close_tests {
    use super::*;

    #[tokio::test]
    async fn close_ends_open_and_later_streams() {
        let hub = EventHub::default();
        let mut open = Box::pin(hub.stream());
        hub.publish(EventKind::Job, &serde_json::json!({"id": 1}));
        assert!(open.next().await.is_some());
        hub.close();
        assert!(open.next().await.is_none());
        let mut later = Box::pin(hub.stream());
        assert!(later.next().await.is_none());
    }
}
