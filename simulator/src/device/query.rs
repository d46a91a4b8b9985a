//! Query verbs: `ID?`, `DET?`, `STATUS?` (and `LIMITS?` in the parent module).

use super::{f, s, Device};
use goniod::device::geometry::Axis;
use goniod::device::goniometer::RangeMode;
use goniod::device::protocol::{Field, PROTOCOL_VERSION};

impl Device {
    pub(super) fn identity_fields(&self) -> Vec<Field> {
        vec![
            s("vendor", "goniod-sim"),
            s("model", "pgII-sim"),
            s("serial", &format!("SIM-{}", self.cfg.seed)),
            s("fw", env!("CARGO_PKG_VERSION")),
            f("proto", PROTOCOL_VERSION as f64),
        ]
    }

    pub(super) fn detector_fields(&self) -> Vec<Field> {
        let d = self.inst.detector_info();
        vec![
            s(
                "gains",
                &d.gains
                    .iter()
                    .map(|g| format!("{g:.9e}"))
                    .collect::<Vec<_>>()
                    .join(","),
            ),
            f("fs", d.full_scale),
            f("sa", d.solid_angle_sr),
            f("resp", d.responsivity),
            f("rel", d.rel_noise),
            f("dsd", d.dark_sd),
            f("shadow", d.shadow_deg),
        ]
    }

    pub(super) fn status_fields(&self) -> Vec<Field> {
        let st = self.st();
        let mut v: Vec<Field> = Axis::ALL
            .iter()
            .zip(st.positions.to_array())
            .map(|(a, x)| f(a.code(), x))
            .collect();
        v.push(s("homed", if st.homed { "1" } else { "0" }));
        v.push(s("sweeping", if st.sweeping { "1" } else { "0" }));
        v.push(s(
            "shutter",
            if st.shutter_open { "open" } else { "closed" },
        ));
        v.push(s(
            "range",
            &match st.range {
                RangeMode::Auto => "auto".to_string(),
                RangeMode::Fixed(r) => r.to_string(),
            },
        ));
        v.push(f("int", st.integration_ms));
        v
    }
}
