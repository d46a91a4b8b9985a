//! The candidate table as CSV and Markdown: the same columns in both.

use crate::fit::compare::{Candidate, Comparison};

/// Column names, in order.
pub const COLUMNS: [&str; 19] = [
    "label",
    "method",
    "format",
    "resolution",
    "fit_s",
    "output_s",
    "total_s",
    "peak_mem_bytes",
    "bytes",
    "gzip_bytes",
    "rel_rms",
    "log_rms",
    "hemi_err",
    "error_source",
    "truth_rel_rms",
    "heldout_rel_rms",
    "noise_rel_rms",
    "pareto",
    "file",
];

fn f(x: f64) -> String {
    if x == 0.0 {
        "0".into()
    } else if x.abs() >= 1e-3 && x.abs() < 1e6 {
        format!("{x:.4}")
    } else {
        format!("{x:.3e}")
    }
}

fn opt<T: ToString>(x: Option<T>) -> String {
    x.map(|v| v.to_string()).unwrap_or_default()
}

fn cells(c: &Comparison, r: &Candidate) -> Vec<String> {
    let mut pareto = Vec::new();
    if c.pareto_time.contains(&r.label) {
        pareto.push("time");
    }
    if c.pareto_storage.contains(&r.label) {
        pareto.push("storage");
    }
    vec![
        r.label.clone(),
        format!("{:?}", r.method).to_lowercase(),
        r.format.clone(),
        opt(r.resolution),
        f(r.fit_seconds),
        f(r.output_seconds),
        f(r.seconds),
        opt(r.peak_bytes),
        r.bytes.to_string(),
        r.gzip_bytes.to_string(),
        f(r.error.rel_rms),
        f(r.error.log_rms),
        f(r.error.hemi_err),
        r.error_source.clone(),
        opt(r.truth_error.map(|e| f(e.rel_rms))),
        opt(r.heldout_error.map(|e| f(e.rel_rms))),
        opt(r.heldout_error.and(c.heldout.noise).map(|e| f(e.rel_rms))),
        pareto.join("+"),
        r.file.clone(),
    ]
}

/// The measured data's own rows: pab-opto text, and goniod's stored BLOBs when known.
fn measured_rows(c: &Comparison) -> Vec<Vec<String>> {
    let m = &c.measured;
    let row = |label: &str, format: &str, bytes: u64, gz: String| {
        let mut v = vec![String::new(); COLUMNS.len()];
        v[0] = label.into();
        v[1] = "measured".into();
        v[2] = format.into();
        v[8] = bytes.to_string();
        v[9] = gz;
        v
    };
    let mut out = vec![row(
        "measured-pabopto",
        &format!("pab-opto text ({} files; {} samples)", m.sets, m.samples),
        m.pabopto_bytes,
        m.pabopto_gzip_bytes.to_string(),
    )];
    if let Some(b) = m.stored_blob_bytes {
        out.push(row(
            "measured-stored",
            "goniod segment BLOBs (deflated)",
            b,
            String::new(),
        ));
    }
    out
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `candidates.csv`.
pub fn csv(c: &Comparison) -> String {
    let mut out = COLUMNS.join(",") + "\n";
    for r in &c.candidates {
        let v: Vec<String> = cells(c, r).iter().map(|s| csv_field(s)).collect();
        out += &(v.join(",") + "\n");
    }
    for v in measured_rows(c) {
        let v: Vec<String> = v.iter().map(|s| csv_field(s)).collect();
        out += &(v.join(",") + "\n");
    }
    out
}

/// `candidates.md`: a title line, what the error is measured against, and the table.
pub fn markdown(c: &Comparison) -> String {
    let mut out = format!(
        "# Candidates{}\n\nError source: **{}**{}. Held out: {} directions ({}), {:.0}% of samples \
         (seed {}). `pareto` marks the Pareto front of rel_rms against compute time and against \
         storage.\n\n",
        c.material
            .as_ref()
            .map(|m| format!(" for {m}"))
            .unwrap_or_default(),
        c.error_source,
        c.truth
            .as_ref()
            .map(|t| format!(" ({t})"))
            .unwrap_or_default(),
        c.heldout.left_out.len(),
        c.heldout
            .left_out
            .iter()
            .map(|a| a.to_string())
            .collect::<Vec<_>>()
            .join(", "),
        100.0 * c.heldout.sample_fraction,
        c.heldout.seed,
    );
    out += &heldout_note(c);
    out += &format!("| {} |\n", COLUMNS.join(" | "));
    out += &format!("|{}\n", "---|".repeat(COLUMNS.len()));
    let esc = |s: &str| s.replace('|', "\\|");
    for r in &c.candidates {
        let v: Vec<String> = cells(c, r).iter().map(|s| esc(s)).collect();
        out += &format!("| {} |\n", v.join(" | "));
    }
    for v in measured_rows(c) {
        let v: Vec<String> = v.iter().map(|s| esc(s)).collect();
        out += &format!("| {} |\n", v.join(" | "));
    }
    for (label, why) in &c.failed {
        out += &format!("\nFailed: {label}: {why}\n");
    }
    out
}

/// The paragraph under the title: units, the outgoing-θ limit, and the held-out figures next
/// to the measurement's own noise level.
fn heldout_note(c: &Comparison) -> String {
    let mut out = String::new();
    if c.units == crate::formats::pabopto::calibration::RELATIVE_UNITS {
        out += "Values are in **relative units** (raw detector signal, no flux reference): \
                errors are relative numbers, hemispherical figures are not reflectances.\n\n";
    }
    if c.candidates.iter().all(|r| r.heldout_error.is_none()) {
        return out;
    }
    out += &format!(
        "Held-out figures weigh samples by projected solid angle and leave out {} samples with \
         outgoing theta above {} degrees. Noise level (what a perfect model would score, from the \
         local scatter of neighbouring samples): {}.\n\n",
        c.heldout.beyond_limit,
        c.heldout.max_theta_out,
        match c.heldout.noise {
            Some(n) => format!(
                "rel_rms {}, log_rms {}, hemi_err {}",
                f(n.rel_rms),
                f(n.log_rms),
                f(n.hemi_err)
            ),
            None => "not estimated (too few neighbouring samples)".into(),
        }
    );
    out += "| label | held-out rel_rms | noise | log_rms | noise | samples rel_rms | noise | directions rel_rms | noise |\n|---|---|---|---|---|---|---|---|---|\n";
    let g = |e: Option<crate::fit::compare::error::ErrorSummary>,
             pick: fn(&crate::fit::compare::error::ErrorSummary) -> f64| {
        e.map(|e| f(pick(&e))).unwrap_or_default()
    };
    let h = &c.heldout;
    for r in &c.candidates {
        if r.heldout_error.is_none() {
            continue;
        }
        out += &format!(
            "| `{}` | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.label.replace('|', "\\|"),
            g(r.heldout_error, |e| e.rel_rms),
            g(h.noise, |e| e.rel_rms),
            g(r.heldout_error, |e| e.log_rms),
            g(h.noise, |e| e.log_rms),
            g(r.heldout_samples_error, |e| e.rel_rms),
            g(h.noise_samples, |e| e.rel_rms),
            g(r.heldout_directions_error, |e| e.rel_rms),
            g(h.noise_directions, |e| e.rel_rms),
        );
    }
    out + "\n"
}
