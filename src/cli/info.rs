//! `goniod info MODEL [--json]`: what a model holds and how it behaves at normal incidence.
//!
//! Prints the representation (basis and rank), the components present, the hemispherical
//! reflectance and transmittance for a source on each side at normal incidence, and a
//! checkBSDF-style health report (energy and reciprocity).

use super::load_model;
use anyhow::Result;
use goniod::bsdf::{Bsdf, Dir, Hemisphere, Side};
use goniod::formats::pabopto::calibration::RELATIVE_UNITS;
use serde::Serialize;
use std::path::PathBuf;

/// Arguments of `goniod info`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The model: an LBNL XML file, Walter parameters as JSON, or a PARAMS.json.
    pub model: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct NormalIncidence {
    /// Source side ("front" = source on +Z).
    source: Side,
    reflectance: f64,
    transmittance: f64,
}

#[derive(Serialize)]
struct Info {
    file: String,
    representation: String,
    /// What the values are in: `1/sr`, or `relative units` for a model of raw detector
    /// values kept uncalibrated on purpose.
    units: &'static str,
    components: Vec<String>,
    normal_incidence: Vec<NormalIncidence>,
    health: goniod::bsdf::health::HealthReport,
}

fn gather(path: &std::path::Path, model: &dyn Bsdf, units: &'static str) -> Info {
    let normal_incidence = [
        (Side::Front, Dir::FRONT_NORMAL),
        (Side::Back, Dir::BACK_NORMAL),
    ]
    .into_iter()
    .map(|(source, i)| NormalIncidence {
        source,
        reflectance: model.hemispherical(i, Hemisphere::Reflection),
        transmittance: model.hemispherical(i, Hemisphere::Transmission),
    })
    .collect();
    Info {
        file: path.display().to_string(),
        representation: model.describe(),
        units,
        components: model.components().iter().map(|c| c.name()).collect(),
        normal_incidence,
        health: goniod::bsdf::health::health(model),
    }
}

pub fn run(args: Args) -> Result<()> {
    let model = load_model(&args.model)?;
    let text = std::fs::read_to_string(&args.model).unwrap_or_default();
    let units = goniod::formats::model::units_of(&model, &text);
    let info = gather(&args.model, model.as_bsdf(), units);
    if args.json {
        print!("{}", super::report_json(&info)?);
        return Ok(());
    }
    println!("file: {}", info.file);
    println!("representation: {}", info.representation);
    if units == RELATIVE_UNITS {
        println!(
            "units: {RELATIVE_UNITS} (raw detector signal, no flux reference): R and T below \
             are relative numbers, not reflectance or transmittance"
        );
    } else {
        println!("units: {units}");
    }
    println!("components: {}", info.components.join(", "));
    for n in &info.normal_incidence {
        let z = if n.source == Side::Front { "+Z" } else { "-Z" };
        println!(
            "source on {z} ({}), normal incidence: R {:.6}  T {:.6}",
            n.source.as_str(),
            n.reflectance,
            n.transmittance
        );
    }
    println!("{}", info.health);
    Ok(())
}
