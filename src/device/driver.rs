//! The async driver: goniod's protocol over any [`Transport`], implementing [`Goniometer`].
//!
//! One reader task owns the incoming byte stream. It cuts lines, checks CRCs, hands replies to
//! the request that owns the tag (a reply nobody waits for any more is *stale* and dropped),
//! broadcasts events, and feeds sweep samples to the running sweep task. Requests carry fresh
//! tags, wait with a timeout derived from the motion they cause, and are retried (bounded) only
//! when the verb is idempotent. After a device reset a recovery task re-enables CRC,
//! re-identifies and re-homes; a running sweep then resumes its segment where it was cut.

use crate::device::geometry::{AxisPositions, SamplePose};
use crate::device::goniometer::{
    DetectorInfo, DeviceError, DeviceEvent, DeviceIdentity, DeviceStatus, Goniometer, Kinematics,
    LampReading, RangeMode, RawSample, Reading, SweepEvent, SweepPath, SweepStream,
};
use crate::device::protocol::{
    decode_line, encode, Command, ErrorCode, Event, Field, Frame, LineBuffer, Outcome, SampleFrame,
    SweepCmd,
};
use crate::device::replies;
use crate::device::transport::{Link, Transport};
use futures::future::BoxFuture;
use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, RwLock};
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::time::{timeout, Instant};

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
#[derive(Debug)]
enum Feed {
    Sample(SampleFrame),
    End { segment: u32, count: u32 },
    Throttle,
    Reset,
}

struct Inner {
    cfg: DriverConfig,
    tx: mpsc::Sender<Vec<u8>>,
    pending: Mutex<HashMap<u32, oneshot::Sender<Outcome>>>,
    next_tag: AtomicU32,
    /// Next unused sample sequence number. Every sweep takes a fresh range, so a sequence
    /// number names one sample of this session: a `RESEND` can never bring back a line of an
    /// earlier sweep under the same number (as it could if every sweep started at 0).
    next_seq: AtomicU64,
    events: broadcast::Sender<DeviceEvent>,
    sweep_feed: Mutex<Option<mpsc::Sender<Feed>>>,
    /// CRC is on at the device, so unprotected lines are rejected.
    crc_active: AtomicBool,
    /// Set once connected: a reset after that starts recovery.
    ready: AtomicBool,
    identity: RwLock<DeviceIdentity>,
    kinematics: RwLock<Kinematics>,
    detector: RwLock<DetectorInfo>,
    positions: Mutex<AxisPositions>,
    /// Bumped after each recovery attempt, with its success.
    recovered: watch::Sender<(u64, bool)>,
    /// Detector settings made through the driver, re-applied after a reset.
    settings: Mutex<Settings>,
}

/// Settings a reset loses and recovery restores.
#[derive(Clone, Copy, Debug, Default)]
struct Settings {
    shutter_open: Option<bool>,
    range: Option<RangeMode>,
    integration_ms: Option<f64>,
}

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

async fn reader(inner: Arc<Inner>, mut link: Link) {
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
    fn event(&self, e: DeviceEvent) {
        let _ = self.events.send(e);
    }

    async fn feed(&self, f: Feed) {
        let tx = lock(&self.sweep_feed).clone();
        if let Some(tx) = tx {
            // Awaiting here is the back-pressure path: a slow sweep consumer slows the reader,
            // the OS buffer fills, and the device slows its sweep.
            let _ = tx.send(f).await;
        }
    }

    async fn dispatch(self: &Arc<Self>, f: Result<(Frame, bool), String>) {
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

    fn tag(&self) -> u32 {
        loop {
            let t = self.next_tag.fetch_add(1, Ordering::SeqCst);
            if t != 0 {
                return t;
            }
        }
    }

    /// Sends a request and registers its tag; the receiver resolves with the reply.
    async fn send(&self, cmd: &Command) -> Result<(u32, oneshot::Receiver<Outcome>), DeviceError> {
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
    async fn request(&self, cmd: Command, wait: Duration) -> Result<Vec<Field>, DeviceError> {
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
    async fn query<T, E: std::fmt::Display>(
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

    fn quick(&self) -> Duration {
        self.cfg.reply_timeout
    }

    /// Timeout for a move: 1.5 × the kinematic duration plus the reply allowance.
    fn move_wait(&self, from: AxisPositions, to: AxisPositions) -> Duration {
        let t = self
            .kinematics
            .read()
            .map(|k| k.move_time(from, to))
            .unwrap_or(60.0);
        self.cfg.reply_timeout + Duration::from_secs_f64(1.5 * t.clamp(0.0, 3600.0))
    }

    /// Timeout for homing: the longest full-range travel, plus a 1 s switch search, × 1.5.
    fn home_wait(&self) -> Duration {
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

    async fn initialise(&self) -> Result<(), DeviceError> {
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
    async fn recover(self: Arc<Self>) {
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

    async fn home(&self) -> Result<(), DeviceError> {
        self.request(Command::Home, self.home_wait()).await?;
        let (s, _) = self
            .query(Command::Status, self.quick(), replies::status)
            .await?;
        *lock(&self.positions) = s.positions;
        Ok(())
    }

    async fn move_to(&self, to: AxisPositions) -> Result<AxisPositions, DeviceError> {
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

    async fn status(&self) -> Result<(DeviceStatus, bool), DeviceError> {
        self.query(Command::Status, self.quick(), replies::status)
            .await
    }

    async fn lamp(&self) -> Result<LampReading, DeviceError> {
        self.query(Command::Lamp, self.quick(), replies::lamp).await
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
        Box::pin(async move {
            validate_path(&path)?;
            let inner = Arc::clone(&self.inner);
            let (feed_tx, feed_rx) = mpsc::channel(4096);
            // One sweep at a time. A sweep whose stream was just dropped ends at once but may
            // still be stopping the device: wait for it (bounded) rather than have its STOP cut
            // this sweep's first move, or call this one a second sweep.
            let free_by = Instant::now() + (2 + inner.cfg.retries) * inner.quick();
            let mut feed_tx = Some(feed_tx);
            loop {
                {
                    let mut f = lock(&inner.sweep_feed);
                    if f.is_none() {
                        *f = feed_tx.take();
                        break;
                    }
                }
                if Instant::now() >= free_by {
                    return Err(DeviceError::Invalid("a sweep is already running".into()));
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            // Put the sample in place and the head at the first segment's start.
            let first = AxisPositions {
                sample: path.sample,
                detector: path.segments[0].from,
            };
            let lamp_start = match async {
                // The engine has usually put the head there already: a second MOVE would
                // cost a round trip and a settle per segment for nothing.
                if *lock(&inner.positions) != first {
                    inner.move_to(first).await?;
                }
                inner.lamp().await
            }
            .await
            {
                Ok(l) => l.current_a,
                Err(e) => {
                    *lock(&inner.sweep_feed) = None;
                    return Err(e);
                }
            };
            let total: u64 = path
                .segments
                .iter()
                .map(|s| s.sample_count(path.rate_hz) as u64)
                .sum();
            let seq_origin = inner.next_seq.fetch_add(total, Ordering::SeqCst);
            let (out_tx, out_rx) = mpsc::channel(1024);
            tokio::spawn(async move {
                let mut run = SweepRun {
                    inner: Arc::clone(&inner),
                    path,
                    feed: feed_rx,
                    out: out_tx.clone(),
                    delivered: 0,
                    seq_origin,
                };
                let result = run.run(lamp_start).await;
                match result {
                    Err(_) if out_tx.is_closed() => {
                        // Nobody listens any more: do not leave the head sweeping. The slot is
                        // freed after the STOP, so it cannot cut the next sweep's moves.
                        let q = inner.quick();
                        let _ = inner.request(Command::Stop, q).await;
                        *lock(&inner.sweep_feed) = None;
                    }
                    Err(e) => {
                        *lock(&inner.sweep_feed) = None;
                        let _ = out_tx.send(Err(e)).await;
                    }
                    Ok(()) => *lock(&inner.sweep_feed) = None,
                }
            });
            Ok(SweepStream::new(out_rx))
        })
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

fn validate_path(p: &SweepPath) -> Result<(), DeviceError> {
    if p.segments.is_empty() {
        return Err(DeviceError::Invalid("sweep path has no segments".into()));
    }
    if !(p.rate_hz.is_finite() && p.rate_hz > 0.0) {
        return Err(DeviceError::Invalid(format!("sweep rate {} Hz", p.rate_hz)));
    }
    for (k, s) in p.segments.iter().enumerate() {
        let ok = [
            s.from.theta,
            s.from.phi,
            s.to.theta,
            s.to.phi,
            s.speed_deg_s,
        ]
        .iter()
        .all(|v| v.is_finite())
            && s.speed_deg_s > 0.0;
        if !ok {
            return Err(DeviceError::Invalid(format!(
                "segment {k}: non-finite position or non-positive speed"
            )));
        }
    }
    Ok(())
}

/// One running sweep: ordering, gap recovery, reset recovery.
struct SweepRun {
    inner: Arc<Inner>,
    path: SweepPath,
    feed: mpsc::Receiver<Feed>,
    out: mpsc::Sender<Result<SweepEvent, DeviceError>>,
    delivered: u64,
    /// Wire sequence number of the sweep's first sample; the stream counts from 0.
    seq_origin: u64,
}

/// Per-segment bookkeeping.
struct Seg {
    index: u32,
    count: u32,
    /// Next index to deliver.
    next: u32,
    /// Sequence number of index 0 of this segment.
    seq_base: u64,
    held: BTreeMap<u32, SampleFrame>,
    end: Option<u32>,
    /// A resend in flight: (first index, count, tag, reply deadline, reply).
    resend: Option<(u32, u32, u32, Instant, oneshot::Receiver<Outcome>)>,
    /// After a resend was accepted: no new one before this instant, so the resent lines
    /// have time to arrive.
    resend_quiet_until: Option<Instant>,
    /// Last index of the accepted resend.
    resend_last: Option<u32>,
    /// Reply to the SWEEP request (tag, receiver), until it arrives.
    start_reply: Option<(u32, oneshot::Receiver<Outcome>)>,
    /// Times the segment was stopped and started again at `next` (see `restart`).
    restarts: u32,
    /// `next` when the last restart began: a restart that got further resets the count,
    /// so only restarts that make no progress use up [`MAX_RESTARTS`].
    restarted_at: u32,
    /// END lines still to come from sweeps stopped for a restart.
    stale_ends: u32,
}

impl Seg {
    /// Whether another restart is allowed: it got further since the last one, or fewer than
    /// [`MAX_RESTARTS`] restarts in a row made no progress.
    fn may_restart(&self) -> bool {
        self.next > self.restarted_at || self.restarts < MAX_RESTARTS
    }
}

impl Seg {
    /// Gives up on the SWEEP reply and any RESEND reply still awaited, and removes their tags
    /// from the driver's table: a reply that was lost must not leave its entry behind.
    fn forget_replies(&mut self, inner: &Inner) {
        let mut pending = lock(&inner.pending);
        if let Some((tag, _)) = self.start_reply.take() {
            pending.remove(&tag);
        }
        if let Some((_, _, tag, _, _)) = self.resend.take() {
            pending.remove(&tag);
        }
    }
}

impl SweepRun {
    async fn emit(&mut self, e: SweepEvent) -> Result<(), DeviceError> {
        self.out
            .send(Ok(e))
            .await
            .map_err(|_| DeviceError::Stopped("sweep stream dropped".into()))
    }

    fn to_raw(&self, f: &SampleFrame) -> RawSample {
        let det = f.detector();
        let pose: SamplePose = self.path.sample;
        RawSample {
            seq: f.seq - self.seq_origin,
            segment: f.segment,
            index: f.index,
            time_s: f.time_us as f64 / 1e6,
            detector: det,
            outgoing: pose.to_sample(det.lab_dir()).angles(),
            signal: f.counts(),
            range: f.range,
            status: f.status,
        }
    }

    async fn start_segment(&self, seg: &mut Seg) -> Result<(), DeviceError> {
        let s = self.path.segments[seg.index as usize];
        let cmd = Command::Sweep(SweepCmd {
            plan: self.path.plan,
            segment: seg.index,
            path: s,
            rate_hz: self.path.rate_hz,
            start: seg.next,
            seq0: seg.seq_base + seg.next as u64,
        });
        let (tag, rx) = self.inner.send(&cmd).await?;
        seg.start_reply = Some((tag, rx));
        Ok(())
    }

    async fn run(&mut self, lamp_start: f64) -> Result<(), DeviceError> {
        let mut seq_base = self.seq_origin;
        for k in 0..self.path.segments.len() {
            let count = self.path.segments[k].sample_count(self.path.rate_hz);
            let mut seg = Seg {
                index: k as u32,
                count,
                next: 0,
                seq_base,
                held: BTreeMap::new(),
                end: None,
                resend: None,
                resend_quiet_until: None,
                resend_last: None,
                start_reply: None,
                restarts: 0,
                restarted_at: 0,
                stale_ends: 0,
            };
            let r = self.run_segment(&mut seg).await;
            seg.forget_replies(&self.inner);
            r?;
            seq_base += count as u64;
        }
        let lamp_end = self.inner.lamp().await?.current_a;
        if lamp_start > 0.0 && ((lamp_end - lamp_start) / lamp_start).abs() > 0.01 {
            self.inner.event(DeviceEvent::LampDrift {
                start_a: lamp_start,
                end_a: lamp_end,
            });
        }
        let samples = self.delivered;
        self.emit(SweepEvent::End {
            samples,
            lamp_start_a: lamp_start,
            lamp_end_a: lamp_end,
        })
        .await
    }

    /// Delivers held samples in order; returns when the next one is missing.
    async fn flush(&mut self, seg: &mut Seg) -> Result<(), DeviceError> {
        while let Some(f) = seg.held.remove(&seg.next) {
            let raw = self.to_raw(&f);
            self.emit(SweepEvent::Sample(raw)).await?;
            self.delivered += 1;
            seg.next += 1;
        }
        Ok(())
    }

    /// Asks for every sample missing between `seg.next` and the last held one (or the segment
    /// end once the device has finished it), in one request: held samples inside the range come
    /// again and are dropped as duplicates, which costs bytes but never a round trip per gap.
    async fn request_missing(&mut self, seg: &mut Seg) -> Result<(), DeviceError> {
        let upto = if seg.end.is_some() {
            seg.count
        } else {
            seg.held.keys().next_back().copied().unwrap_or(seg.next)
        };
        if seg.resend.is_some() || upto <= seg.next {
            return Ok(());
        }
        if seg.resend_quiet_until.is_some_and(|t| Instant::now() < t) {
            return Ok(());
        }
        let count = (upto - seg.next).min(4096);
        let (tag, rx) = self
            .inner
            .send(&Command::Resend {
                seq: seg.seq_base + seg.next as u64,
                count,
            })
            .await?;
        let deadline = Instant::now() + self.inner.cfg.reply_timeout;
        seg.resend = Some((seg.next, count, tag, deadline, rx));
        Ok(())
    }

    async fn declare_gap(
        &mut self,
        seg: &mut Seg,
        first: u32,
        count: u32,
    ) -> Result<(), DeviceError> {
        if seg.next == first {
            seg.next = first + count;
            self.emit(SweepEvent::Gap {
                segment: seg.index,
                first,
                count,
            })
            .await?;
        }
        self.flush(seg).await
    }

    /// How long the rest of a segment may take before the driver checks on it: the run-up
    /// move, the remaining samples at the sweep rate, 50 % margin, and two idle periods.
    fn segment_budget(&self, seg: &Seg) -> Duration {
        let start = AxisPositions {
            sample: self.path.sample,
            detector: self.path.segments[seg.index as usize].from,
        };
        let here = *lock(&self.inner.positions);
        let run_up = self.inner.move_wait(here, start);
        let left = seg.count.saturating_sub(seg.next) as f64 / self.path.rate_hz;
        run_up + Duration::from_secs_f64(1.5 * left.clamp(0.0, 1e6)) + 2 * self.inner.cfg.sweep_idle
    }

    async fn run_segment(&mut self, seg: &mut Seg) -> Result<(), DeviceError> {
        self.start_segment(seg).await?;
        let idle = self.inner.cfg.sweep_idle;
        let mut deadline = Instant::now() + self.segment_budget(seg);
        let mut quiet_checks = 0u32;
        // The segment as a whole: past this the device is asked whether it is still sweeping
        // (see the last branch below). Lines that keep arriving (resent duplicates, stale
        // samples) reset the idle deadline but never this one.
        let mut seg_deadline = deadline;
        let mut next_at_check = seg.next;
        loop {
            if seg.next >= seg.count && seg.end.is_some() {
                break;
            }
            let start_reply = async {
                match seg.start_reply.as_mut() {
                    Some((_, rx)) => rx.await.ok(),
                    None => std::future::pending().await,
                }
            };
            // `None`: the reply timed out (a damaged line); `Some(None)`: the link closed.
            let resend_reply = async {
                match seg.resend.as_mut() {
                    Some((_, _, _, deadline, rx)) => tokio::time::timeout_at(*deadline, rx)
                        .await
                        .ok()
                        .map(|r| r.ok()),
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                biased;
                _ = self.out.closed() => {
                    // Nobody reads the stream any more: end now (the caller stops the device)
                    // instead of waiting for the next sample to find out.
                    return Err(DeviceError::Stopped("sweep stream dropped".into()));
                }
                r = start_reply => {
                    seg.start_reply = None;
                    match r {
                        Some(Outcome::Ok(_)) => {}
                        Some(Outcome::Err { code: ErrorCode::Busy, .. })
                            if seg.may_restart() =>
                        {
                            // The device still ran an earlier sweep of this segment (a STOP
                            // and a restart crossed its end on the wire): stop it and sweep
                            // again from the first sample not delivered.
                            let (_, sweeping) = self.inner.status().await?;
                            self.restart(seg, sweeping).await?;
                            seg_deadline = Instant::now() + self.segment_budget(seg);
                            next_at_check = seg.next;
                        }
                        Some(Outcome::Err { code, text }) => {
                            return Err(DeviceError::Device { verb: "SWEEP".into(), code, text });
                        }
                        None => return Err(DeviceError::Closed),
                    }
                }
                r = resend_reply => {
                    let Some((first, count, tag, _, _)) = seg.resend.take() else { continue };
                    match r {
                        Some(Some(Outcome::Ok(_))) => {
                            seg.resend_quiet_until = Some(Instant::now() + self.inner.cfg.reply_timeout);
                            seg.resend_last = Some(first + count - 1);
                        }
                        Some(Some(Outcome::Err { code: ErrorCode::Gone, .. })) => {
                            if seg.may_restart() {
                                // Out of the replay buffer, but not lost: measure them again
                                // by sweeping on from the first missing index.
                                let (_, sweeping) = self.inner.status().await?;
                                self.restart(seg, sweeping).await?;
                                seg_deadline = Instant::now() + self.segment_budget(seg);
                                next_at_check = seg.next;
                            } else {
                                self.declare_gap(seg, first, count).await?;
                            }
                        }
                        Some(Some(Outcome::Err { code, text })) => {
                            return Err(DeviceError::Device { verb: "RESEND".into(), code, text });
                        }
                        Some(None) => return Err(DeviceError::Closed),
                        None => {
                            // Reply lost: forget the tag and ask again (RESEND is idempotent).
                            lock(&self.inner.pending).remove(&tag);
                            self.inner.event(DeviceEvent::Retried { verb: "RESEND".into(), attempt: 2 });
                            self.request_missing(seg).await?;
                        }
                    }
                }
                f = self.feed.recv() => {
                    let Some(f) = f else { return Err(DeviceError::Closed) };
                    deadline = Instant::now() + idle;
                    quiet_checks = 0;
                    match f {
                        Feed::Sample(s)
                            if s.segment == seg.index
                                && s.index < seg.count
                                && s.seq == seg.seq_base + s.index as u64 =>
                        {
                            if s.index >= seg.next && !seg.held.contains_key(&s.index) {
                                if seg.held.len() >= self.inner.cfg.reorder_window {
                                    // Cannot hold more: what is missing before the window is
                                    // declared a gap rather than stalling the sweep.
                                    let first_held = seg.held.keys().next().copied().unwrap_or(seg.next);
                                    let n = first_held - seg.next;
                                    let first = seg.next;
                                    self.declare_gap(seg, first, n).await?;
                                }
                                seg.held.insert(s.index, s);
                                self.flush(seg).await?;
                                if seg.resend_last.is_some_and(|last| s.index >= last) {
                                    // The resent range has been through: ask again at once if
                                    // anything is still missing.
                                    seg.resend_last = None;
                                    seg.resend_quiet_until = None;
                                }
                                self.request_missing(seg).await?;
                            }
                            // else: a duplicate (resend overlap or resumed segment), dropped.
                        }
                        // Stale (an earlier segment or sweep) or damaged beyond recognition.
                        Feed::Sample(_) => {}
                        Feed::End { segment, count } if segment == seg.index => {
                            if count < seg.count && seg.stale_ends > 0 {
                                // The END of a sweep this driver stopped to restart it.
                                seg.stale_ends -= 1;
                                continue;
                            }
                            if let Some((tag, _)) = seg.start_reply.take() {
                                lock(&self.inner.pending).remove(&tag);
                            }
                            if count < seg.count && !self.inner.crc_active.load(Ordering::SeqCst) {
                                // Without CRC a short count may be a damaged digit: check by
                                // sweeping again from the first missing sample (bounded).
                                self.restart(seg, false).await?;
                                continue;
                            }
                            if count < seg.count {
                                // The device ended early: a STOP.
                                self.flush(seg).await?;
                                return Err(DeviceError::Stopped(format!(
                                    "segment {} ended after {count} of {} samples",
                                    seg.index, seg.count
                                )));
                            }
                            seg.end = Some(count);
                            if seg.next < seg.count {
                                self.request_missing(seg).await?;
                            }
                        }
                        Feed::End { .. } => {}
                        Feed::Throttle => {}
                        Feed::Reset => {
                            self.resume_after_reset(seg).await?;
                            seg_deadline = Instant::now() + self.segment_budget(seg);
                        }
                    }
                }
                _ = tokio::time::sleep_until(seg.resend_quiet_until.unwrap_or(deadline)), if seg.resend_quiet_until.is_some() => {
                    // Resent lines should have arrived by now; whatever is still missing is
                    // asked for again.
                    seg.resend_quiet_until = None;
                    seg.resend_last = None;
                    self.request_missing(seg).await?;
                }
                _ = tokio::time::sleep_until(seg_deadline) => {
                    // The segment has had the time its length and speed allow. Ask the
                    // device: still sweeping and still delivering (a throttled line) earns
                    // more time; otherwise stop it and sweep again from the first missing
                    // sample, as after a reset.
                    let (_, sweeping) = self.inner.status().await?;
                    if sweeping && seg.next > next_at_check {
                        next_at_check = seg.next;
                    } else if !sweeping && seg.next >= seg.count {
                        // All samples are in; only the END line was lost.
                        seg.end.get_or_insert(seg.count);
                        seg.forget_replies(&self.inner);
                    } else {
                        self.restart(seg, sweeping).await?;
                        next_at_check = seg.next;
                    }
                    seg_deadline = Instant::now() + self.segment_budget(seg);
                    deadline = Instant::now() + idle;
                }
                _ = tokio::time::sleep_until(deadline) => {
                    // Nothing for a while: is the device still sweeping?
                    quiet_checks += 1;
                    if quiet_checks > 4 {
                        return Err(DeviceError::Timeout {
                            verb: "SWEEP".into(),
                            timeout_ms: (idle.as_millis() as u64) * 4,
                            attempts: quiet_checks,
                        });
                    }
                    let (_, sweeping) = self.inner.status().await?;
                    if !sweeping {
                        // Its END was lost: the count is known from the path.
                        seg.end.get_or_insert(seg.count);
                        if let Some((tag, _)) = seg.start_reply.take() {
                            lock(&self.inner.pending).remove(&tag);
                        }
                        if seg.next < seg.count {
                            self.request_missing(seg).await?;
                        }
                    }
                    deadline = Instant::now() + idle;
                }
            }
        }
        let count = seg.end.unwrap_or(seg.count);
        self.emit(SweepEvent::SegmentEnd {
            segment: seg.index,
            count,
        })
        .await
    }

    /// Stops the device and sweeps the segment again from the first sample not delivered
    /// (held later samples stay valid: each is a pure function of its index). The way out of
    /// a sweep that lost its lines beyond what `RESEND` recovers; bounded by `MAX_RESTARTS`.
    async fn restart(&mut self, seg: &mut Seg, was_sweeping: bool) -> Result<(), DeviceError> {
        if seg.next > seg.restarted_at {
            seg.restarts = 0;
        }
        seg.restarted_at = seg.next;
        seg.restarts += 1;
        if seg.restarts > MAX_RESTARTS {
            return Err(DeviceError::Timeout {
                verb: "SWEEP".into(),
                timeout_ms: self.segment_budget(seg).as_millis() as u64,
                attempts: seg.restarts,
            });
        }
        seg.forget_replies(&self.inner);
        seg.resend_quiet_until = None;
        seg.resend_last = None;
        seg.end = None;
        let q = self.inner.quick();
        self.inner.request(Command::Stop, q).await?;
        if was_sweeping {
            // Its END (with a short count) is still to come: not the end of this segment.
            seg.stale_ends += 1;
        }
        let mut idle = false;
        for _ in 0..20 {
            if !self.inner.status().await?.1 {
                idle = true;
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        if !idle {
            return Err(DeviceError::Stopped(format!(
                "segment {}: the device keeps sweeping after STOP",
                seg.index
            )));
        }
        self.inner.event(DeviceEvent::Retried {
            verb: "SWEEP".into(),
            attempt: seg.restarts + 1,
        });
        let here = AxisPositions {
            sample: self.path.sample,
            detector: self.path.segments[seg.index as usize].from,
        };
        self.inner.move_to(here).await?;
        self.start_segment(seg).await
    }

    async fn resume_after_reset(&mut self, seg: &mut Seg) -> Result<(), DeviceError> {
        let mut rx = self.inner.recovered.subscribe();
        let before = rx.borrow().0;
        let wait = self.inner.home_wait() + self.inner.quick() * 4;
        let ok = timeout(wait, async {
            loop {
                if rx.changed().await.is_err() {
                    return false;
                }
                let (g, ok) = *rx.borrow();
                if g > before {
                    return ok;
                }
            }
        })
        .await
        .unwrap_or(false);
        if !ok {
            return Err(DeviceError::ResetUnrecovered(format!(
                "during sweep segment {} at sample {}",
                seg.index, seg.next
            )));
        }
        // The reset lost the replay buffer and the sample pose; held samples stay valid
        // (each is a pure function of its index) and re-sent ones will be dropped as duplicates.
        seg.forget_replies(&self.inner);
        seg.resend_quiet_until = None;
        seg.resend_last = None;
        seg.stale_ends = 0;
        let here = AxisPositions {
            sample: self.path.sample,
            detector: self.path.segments[seg.index as usize].from,
        };
        self.inner.move_to(here).await?;
        let resumed_at = seg.next;
        self.emit(SweepEvent::Interrupted {
            segment: seg.index,
            resumed_at,
            reason: "device reset".into(),
        })
        .await?;
        self.start_segment(seg).await
    }
}

/// Restarts of one segment in a row without progress (see `SweepRun::restart`) before the
/// sweep fails.
const MAX_RESTARTS: u32 = 3;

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
