//! `goniod compare`, `goniod choose` and `goniod suggest` end to end on pab-opto files of a
//! simulated scan: the output files, the charts as SVG, the choice and its failure report, and
//! a suggestion that fills a gap in incident theta.

use crate::common;
use crate::compare_support;

use compare_support::{files, parse_svg};
use std::process::Command;

fn goniod(args: &[&str]) -> std::process::Output {
    Command::new(common::goniod_bin())
        .args(args)
        .output()
        .expect("goniod runs")
}

#[test]
fn compare_choose_and_suggest_from_files() {
    let tmp = common::tempdir();
    let data = tmp.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    let paths = files(&data);
    let out = tmp.path().join("cmp");
    let mut args: Vec<String> = vec!["compare".into()];
    args.extend(paths.iter().map(|p| p.display().to_string()));
    args.extend(
        [
            "--truth",
            "frosted-glass",
            "--candidates",
            "walter-params,ward-tt3-g4,klems-half",
            "--quick",
            "--out",
        ]
        .map(String::from),
    );
    args.push(out.display().to_string());
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = goniod(&argv);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // Tables: the same rows in CSV and Markdown, plus the measured data's own size.
    let csv = std::fs::read_to_string(out.join("candidates.csv")).unwrap();
    let md = std::fs::read_to_string(out.join("candidates.md")).unwrap();
    let labels = ["walter-params", "ward-tt3-g4", "klems-half"];
    for l in labels.iter().chain(&["measured-pabopto"]) {
        assert_eq!(
            csv.lines()
                .filter(|x| x.starts_with(&format!("{l},")))
                .count(),
            1,
            "{l}\n{csv}"
        );
        assert_eq!(
            md.lines()
                .filter(|x| x.starts_with(&format!("| {l} |")))
                .count(),
            1,
            "{l}\n{md}"
        );
    }
    let header = csv.lines().next().unwrap();
    assert!(header.contains("peak_mem_bytes") && header.contains("gzip_bytes"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("candidates.json")).unwrap())
            .unwrap();
    let cands = json["candidates"].as_array().unwrap();
    assert_eq!(cands.len(), 3);
    for c in cands {
        let file = out.join(c["file"].as_str().unwrap());
        assert!(file.exists(), "{}", file.display());
        assert_eq!(
            std::fs::metadata(&file).unwrap().len(),
            c["bytes"].as_u64().unwrap()
        );
        // The binary registers the counting allocator: peaks are measured.
        assert!(c["peak_bytes"].as_u64().unwrap() > 0, "{c}");
    }

    // Charts: valid SVG, axes labelled with units, one labelled point per candidate.
    for (name, x_unit) in [
        ("error_vs_time.svg", "[s]"),
        ("error_vs_storage.svg", "[bytes]"),
    ] {
        let svg = std::fs::read_to_string(out.join(name)).unwrap();
        let (texts, circles) = parse_svg(&svg);
        assert!(
            texts.iter().any(|t| t.contains(x_unit)),
            "{name}: {texts:?}"
        );
        assert!(
            texts.iter().any(|t| t.starts_with("relative RMS error")),
            "{name}"
        );
        assert!(
            texts.iter().any(|t| t.starts_with("Pareto front")),
            "{name}: legend"
        );
        for l in labels {
            assert_eq!(
                texts.iter().filter(|t| *t == l).count(),
                1,
                "{name}: label {l}"
            );
        }
        let points = circles
            .iter()
            .filter(|a| a.iter().any(|(k, v)| k == "r" && v == "6"))
            .count();
        assert_eq!(points, labels.len(), "{name}: one point per candidate");
    }
    for name in ["per_incident.svg", "hemisphere_map.svg"] {
        let svg = std::fs::read_to_string(out.join(name)).unwrap();
        let (texts, _) = parse_svg(&svg);
        assert!(
            texts.iter().any(|t| t.contains("[1")),
            "{name}: unit label {texts:?}"
        );
    }

    // choose: the Walter parameters meet a Walter material's scene and are written.
    let scene = tmp.path().join("scene.toml");
    std::fs::write(&scene, "max_rel_rms = 0.05\ncomponents = [\"front-transmission\"]\nincident_range = { theta = [0, 60], phi = [0, 0], step_deg = 15 }\n").unwrap();
    let chosen = tmp.path().join("chosen.json");
    let o = goniod(&[
        "choose",
        "--from",
        out.to_str().unwrap(),
        "--scene",
        scene.to_str().unwrap(),
        "--out",
        chosen.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("Chosen: **walter-params**"), "{stdout}");
    assert!(std::fs::read_to_string(&chosen)
        .unwrap()
        .contains("\"walter\""));
    assert!(tmp.path().join("chosen.json.choice.md").exists());
    let text = std::fs::read_to_string(tmp.path().join("chosen.json.choice.json")).unwrap();
    let choice: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(
        choice["rows"].as_array().is_some_and(|r| !r.is_empty()),
        "{choice}"
    );
    common::assert_numbers_for_people(&text);

    // An impossible scene: non-zero exit naming the requirement and the margin.
    std::fs::write(&scene, "max_rel_rms = 1e-7\n").unwrap();
    let o = goniod(&[
        "choose",
        "--from",
        out.to_str().unwrap(),
        "--scene",
        scene.to_str().unwrap(),
        "--out",
        tmp.path().join("none.xml").to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("max_rel_rms") && stderr.contains("over by"),
        "{stderr}"
    );
    assert!(!tmp.path().join("none.xml").exists());

    // A typo in a scene is refused with the key named.
    std::fs::write(&scene, "max_rel_rsm = 0.1\n").unwrap();
    let o = goniod(&[
        "choose",
        "--from",
        out.to_str().unwrap(),
        "--scene",
        scene.to_str().unwrap(),
        "--out",
        tmp.path().join("x.xml").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("max_rel_rsm"));

    // suggest: the first direction lies in the measured gap (20, 50).
    std::fs::write(
        &scene,
        "incident_range = { theta = [0, 60], phi = [0, 0], step_deg = 5 }\n",
    )
    .unwrap();
    let o = goniod(&[
        "suggest",
        "--from",
        out.to_str().unwrap(),
        "--scene",
        scene.to_str().unwrap(),
        "--count",
        "2",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    common::assert_numbers_for_people(&String::from_utf8_lossy(&o.stdout));
    let first = s[0]["incident"]["theta"].as_f64().unwrap();
    assert!(first > 20.0 && first < 50.0, "{s}");
    assert!(s[0]["reason"]
        .as_str()
        .unwrap()
        .contains("nearest measured"));
}
