//! Motion verbs: `HOME` and `MOVE`, with the kinematic timing and the stall and limit-switch
//! faults.

use super::{f, Device, HOME};
use goniod::device::geometry::{Axis, AxisPositions};
use goniod::device::protocol::{ErrorCode, Event, Frame};
use std::sync::atomic::Ordering;

impl Device {
    pub(super) fn home(&self, tag: u32) {
        if self.st().sweeping {
            return self.reply_err(tag, ErrorCode::Busy, "sweep running");
        }
        let from = self.st().positions;
        let g = self.generation.load(Ordering::SeqCst);
        // Travel to the reference switches, then a slow final approach of 1 s.
        let t = self.cfg.kinematics.move_time(from, HOME) + 1.0;
        if !self.wait(t, g) {
            return self.reply_err(tag, ErrorCode::Busy, "homing interrupted");
        }
        {
            let mut st = self.st();
            st.positions = HOME;
            st.homed = true;
        }
        self.ok(tag, vec![]);
    }

    pub(super) fn move_to(&self, tag: u32, to: AxisPositions) {
        let (from, homed, sweeping, n) = {
            let mut st = self.st();
            st.moves += 1;
            (st.positions, st.homed, st.sweeping, st.moves)
        };
        if sweeping {
            return self.reply_err(tag, ErrorCode::Busy, "sweep running");
        }
        if !homed {
            return self.reply_err(tag, ErrorCode::NotHomed, "home first");
        }
        if let Some(ax) = self.cfg.kinematics.violation(to) {
            let l = self.cfg.kinematics.axis(ax);
            let (lo, hi) = l.map(|l| (l.min, l.max)).unwrap_or((0.0, 0.0));
            return self.reply_err(
                tag,
                ErrorCode::SoftLimit,
                &format!(
                    "{} {} outside [{lo}, {hi}]",
                    ax.code(),
                    to.to_array()[ax.index()]
                ),
            );
        }
        let g = self.generation.load(Ordering::SeqCst);
        let t = self.cfg.kinematics.move_time(from, to);
        let faults = &self.cfg.faults;
        if faults.stall_move == Some(n) || faults.limit_move == Some(n) {
            // Run half way, then fail where the motor stopped.
            self.wait(t / 2.0, g);
            let mut mid = from.to_array();
            let target = to.to_array();
            for k in 0..4 {
                mid[k] = 0.5 * (mid[k] + target[k]);
            }
            let stall = faults.stall_move == Some(n);
            {
                let mut st = self.st();
                st.positions = AxisPositions::from_array(mid);
                if !stall {
                    st.homed = false;
                }
            }
            return if stall {
                self.send(&Frame::Event(Event::Fault {
                    code: ErrorCode::Stall,
                    text: "dt motor stalled".into(),
                }));
                self.reply_err(tag, ErrorCode::Stall, &format!("dt stalled at {}", mid[2]))
            } else {
                self.send(&Frame::Event(Event::Limit(Axis::DetTheta)));
                self.reply_err(
                    tag,
                    ErrorCode::LimitSwitch,
                    &format!("dt limit switch at {}; home required", mid[2]),
                )
            };
        }
        // `move_time` includes the settling time.
        let done = self.wait(t, g);
        if !done {
            return self.reply_err(tag, ErrorCode::Busy, "move interrupted");
        }
        self.st().positions = to;
        self.send(&Frame::Event(Event::MoveDone(to)));
        let fields = Axis::ALL
            .iter()
            .zip(to.to_array())
            .map(|(a, x)| f(a.code(), x))
            .collect();
        self.ok(tag, fields);
    }
}
