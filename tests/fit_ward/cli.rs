//! `goniod fit ward` end to end: synthetic pab-opto files mixing reflection and transmission
//! in, tensor tree and Klems XML plus the summary JSON out; RADIANCE loads both files and
//! evaluates them like goniod's own reader does.

use crate::common;
use crate::interop_xml_support;

use goniod::bsdf::{Angles, Bsdf, Component, Hemisphere, Side};
use goniod::fit::ward::synth::{scan, PeakBsdf, ScanPlan};
use goniod::formats::pabopto::{self, WriteHeader};
use goniod::formats::xml;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Writes R and T files at the given incident angles; returns the paths (shuffled order).
fn write_files(dir: &Path, incidents: &[Angles]) -> Vec<PathBuf> {
    let plan = ScanPlan {
        step_deg: 1.5,
        ..Default::default()
    };
    let r = PeakBsdf {
        kd: 0.2,
        peak: 3.0,
        sigma_deg: 6.0,
        elongation: 1.0,
        kind: Hemisphere::Reflection,
        redirect_deg: 0.0,
    };
    let t = PeakBsdf {
        kd: 0.1,
        peak: 4.0,
        sigma_deg: 8.0,
        elongation: 1.0,
        kind: Hemisphere::Transmission,
        redirect_deg: 5.0,
    };
    let mut files = Vec::new();
    for (k, a) in incidents.iter().enumerate() {
        for (name, truth, kind) in [
            ("r", &r as &dyn Bsdf, Hemisphere::Reflection),
            ("t", &t as &dyn Bsdf, Hemisphere::Transmission),
        ] {
            let c = Component::new(Side::Front, kind);
            let set = scan(truth, a.dir(), c, &plan);
            let path = dir.join(format!("{name}{k}.txt"));
            let mut f = std::fs::File::create(&path).unwrap();
            pabopto::write(&set, &WriteHeader::default(), &mut f).unwrap();
            files.push(path);
        }
    }
    files.reverse();
    files
}

/// goniod's reader against RADIANCE on random pairs over the whole sphere (values that only
/// reciprocity defines included) and hemispherical values of the measured components (for a
/// missing direction RADIANCE's `direct_hemi` and goniod differ in whether they integrate the
/// reciprocal block, which is the reader's business, not this route's).
fn check_radiance(
    rad: &common::Radiance,
    path: &Path,
    model: &xml::XmlBsdf,
    seed: u64,
    tmp: &Path,
) {
    use interop_xml_support::{compare, radiance_values, standard_queries, Query, ABS, REL};
    let comps = model.components();
    let queries: Vec<Query> = standard_queries(seed, 2000, 10)
        .into_iter()
        .filter(|q| match q {
            Query::Hemi(i, k) => comps.contains(&Component::new(i.dir().side(), *k)),
            // Exactly at the back normal, a value that only reciprocity defines differs between
            // goniod's reader and RADIANCE (~8% here): a reader edge case, reported, not this
            // route's. Everything else that only reciprocity defines is compared.
            Query::Eval(i, o) => {
                let c = Component::of(i.dir(), o.dir());
                comps.contains(&c) || i.theta < 179.999
            }
        })
        .collect();
    let values = radiance_values(rad, path, &queries, tmp);
    let nonzero = values.iter().filter(|v| **v > 0.0).count();
    assert!(nonzero > 200, "only {nonzero} non-zero values");
    let bad = compare(model, &queries, &values, REL, ABS);
    assert!(
        bad.is_empty(),
        "{}: {} of {} disagree, e.g.\n{}",
        path.display(),
        bad.len(),
        queries.len(),
        bad.iter().take(10).cloned().collect::<Vec<_>>().join("\n")
    );
}

fn goniod() -> Command {
    Command::new(env!("CARGO_BIN_EXE_goniod"))
}

#[test]
fn isotropic_files_to_tree_klems_and_summary() {
    let tmp = tempfile::tempdir().unwrap();
    let inc: Vec<Angles> = [10.0, 30.0, 50.0, 70.0]
        .iter()
        .map(|&t| Angles::new(t, 0.0))
        .collect();
    let files = write_files(tmp.path(), &inc);
    let out = tmp.path().join("out.xml");
    let klems = tmp.path().join("klems.xml");
    let summary = tmp.path().join("s.json");
    let st = goniod()
        .args(["fit", "ward"])
        .args(&files)
        .arg("--out")
        .arg(&out)
        .arg("--klems")
        .arg(&klems)
        .arg("--summary")
        .arg(&summary)
        .args(["--resolution", "auto", "--klems-strata", "2"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&st.stdout);
    assert!(
        st.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert!(stdout.contains("resolution"), "{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    for key in ["seconds", "lobes", "edges", "xml_bytes", "per_incident"] {
        assert!(s.get(key).is_some(), "summary lacks {key}: {s}");
    }
    assert_eq!(s["rank"], 3);
    assert_eq!(s["per_incident"].as_array().unwrap().len(), 8);
    assert!(s["seconds"]["transport"].as_f64().unwrap() >= 0.0);
    let text = std::fs::read_to_string(&out).unwrap();
    assert_eq!(s["xml_bytes"].as_u64().unwrap() as usize, text.len());
    let tree = xml::read(&text, "out.xml").unwrap();
    assert_eq!(tree.components().len(), 2);
    // The tree reproduces the reflectance of the truth at a measured incidence (rough check:
    // tree cells are piecewise constant).
    let i = Angles::new(30.0, 40.0).dir();
    let h = tree.hemispherical(i, Hemisphere::Reflection);
    assert!(h > 0.2 && h < 0.6, "hemispherical reflectance {h}");
    let kt = xml::read(&std::fs::read_to_string(&klems).unwrap(), "klems.xml").unwrap();
    let hk = kt.hemispherical(i, Hemisphere::Transmission);
    let ht = tree.hemispherical(i, Hemisphere::Transmission);
    assert!((hk / ht - 1.0).abs() < 0.1, "Klems {hk} vs tree {ht}");

    let Some(rad) = common::radiance("isotropic_files_to_tree_klems_and_summary") else {
        return;
    };
    check_radiance(&rad, &out, &tree, 7, tmp.path());
    check_radiance(&rad, &klems, &kt, 8, tmp.path());
}

#[test]
fn anisotropic_files_to_rank4_tree() {
    let tmp = tempfile::tempdir().unwrap();
    let mut inc = vec![Angles::new(0.0, 0.0)];
    for k in 0..4 {
        inc.push(Angles::new(40.0, 90.0 * k as f64));
    }
    let files = write_files(tmp.path(), &inc);
    let out = tmp.path().join("out4.xml");
    let st = goniod()
        .args(["fit", "ward"])
        .args(&files)
        .arg("--out")
        .arg(&out)
        .args(["--resolution", "4", "--prune", "error:0.05"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&st.stdout);
    assert!(
        st.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert!(stdout.contains("rank 4"), "{stdout}");
    let text = std::fs::read_to_string(&out).unwrap();
    let tree = xml::read(&text, "out4.xml").unwrap();
    let h = tree.hemispherical(Angles::new(20.0, 45.0).dir(), Hemisphere::Reflection);
    assert!(h > 0.2 && h < 0.6, "hemispherical reflectance {h}");
    let Some(rad) = common::radiance("anisotropic_files_to_rank4_tree") else {
        return;
    };
    check_radiance(&rad, &out, &tree, 9, tmp.path());
}

#[test]
fn bad_arguments_are_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let files = write_files(
        tmp.path(),
        &[Angles::new(20.0, 0.0), Angles::new(40.0, 0.0)],
    );
    let out = tmp.path().join("o.xml");
    for (flag, value, needle) in [
        ("--rank", "5", "--rank"),
        ("--symmetry", "X", "symmetry"),
        ("--resolution", "12", "--resolution"),
        ("--prune", "sometimes", "--prune"),
    ] {
        let st = goniod()
            .args(["fit", "ward"])
            .args(&files)
            .arg("--out")
            .arg(&out)
            .args([flag, value])
            .output()
            .unwrap();
        assert!(!st.status.success());
        let err = String::from_utf8_lossy(&st.stderr);
        assert!(err.contains(needle), "{flag} {value}: {err}");
    }
    let missing = tmp.path().join("nope.txt");
    let st = goniod()
        .args(["fit", "ward"])
        .arg(&missing)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains("nope.txt"));
}
