//! Device calls bounded in time, homing, detector set-up and dark calibration.

use super::{Engine, EngineError};
use crate::acquisition::calibration::Calibration;
use crate::acquisition::kinematics::InstrumentModel;
use crate::acquisition::plan::{RangeSetting, ScanPlan};
use crate::device::{DeviceError, Goniometer, RangeMode};
use std::sync::Arc;
use std::time::Duration;

impl Engine {
    pub(super) async fn bounded<T>(
        &self,
        what: &str,
        f: impl std::future::Future<Output = Result<T, DeviceError>>,
    ) -> Result<T, DeviceError> {
        match tokio::time::timeout(self.cfg.call_timeout, f).await {
            Ok(r) => r,
            Err(_) => Err(DeviceError::Timeout {
                verb: what.to_string(),
                timeout_ms: self.cfg.call_timeout.as_millis() as u64,
                attempts: 1,
            }),
        }
    }

    /// Closes the shutter, if the device answers (best effort: the light must not stay on,
    /// but a device that cannot be reached has nothing to close).
    pub(super) async fn close_shutter(&self) {
        if let Err(e) = self.bounded("SHUTTER", self.dev.set_shutter(false)).await {
            tracing::debug!(error = %e, "closing the shutter failed");
        }
    }

    /// Homes, first stopping whatever the previous scan (or a dead process) left moving: a
    /// device still finishing an aborted sweep answers `busy` for a moment.
    pub(super) async fn home(&self, dev: &Arc<dyn Goniometer>) -> Result<(), DeviceError> {
        let _ = self.bounded("STOP", dev.stop()).await;
        let mut attempt = 0;
        loop {
            match self.bounded("HOME", dev.home()).await {
                Err(e)
                    if e.code() == Some(crate::device::goniometer::ErrorCode::Busy)
                        && attempt < 10 =>
                {
                    attempt += 1;
                    let _ = self.bounded("STOP", dev.stop()).await;
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                r => return r,
            }
        }
    }

    /// Dark readings per range with the shutter closed, then the lamp reference.
    pub(super) async fn calibrate(
        &self,
        plan: &ScanPlan,
        model: &InstrumentModel,
    ) -> Result<Calibration, EngineError> {
        let dev = self.dev.clone();
        let det = dev.detector_info();
        self.bounded("INTEG", dev.set_integration(plan.detector.integration_ms))
            .await?;
        self.bounded("SHUTTER", dev.set_shutter(false)).await?;
        let mut dark = Vec::with_capacity(det.gains.len());
        for r in 0..det.gains.len().min(model.ranges.max(1) as usize) {
            self.bounded("RANGE", dev.set_range(RangeMode::Fixed(r as u8)))
                .await?;
            let reading = self.bounded("READ", dev.read()).await?;
            dark.push(reading.counts);
        }
        self.bounded("SHUTTER", dev.set_shutter(true)).await?;
        let lamp = self.bounded("LAMP", dev.lamp()).await?;
        Ok(Calibration::new(&det, dark, lamp.current_a)?)
    }

    /// Puts the detector settings of the plan on the device and opens the shutter.
    pub(super) async fn apply_settings(&self, plan: &ScanPlan) -> Result<(), DeviceError> {
        let dev = self.dev.clone();
        let range = match plan.detector.range {
            RangeSetting::Auto => RangeMode::Auto,
            RangeSetting::Fixed(r) => RangeMode::Fixed(r),
        };
        self.bounded("INTEG", dev.set_integration(plan.detector.integration_ms))
            .await?;
        self.bounded("RANGE", dev.set_range(range)).await?;
        self.bounded("SHUTTER", dev.set_shutter(true)).await
    }
}
