//! Detector verbs: `READ` (single reading with the integration time's noise reduction).

use super::{f, s, status_code, Device};
use goniod::device::goniometer::RangeMode;
use goniod::device::protocol::ErrorCode;
use std::sync::atomic::Ordering;

impl Device {
    pub(super) fn read(&self, tag: u32) {
        let (n, pos, shutter, range, int_ms) = {
            let mut st = self.st();
            st.reads += 1;
            (
                st.reads,
                st.positions,
                st.shutter_open,
                st.range,
                st.integration_ms,
            )
        };
        if self.cfg.faults.overrange_read == Some(n) {
            return self.reply_err(tag, ErrorCode::OverRange, "detector over range");
        }
        let g = self.generation.load(Ordering::SeqCst);
        if !self.wait(int_ms / 1000.0, g) {
            return self.reply_err(tag, ErrorCode::Busy, "read interrupted");
        }
        let fixed = match range {
            RangeMode::Auto => None,
            RangeMode::Fixed(r) => Some(r),
        };
        let daq_s = 1.0 / self.cfg.instrument.daq_rate_hz;
        let noise_scale = (daq_s / (int_ms / 1000.0)).sqrt();
        let r = self.inst.reading(
            &self.material,
            pos.sample,
            pos.detector,
            self.lamp_now(),
            shutter,
            fixed,
            noise_scale,
            &[self.cfg.seed, 0x5EAD, n],
        );
        let fields = vec![
            f("c", r.counts),
            f("r", r.range as f64),
            s("st", status_code(r.status)),
            f("t", self.clock()),
        ];
        self.ok(tag, fields);
    }
}
