//! The stability study as a library: deterministic for its seeds, and against a refit of the
//! unperturbed data the zero-perturbation level has (near) zero error.

use goniod::fit::stability::{
    material_plan, material_score_directions, run, Kind, Method, Reference, StudyOptions,
};
use goniod::fit::walter::synth::scan;
use goniod::formats::material::preset;

fn small() -> StudyOptions {
    StudyOptions {
        levels: vec![(Kind::Noise, vec![0.0, 0.05]), (Kind::Decimate, vec![2.0])],
        seeds: 2,
        ..StudyOptions::quick()
    }
}

#[test]
fn same_seeds_same_numbers() {
    let truth = preset("frosted-glass").unwrap();
    let plan = material_plan(&truth, true);
    let base = scan(&truth, &plan).sets;
    let at = material_score_directions(&plan);
    let opts = small();
    let a = run(
        &base,
        Reference::Truth(&truth),
        &at,
        &opts,
        &goniod::fit::clock::NoClock,
    )
    .unwrap();
    let b = run(
        &base,
        Reference::Truth(&truth),
        &at,
        &opts,
        &goniod::fit::clock::NoClock,
    )
    .unwrap();
    assert_eq!(a.rows.len(), 2 * 3);
    for (x, y) in a.trials.iter().zip(&b.trials) {
        assert_eq!(
            (x.method, x.kind, x.level, x.seed),
            (y.method, y.kind, y.level, y.seed)
        );
        let same = x
            .values
            .iter()
            .zip(&y.values)
            .all(|(p, q)| p == q || (p.is_nan() && q.is_nan()));
        assert!(same, "{x:?}\n{y:?}");
    }
    // Noise 0: every seed sees the same data, so the Ward route (which has no seed) agrees
    // with itself exactly; the 5% level spreads.
    let ward0 = a
        .rows
        .iter()
        .find(|r| r.method == Method::Ward && r.kind == Kind::Noise && r.level == 0.0)
        .unwrap();
    assert_eq!(ward0.get("rel_rms").unwrap().stat.unwrap().iqr, 0.0);
}

#[test]
fn refit_reference_gives_zero_error_without_perturbation() {
    let truth = preset("diffuse-paper").unwrap();
    let plan = material_plan(&truth, true);
    let base = scan(&truth, &plan).sets;
    let at = material_score_directions(&plan);
    let opts = StudyOptions {
        methods: vec![Method::Walter],
        baseline_noise: 0.0,
        ..small()
    };
    let s = run(
        &base,
        Reference::Refit,
        &at,
        &opts,
        &goniod::fit::clock::NoClock,
    )
    .unwrap();
    let r0 = s
        .rows
        .iter()
        .find(|r| r.kind == Kind::Noise && r.level == 0.0)
        .unwrap();
    let e0 = r0.get("rel_rms").unwrap().stat.unwrap().median;
    let r5 = s
        .rows
        .iter()
        .find(|r| r.kind == Kind::Noise && r.level == 0.05)
        .unwrap();
    let e5 = r5.get("rel_rms").unwrap().stat.unwrap().median;
    assert!(e0 < 1e-3, "unperturbed refit error {e0}");
    assert!(e5 > e0, "5% noise {e5} vs none {e0}");
    assert!(s.reference.contains("refit"));
}
