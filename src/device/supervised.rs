//! A goniometer that survives its link: connects in the background, retries with backoff
//! while the instrument is missing, and reconnects when the link is lost.
//!
//! The daemon's run engine and API hold one [`Supervised`] for the daemon's whole life. While
//! no link is up every call fails at once with [`DeviceError::Transport`] naming the last
//! connection error, which the engine treats as lost communication (the scan is suspended and
//! probed until the device answers again); [`Supervised::availability`] says
//! `unavailable (retrying)` with the cause and the next attempt. A call that finds the link
//! closed ([`DeviceError::Closed`]: the serial line or the simulator went away) drops that
//! link and wakes the connector.

use super::geometry::AxisPositions;
use super::goniometer::{
    DetectorInfo, DeviceError, DeviceEvent, DeviceIdentity, DeviceStatus, Goniometer, Kinematics,
    LampReading, RangeMode, Reading, SweepPath, SweepStream,
};
use futures::future::BoxFuture;
use serde::Serialize;
use std::sync::{Arc, RwLock};
use std::time::Duration;
use tokio::sync::{broadcast, watch, Notify};

/// Makes one connection attempt: the device, and whatever must live as long as it (the
/// simulator process behind a pty).
pub type Connector = Arc<
    dyn Fn() -> BoxFuture<
            'static,
            Result<(Arc<dyn Goniometer>, Option<Box<dyn Send + Sync>>), String>,
        > + Send
        + Sync,
>;

/// Whether the instrument can be reached.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum Availability {
    /// The first attempt is under way.
    Connecting,
    Connected,
    /// The last attempt failed (or the link was lost); another follows after `retry_in_s`.
    Unavailable {
        error: String,
        attempts: u32,
        retry_in_s: f64,
    },
}

impl Availability {
    /// The word the API and console show.
    pub fn label(&self) -> &'static str {
        match self {
            Availability::Connecting => "connecting",
            Availability::Connected => "connected",
            Availability::Unavailable { .. } => "unavailable (retrying)",
        }
    }
}

/// How often an idle link is checked.
const HEARTBEAT: Duration = Duration::from_secs(2);

/// Backoff between connection attempts.
pub use crate::backoff::Backoff;

struct Link {
    dev: Arc<dyn Goniometer>,
    _keep: Option<Box<dyn Send + Sync>>,
    generation: u64,
}

/// See the module doc.
pub struct Supervised {
    link: RwLock<Option<Arc<Link>>>,
    /// Identity, kinematics and detector of the last device seen (nominal before the first).
    cached: RwLock<(DeviceIdentity, Kinematics, DetectorInfo)>,
    availability: watch::Sender<Availability>,
    events: broadcast::Sender<DeviceEvent>,
    lost: Arc<Notify>,
}

fn read<T: Clone>(l: &RwLock<T>) -> T {
    match l.read() {
        Ok(g) => g.clone(),
        Err(e) => e.into_inner().clone(),
    }
}

impl Supervised {
    /// Starts connecting in the background (on the current tokio runtime) and returns at
    /// once. `nominal` stands in for the device's identity, kinematics and detector until a
    /// device has answered.
    pub fn start(
        connector: Connector,
        nominal: (DeviceIdentity, Kinematics, DetectorInfo),
        backoff: Backoff,
    ) -> Arc<Supervised> {
        let (availability, _) = watch::channel(Availability::Connecting);
        let (events, _) = broadcast::channel(1024);
        let me = Arc::new(Supervised {
            link: RwLock::new(None),
            cached: RwLock::new(nominal),
            availability,
            events,
            lost: Arc::new(Notify::new()),
        });
        let weak = Arc::downgrade(&me);
        tokio::spawn(async move {
            let mut attempts = 0u32;
            let mut delay = backoff.first;
            let mut generation = 0u64;
            loop {
                let Some(me) = weak.upgrade() else { return };
                let link = me.link.read().ok().and_then(|l| l.clone());
                if let Some(link) = link {
                    // Wait until a call reports the link closed; while nobody calls, a status
                    // query now and then notices a link that went away unseen.
                    let lost = me.lost.clone();
                    drop(me);
                    tokio::select! {
                        _ = lost.notified() => {
                            // A lost link is tried again after the first backoff step, not
                            // at once: what broke it may take a moment to go away.
                            tokio::time::sleep(backoff.first).await;
                        }
                        _ = tokio::time::sleep(HEARTBEAT) => {
                            let probe = tokio::time::timeout(HEARTBEAT, link.dev.status()).await;
                            if let Ok(Err(e @ DeviceError::Closed)) = probe {
                                if let Some(me) = weak.upgrade() {
                                    me.drop_link(&link, &e);
                                }
                                tokio::time::sleep(backoff.first).await;
                            }
                        }
                    }
                    continue;
                }
                match connector().await {
                    Ok((dev, keep)) => {
                        generation += 1;
                        attempts = 0;
                        delay = backoff.first;
                        if let Ok(mut c) = me.cached.write() {
                            *c = (dev.identity(), dev.kinematics(), dev.detector_info());
                        }
                        me.forward_events(dev.as_ref());
                        if let Ok(mut l) = me.link.write() {
                            *l = Some(Arc::new(Link {
                                dev,
                                _keep: keep,
                                generation,
                            }));
                        }
                        tracing::info!("device connected");
                        me.availability.send_replace(Availability::Connected);
                    }
                    Err(error) => {
                        attempts += 1;
                        tracing::warn!(attempts, retry_in_s = delay.as_secs_f64(), %error, "device unavailable; retrying");
                        me.availability.send_replace(Availability::Unavailable {
                            error,
                            attempts,
                            retry_in_s: delay.as_secs_f64(),
                        });
                        drop(me);
                        tokio::time::sleep(delay).await;
                        delay = backoff.after(delay);
                    }
                }
            }
        });
        me
    }

    /// Connection state, updated at every attempt.
    pub fn availability(&self) -> watch::Receiver<Availability> {
        self.availability.subscribe()
    }

    /// Forwards the device's own events to this wrapper's subscribers.
    fn forward_events(&self, dev: &dyn Goniometer) {
        let mut rx = dev.subscribe();
        let tx = self.events.clone();
        tokio::spawn(async move {
            loop {
                match rx.recv().await {
                    Ok(ev) => {
                        let _ = tx.send(ev);
                    }
                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(_) => return,
                }
            }
        });
    }

    fn current(&self) -> Result<Arc<Link>, DeviceError> {
        if let Some(l) = read(&self.link) {
            return Ok(l);
        }
        Err(DeviceError::Transport(match &*self.availability.borrow() {
            Availability::Unavailable { error, .. } => format!("device unavailable: {error}"),
            _ => "device not connected yet".to_string(),
        }))
    }

    /// Drops `link` if it is still the current one and wakes the connector.
    fn drop_link(&self, link: &Link, why: &DeviceError) {
        let mut dropped = false;
        if let Ok(mut l) = self.link.write() {
            if l.as_ref().is_some_and(|c| c.generation == link.generation) {
                *l = None;
                dropped = true;
            }
        }
        if dropped {
            tracing::warn!(error = %why, "device link lost; reconnecting");
            self.availability.send_replace(Availability::Unavailable {
                error: format!("link lost: {why}"),
                attempts: 0,
                retry_in_s: 0.5,
            });
            self.lost.notify_one();
        }
    }

    /// Runs one call on the current link, noticing a closed link.
    fn call<'a, T: Send + 'a>(
        &'a self,
        f: impl FnOnce(Arc<dyn Goniometer>) -> BoxFuture<'a, Result<T, DeviceError>> + Send + 'a,
    ) -> BoxFuture<'a, Result<T, DeviceError>> {
        Box::pin(async move {
            let link = self.current()?;
            let r = f(link.dev.clone()).await;
            if let Err(e @ DeviceError::Closed) = &r {
                self.drop_link(&link, e);
            }
            r
        })
    }
}

impl Goniometer for Supervised {
    fn identity(&self) -> DeviceIdentity {
        read(&self.cached).0
    }
    fn kinematics(&self) -> Kinematics {
        read(&self.cached).1
    }
    fn detector_info(&self) -> DetectorInfo {
        read(&self.cached).2
    }
    fn home(&self) -> BoxFuture<'_, Result<(), DeviceError>> {
        self.call(|d| Box::pin(async move { d.home().await }))
    }
    fn move_to(&self, to: AxisPositions) -> BoxFuture<'_, Result<AxisPositions, DeviceError>> {
        self.call(move |d| Box::pin(async move { d.move_to(to).await }))
    }
    fn status(&self) -> BoxFuture<'_, Result<DeviceStatus, DeviceError>> {
        self.call(|d| Box::pin(async move { d.status().await }))
    }
    fn lamp(&self) -> BoxFuture<'_, Result<LampReading, DeviceError>> {
        self.call(|d| Box::pin(async move { d.lamp().await }))
    }
    fn set_shutter(&self, open: bool) -> BoxFuture<'_, Result<(), DeviceError>> {
        self.call(move |d| Box::pin(async move { d.set_shutter(open).await }))
    }
    fn set_range(&self, mode: RangeMode) -> BoxFuture<'_, Result<(), DeviceError>> {
        self.call(move |d| Box::pin(async move { d.set_range(mode).await }))
    }
    fn set_integration(&self, ms: f64) -> BoxFuture<'_, Result<(), DeviceError>> {
        self.call(move |d| Box::pin(async move { d.set_integration(ms).await }))
    }
    fn read(&self) -> BoxFuture<'_, Result<Reading, DeviceError>> {
        self.call(|d| Box::pin(async move { d.read().await }))
    }
    fn sweep(&self, path: SweepPath) -> BoxFuture<'_, Result<SweepStream, DeviceError>> {
        self.call(move |d| Box::pin(async move { d.sweep(path).await }))
    }
    fn stop(&self) -> BoxFuture<'_, Result<(), DeviceError>> {
        self.call(|d| Box::pin(async move { d.stop().await }))
    }
    fn subscribe(&self) -> broadcast::Receiver<DeviceEvent> {
        self.events.subscribe()
    }
}
