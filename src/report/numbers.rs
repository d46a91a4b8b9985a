//! Numbers for people: sizes in SI units and JSON reports without float noise.
//!
//! A float that went through trigonometry or a sum prints as `29.999999999999993` or
//! `34.99999999999999`; in a report that is noise a reader has to look through. Reports
//! therefore carry angles at a thousandth of a degree (below any gonio-photometer's
//! resolution) and every other measured figure at nine significant digits, far beyond what
//! any error metric, timing or size here means. Sizes are SI: 1 kB = 1000 bytes, in the CLI,
//! the reports, the API and the console alike.

use serde_json::Value;

/// `724481` -> `"724.5 kB"`; SI prefixes (1 kB = 1000 bytes), whole bytes below 1 kB.
pub fn si_bytes(b: u64) -> String {
    let x = b as f64;
    if b < 1000 {
        format!("{b} B")
    } else if x < 1e6 {
        format!("{:.1} kB", x / 1e3)
    } else if x < 1e9 {
        format!("{:.2} MB", x / 1e6)
    } else {
        format!("{:.2} GB", x / 1e9)
    }
}

/// An angle in degrees at a thousandth of a degree, without trailing zeros (`30`, `12.5`).
pub fn angle_text(deg: f64) -> String {
    let s = format!("{deg:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.to_string()
    }
}

/// Whether a JSON key holds an angle in degrees (`theta`, `phi`, `theta_in`, `max_theta_out`,
/// `radius_deg`, ...).
fn is_angle_key(key: &str) -> bool {
    key.ends_with("_deg") || key.split('_').any(|w| w == "theta" || w == "phi")
}

fn round_to_milli(x: f64) -> f64 {
    let r = (x * 1000.0).round() / 1000.0;
    if r == 0.0 {
        0.0
    } else {
        r
    }
}

/// `x` at nine significant digits (the shortest text of the result is then short too).
fn significant9(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    format!("{x:.8e}").parse().unwrap_or(x)
}

/// Rounds every float of a JSON report in place: angles (by key) to 0.001 degree, the rest to
/// nine significant digits. Integers are left exact.
pub fn tidy_json(v: &mut Value) {
    tidy(v, false);
}

fn tidy(v: &mut Value, angle: bool) {
    match v {
        Value::Number(n) if n.is_f64() => {
            if let Some(x) = n.as_f64() {
                let y = if angle {
                    round_to_milli(x)
                } else {
                    significant9(x)
                };
                if let Some(m) = serde_json::Number::from_f64(y) {
                    *n = m;
                }
            }
        }
        Value::Array(a) => a.iter_mut().for_each(|x| tidy(x, angle)),
        Value::Object(o) => {
            for (k, x) in o.iter_mut() {
                tidy(x, angle || is_angle_key(k));
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_si() {
        assert_eq!(si_bytes(0), "0 B");
        assert_eq!(si_bytes(999), "999 B");
        assert_eq!(si_bytes(724_481), "724.5 kB");
        assert_eq!(si_bytes(100_000), "100.0 kB");
        assert_eq!(si_bytes(2_500_000), "2.50 MB");
        assert_eq!(si_bytes(3_000_000_000), "3.00 GB");
    }

    #[test]
    fn angles_and_figures_lose_their_float_noise() {
        let mut v = serde_json::json!({
            "theta": 29.999999999999993,
            "left_out": [{"theta": 34.99999999999999, "phi": 359.9999999}],
            "max_theta_out": 85.0,
            "rel_rms": 0.38612345678901234,
            "tiny": 1.447042321454215e-15,
            "seconds": 34.99999999999999,
            "bytes": 724481,
            "label": "ward-tt3-g4"
        });
        tidy_json(&mut v);
        let text = v.to_string();
        assert!(text.contains(r#""theta":30.0"#), "{text}");
        assert!(text.contains(r#""theta":35.0"#), "{text}");
        assert!(text.contains(r#""phi":360.0"#), "{text}");
        assert!(text.contains(r#""rel_rms":0.386123457"#), "{text}");
        assert!(text.contains(r#""tiny":1.44704232e-15"#), "{text}");
        assert!(text.contains(r#""seconds":35.0"#), "{text}");
        assert!(text.contains(r#""bytes":724481"#), "{text}");
        assert_eq!(angle_text(29.999999999999993), "30");
        assert_eq!(angle_text(12.5), "12.5");
        assert_eq!(angle_text(-0.0001), "0");
    }
}
