//! Suspenders: lamp drift, saturation and lost communication suspend the scan by themselves,
//! probe for recovery and resume it.

use super::scan::Ctx;
use super::{Engine, Stop};
use crate::acquisition::path::Segment;
use crate::acquisition::state::RunState;
use crate::device::{DeviceError, SampleStatus};
use std::time::Instant;

/// A suspender that tripped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Suspender {
    LampDrift,
    Saturation,
    Comms,
}

impl Suspender {
    pub(super) fn kind(self) -> &'static str {
        match self {
            Suspender::LampDrift => "lamp_drift",
            Suspender::Saturation => "saturation",
            Suspender::Comms => "comms",
        }
    }
}

impl Engine {
    pub(super) async fn comms_problem(
        &mut self,
        ctx: &mut Ctx,
        seg: &Segment,
        e: &DeviceError,
        tries: u32,
    ) -> Result<(), Stop> {
        match e {
            // The device refused the request itself (soft limit, not homed, ...): retrying
            // the same request cannot help.
            DeviceError::Device { .. } => Err(Stop::Failed(format!("segment {}: {e}", seg.index))),
            _ if tries > self.cfg.comms_retries => Err(Stop::Failed(format!(
                "segment {}: {e} (after {} attempts)",
                seg.index, tries
            ))),
            _ => {
                // Suspended at once, so the interruption covers the whole outage; the first
                // recovery probe stops whatever sweep may be left running.
                let msg = format!("segment {}: {e}", seg.index);
                self.suspend(ctx, seg, Suspender::Comms, &msg).await
            }
        }
    }

    /// Suspends the scan until `which` recovers (or the suspension times out or is aborted).
    pub(super) async fn suspend(
        &mut self,
        ctx: &mut Ctx,
        seg: &Segment,
        which: Suspender,
        msg: &str,
    ) -> Result<(), Stop> {
        tracing::warn!(
            scan = ctx.scan,
            segment = seg.index,
            kind = which.kind(),
            "{msg}"
        );
        self.close_shutter().await;
        ctx.shutter_open = false;
        self.set_state(ctx, RunState::Suspended, Some(msg)).await?;
        let int = self
            .store
            .begin_interruption(ctx.scan, Some(ctx.run), which.kind(), Some(seg.index), msg)
            .await?;
        let started = Instant::now();
        loop {
            let wait = tokio::time::sleep(self.cfg.suspend_poll);
            tokio::select! {
                _ = wait => {}
                c = self.commands.recv() => {
                    if let Some(c) = c {
                        if let Err(stop) = self.on_command(ctx, c).await {
                            self.store.end_interruption(int).await?;
                            return Err(stop);
                        }
                    }
                    continue;
                }
            }
            if self.recovered(ctx, seg, which).await {
                break;
            }
            if started.elapsed() > self.cfg.max_suspend {
                self.store.end_interruption(int).await?;
                return Err(Stop::Failed(format!(
                    "suspended for more than {:?} ({msg})",
                    self.cfg.max_suspend
                )));
            }
        }
        self.store.end_interruption(int).await?;
        let next = if ctx.paused_requested {
            RunState::Pausing
        } else {
            RunState::Running
        };
        self.set_state(ctx, next, None).await
    }

    /// One recovery probe.
    pub(super) async fn recovered(&self, ctx: &Ctx, seg: &Segment, which: Suspender) -> bool {
        let dev = self.dev.clone();
        match which {
            Suspender::LampDrift => match self.bounded("LAMP", dev.lamp()).await {
                Ok(l) => (l.current_a / ctx.cal.lamp_ref_a - 1.0).abs() <= self.cfg.lamp_recover,
                Err(_) => false,
            },
            Suspender::Saturation => {
                let to = seg.start();
                if self.bounded("MOVE", dev.move_to(to)).await.is_err() {
                    return false;
                }
                // The probe needs the light; the shutter is closed again right after.
                if self
                    .bounded("SHUTTER", dev.set_shutter(true))
                    .await
                    .is_err()
                {
                    return false;
                }
                let reading = self.bounded("READ", dev.read()).await;
                self.close_shutter().await;
                matches!(reading, Ok(r) if r.status != SampleStatus::Saturated)
            }
            Suspender::Comms => {
                // Whatever was in flight is abandoned: the device must answer a STOP (and so
                // be reachable and idle) before anything else.
                if self.bounded("STOP", dev.stop()).await.is_err() {
                    return false;
                }
                let homed = match self.bounded("STATUS", dev.status()).await {
                    Ok(s) if s.homed => true,
                    Ok(_) => self.bounded("HOME", dev.home()).await.is_ok(),
                    Err(_) => false,
                };
                // A device that reset forgot its settings (shutter, range, integration).
                homed && self.apply_settings(&ctx.plan).await.is_ok()
            }
        }
    }
}
