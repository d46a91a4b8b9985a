//! Raw Mountain exports calibrated as a lab does it, through the built binary: a synthetic
//! export of a known glossy paper measured with a known beam signal and aperture (noise floor,
//! negative values, Mountain's header keys), and a second export of a Lambertian R = 0.99
//! reference standard. Every route (beam signal x aperture, reference standard, explicit
//! scale) recovers the true DSF within 1 %; `--relative` keeps the detector's units and says
//! so; truncated copies, repeated imports and exports into occupied folders are refused.

use crate::raw_support;

use goniod::bsdf::{Bsdf, Dir};
use goniod::formats::pabopto::calibration::{Calibration, RELATIVE_UNITS};
use goniod::formats::pabopto::{read, RawHandling, ReadOptions};
use goniod::store::Store;
use raw_support::*;
use std::path::Path;

/// Least-squares ratio of stored to true DSF over a scan's samples (1 when calibrated).
async fn recovered_ratio(db: &Path, scan: i64, truth: &dyn Bsdf, incident: Dir) -> f64 {
    let s = Store::open(db).await.unwrap();
    let (mut num, mut den) = (0.0, 0.0);
    for seg in s.segments(scan, None).await.unwrap() {
        for x in &seg.samples {
            let o = x.outgoing.dir();
            let t = truth.eval(incident, o) * o.z();
            num += x.bsdf * o.z() * t;
            den += t * t;
        }
    }
    s.close().await;
    num / den
}

fn fine() -> Sampling {
    Sampling {
        ring_deg: 2.0,
        along_deg: 0.5,
        max_theta: 89.5,
        peak_patch: Some((4.0, 0.2)),
        floor_ua: 5e-4,
        relative: 0.01,
    }
}

#[test]
fn each_calibration_route_recovers_the_true_dsf() {
    let dir = tempfile::tempdir().unwrap();
    let paper = walter_paper();
    let theta = 26.842099999999995;
    let sample = write_raw(dir.path(), "paper.txt", &paper, theta, &fine(), 11, None);
    let reference = write_raw(
        dir.path(),
        "white-standard.txt",
        &lambertian(0.99),
        theta,
        &fine(),
        12,
        None,
    );
    assert!(
        sample.negative > 0 && reference.negative > 0,
        "noise gives negatives"
    );
    let db = dir.path().join("g.db");
    let (db_s, file, refr) = (
        db.to_str().unwrap(),
        sample.path.to_str().unwrap(),
        reference.path.to_str().unwrap(),
    );
    let beam = BEAM_UA.to_string();
    let ap = APERTURE_SR.to_string();
    let scale = (1.0 / (BEAM_UA * APERTURE_SR)).to_string();
    let routes: Vec<(&str, Vec<&str>)> = vec![
        ("beam", vec!["--beam-signal", &beam, "--aperture-sr", &ap]),
        (
            "reference",
            vec!["--reference", refr, "--reference-reflectance", "0.99"],
        ),
        ("scale", vec!["--scale", &scale]),
        ("relative", vec!["--relative"]),
    ];
    let i = radiance_dir(goniod::bsdf::Angles::new(theta, 0.0));
    let rt = tokio::runtime::Runtime::new().unwrap();
    for (k, (name, opts)) in routes.iter().enumerate() {
        let mut args = vec!["import", file, "--material", "paper", "--database", db_s];
        args.extend(opts.iter().copied());
        if k > 0 {
            args.push("--again");
        }
        let said = ok(&args);
        let scan = k as i64 + 1;
        assert!(said.contains(&format!("scan {scan} imported")), "{said}");
        let r = rt.block_on(recovered_ratio(&db, scan, &paper, i));
        let k_true = BEAM_UA * APERTURE_SR;
        let err = if *name == "relative" {
            assert!(said.contains(RELATIVE_UNITS), "{said}");
            r / k_true - 1.0
        } else {
            assert!(said.contains("values in 1/sr"), "{said}");
            r - 1.0
        };
        println!("{name}: recovered DSF / true DSF - 1 = {err:+.2e} ({said})");
        assert!(err.abs() < 0.01, "{name}: {err}");
        // The record says which calibration, with its parameters.
        let rec = rt.block_on(async {
            let s = Store::open(&db).await.unwrap();
            let r = s.scan(scan).await.unwrap();
            s.close().await;
            r
        });
        let cal: Calibration =
            serde_json::from_str(rec.import_calibration_json.as_deref().unwrap()).unwrap();
        assert_eq!(cal.kind(), *name);
        assert_eq!(rec.units == RELATIVE_UNITS, *name == "relative");
    }

    // The reference route's scale against the truth, in the library.
    let text = std::fs::read(&reference.path).unwrap();
    let opts = ReadOptions {
        flip: false,
        raw: RawHandling::Uncalibrated,
    };
    let p = read(&text[..], "white-standard.txt", &opts).unwrap();
    let c = Calibration::reference(&p, "white-standard.txt", 0.99).unwrap();
    let err = c.scale() * BEAM_UA * APERTURE_SR - 1.0;
    println!(
        "reference standard: scale {:e} vs true {:e} ({err:+.2e}); {}",
        c.scale(),
        1.0 / (BEAM_UA * APERTURE_SR),
        c.note()
    );
    assert!(err.abs() < 0.01);
}

#[test]
fn raw_files_without_a_calibration_list_the_choices_and_normalise_is_relative() {
    let dir = tempfile::tempdir().unwrap();
    let w = write_raw(
        dir.path(),
        "a.txt",
        &walter_paper(),
        30.0,
        &Sampling::coarse(),
        1,
        None,
    );
    let f = w.path.to_str().unwrap();
    let out = dir.path().join("o");
    let o = out.to_str().unwrap();
    let db = dir.path().join("g.db");
    for args in [
        vec![
            "import",
            f,
            "--material",
            "m",
            "--database",
            db.to_str().unwrap(),
        ],
        vec!["fit", "walter", f, "--out", o],
        vec!["fit", "ward", f, "--out", o],
        vec!["compare", f, "--out", o, "--quick"],
        vec!["stability", f, "--out", o, "--quick"],
    ] {
        let (okay, _, err) = run(&args);
        assert!(!okay, "{args:?} accepted a raw file without a calibration");
        for choice in ["--beam-signal", "--reference", "--scale", "--relative"] {
            assert!(err.contains(choice), "{args:?}: {err}");
        }
        assert!(err.contains("a.txt"), "{err}");
    }
    let said = ok(&[
        "import",
        f,
        "--material",
        "m",
        "--normalise",
        "--database",
        db.to_str().unwrap(),
    ]);
    assert!(said.contains("--normalise is --relative"), "{said}");
    assert!(said.contains("not a reflectance"), "{said}");
    assert!(said.contains(RELATIVE_UNITS), "{said}");
}

#[test]
fn truncated_copies_are_refused_unless_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let s = Sampling::coarse();
    let probe = write_raw(dir.path(), "probe.txt", &walter_paper(), 30.0, &s, 3, None);
    let declared = probe.points + 700;
    let w = write_raw(
        dir.path(),
        "cut.txt",
        &walter_paper(),
        30.0,
        &s,
        3,
        Some(declared),
    );
    let f = w.path.to_str().unwrap();
    let db = dir.path().join("g.db");
    let counts = [declared.to_string(), w.points.to_string()];
    let share = format!("{:.1}% missing", 100.0 * 700.0 / declared as f64);
    for args in [
        vec![
            "import",
            f,
            "--material",
            "m",
            "--relative",
            "--database",
            db.to_str().unwrap(),
        ],
        vec!["fit", "walter", f, "--relative", "--out", "p.json"],
    ] {
        let (okay, _, err) = run(&args);
        assert!(!okay, "{args:?} accepted a truncated copy");
        assert!(err.contains("truncated"), "{err}");
        for c in counts.iter().chain([&share]) {
            assert!(err.contains(c.as_str()), "{err} lacks {c}");
        }
    }
    let said = ok(&[
        "import",
        f,
        "--material",
        "m",
        "--relative",
        "--allow-truncated",
        "--database",
        db.to_str().unwrap(),
    ]);
    assert!(
        said.contains("warning") && said.contains("truncated"),
        "{said}"
    );
    for c in &counts {
        assert!(said.contains(c.as_str()), "{said} lacks {c}");
    }
}

#[test]
fn same_content_is_not_imported_twice_and_exports_keep_folders_clean() {
    let dir = tempfile::tempdir().unwrap();
    let s = Sampling::coarse();
    let a = write_raw(
        dir.path(),
        "a.txt",
        &walter_paper(),
        26.842099999999995,
        &s,
        5,
        None,
    );
    let b = write_raw(dir.path(), "b.txt", &walter_paper(), 50.0, &s, 6, None);
    let db = dir.path().join("g.db");
    let (db_s, fa, fb) = (
        db.to_str().unwrap(),
        a.path.to_str().unwrap(),
        b.path.to_str().unwrap(),
    );
    let scale = (1.0 / (BEAM_UA * APERTURE_SR)).to_string();
    ok(&[
        "import",
        fa,
        fb,
        "--material",
        "m",
        "--scale",
        &scale,
        "--database",
        db_s,
    ]);
    // The same files in another order, or with another calibration, are the same content.
    for cal in [vec!["--scale", scale.as_str()], vec!["--relative"]] {
        let mut args = vec!["import", fb, fa, "--material", "m2", "--database", db_s];
        args.extend(cal);
        let (okay, _, err) = run(&args);
        assert!(!okay);
        assert!(
            err.contains("already stored as scan 1") && err.contains("--again"),
            "{err}"
        );
    }
    let said = ok(&[
        "import",
        fa,
        "--material",
        "m",
        "--scale",
        &scale,
        "--database",
        db_s,
    ]);
    assert!(
        said.contains("scan 2 imported"),
        "a subset is new content: {said}"
    );
    let said = ok(&[
        "import",
        fa,
        fb,
        "--material",
        "m",
        "--scale",
        &scale,
        "--database",
        db_s,
        "--again",
    ]);
    assert!(said.contains("scan 3 imported"), "{said}");

    // Export: an occupied folder is refused, --force writes; names and headers at 0.001 deg.
    let out = dir.path().join("export");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let o = out.to_str().unwrap();
    let (okay, _, err) = run(&["export", "1", "--dir", o, "--database", db_s]);
    assert!(
        !okay && err.contains("not empty") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_dir(&out).unwrap().count(),
        1,
        "nothing written"
    );
    ok(&["export", "1", "--dir", o, "--database", db_s, "--force"]);
    let name = out.join("front-reflection-theta26.842-phi90.txt");
    let text = std::fs::read_to_string(&name)
        .unwrap_or_else(|_| panic!("{:?}", std::fs::read_dir(&out).unwrap().collect::<Vec<_>>()));
    assert!(text.contains("#intheta 26.842\n"), "{}", &text[..200]);
    // Every sample line is the shortest text that reads back as the stored value.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let stored: Vec<(f64, f64, f64)> = rt.block_on(async {
        let s = Store::open(&db).await.unwrap();
        let v = s.segments(1, Some(0)).await.unwrap()[0]
            .samples
            .iter()
            .map(|x| (x.outgoing.theta, x.outgoing.phi, x.bsdf))
            .collect();
        s.close().await;
        v
    });
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(lines.len(), stored.len());
    for (l, (t, p, v)) in lines.iter().zip(&stored) {
        let w: Vec<&str> = l.split(' ').collect();
        for (word, x) in w.iter().zip([t, p, v]) {
            assert_eq!(word.parse::<f64>().unwrap().to_bits(), x.to_bits(), "{l}");
            // Rust's `{}` / `{:e}` print the shortest text that reads back exactly.
            let a = x.abs();
            let shortest = if *x == 0.0 || (1e-5..1e15).contains(&a) {
                format!("{x}")
            } else {
                format!("{x:e}")
            };
            assert_eq!(*word, shortest, "{l}");
        }
    }
}
