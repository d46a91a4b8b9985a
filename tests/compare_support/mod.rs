//! Shared by the compare tests: a small simulated scan as pab-opto files, and an SVG reader.
#![allow(dead_code)]

use goniod::bsdf::{Angles, Dir, Hemisphere};
use goniod::fit::walter::synth::{scan, ScanPlan};
use goniod::formats::material::preset;
use goniod::formats::pabopto::{write, WriteHeader};
use quick_xml::events::Event;
use quick_xml::Reader;
use std::path::{Path, PathBuf};

/// Writes a small frosted-glass scan (incident theta with a gap between 20 and 50) as
/// pab-opto files.
pub fn files(dir: &Path) -> Vec<PathBuf> {
    let truth = preset("frosted-glass").unwrap();
    let incident: Vec<Dir> = [0.0, 10.0, 20.0, 50.0, 60.0]
        .iter()
        .map(|&t| Angles::new(t, 0.0).dir())
        .collect();
    let plan = ScanPlan {
        incident,
        hemispheres: vec![Hemisphere::Reflection, Hemisphere::Transmission],
        path_spacing_deg: 5.0,
        along_deg: 1.5,
        peak_patch: Some((4.0, 0.5)),
        noise: 0.01,
        seed: 5,
        ..ScanPlan::default()
    };
    let sets = scan(&truth, &plan).sets;
    sets.iter()
        .enumerate()
        .map(|(k, s)| {
            let p = dir.join(format!("set{k}.txt"));
            let mut f = std::fs::File::create(&p).unwrap();
            write(s, &WriteHeader::default(), &mut f).unwrap();
            p
        })
        .collect()
}

/// Every element's text, and the attributes of every `circle`.
pub fn parse_svg(text: &str) -> (Vec<String>, Vec<Vec<(String, String)>>) {
    let mut r = Reader::from_str(text);
    let (mut texts, mut circles) = (Vec::new(), Vec::new());
    let mut in_text = false;
    loop {
        match r.read_event().expect("valid SVG") {
            Event::Start(e) if e.name().as_ref() == b"text" => in_text = true,
            Event::End(e) if e.name().as_ref() == b"text" => in_text = false,
            Event::Text(t) if in_text => {
                texts.push(String::from_utf8_lossy(t.as_ref()).trim().to_string())
            }
            Event::Start(e) | Event::Empty(e) if e.name().as_ref() == b"circle" => circles.push(
                e.attributes()
                    .map(|a| {
                        let a = a.unwrap();
                        (
                            String::from_utf8_lossy(a.key.as_ref()).to_string(),
                            String::from_utf8_lossy(&a.value).to_string(),
                        )
                    })
                    .collect(),
            ),
            Event::Eof => break,
            _ => {}
        }
    }
    (texts, circles)
}
