//! The async driver: goniod's protocol over any [`Transport`], implementing [`Goniometer`].
//!
//! One reader task owns the incoming byte stream. It cuts lines, checks CRCs, hands replies to
//! the request that owns the tag (a reply nobody waits for any more is *stale* and dropped),
//! broadcasts events, and feeds sweep samples to the running sweep task. Requests carry fresh
//! tags, wait with a timeout derived from the motion they cause, and are retried (bounded) only
//! when the verb is idempotent. After a device reset a recovery task re-enables CRC,
//! re-identifies and re-homes; a running sweep then resumes its segment where it was cut.
//!
//! - [`link`]: the shared state, the reader task, requests and replies, recovery;
//! - [`sweep`]: one running sweep, segment after segment, and how a segment is started again;
//! - [`segment`]: what arrives during one segment, in order, with gaps and resends.

mod link;
mod segment;
mod sweep;

use link::{reader, Inner, Settings};

use crate::device::geometry::AxisPositions;
use crate::device::goniometer::{
    DetectorInfo, DeviceError, DeviceEvent, DeviceIdentity, DeviceStatus, Goniometer, Kinematics,
    LampReading, RangeMode, Reading, SweepPath, SweepStream,
};
use crate::device::protocol::Command;
use crate::device::replies;
use crate::device::transport::Transport;
use futures::future::BoxFuture;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, RwLock};
use std::time::Duration;
use tokio::sync::{broadcast, watch};

/// Driver tuning. The defaults suit a pgII on a serial line.
#[derive(Clone, Debug)]
pub struct DriverConfig {
    /// Reply timeout of a request that causes no motion.
    pub reply_timeout: Duration,
    /// Extra attempts for idempotent verbs after a timeout or a checksum error.
    pub retries: u32,
    /// Ask the device for CRC-protected lines and reject unprotected ones.
    pub crc: bool,
    /// A sweep with no incoming line for this long checks the device's state.
    pub sweep_idle: Duration,
    /// Samples held while waiting for a missing one to be resent.
    pub reorder_window: usize,
}

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig {
            reply_timeout: Duration::from_millis(1000),
            retries: 3,
            crc: true,
            sweep_idle: Duration::from_millis(1500),
            reorder_window: 8192,
        }
    }
}

/// What the reader hands the running sweep.
/// The driver. Cheap to share: wrap it in an `Arc` (it is `Send + Sync`).
pub struct Driver {
    inner: Arc<Inner>,
    describe: String,
    /// The reader task owns the link; ending it closes the port.
    reader: tokio::task::JoinHandle<()>,
}

impl Drop for Driver {
    /// Closes the port with the driver: the reader task would otherwise keep the link (and
    /// the port's exclusive lock) open for ever, so a reconnect could never open it again.
    fn drop(&mut self) {
        self.reader.abort();
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn bad(verb: &str, e: impl std::fmt::Display) -> DeviceError {
    DeviceError::BadReply {
        verb: verb.to_string(),
        detail: e.to_string(),
    }
}

impl Driver {
    /// Opens `transport`, enables CRC (if configured), reads identity, limits, detector data
    /// and state. Does not home: call [`Goniometer::home`].
    pub async fn connect(
        transport: Box<dyn Transport>,
        cfg: DriverConfig,
    ) -> Result<Driver, DeviceError> {
        let describe = transport.describe();
        let link = transport.open()?;
        let (events, _) = broadcast::channel(1024);
        let (recovered, _) = watch::channel((0, true));
        let unknown = DeviceIdentity {
            vendor: String::new(),
            model: String::new(),
            serial: String::new(),
            firmware: String::new(),
            protocol: 0,
        };
        let inner = Arc::new(Inner {
            cfg,
            tx: link.tx.clone(),
            pending: Mutex::new(HashMap::new()),
            next_tag: AtomicU32::new(1),
            next_seq: AtomicU64::new(0),
            events,
            sweep_feed: Mutex::new(None),
            crc_active: AtomicBool::new(false),
            ready: AtomicBool::new(false),
            identity: RwLock::new(unknown),
            kinematics: RwLock::new(Kinematics {
                axes: vec![],
                daq_rate_hz: 0.0,
                settle_s: 0.0,
            }),
            detector: RwLock::new(DetectorInfo {
                gains: vec![],
                full_scale: 0.0,
                solid_angle_sr: 0.0,
                responsivity: 0.0,
                rel_noise: 0.0,
                dark_sd: 0.0,
                shadow_deg: 0.0,
            }),
            positions: Mutex::new(AxisPositions::from_array([0.0; 4])),
            recovered,
            settings: Mutex::new(Settings::default()),
        });
        let reader = tokio::spawn(reader(Arc::clone(&inner), link));
        if let Err(e) = inner.initialise().await {
            // Release the port at once, so the caller can try again.
            reader.abort();
            return Err(e);
        }
        inner.ready.store(true, Ordering::SeqCst);
        Ok(Driver {
            inner,
            describe,
            reader,
        })
    }

    /// The transport's description.
    pub fn describe(&self) -> &str {
        &self.describe
    }

    /// Requests waiting for a reply. Zero whenever the driver is idle: a reply that never
    /// came must not leave its tag behind (a long scan would grow the table without bound).
    pub fn pending_requests(&self) -> usize {
        lock(&self.inner.pending).len()
    }
}

impl Goniometer for Driver {
    fn identity(&self) -> DeviceIdentity {
        self.inner
            .identity
            .read()
            .map(|i| i.clone())
            .unwrap_or_else(|e| e.into_inner().clone())
    }

    fn kinematics(&self) -> Kinematics {
        self.inner
            .kinematics
            .read()
            .map(|k| k.clone())
            .unwrap_or_else(|e| e.into_inner().clone())
    }

    fn detector_info(&self) -> DetectorInfo {
        self.inner
            .detector
            .read()
            .map(|d| d.clone())
            .unwrap_or_else(|e| e.into_inner().clone())
    }

    fn home(&self) -> BoxFuture<'_, Result<(), DeviceError>> {
        Box::pin(self.inner.home())
    }

    fn move_to(&self, to: AxisPositions) -> BoxFuture<'_, Result<AxisPositions, DeviceError>> {
        Box::pin(self.inner.move_to(to))
    }

    fn status(&self) -> BoxFuture<'_, Result<DeviceStatus, DeviceError>> {
        Box::pin(async move { Ok(self.inner.status().await?.0) })
    }

    fn lamp(&self) -> BoxFuture<'_, Result<LampReading, DeviceError>> {
        Box::pin(self.inner.lamp())
    }

    fn set_shutter(&self, open: bool) -> BoxFuture<'_, Result<(), DeviceError>> {
        Box::pin(async move {
            let q = self.inner.quick();
            self.inner.request(Command::Shutter(open), q).await?;
            lock(&self.inner.settings).shutter_open = Some(open);
            Ok(())
        })
    }

    fn set_range(&self, mode: RangeMode) -> BoxFuture<'_, Result<(), DeviceError>> {
        Box::pin(async move {
            let q = self.inner.quick();
            self.inner.request(Command::Range(mode), q).await?;
            lock(&self.inner.settings).range = Some(mode);
            Ok(())
        })
    }

    fn set_integration(&self, ms: f64) -> BoxFuture<'_, Result<(), DeviceError>> {
        Box::pin(async move {
            if !(ms.is_finite() && ms > 0.0) {
                return Err(DeviceError::Invalid(format!("integration time {ms} ms")));
            }
            let q = self.inner.quick();
            self.inner.request(Command::Integration(ms), q).await?;
            lock(&self.inner.settings).integration_ms = Some(ms);
            Ok(())
        })
    }

    fn read(&self) -> BoxFuture<'_, Result<Reading, DeviceError>> {
        Box::pin(async move {
            // The integration time bounds how long the device may take: the one this driver
            // set, else the device's (one more round trip).
            let known = lock(&self.inner.settings).integration_ms;
            let int_ms = match known {
                Some(ms) => ms,
                None => match self.inner.status().await {
                    Ok((s, _)) => s.integration_ms,
                    Err(_) => 10_000.0,
                },
            };
            let wait = self.inner.quick() + Duration::from_secs_f64(int_ms.clamp(0.0, 1e7) / 1e3);
            self.inner
                .query(Command::Read, wait, replies::reading)
                .await
        })
    }

    fn sweep(&self, path: SweepPath) -> BoxFuture<'_, Result<SweepStream, DeviceError>> {
        Box::pin(sweep::start(Arc::clone(&self.inner), path))
    }

    fn stop(&self) -> BoxFuture<'_, Result<(), DeviceError>> {
        Box::pin(async move {
            let q = self.inner.quick();
            self.inner.request(Command::Stop, q).await.map(|_| ())
        })
    }

    fn subscribe(&self) -> broadcast::Receiver<DeviceEvent> {
        self.inner.events.subscribe()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::transport::MemoryTransport;

    /// A driver against a peer that never answers must fail with a timeout, not hang.
    #[tokio::test]
    async fn silent_device_times_out() {
        let (t, _peer) = MemoryTransport::pair();
        let cfg = DriverConfig {
            reply_timeout: Duration::from_millis(50),
            retries: 1,
            ..DriverConfig::default()
        };
        let r = Driver::connect(Box::new(t), cfg).await;
        match r {
            Err(DeviceError::Timeout { attempts, .. }) => assert_eq!(attempts, 2),
            Err(e) => panic!("unexpected error {e}"),
            Ok(_) => panic!("connected to a silent device"),
        }
    }
}
