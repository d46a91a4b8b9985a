//! `gonio-sim`: serve a simulated pgII on a pseudo-terminal (default) or TCP on loopback.

use anyhow::{Context, Result};
use clap::Parser;
use gonio_sim::device::SimConfig;
use gonio_sim::material;
use std::path::PathBuf;

/// A simulated pgII gonio-photometer speaking goniod's protocol (docs/protocol.md).
#[derive(Parser, Debug)]
#[command(name = "gonio-sim", version, about)]
struct Args {
    /// Material: a preset name (diffuse-paper, frosted-glass, clear-glass, redirecting-film,
    /// mirror) or a .json/.toml/.xml file.
    #[arg(long, default_value = "diffuse-paper")]
    material: String,
    /// TOML configuration file (sections: instrument, kinematics, faults); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Serve TCP on this address (e.g. 127.0.0.1:0) instead of a pty.
    #[arg(long)]
    tcp: Option<String>,
    #[arg(long)]
    seed: Option<u64>,
    /// Simulated clock speed relative to real time.
    #[arg(long)]
    speed: Option<f64>,
    /// What the device clock counts: `real` (time since power-up) or `busy` (only the time the
    /// device works, so a run's device time does not depend on the host's speed).
    #[arg(long, value_enum)]
    clock: Option<gonio_sim::device::ClockMode>,
    /// Pace output at this baud rate (0: unpaced).
    #[arg(long)]
    baud: Option<u32>,
    /// Detector aperture radius, degrees.
    #[arg(long)]
    aperture: Option<f64>,
    /// Beam divergence half-angle, degrees.
    #[arg(long)]
    divergence: Option<f64>,
    /// Probability per output line of losing one byte.
    #[arg(long)]
    fault_drop: Option<f64>,
    /// Probability per output line of one garbled byte.
    #[arg(long)]
    fault_garble: Option<f64>,
    /// Probability per reply of a delay of --fault-delay-ms.
    #[arg(long)]
    fault_delay: Option<f64>,
    #[arg(long)]
    fault_delay_ms: Option<u64>,
    /// The Nth MOVE stalls.
    #[arg(long)]
    fault_stall_move: Option<u64>,
    /// The Nth MOVE trips a limit switch.
    #[arg(long)]
    fault_limit_move: Option<u64>,
    /// Probability per sweep sample of an over-range spike.
    #[arg(long)]
    fault_overrange: Option<f64>,
    /// The Nth READ reports over-range.
    #[arg(long)]
    fault_overrange_read: Option<u64>,
    /// Lamp drift per hour of device time (fraction).
    #[arg(long)]
    fault_lamp_drift: Option<f64>,
    /// Reset the device after this many sweep samples (once).
    #[arg(long)]
    fault_reset_after: Option<u64>,
    /// A lamp excursion that recovers: AFTER_SAMPLES,RAMP_S,HOLD_S,AMPLITUDE. After that many
    /// sweep samples the lamp ramps by AMPLITUDE (fraction, e.g. 0.05) over RAMP_S device
    /// seconds, holds HOLD_S, and ramps back over RAMP_S (once).
    #[arg(long, value_parser = gonio_sim::faults::LampExcursion::parse)]
    fault_lamp_excursion: Option<gonio_sim::faults::LampExcursion>,
    /// A link outage that ends: AFTER_SAMPLES,DURATION_S. After that many sweep samples the
    /// line is dead both ways for DURATION_S device seconds (once).
    #[arg(long, value_parser = gonio_sim::faults::LinkOutage::parse)]
    fault_link_outage: Option<gonio_sim::faults::LinkOutage>,
    /// Append the verb of every request received to this file (one per line).
    #[arg(long)]
    log_commands: Option<PathBuf>,
}

fn main() -> Result<()> {
    let a = Args::parse();
    exit_with_parent();
    let mut cfg = match &a.config {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            toml::from_str::<SimConfig>(&text).with_context(|| format!("{}", p.display()))?
        }
        None => SimConfig::default(),
    };
    macro_rules! set {
        ($opt:expr, $field:expr) => {
            if let Some(v) = $opt {
                $field = v;
            }
        };
    }
    set!(a.seed, cfg.seed);
    set!(a.speed, cfg.speed);
    set!(a.clock, cfg.clock);
    set!(a.baud, cfg.baud);
    set!(a.aperture, cfg.instrument.aperture_deg);
    set!(a.divergence, cfg.instrument.divergence_deg);
    set!(a.fault_drop, cfg.faults.drop_byte_rate);
    set!(a.fault_garble, cfg.faults.garble_byte_rate);
    set!(a.fault_delay, cfg.faults.delay_rate);
    set!(a.fault_delay_ms, cfg.faults.delay_ms);
    set!(a.fault_overrange, cfg.faults.overrange_rate);
    set!(a.fault_lamp_drift, cfg.faults.lamp_drift_per_hour);
    if a.fault_stall_move.is_some() {
        cfg.faults.stall_move = a.fault_stall_move;
    }
    if a.fault_limit_move.is_some() {
        cfg.faults.limit_move = a.fault_limit_move;
    }
    if a.fault_overrange_read.is_some() {
        cfg.faults.overrange_read = a.fault_overrange_read;
    }
    if a.fault_link_outage.is_some() {
        cfg.faults.link_outage = a.fault_link_outage;
    }
    if a.fault_lamp_excursion.is_some() {
        cfg.faults.lamp_excursion = a.fault_lamp_excursion;
    }
    if a.log_commands.is_some() {
        cfg.command_log = a.log_commands.clone();
    }
    if a.fault_reset_after.is_some() {
        cfg.faults.reset_after_samples = a.fault_reset_after;
    }
    anyhow::ensure!(
        cfg.speed.is_finite() && cfg.speed > 0.0,
        "--speed must be a positive number, got {}",
        cfg.speed
    );
    let m = material::resolve(&a.material).with_context(|| format!("material {:?}", a.material))?;
    match &a.tcp {
        Some(addr) => gonio_sim::server::serve_tcp(addr, cfg, m),
        None => gonio_sim::server::serve_pty(cfg, m),
    }
}

/// Ends the simulator when the process that started it goes away.
///
/// The simulator holds both ends of its pseudo-terminal, so it never sees a hang-up when its
/// client dies; without this, a `kill -9` of the daemon (or a test that drops one) would leave
/// the simulated instrument running forever, holding its parent's output pipes open. A real
/// instrument would carry on, but nothing could ever talk to this one again.
fn exit_with_parent() {
    let parent = std::os::unix::process::parent_id();
    std::thread::spawn(move || loop {
        std::thread::sleep(std::time::Duration::from_millis(250));
        if std::os::unix::process::parent_id() != parent {
            std::process::exit(0);
        }
    });
}
