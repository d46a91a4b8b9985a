//! `goniod export` / `goniod import`: one pab-opto file per incident direction and hemisphere,
//! named from the plan only; RADIANCE's `pabopto2bsdf` accepts them; re-import gives back
//! theta, phi and value exactly. Raw Mountain exports import with a scale.

use crate::common;

use goniod::store::Store;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn goniod() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_goniod"))
}

fn run(args: &[&str]) -> String {
    let out = Command::new(goniod()).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "goniod {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Per block: (theta bits, phi bits, value bits, flags) of a scan's samples.
async fn triples(db: &Path, scan: i64) -> BTreeMap<u32, Vec<(u64, u64, u64, u8)>> {
    let s = Store::open(db).await.unwrap();
    let mut m: BTreeMap<u32, Vec<(u64, u64, u64, u8)>> = BTreeMap::new();
    for seg in s.segments(scan, None).await.unwrap() {
        for x in &seg.samples {
            m.entry(seg.block).or_default().push((
                x.outgoing.theta.to_bits(),
                x.outgoing.phi.to_bits(),
                x.bsdf.to_bits(),
                x.flags,
            ));
        }
    }
    s.close().await;
    m
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn export_import_round_trip_and_radiance_accepts_the_files() {
    let sim = goniod::acquisition::connect::sim_next_to(&goniod());
    assert!(sim.exists(), "gonio-sim not found at {}", sim.display());
    let dir = tempfile::tempdir().unwrap();
    let plan = dir.path().join("plan.json");
    std::fs::write(
        &plan,
        r#"{"incident": [{"theta": 20, "phi": 0}, {"theta": 45, "phi": 0}],
            "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 10,
            "step_deg": 1.0, "peak": {"radius_deg": 1.0, "step_deg": 0.5}}"#,
    )
    .unwrap();
    let db = dir.path().join("g.db");
    let dbs = db.to_str().unwrap();
    run(&[
        "scan",
        "run",
        plan.to_str().unwrap(),
        "--material",
        "frosted",
        "--database",
        dbs,
        "--sim",
        "--sim-arg=--material=frosted-glass",
        "--sim-arg=--speed=200",
    ]);
    let out = dir.path().join("export");
    let listing = run(&[
        "export",
        "1",
        "--dir",
        out.to_str().unwrap(),
        "--database",
        dbs,
    ]);
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "front-reflection-theta20-phi0.txt",
            "front-reflection-theta45-phi0.txt",
            "front-transmission-theta20-phi0.txt",
            "front-transmission-theta45-phi0.txt",
        ],
        "{listing}"
    );
    // Exactly three numbers per record; never an outgoing theta of 90.
    for n in &names {
        let text = std::fs::read_to_string(out.join(n)).unwrap();
        assert!(text.contains("#format: theta phi BSDF"));
        let data: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
        assert!(data.len() > 100, "{n}");
        for l in data {
            let f: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            assert_eq!(f.len(), 3, "{n}: {l}");
            assert_ne!(f[0], 90.0);
        }
    }

    // Re-import: theta, phi and value come back bit for bit.
    let files: Vec<String> = names
        .iter()
        .map(|n| out.join(n).to_string_lossy().into_owned())
        .collect();
    let mut args = vec!["import"];
    args.extend(files.iter().map(|s| s.as_str()));
    args.extend(["--material", "frosted-again", "--database", dbs]);
    let said = run(&args);
    assert!(said.contains("scan 2 imported"), "{said}");
    let original = triples(&db, 1).await;
    let back = triples(&db, 2).await;
    // The import holds one block per file, in the order given (sorted names above); map the
    // original's blocks (plan order: 20R, 20T, 45R, 45T) onto them.
    let order = [0u32, 2, 1, 3];
    let s = Store::open(&db).await.unwrap();
    let rec = s.scan(1).await.unwrap();
    s.close().await;
    for (imported_block, &orig_block) in order.iter().enumerate() {
        // Blind and saturated samples and anything on the other side are not exported.
        let exported: Vec<_> = original[&orig_block]
            .iter()
            .filter(|(t, _, v, flags)| {
                let front = f64::from_bits(*t) < 90.0;
                flags & 3 == 0 && f64::from_bits(*v).is_finite() && front == (orig_block % 2 == 0)
            })
            .map(|&(t, p, v, _)| (t, p, v))
            .collect();
        let got: Vec<_> = back[&(imported_block as u32)]
            .iter()
            .map(|&(t, p, v, _)| (t, p, v))
            .collect();
        assert_eq!(got.len(), exported.len(), "block {orig_block}");
        assert!(
            got == exported,
            "block {orig_block}: values differ after the round trip"
        );
    }
    assert_eq!(rec.state, "done");

    // RADIANCE reads the exported files.
    let Some(rad) = common::radiance("export_import_round_trip_and_radiance_accepts_the_files")
    else {
        return;
    };
    let sir = dir.path().join("refl.sir");
    let status = rad
        .cmd("pabopto2bsdf")
        .arg(&files[0])
        .arg(&files[1])
        .stdout(std::fs::File::create(&sir).unwrap())
        .status()
        .unwrap();
    assert!(
        status.success(),
        "pabopto2bsdf refused the reflection files"
    );
    assert!(std::fs::metadata(&sir).unwrap().len() > 1000);
}

#[test]
fn raw_mountain_exports_import_with_a_scale_and_are_refused_without() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw.txt");
    let mut text = String::from(
        "#sample_name \"film\"\n#format: theta phi [uA]\n#measured_at 2020-01-01\n#lamp halogen\n\
         #upphi 90\n#intheta 30\n#inphi 0\n#datapoints_in_file 50\n",
    );
    for k in 0..50 {
        text.push_str(&format!(
            "{} {} {}\n",
            10.0 + k as f64,
            5.0 * k as f64,
            0.5 + k as f64 * 0.01
        ));
    }
    std::fs::write(&raw, text).unwrap();
    let db = dir.path().join("g.db");
    let out = Command::new(goniod())
        .args([
            "import",
            raw.to_str().unwrap(),
            "--material",
            "film",
            "--database",
        ])
        .arg(&db)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("raw.txt"), "{err}");
    for choice in ["--beam-signal", "--reference", "--scale", "--relative"] {
        assert!(err.contains(choice), "{err}");
    }

    let said = run(&[
        "import",
        raw.to_str().unwrap(),
        "--material",
        "film",
        "--scale",
        "2",
        "--database",
        db.to_str().unwrap(),
    ]);
    assert!(said.contains("50 samples"), "{said}");
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let s = Store::open(&db).await.unwrap();
        let scan = s.scans().await.unwrap().remove(0);
        assert_eq!(scan.source, "import");
        let segs = s.segments(scan.id, None).await.unwrap();
        let x = segs[0].samples[3];
        // DSF = raw * scale; BSDF = DSF / |cos theta_out|; angles exactly as written.
        assert_eq!(x.outgoing.theta, 13.0);
        assert_eq!(x.outgoing.phi, 15.0);
        let want = (0.5 + 0.03) * 2.0 / 13f64.to_radians().cos();
        assert!((x.bsdf - want).abs() < 1e-12, "{} vs {want}", x.bsdf);
    });
}
