//! Writing: an [`XmlBsdf`] back to text, data blocks in RADIANCE's number formats.

use super::dom;
use super::*;
use std::collections::HashMap;
use std::fmt::Write as _;

/// Writes a file RADIANCE and WINDOW read.
pub fn write(bsdf: &XmlBsdf, out: &mut impl std::io::Write) -> std::io::Result<()> {
    out.write_all(to_string(bsdf).as_bytes())
}

/// The file as a string.
pub fn to_string(bsdf: &XmlBsdf) -> String {
    let by_path: HashMap<&[usize], usize> = bsdf
        .blocks
        .iter()
        .enumerate()
        .map(|(k, b)| (b.path.as_slice(), k))
        .collect();
    let replace = |p: &[usize]| -> Option<String> {
        let k = *by_path.get(p)?;
        Some(scattering_text(
            &bsdf.blocks[k].data,
            bsdf.structure,
            bsdf.klems_digits,
        ))
    };
    let mut out = String::new();
    dom::write(&bsdf.doc, &replace, &mut out);
    out
}

pub(super) fn scattering_text(
    data: &BlockData,
    structure: Structure,
    digits: Option<usize>,
) -> String {
    let mut s = String::from("\n");
    match data {
        BlockData::Tree(t) => t.write_text(&mut s),
        BlockData::Klems(m) => {
            let (ni, no) = (m.n_incident(), m.n_outgoing());
            let num = |s: &mut String, v: f64| match digits {
                Some(d) if v.is_finite() => write_significant(s, v, d),
                _ => crate::bsdf::ttree::write_f32(s, v as f32),
            };
            if structure == Structure::Rows {
                for i in 0..ni {
                    for o in 0..no {
                        num(&mut s, m.get(o, i));
                        s.push(if o + 1 < no { '\t' } else { '\n' });
                    }
                }
            } else {
                for o in 0..no {
                    for i in 0..ni {
                        num(&mut s, m.get(o, i));
                        s.push(if i + 1 < ni { '\t' } else { '\n' });
                    }
                }
            }
        }
    }
    s
}

/// Writes `v` rounded to `digits` significant digits in the shorter of plain and exponent
/// notation (`0.2747`, `13.86`, `1.816e-4`, `0`), trailing zeros dropped: the fewest bytes
/// for that precision, which is what makes a Klems file no larger than RADIANCE's
/// fixed-width `%.3e` text. Ties go to plain notation.
pub fn write_significant(out: &mut String, v: f64, digits: usize) {
    if v == 0.0 || !v.is_finite() {
        out.push('0');
        return;
    }
    let sci = format!("{:.*e}", digits.clamp(1, 17) - 1, v);
    let (mant, exp) = sci.split_once('e').unwrap_or((sci.as_str(), "0"));
    let exp: i64 = exp.parse().unwrap_or(0);
    let neg = mant.starts_with('-');
    let mut ds: String = mant.chars().filter(|c| c.is_ascii_digit()).collect();
    while ds.len() > 1 && ds.ends_with('0') {
        ds.pop();
    }
    let mut e_form = String::new();
    e_form.push_str(&ds[..1]);
    if ds.len() > 1 {
        e_form.push('.');
        e_form.push_str(&ds[1..]);
    }
    let _ = write!(e_form, "e{exp}");
    let plain = if exp >= 0 {
        let int = exp as usize + 1;
        if ds.len() <= int {
            format!("{ds}{}", "0".repeat(int - ds.len()))
        } else {
            format!("{}.{}", &ds[..int], &ds[int..])
        }
    } else {
        format!("0.{}{ds}", "0".repeat((-exp - 1) as usize))
    };
    if neg {
        out.push('-');
    }
    out.push_str(if e_form.len() < plain.len() {
        &e_form
    } else {
        &plain
    });
}
