//! Tensor trees RADIANCE makes at test time (`bsdf2ttree -t3 -g 5` and `-t4`, from a
//! self-contained Walter `.cal` that goniod writes) load in goniod, evaluate as in RADIANCE
//! (1e-3), and survive a goniod write/read with identical values, which RADIANCE again
//! evaluates to goniod's values. This is also the test of the Shirley-Chiu orientation and of
//! both tree orders (child index vs leaf grid): a mistake in either moves values to the wrong
//! cells.
//!
//! `bsdf2ttree -t4 -g 5` is single-threaded and takes RADIANCE ~30 s of CPU (the largest part
//! of these tests); set `GONIOD_QUICK_INTEROP=1` to use `-g 4` while iterating.

use crate::common;
use crate::interop_xml_support;

use goniod::bsdf::Bsdf;
use goniod::formats::xml::{self, BlockData};
use interop_xml_support::*;
use std::process::Stdio;

fn radiance_tree(
    rad: &common::Radiance,
    rank: usize,
    g: u32,
    tmp: &std::path::Path,
) -> std::path::PathBuf {
    let cal = tmp.join("walter.cal");
    std::fs::write(&cal, walter().to_cal()).unwrap();
    let out = tmp.join(format!("radiance-t{rank}.xml"));
    let file = std::fs::File::create(&out).unwrap();
    let st = rad
        .cmd("bsdf2ttree")
        .current_dir(tmp)
        .arg(format!("-t{rank}"))
        .arg("-g")
        .arg(g.to_string())
        .arg("-f")
        .arg("walter.cal")
        .arg("walter")
        .stdout(file)
        .stderr(Stdio::null())
        .status()
        .expect("run bsdf2ttree");
    assert!(st.success(), "bsdf2ttree -t{rank} failed");
    out
}

fn check_rank(rank: usize, g: u32) {
    let name = format!("radiance_t{rank}_trees_load_evaluate_and_round_trip");
    let Some(rad) = common::radiance(&name) else {
        return;
    };
    let tmp = common::tempdir();
    let path = radiance_tree(&rad, rank, g, tmp.path());
    let text = std::fs::read_to_string(&path).unwrap();
    let model = xml::read(&text, &path.display().to_string()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(model.blocks().len(), 2);
    for b in model.blocks() {
        let BlockData::Tree(t) = &b.data else {
            panic!("not a tree")
        };
        assert_eq!(t.rank(), rank);
    }
    check_against_radiance(&rad, &path, &model, 40 + rank as u64, tmp.path());

    // goniod write -> read keeps every value; RADIANCE reads goniod's file the same way.
    let rewritten = tmp.path().join(format!("goniod-t{rank}.xml"));
    std::fs::write(&rewritten, xml::to_string(&model)).unwrap();
    let again = xml::read(&std::fs::read_to_string(&rewritten).unwrap(), "rewritten").unwrap();
    assert_eq!(
        again.blocks(),
        model.blocks(),
        "write/read changed the trees"
    );
    let mut rng = Rng(5);
    for _ in 0..2000 {
        let (i, o) = (rng.sphere().dir(), rng.sphere().dir());
        assert_eq!(model.eval(i, o), again.eval(i, o));
    }
    check_against_radiance(&rad, &rewritten, &again, 50 + rank as u64, tmp.path());
    check_bsdf_accepts(&rad, &rewritten);
}

#[test]
fn radiance_t3_trees_load_evaluate_and_round_trip() {
    check_rank(3, 5);
}

#[test]
fn radiance_t4_trees_load_evaluate_and_round_trip() {
    let quick = std::env::var("GONIOD_QUICK_INTEROP").is_ok_and(|v| v == "1");
    check_rank(4, if quick { 4 } else { 5 });
}
