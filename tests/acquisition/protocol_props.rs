//! Property tests of the line codec: every frame type round-trips, and arbitrary bytes give
//! frames or errors, never a panic.

use goniod::device::geometry::{Axis, AxisPositions, DetectorPos};
use goniod::device::goniometer::{RangeMode, SampleStatus, SweepSegment};
use goniod::device::protocol::{
    decode_line, encode, Command, ErrorCode, Event, Frame, LineBuffer, Outcome, SampleFrame,
    SweepCmd, MAX_LINE,
};
use proptest::prelude::*;

/// Finite numbers with a bounded text length (like the ones the driver sends).
fn num() -> impl Strategy<Value = f64> {
    prop_oneof![
        (-400_000i64..400_000).prop_map(|v| v as f64 / 1000.0),
        (-1e6f64..1e6),
        Just(0.0),
    ]
}

fn axes() -> impl Strategy<Value = AxisPositions> {
    prop::array::uniform4(num()).prop_map(AxisPositions::from_array)
}

fn det() -> impl Strategy<Value = DetectorPos> {
    (num(), num()).prop_map(|(theta, phi)| DetectorPos { theta, phi })
}

fn command() -> impl Strategy<Value = Command> {
    prop_oneof![
        Just(Command::Identify),
        Just(Command::Limits),
        Just(Command::Detector),
        Just(Command::Status),
        Just(Command::Home),
        Just(Command::Stop),
        Just(Command::Lamp),
        Just(Command::Read),
        axes().prop_map(Command::Move),
        any::<bool>().prop_map(Command::Shutter),
        prop_oneof![
            Just(RangeMode::Auto),
            any::<u8>().prop_map(RangeMode::Fixed)
        ]
        .prop_map(Command::Range),
        num().prop_map(Command::Integration),
        (any::<u64>(), any::<u32>()).prop_map(|(seq, count)| Command::Resend { seq, count }),
        any::<bool>().prop_map(Command::Crc),
        (
            any::<u64>(),
            any::<u32>(),
            det(),
            det(),
            num(),
            num(),
            any::<u32>(),
            any::<u64>()
        )
            .prop_map(|(plan, segment, from, to, v, rate, start, seq0)| {
                Command::Sweep(SweepCmd {
                    plan,
                    segment,
                    path: SweepSegment {
                        from,
                        to,
                        speed_deg_s: v,
                    },
                    rate_hz: rate,
                    start,
                    seq0,
                })
            }),
    ]
}

fn code() -> impl Strategy<Value = ErrorCode> {
    prop::sample::select(ErrorCode::ALL.to_vec())
}

/// Free text as it appears on the wire: single-spaced printable words without `*`.
fn text() -> impl Strategy<Value = String> {
    prop::collection::vec("[a-zA-Z0-9.,:;()\\[\\]<>/_-]{1,8}", 0..6).prop_map(|w| w.join(" "))
}

fn fields() -> impl Strategy<Value = Vec<(String, String)>> {
    prop::collection::vec(("[a-z][a-z0-9_]{0,5}", "[a-zA-Z0-9.,_+-]{1,12}"), 0..6)
}

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        Just(Event::Reset),
        axes().prop_map(Event::MoveDone),
        prop::sample::select(Axis::ALL.to_vec()).prop_map(Event::Limit),
        (code(), text()).prop_map(|(code, text)| Event::Fault { code, text }),
        (any::<u64>(), any::<u32>(), any::<u32>()).prop_map(|(plan, segment, count)| {
            Event::SweepEnd {
                plan,
                segment,
                count,
            }
        }),
        any::<u32>().prop_map(|segment| Event::Throttle { segment }),
    ]
}

fn sample() -> impl Strategy<Value = SampleFrame> {
    (
        any::<u64>(),
        any::<u32>(),
        any::<u32>(),
        any::<u64>(),
        any::<i32>(),
        any::<i32>(),
        any::<u32>(),
        any::<u8>(),
        prop::sample::select(vec![
            SampleStatus::Ok,
            SampleStatus::Saturated,
            SampleStatus::Blind,
        ]),
    )
        .prop_map(
            |(seq, segment, index, time_us, dt, dp, c, range, status)| SampleFrame {
                seq,
                segment,
                index,
                time_us,
                det_theta_mdeg: dt,
                det_phi_mdeg: dp,
                centicounts: c,
                range,
                status,
            },
        )
}

fn frame() -> impl Strategy<Value = Frame> {
    prop_oneof![
        (any::<u32>(), command()).prop_map(|(tag, cmd)| Frame::Request { tag, cmd }),
        (any::<u32>(), fields()).prop_map(|(tag, f)| Frame::Reply {
            tag,
            outcome: Outcome::Ok(f)
        }),
        (any::<u32>(), code(), text()).prop_map(|(tag, code, text)| Frame::Reply {
            tag,
            outcome: Outcome::Err { code, text }
        }),
        event().prop_map(Frame::Event),
        sample().prop_map(Frame::Sample),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn every_frame_round_trips(f in frame(), crc in any::<bool>()) {
        let line = encode(&f, crc);
        prop_assert!(line.len() <= MAX_LINE, "{} bytes: {line}", line.len());
        prop_assert!(line.ends_with('\n') && line.matches('\n').count() == 1);
        let (back, had_crc) = decode_line(line.as_bytes()).map_err(|e| {
            TestCaseError::fail(format!("{line:?}: {e}"))
        })?;
        prop_assert_eq!(back, f);
        prop_assert_eq!(had_crc, crc);
    }

    #[test]
    fn a_stream_of_frames_splits_back_into_the_same_frames(
        fs in prop::collection::vec(frame(), 1..20),
        cuts in prop::collection::vec(1usize..64, 1..40),
    ) {
        let bytes: Vec<u8> = fs.iter().flat_map(|f| encode(f, true).into_bytes()).collect();
        let mut lb = LineBuffer::new();
        let mut out = Vec::new();
        let mut pos = 0;
        let mut k = 0;
        while pos < bytes.len() {
            let n = cuts[k % cuts.len()].min(bytes.len() - pos);
            lb.push(&bytes[pos..pos + n], |l| out.push(l.map(|l| decode_line(l).map(|x| x.0))));
            pos += n;
            k += 1;
        }
        let got: Vec<Frame> = out.into_iter().map(|r| r.unwrap().unwrap()).collect();
        prop_assert_eq!(got, fs);
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let _ = decode_line(&bytes);
        let mut lb = LineBuffer::new();
        lb.push(&bytes, |l| {
            if let Ok(l) = l {
                assert!(l.len() < MAX_LINE);
                let _ = decode_line(l);
            }
        });
    }

    #[test]
    fn near_miss_text_never_panics(s in "[0-9A-Z!S* =.,a-z?-]{0,80}") {
        let _ = decode_line(s.as_bytes());
    }

    #[test]
    fn one_damaged_byte_in_a_crc_line_is_caught(f in frame(), pos in any::<prop::sample::Index>(), b in 0x20u8..0x7f) {
        let line = encode(&f, true);
        let body = line.trim_end_matches('\n').as_bytes().to_vec();
        let i = pos.index(body.len());
        prop_assume!(body[i] != b);
        let mut bad = body.clone();
        bad[i] = b;
        // A changed byte fails to decode, or decodes to the very same frame (a hex digit's
        // case), or destroyed the '*' so the line is no longer protected (which a driver in
        // CRC mode rejects). It never yields a different CRC-checked frame.
        if let Ok((g, crc)) = decode_line(&bad) {
            prop_assert!(!crc || g == f, "{:?} accepted as {:?}", String::from_utf8_lossy(&bad), g);
        }
        // A dropped byte is caught with probability 1 - 2^-16 only (CRC-16 guarantees
        // substitutions, not deletions); here it must at least never panic.
        let mut dropped = body.clone();
        dropped.remove(i);
        let _ = decode_line(&dropped);
    }
}
