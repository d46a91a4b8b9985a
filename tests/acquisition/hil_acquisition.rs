//! Hardware in the loop: the run engine drives `gonio-sim` over a real pseudo-terminal through
//! the device driver, and the store keeps every sample.

use goniod::acquisition::check::check;
use goniod::acquisition::connect::{connect_serial, sim_next_to, SimProcess};
use goniod::acquisition::duration::{home_position, DurationModel};
use goniod::acquisition::engine::{scan_plan, submit, Engine, EngineConfig, Mode, Submission};
use goniod::acquisition::kinematics::InstrumentModel;
use goniod::acquisition::path::{self, Pass};
use goniod::acquisition::plan::{PlanFormat, ScanPlan};
use goniod::bsdf::{Angles, Dir};
use goniod::device::Goniometer;
use goniod::store::Store;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

fn sim_exe() -> std::path::PathBuf {
    let p = sim_next_to(Path::new(env!("CARGO_BIN_EXE_goniod")));
    assert!(
        p.exists(),
        "gonio-sim not found at {}: run `cargo build -p gonio-sim` (cargo test --workspace builds it)",
        p.display()
    );
    p
}

struct Run {
    store: Store,
    scan: i64,
    model: InstrumentModel,
    plan: ScanPlan,
    _dir: tempfile::TempDir,
}

async fn run_plan(sim_args: &[&str], plan_json: &str) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("hil.db")).await.unwrap();
    let args: Vec<String> = sim_args.iter().map(|s| s.to_string()).collect();
    let sim = SimProcess::spawn(&sim_exe(), &args).unwrap();
    let dev: Arc<dyn Goniometer> = Arc::new(connect_serial(&sim.pty, 115200).await.unwrap());
    // What the device reports about itself (`LIMITS?`, `DET?`): the same every time.
    let model = InstrumentModel::of_device(dev.as_ref());
    let plan = ScanPlan::parse(plan_json, PlanFormat::Json, "test").unwrap();
    let scan = submit(
        &store,
        &plan,
        &model,
        &Submission {
            material: "test".into(),
            ..Default::default()
        },
    )
    .await
    .unwrap();
    let engine = Engine::new(store.clone(), dev, EngineConfig::default());
    // Bounds a hang only: these runs take well under a minute even on a loaded machine.
    tokio::time::timeout(Duration::from_secs(600), engine.run(Mode::UntilIdle))
        .await
        .expect("the engine hung")
        .unwrap();
    drop(sim);
    Run {
        store,
        scan,
        model,
        plan,
        _dir: dir,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_scan_stores_every_sample() {
    let plan = r#"{"incident": [{"theta": 20, "phi": 0}, {"theta": 140, "phi": 30}],
        "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 15, "step_deg": 0.5,
        "peak": {"radius_deg": 1.0, "step_deg": 0.25}}"#;
    let r = run_plan(
        &[
            "--material",
            "diffuse-paper",
            "--seed",
            "5",
            "--speed",
            "20",
        ],
        plan,
    )
    .await;
    let rec = r.store.scan(r.scan).await.unwrap();
    assert_eq!(rec.state, "done", "{:?}", rec.state_reason);
    let report = check(&r.plan, DurationModel::new(&r.model, 20.0), "device");
    assert_eq!(rec.total_samples, report.points);
    assert_eq!(rec.done_samples, report.points);
    assert_eq!(r.store.sample_count(r.scan).await.unwrap(), report.points);
    assert!(rec.calibration_json.is_some() && rec.device_json.is_some());

    // Every planned segment once, every sample of it once and in order, where it was planned.
    let (plan, model) = scan_plan(&rec).unwrap();
    let model = model.unwrap();
    let layouts = path::layout(&plan, &model);
    let segs = r.store.segments(r.scan, None).await.unwrap();
    let n_planned: u32 = layouts.iter().map(|b| b.segments()).sum();
    assert_eq!(segs.len() as u32, n_planned);
    for (i, s) in segs.iter().enumerate() {
        assert_eq!(s.seg_index, i as u32);
        assert_eq!(s.samples.len() as u32, s.points);
        for (k, x) in s.samples.iter().enumerate() {
            assert_eq!(x.seq, k as u32, "segment {i}");
            assert!(x.bsdf.is_finite() && x.raw.is_finite());
        }
        if s.pass == Pass::Coarse.as_str() {
            let planned = layouts
                .iter()
                .flat_map(|b| b.coarse.iter())
                .find(|c| c.index == s.seg_index)
                .unwrap();
            for k in [0, s.points / 2, s.points - 1] {
                let want = planned.outgoing(k);
                let got = s.samples[k as usize].outgoing.dir();
                // The device reports positions to 1 mdeg.
                assert!(
                    got.angle_to(want).to_degrees() < 0.01,
                    "segment {i} sample {k}"
                );
            }
        }
    }
}

/// Planned duration against the simulated time of the run, both on the device's clock: the
/// simulator runs with `--clock busy`, which counts only the device's own work (moves,
/// settling, sampling) and not the time it waits for the host, so the measured figure is a
/// function of what the engine asked for, whatever the load on the machine; the planned figure
/// comes from the model the device reports, which does not depend on timing either. Measured:
/// device clock from the first to the last sample, plus the planned move from home to the
/// first segment (the clock is not sampled before it). Returns (planned, simulated, relative
/// error).
async fn duration_error(material: &str, seed: &str, plan: &str) -> (f64, f64, f64) {
    let speed = "20";
    let r = run_plan(
        &[
            "--material",
            material,
            "--seed",
            seed,
            "--speed",
            speed,
            "--clock",
            "busy",
        ],
        plan,
    )
    .await;
    let rec = r.store.scan(r.scan).await.unwrap();
    assert_eq!(rec.state, "done", "{:?}", rec.state_reason);
    let planned = DurationModel::new(&r.model, 20.0).plan(&r.plan).device_s;
    let (plan, model) = scan_plan(&rec).unwrap();
    let model = model.unwrap();
    assert_eq!(model, r.model);
    let segs = r.store.segments(r.scan, None).await.unwrap();
    let first_move = report_first_move(&plan, &model);
    let times: Vec<f64> = segs
        .iter()
        .flat_map(|s| s.samples.iter().map(|x| x.time_s))
        .collect();
    let first = times.iter().cloned().fold(f64::MAX, f64::min);
    let last = times.iter().cloned().fold(f64::MIN, f64::max);
    let measured = last - first + first_move;
    let err = (measured - planned).abs() / planned;
    eprintln!(
        "{material}: planned {planned:.2} s, simulated {measured:.2} s ({:+.2}%) of device time",
        100.0 * (planned - measured) / measured,
    );
    (planned, measured, err)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_plan_duration_matches_the_simulated_run() {
    let plan = r#"{"incident": [{"theta": 20, "phi": 0}, {"theta": 140, "phi": 30}],
        "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 12, "step_deg": 1.0}"#;
    let (planned, measured, err) = duration_error("frosted-glass", "2", plan).await;
    assert!(err < 0.10, "planned {planned} s vs simulated {measured} s");
    // Without a peak patch the plan knows every segment in advance: the model and the
    // simulator's busy clock agree to the clock's microsecond stamps.
    assert!(err < 1e-3, "planned {planned} s vs simulated {measured} s");
}

/// With peak refinement the patch lands where the coarse pass finds the peak, which the plan
/// cannot know: on diffuse paper (a sheen at grazing angles, noise in its empty transmission
/// hemisphere) far from the mirror direction, on the redirecting film 35 degrees off straight
/// through. The estimate costs the patch by its expectation over the hemisphere and stays
/// within 10 % of the simulated run on both.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_plan_duration_with_peak_refinement_matches_the_simulated_run() {
    let plan = r#"{"incident": [{"theta": 20, "phi": 0}, {"theta": 140, "phi": 30}],
        "hemispheres": ["reflection", "transmission"], "path_spacing_deg": 12, "step_deg": 1.0,
        "peak": {"radius_deg": 2.0, "step_deg": 0.2}}"#;
    for (material, seed) in [("diffuse-paper", "2"), ("redirecting-film", "9")] {
        let (planned, measured, err) = duration_error(material, seed, plan).await;
        assert!(
            err < 0.10,
            "{material}: planned {planned} s vs simulated {measured} s"
        );
    }
}

fn report_first_move(plan: &ScanPlan, model: &InstrumentModel) -> f64 {
    let l = path::layout(plan, model);
    model
        .kinematics
        .move_time(home_position(), l[0].coarse[0].start())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_paper_calibrates_to_its_albedo() {
    let plan = r#"{"incident": [{"theta": 20, "phi": 0}], "hemispheres": ["reflection"],
        "path_spacing_deg": 10, "step_deg": 1.0}"#;
    let r = run_plan(
        &[
            "--material",
            "diffuse-paper",
            "--seed",
            "5",
            "--speed",
            "200",
        ],
        plan,
    )
    .await;
    let rec = r.store.scan(r.scan).await.unwrap();
    assert_eq!(rec.state, "done", "{:?}", rec.state_reason);
    let segs = r.store.segments(r.scan, None).await.unwrap();
    // Diffuse paper (kd 0.75): reflection values near 0.75/pi away from the sheen.
    let refl: Vec<f64> = segs
        .iter()
        .filter(|s| s.block == 0 && s.pass == "coarse")
        .flat_map(|s| s.samples.iter().map(|x| x.bsdf))
        .collect();
    let mut sorted = refl.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!(
        (median - 0.75 / std::f64::consts::PI).abs() < 0.05,
        "{median}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hil_peak_patch_finds_the_redirected_beam() {
    let plan = r#"{"incident": [{"theta": 20, "phi": 0}], "hemispheres": ["transmission"],
        "path_spacing_deg": 4, "step_deg": 1.0, "peak": {"radius_deg": 1.0, "step_deg": 0.25}}"#;
    let r = run_plan(
        &[
            "--material",
            "redirecting-film",
            "--seed",
            "9",
            "--speed",
            "200",
        ],
        plan,
    )
    .await;
    let rec = r.store.scan(r.scan).await.unwrap();
    assert_eq!(rec.state, "done", "{:?}", rec.state_reason);
    let segs = r.store.segments(r.scan, None).await.unwrap();
    let peak: Vec<_> = segs.iter().filter(|s| s.pass == "peak").collect();
    assert_eq!(peak.len(), 9);
    let mid = &peak[peak.len() / 2].samples;
    let centre = mid[mid.len() / 2].outgoing.dir();
    // The film bends the beam 35 degrees about +X away from straight through.
    let incident = Angles::new(20.0, 0.0).dir();
    let straight = incident.reversed();
    let tilt = glam::DMat3::from_rotation_x(35f64.to_radians());
    let beam = Dir::new(tilt * straight.vec()).unwrap();
    let off_beam = centre.angle_to(beam).to_degrees();
    let off_straight = centre.angle_to(straight).to_degrees();
    eprintln!("patch centre {:?}: {off_beam:.2} deg from the beam, {off_straight:.1} from straight through", centre.angles());
    assert!(off_beam < 1.0, "{off_beam}");
    assert!(off_straight > 30.0, "{off_straight}");
    // The dense patch holds the peak: its largest value beats every coarse one.
    let max_of = |pass: &str| {
        segs.iter()
            .filter(|s| s.pass == pass)
            .flat_map(|s| s.samples.iter().map(|x| x.bsdf))
            .fold(f64::MIN, f64::max)
    };
    assert!(max_of("peak") >= max_of("coarse"));
}

/// `goniod plan check` without a device plans with `InstrumentModel::simulator()`: it must be
/// exactly what a default gonio-sim reports, or the offline figure is not the daemon's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_offline_model_is_what_a_default_simulator_reports() {
    let sim = SimProcess::spawn::<&str>(&sim_exe(), &[]).unwrap();
    let dev = connect_serial(&sim.pty, 115200).await.unwrap();
    assert_eq!(
        InstrumentModel::of_device(&dev),
        InstrumentModel::simulator()
    );
}
