//! `goniod query MODEL`: evaluates a model at direction pairs read from stdin.
//!
//! Each input line is `theta_in phi_in theta_out phi_out` in degrees (RADIANCE vectors: both
//! point away from the surface). Each output line is the BSDF (photometric Y, 1/sr) with 10
//! significant digits, in input order. Blank lines and `#` comments are skipped without output;
//! a malformed line stops with an error that names it and a non-zero exit.

use super::load_model;
use anyhow::{bail, Context, Result};
use goniod::bsdf::{Angles, Bsdf};
use std::io::{BufRead, BufWriter, Write};
use std::path::PathBuf;

/// Arguments of `goniod query`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The model: an LBNL XML file, Walter parameters as JSON, or a PARAMS.json.
    pub model: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let model = load_model(&args.model)?;
    let stdin = std::io::stdin();
    let stdout = std::io::stdout();
    let mut out = BufWriter::new(stdout.lock());
    query_lines(model.as_bsdf(), stdin.lock(), &mut out)?;
    out.flush()?;
    Ok(())
}

/// Parses one line into incident and outgoing angles; `None` for a blank or comment line.
pub fn parse_pair(line: &str) -> Result<Option<(Angles, Angles)>, String> {
    let t = line.trim();
    if t.is_empty() || t.starts_with('#') {
        return Ok(None);
    }
    let fields: Vec<&str> = t.split_whitespace().collect();
    if fields.len() != 4 {
        return Err(format!(
            "expected 4 numbers `theta_in phi_in theta_out phi_out`, found {} field(s)",
            fields.len()
        ));
    }
    let names = ["theta_in", "phi_in", "theta_out", "phi_out"];
    let mut v = [0.0f64; 4];
    for k in 0..4 {
        v[k] = fields[k]
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{}: `{}` is not a finite number", names[k], fields[k]))?;
    }
    for k in [0, 2] {
        if !(0.0..=180.0).contains(&v[k]) {
            return Err(format!(
                "{}: {} is outside [0, 180] degrees",
                names[k], v[k]
            ));
        }
    }
    Ok(Some((Angles::new(v[0], v[1]), Angles::new(v[2], v[3]))))
}

fn query_lines(model: &dyn Bsdf, input: impl BufRead, out: &mut impl Write) -> Result<()> {
    for (n, line) in input.lines().enumerate() {
        let line = line.with_context(|| format!("stdin line {}: unreadable", n + 1))?;
        match parse_pair(&line) {
            Ok(None) => {}
            Ok(Some((i, o))) => {
                let v = model.eval(i.dir(), o.dir());
                writeln!(out, "{v:.9e}")?;
            }
            Err(msg) => {
                out.flush()?;
                bail!("stdin line {}: {msg}", n + 1);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        assert!(parse_pair("  ").unwrap().is_none());
        assert!(parse_pair("# c").unwrap().is_none());
        let (i, o) = parse_pair("10 20 30 40").unwrap().unwrap();
        assert_eq!((i.theta, i.phi, o.theta, o.phi), (10.0, 20.0, 30.0, 40.0));
        assert!(parse_pair("1 2 3").unwrap_err().contains("found 3"));
        assert!(parse_pair("1 2 x 4").unwrap_err().contains("theta_out"));
        assert!(parse_pair("1 2 nan 4").is_err());
        assert!(parse_pair("190 2 3 4").unwrap_err().contains("theta_in"));
    }
}
