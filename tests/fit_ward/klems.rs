//! Klems matrices written by `fit::ward::klems_out` (the writer every Ward and comparison
//! Klems goes through): RADIANCE loads them and evaluates them like goniod, and at 4
//! significant digits the data text is never longer than RADIANCE's own `bsdf2klems` layout
//! (one `\t%.3e\n` per value) for the same matrix.

use crate::common;
use crate::interop_xml_support;

use goniod::bsdf::klems::KlemsBasis;
use goniod::bsdf::Bsdf;
use goniod::fit::ward::klems_out::klems_xml_on;
use goniod::formats::xml::{self, BlockData, Metadata};
use interop_xml_support::*;

/// `v` as C's `%.3e`.
fn c_e3(v: f64) -> String {
    let r = format!("{v:.3e}");
    let (m, e) = r.split_once('e').unwrap();
    let e: i32 = e.parse().unwrap();
    format!("{m}e{}{:02}", if e < 0 { '-' } else { '+' }, e.abs())
}

/// The text of every `ScatteringData` element, in order.
fn data_texts(doc: &str) -> Vec<&str> {
    doc.split("<ScatteringData>")
        .skip(1)
        .map(|s| &s[..s.find("</ScatteringData>").unwrap()])
        .collect()
}

#[test]
fn written_klems_is_no_larger_than_radiance_and_loads_in_radiance() {
    let Some(rad) =
        common::radiance("written_klems_is_no_larger_than_radiance_and_loads_in_radiance")
    else {
        return;
    };
    let tmp = common::tempdir();
    let w = walter();
    for (k, basis) in [KlemsBasis::full(), KlemsBasis::half()]
        .into_iter()
        .enumerate()
    {
        let doc = klems_xml_on(&w, &basis, 2, 2, &Metadata::default()).unwrap();
        assert_eq!(doc.blocks().len(), 4);
        let text = xml::to_string(&doc);
        // Size: each block's data text against RADIANCE's layout of the same values.
        let texts = data_texts(&text);
        assert_eq!(texts.len(), doc.blocks().len());
        for (t, b) in texts.iter().zip(doc.blocks()) {
            let BlockData::Klems(m) = &b.data else {
                panic!("not Klems")
            };
            let radiance: usize = m.values().iter().map(|&v| c_e3(v).len() + 2).sum();
            assert!(
                t.len() <= radiance,
                "{} {}: {} bytes vs RADIANCE's {radiance}",
                basis.name(),
                b.component,
                t.len()
            );
        }
        // Round trip: every value within half a unit of its 4th significant digit.
        let back = xml::read(&text, "klems.xml").unwrap();
        for (a, b) in doc.blocks().iter().zip(back.blocks()) {
            let (BlockData::Klems(ma), BlockData::Klems(mb)) = (&a.data, &b.data) else {
                panic!("not Klems")
            };
            for (p, q) in ma.values().iter().zip(mb.values()) {
                assert!((p - q).abs() <= 5e-4 * p.abs(), "{p} read back as {q}");
            }
        }
        // RADIANCE against goniod's unrounded matrix (rounding and RADIANCE's perturbation
        // together stay inside 1e-3) and against goniod's reading of the file.
        let path = tmp.path().join(format!("klems-{k}.xml"));
        std::fs::write(&path, &text).unwrap();
        check_against_radiance(&rad, &path, &doc, 40 + k as u64, tmp.path());
        check_against_radiance(&rad, &path, &back, 50 + k as u64, tmp.path());
        let report = check_bsdf_accepts(&rad, &path);
        // checkBSDF names Klems Full ("Klems_Full"); other bases are an "Unknown_Matrix".
        assert!(
            report.contains("Klems") || report.contains("_Matrix"),
            "{report}"
        );
        // The matrix is the model's: hemispherical transmittance at normal incidence within
        // a few percent of the model's own (Klems Half is coarse for a glossy lobe).
        let n = goniod::bsdf::Angles::new(0.0, 0.0).dir();
        let (hm, hk) = (
            w.hemispherical(n, goniod::bsdf::Hemisphere::Transmission),
            back.hemispherical(n, goniod::bsdf::Hemisphere::Transmission),
        );
        assert!(
            (hk / hm - 1.0).abs() < 0.05,
            "{}: {hk} vs {hm}",
            basis.name()
        );
    }
}

/// The `bench ward` cases' truth restricted to front transmission, as `goniod bench ward
/// score` scores it (its `OneComponent`).
struct FrontTransmission(goniod::formats::material::Material);

impl Bsdf for FrontTransmission {
    fn eval(&self, i: goniod::bsdf::Dir, o: goniod::bsdf::Dir) -> f64 {
        let c = goniod::bsdf::Component::of(i, o);
        if c.source != goniod::bsdf::Side::Front || c.kind != goniod::bsdf::Hemisphere::Transmission
        {
            return 0.0;
        }
        self.0.eval(i, o)
    }
    fn components(&self) -> Vec<goniod::bsdf::Component> {
        vec![goniod::bsdf::Component::new(
            goniod::bsdf::Side::Front,
            goniod::bsdf::Hemisphere::Transmission,
        )]
    }
    fn describe(&self) -> String {
        format!("{} (front transmission only)", self.0.describe())
    }
}

/// A measurement, not a test (`--ignored`): the best a Klems Full matrix can score on the
/// `bench ward` cases (the truth itself projected by `klems_out`), next to the Klems files in
/// `$KLEMS_BENCH_DIR/<case>/` (default `/tmp/wb2`, as written by `bench/ward_vs_radiance.sh`),
/// on the bench's 32 x 32 grid and on a 256 x 256 one. The incidences are `bench ward`'s; the
/// 32-grid numbers are checked against `goniod bench ward score` on the same file, so the two
/// lists cannot drift apart. `KLEMS_EXTRA` adds files (`:`-separated, each scored for the
/// case its path names).
///
/// `cargo test --release --test fit_ward_klems -- --ignored --nocapture`
#[test]
#[ignore]
fn klems_truth_projection_bound() {
    use goniod::bsdf::Angles;
    use goniod::fit::metrics::score;
    let root = std::path::PathBuf::from(
        std::env::var("KLEMS_BENCH_DIR").unwrap_or_else(|_| "/tmp/wb2".into()),
    );
    let tmp = common::tempdir();
    for case in ["frosted-glass", "redirecting-film"] {
        let (measured, unmeasured): (Vec<Angles>, Vec<Angles>) = if case == "frosted-glass" {
            (
                [0.0, 15.0, 30.0, 45.0, 60.0, 75.0]
                    .iter()
                    .map(|&t| Angles::new(t, 0.0))
                    .collect(),
                [7.5, 22.5, 37.5, 52.5, 67.5]
                    .iter()
                    .map(|&t| Angles::new(t, 90.0))
                    .collect(),
            )
        } else {
            let mut m = vec![Angles::new(0.0, 0.0)];
            for t in [20.0, 40.0, 60.0] {
                m.extend((0..8).map(|k| Angles::new(t, 45.0 * k as f64)));
            }
            let u = [(10.0, 22.5), (30.0, 67.5), (50.0, 202.5), (30.0, 292.5)];
            (m, u.iter().map(|&(t, p)| Angles::new(t, p)).collect())
        };
        let (m, u): (Vec<_>, Vec<_>) = (
            measured.iter().map(|a| a.dir()).collect(),
            unmeasured.iter().map(|a| a.dir()).collect(),
        );
        let truth = FrontTransmission(goniod::formats::material::preset(case).unwrap());
        let t0 = std::time::Instant::now();
        let bound = klems_xml_on(&truth, &KlemsBasis::full(), 12, 6, &Metadata::default()).unwrap();
        let secs = t0.elapsed().as_secs_f64();
        let bound_path = tmp.path().join(format!("{case}-truth-klems.xml"));
        std::fs::write(&bound_path, xml::to_string(&bound)).unwrap();
        println!("{case}: truth projection (k_in 12, k_out 6) in {secs:.1} s");
        let mut files = vec![bound_path];
        for f in ["goniod_klems.xml", "radiance_klems.xml"] {
            let p = root.join(case).join(f);
            if p.exists() {
                files.push(p);
            }
        }
        // More files to score, `:`-separated; each goes to the case its path names.
        let extra = std::env::var("KLEMS_EXTRA").unwrap_or_default();
        files.extend(
            extra
                .split(':')
                .filter(|p| !p.is_empty() && p.contains(case))
                .map(std::path::PathBuf::from),
        );
        let cli = std::process::Command::new(common::goniod_bin())
            .args(["bench", "ward", "score", "--case", case])
            .args(&files)
            .output()
            .unwrap();
        assert!(
            cli.status.success(),
            "{}",
            String::from_utf8_lossy(&cli.stderr)
        );
        let cli: serde_json::Value = serde_json::from_slice(&cli.stdout).unwrap();
        for f in &files {
            let text = std::fs::read_to_string(f).unwrap();
            let model = xml::read(&text, "k").unwrap();
            let mut line = format!("  {:>9} B  {}", text.len(), f.display());
            for grid in [32, 256] {
                let sm = score(&truth, &model, &m, grid).unwrap();
                let su = score(&truth, &model, &u, grid).unwrap();
                if grid == 32 {
                    let want = &cli[f.display().to_string()]["measured"]["rel_rms"];
                    assert!(
                        (want.as_f64().unwrap() - sm.rel_rms).abs() < 1e-9,
                        "{want} {sm:?}"
                    );
                    let want = &cli[f.display().to_string()]["unmeasured"]["log_rms"];
                    assert!(
                        (want.as_f64().unwrap() - su.log_rms).abs() < 1e-9,
                        "{want} {su:?}"
                    );
                }
                line += &format!(
                    "  grid {grid}: rel {:.3} / {:.3}  log {:.3} / {:.3}",
                    sm.rel_rms, su.rel_rms, sm.log_rms, su.log_rms
                );
            }
            println!("{line}");
        }
    }
}
