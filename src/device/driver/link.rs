//! The driver's shared state and its link: the reader task that cuts and dispatches lines,
//! tagged requests with bounded retries, the waits motion allows, and recovery after a reset.

use super::{bad, lock, DriverConfig};
use crate::device::geometry::AxisPositions;
use crate::device::goniometer::{
    DetectorInfo, DeviceError, DeviceEvent, DeviceIdentity, DeviceStatus, Kinematics, LampReading,
    RangeMode,
};
use crate::device::protocol::{
    decode_line, encode, Command, ErrorCode, Event, Field, Frame, LineBuffer, Outcome, SampleFrame,
};
use crate::device::replies;
use crate::device::transport::Link;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::time::timeout;

/// What the reader hands the running sweep.
#[derive(Debug)]
pub(super) enum Feed {
    Sample(SampleFrame),
    End { segment: u32, count: u32 },
    Throttle,
    Reset,
}

pub(super) struct Inner {
    pub(super) cfg: DriverConfig,
    pub(super) tx: mpsc::Sender<Vec<u8>>,
    pub(super) pending: Mutex<HashMap<u32, oneshot::Sender<Outcome>>>,
    pub(super) next_tag: AtomicU32,
    /// Next unused sample sequence number. Every sweep takes a fresh range, so a sequence
    /// number names one sample of this session: a `RESEND` can never bring back a line of an
    /// earlier sweep under the same number (as it could if every sweep started at 0).
    pub(super) next_seq: AtomicU64,
    pub(super) events: broadcast::Sender<DeviceEvent>,
    pub(super) sweep_feed: Mutex<Option<mpsc::Sender<Feed>>>,
    /// CRC is on at the device, so unprotected lines are rejected.
    pub(super) crc_active: AtomicBool,
    /// Set once connected: a reset after that starts recovery.
    pub(super) ready: AtomicBool,
    pub(super) identity: RwLock<DeviceIdentity>,
    pub(super) kinematics: RwLock<Kinematics>,
    pub(super) detector: RwLock<DetectorInfo>,
    pub(super) positions: Mutex<AxisPositions>,
    /// Bumped after each recovery attempt, with its success.
    pub(super) recovered: watch::Sender<(u64, bool)>,
    /// Detector settings made through the driver, re-applied after a reset.
    pub(super) settings: Mutex<Settings>,
}

/// Settings a reset loses and recovery restores.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Settings {
    pub(super) shutter_open: Option<bool>,
    pub(super) range: Option<RangeMode>,
    pub(super) integration_ms: Option<f64>,
}

pub(super) async fn reader(inner: Arc<Inner>, mut link: Link) {
    let mut lines = LineBuffer::new();
    while let Some(chunk) = link.rx.recv().await {
        let bytes = match chunk {
            Ok(b) => b,
            Err(_) => break,
        };
        let mut frames = Vec::new();
        lines.push(&bytes, |l| match l {
            Ok(l) if l.iter().all(|b| b.is_ascii_whitespace()) => {}
            Ok(l) => frames.push(decode_line(l).map_err(|e| e.to_string())),
            Err(e) => frames.push(Err(e.to_string())),
        });
        for f in frames {
            inner.dispatch(f).await;
        }
    }
    // The link is gone: fail every waiting request now rather than at its timeout.
    lock(&inner.pending).clear();
    *lock(&inner.sweep_feed) = None;
}

impl Inner {
    pub(super) fn event(&self, e: DeviceEvent) {
        let _ = self.events.send(e);
    }

    pub(super) async fn feed(&self, f: Feed) {
        let tx = lock(&self.sweep_feed).clone();
        if let Some(tx) = tx {
            // Awaiting here is the back-pressure path: a slow sweep consumer slows the reader,
            // the OS buffer fills, and the device slows its sweep.
            let _ = tx.send(f).await;
        }
    }

    pub(super) async fn dispatch(self: &Arc<Self>, f: Result<(Frame, bool), String>) {
        let (frame, has_crc) = match f {
            Ok(x) => x,
            Err(e) => return self.event(DeviceEvent::BadLine(e)),
        };
        let unprotected_ok = matches!(frame, Frame::Event(Event::Reset));
        if self.crc_active.load(Ordering::SeqCst) && !has_crc && !unprotected_ok {
            return self.event(DeviceEvent::BadLine("line without CRC".into()));
        }
        match frame {
            Frame::Reply { tag, outcome } => {
                let waiter = lock(&self.pending).remove(&tag);
                match waiter {
                    Some(w) => {
                        let _ = w.send(outcome);
                    }
                    None => self.event(DeviceEvent::StaleReply { tag }),
                }
            }
            Frame::Sample(s) => self.feed(Feed::Sample(s)).await,
            Frame::Event(ev) => match ev {
                Event::Reset => {
                    self.crc_active.store(false, Ordering::SeqCst);
                    if self.ready.load(Ordering::SeqCst) {
                        self.feed(Feed::Reset).await;
                        tokio::spawn(Arc::clone(self).recover());
                    }
                }
                Event::MoveDone(p) => self.event(DeviceEvent::MoveDone(p)),
                Event::Limit(a) => self.event(DeviceEvent::LimitHit(a)),
                Event::Fault { code, text } => self.event(DeviceEvent::Fault { code, text }),
                Event::SweepEnd { segment, count, .. } => {
                    self.feed(Feed::End { segment, count }).await
                }
                Event::Throttle { segment } => {
                    self.event(DeviceEvent::Throttled { segment });
                    self.feed(Feed::Throttle).await
                }
            },
            Frame::Request { .. } => self.event(DeviceEvent::BadLine("request from device".into())),
        }
    }

    pub(super) fn tag(&self) -> u32 {
        loop {
            let t = self.next_tag.fetch_add(1, Ordering::SeqCst);
            if t != 0 {
                return t;
            }
        }
    }

    /// Sends a request and registers its tag; the receiver resolves with the reply.
    pub(super) async fn send(
        &self,
        cmd: &Command,
    ) -> Result<(u32, oneshot::Receiver<Outcome>), DeviceError> {
        let tag = self.tag();
        let (tx, rx) = oneshot::channel();
        lock(&self.pending).insert(tag, tx);
        let line = encode(
            &Frame::Request {
                tag,
                cmd: cmd.clone(),
            },
            self.cfg.crc,
        );
        if self.tx.send(line.into_bytes()).await.is_err() {
            lock(&self.pending).remove(&tag);
            return Err(DeviceError::Closed);
        }
        Ok((tag, rx))
    }

    /// One request with its timeout and, for idempotent verbs, bounded retries.
    pub(super) async fn request(
        &self,
        cmd: Command,
        wait: Duration,
    ) -> Result<Vec<Field>, DeviceError> {
        let verb = cmd.verb();
        let attempts = if cmd.idempotent() {
            1 + self.cfg.retries
        } else {
            1
        };
        for attempt in 1..=attempts {
            let (tag, rx) = self.send(&cmd).await?;
            match timeout(wait, rx).await {
                Ok(Ok(Outcome::Ok(fields))) => return Ok(fields),
                Ok(Ok(Outcome::Err { code, text })) => {
                    if code == ErrorCode::Checksum && attempt < attempts {
                        self.event(DeviceEvent::Retried {
                            verb: verb.into(),
                            attempt: attempt + 1,
                        });
                        continue;
                    }
                    return Err(DeviceError::Device {
                        verb: verb.into(),
                        code,
                        text,
                    });
                }
                Ok(Err(_)) => return Err(DeviceError::Closed),
                Err(_) => {
                    lock(&self.pending).remove(&tag);
                    if attempt < attempts {
                        self.event(DeviceEvent::Retried {
                            verb: verb.into(),
                            attempt: attempt + 1,
                        });
                    }
                }
            }
        }
        Err(DeviceError::Timeout {
            verb: verb.into(),
            timeout_ms: wait.as_millis() as u64,
            attempts,
        })
    }

    /// A request whose reply is parsed by `parse`. Without CRC a damaged reply can still
    /// decode (a field lost, a digit garbled) and then fails to parse: for an idempotent verb
    /// that is retried like a lost reply, within the same bound.
    pub(super) async fn query<T, E: std::fmt::Display>(
        &self,
        cmd: Command,
        wait: Duration,
        parse: impl Fn(&[Field]) -> Result<T, E>,
    ) -> Result<T, DeviceError> {
        let verb = cmd.verb();
        let attempts = if cmd.idempotent() {
            1 + self.cfg.retries
        } else {
            1
        };
        let mut attempt = 1;
        loop {
            let fields = self.request(cmd.clone(), wait).await?;
            match parse(&fields) {
                Ok(v) => return Ok(v),
                Err(e) if attempt < attempts => {
                    attempt += 1;
                    self.event(DeviceEvent::BadLine(format!("{verb} reply: {e}")));
                    self.event(DeviceEvent::Retried {
                        verb: verb.into(),
                        attempt,
                    });
                }
                Err(e) => return Err(bad(verb, e)),
            }
        }
    }

    pub(super) fn quick(&self) -> Duration {
        self.cfg.reply_timeout
    }

    /// Timeout for a move: 1.5 × the kinematic duration plus the reply allowance.
    pub(super) fn move_wait(&self, from: AxisPositions, to: AxisPositions) -> Duration {
        let t = self
            .kinematics
            .read()
            .map(|k| k.move_time(from, to))
            .unwrap_or(60.0);
        self.cfg.reply_timeout + Duration::from_secs_f64(1.5 * t.clamp(0.0, 3600.0))
    }

    /// Timeout for homing: the longest full-range travel, plus a 1 s switch search, × 1.5.
    pub(super) fn home_wait(&self) -> Duration {
        let t = self
            .kinematics
            .read()
            .map(|k| {
                k.axes
                    .iter()
                    .map(|l| l.move_time(l.max - l.min))
                    .fold(0.0, f64::max)
                    + 1.0
                    + k.settle_s
            })
            .unwrap_or(60.0);
        self.cfg.reply_timeout + Duration::from_secs_f64(1.5 * t.clamp(0.0, 3600.0))
    }

    pub(super) async fn initialise(&self) -> Result<(), DeviceError> {
        if self.cfg.crc {
            self.request(Command::Crc(true), self.quick()).await?;
            self.crc_active.store(true, Ordering::SeqCst);
        }
        let q = self.quick();
        let id = self.query(Command::Identify, q, replies::identity).await?;
        let k = self.query(Command::Limits, q, replies::kinematics).await?;
        let d = self.query(Command::Detector, q, replies::detector).await?;
        let (s, _) = self.query(Command::Status, q, replies::status).await?;
        if let Ok(mut w) = self.identity.write() {
            *w = id;
        }
        if let Ok(mut w) = self.kinematics.write() {
            *w = k;
        }
        if let Ok(mut w) = self.detector.write() {
            *w = d;
        }
        *lock(&self.positions) = s.positions;
        Ok(())
    }

    /// After a reset: CRC on, same identity, home. Reports the outcome as an event.
    pub(super) async fn recover(self: Arc<Self>) {
        let result = async {
            if self.cfg.crc {
                self.request(Command::Crc(true), self.quick()).await?;
                self.crc_active.store(true, Ordering::SeqCst);
            }
            let id = self
                .query(Command::Identify, self.quick(), replies::identity)
                .await?;
            let known = self
                .identity
                .read()
                .map(|i| i.serial.clone())
                .unwrap_or_default();
            if id.serial != known {
                return Err(DeviceError::ResetUnrecovered(format!(
                    "device serial changed from {known} to {}",
                    id.serial
                )));
            }
            self.home().await?;
            // The reset closed the shutter and reset range and integration: restore them.
            let st = *lock(&self.settings);
            let q = self.quick();
            if let Some(open) = st.shutter_open {
                self.request(Command::Shutter(open), q).await?;
            }
            if let Some(r) = st.range {
                self.request(Command::Range(r), q).await?;
            }
            if let Some(ms) = st.integration_ms {
                self.request(Command::Integration(ms), q).await?;
            }
            Ok(())
        }
        .await;
        let ok = result.is_ok();
        if let Err(e) = &result {
            self.event(DeviceEvent::Fault {
                code: ErrorCode::Busy,
                text: format!("recovery after reset failed: {e}"),
            });
        }
        self.event(DeviceEvent::Reset { recovered: ok });
        self.recovered.send_modify(|(g, o)| {
            *g += 1;
            *o = ok;
        });
    }

    pub(super) async fn home(&self) -> Result<(), DeviceError> {
        self.request(Command::Home, self.home_wait()).await?;
        let (s, _) = self
            .query(Command::Status, self.quick(), replies::status)
            .await?;
        *lock(&self.positions) = s.positions;
        Ok(())
    }

    pub(super) async fn move_to(&self, to: AxisPositions) -> Result<AxisPositions, DeviceError> {
        if to.to_array().iter().any(|v| !v.is_finite()) {
            return Err(DeviceError::Invalid(format!("non-finite target {to:?}")));
        }
        let from = *lock(&self.positions);
        let wait = self.move_wait(from, to);
        let p = self
            .query(Command::Move(to), wait, replies::positions)
            .await?;
        *lock(&self.positions) = p;
        Ok(p)
    }

    pub(super) async fn status(&self) -> Result<(DeviceStatus, bool), DeviceError> {
        self.query(Command::Status, self.quick(), replies::status)
            .await
    }

    pub(super) async fn lamp(&self) -> Result<LampReading, DeviceError> {
        self.query(Command::Lamp, self.quick(), replies::lamp).await
    }
}
