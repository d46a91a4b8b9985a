//! The raw-export options of every command that reads pab-opto files (`import`, `fit walter`,
//! `fit ward`, `compare`, `choose`, `suggest`, `stability`), flattened into each command's
//! `Args`, and the one reading path they share: read the file keeping raw values raw, then
//! calibrate the parsed file (`goniod::formats::pabopto::calibration`).

use anyhow::{bail, Context, Result};
use goniod::bsdf::measured::IncidentSet;
use goniod::fit::walter::NoiseWeighting;
use goniod::formats::pabopto::calibration::{
    self, Calibration, InputPolicy, ABSOLUTE_UNITS, RELATIVE_UNITS,
};
use goniod::formats::pabopto::{self, PabOpto, RawHandling, ReadOptions};
use std::io::BufReader;
use std::path::{Path, PathBuf};

/// How raw Mountain exports (`#format: theta phi [uA]`) become DSF. `#front_integral` is the
/// integral of the raw values (µA·sr), not a reflectance: an absolute DSF needs a beam signal
/// or a reference standard.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct CalibrationArgs {
    /// Raw exports: the detector's signal for the whole unobstructed beam (sample removed), in
    /// the file's unit; with --aperture-sr, DSF = raw / (beam x aperture).
    #[arg(long, value_name = "UA", requires = "aperture_sr",
        conflicts_with_all = ["reference", "relative", "scale", "normalise"])]
    pub beam_signal: Option<f64>,
    /// Raw exports: the detector aperture's solid angle, sr (with --beam-signal).
    #[arg(long, value_name = "SR", requires = "beam_signal")]
    pub aperture_sr: Option<f64>,
    /// Raw exports: a raw export of a diffuse reference standard measured at the same
    /// incidence and settings; the scale makes its DSF integral equal --reference-reflectance.
    #[arg(long, value_name = "FILE", requires = "reference_reflectance",
        conflicts_with_all = ["relative", "scale", "normalise"])]
    pub reference: Option<PathBuf>,
    /// The reference standard's hemispherical reflectance (e.g. 0.99).
    #[arg(long, value_name = "R", requires = "reference")]
    pub reference_reflectance: Option<f64>,
    /// Raw exports: keep the detector's units on purpose; everything made from them says
    /// "relative units".
    #[arg(long, conflicts_with = "scale")]
    pub relative: bool,
    /// Raw exports: multiply the detector values by this to get DSF.
    #[arg(long, value_name = "S", conflicts_with = "normalise")]
    pub scale: Option<f64>,
    /// Same as --relative (warns): `#front_integral` is the raw values' own integral (µA·sr),
    /// so scaling to it is not a calibration.
    #[arg(long)]
    pub normalise: bool,
    /// Use a file that holds fewer data points than its `#datapoints_in_file` (a truncated
    /// copy), with a warning naming the counts.
    #[arg(long)]
    pub allow_truncated: bool,
    /// Whether Walter fits weigh samples by the measurement's noise (a detector floor plus a
    /// relative term): `auto` (on for raw exports), `on` or `off`.
    #[arg(long, default_value = "auto", value_parser = ["auto", "on", "off"])]
    pub noise_weights: String,
    /// Raw exports: the detector's noise floor (standard deviation at zero signal) in the
    /// file's unit; estimated from the data when not given.
    #[arg(long, value_name = "UA")]
    pub noise_floor: Option<f64>,
    /// Raw exports: the relative noise of the signal (e.g. 0.01); estimated from the data when
    /// not given.
    #[arg(long, value_name = "FRACTION")]
    pub noise_relative: Option<f64>,
}

/// The options resolved: the reference standard read, the scale known.
#[derive(Clone, Debug)]
pub struct Calibrator {
    pub calibration: Option<Calibration>,
    pub policy: InputPolicy,
    /// The reference standard's raw unit, which every raw file must share.
    reference_unit: Option<String>,
    flip: bool,
    noise_weights: String,
    noise_floor: Option<f64>,
    noise_relative: Option<f64>,
}

/// Files read and calibrated.
pub struct ReadSets {
    pub sets: Vec<IncidentSet>,
    /// `1/sr` or `relative units`.
    pub units: &'static str,
    /// The Walter fit's noise weighting for these files (see `--noise-weights`).
    pub noise: NoiseWeighting,
}

impl CalibrationArgs {
    /// Checks the options, reads the reference standard (if any) and prints the warning of
    /// `--normalise`.
    pub fn resolve(&self, flip: bool) -> Result<Calibrator> {
        if self.normalise {
            eprintln!(
                "warning: --normalise is --relative: #front_integral is the integral of the raw \
                 values themselves (uA sr), not a reflectance, so scaling to it calibrates \
                 nothing; the data stay in relative units. For an absolute DSF give \
                 --beam-signal UA --aperture-sr SR or --reference FILE --reference-reflectance R"
            );
        }
        for (name, v) in [
            ("--noise-floor", self.noise_floor),
            ("--noise-relative", self.noise_relative),
        ] {
            if let Some(v) = v {
                if !(v.is_finite() && v >= 0.0) {
                    bail!("{name} must be a finite number >= 0, got {v}");
                }
            }
        }
        let mut reference_unit = None;
        let calibration = match (
            self.beam_signal,
            self.aperture_sr,
            &self.reference,
            self.reference_reflectance,
            self.scale,
            self.relative || self.normalise,
        ) {
            (Some(b), Some(a), None, _, None, false) => Some(Calibration::beam(b, a)?),
            (None, None, Some(file), Some(r), None, false) => {
                let name = file.display().to_string();
                let p = read_uncalibrated(file, flip)?;
                reference_unit = calibration::raw_unit(&p).map(str::to_owned);
                let c = Calibration::reference(&p, &name, r)?;
                Some(c)
            }
            (None, None, None, None, Some(s), false) => Some(Calibration::scale_by(s)?),
            (None, None, None, None, None, true) => Some(Calibration::Relative),
            (None, None, None, None, None, false) => None,
            _ => bail!(
                "give one calibration for raw exports: --beam-signal with --aperture-sr, \
                 --reference with --reference-reflectance, --scale, or --relative"
            ),
        };
        Ok(Calibrator {
            calibration,
            policy: InputPolicy {
                allow_truncated: self.allow_truncated,
            },
            reference_unit,
            flip,
            noise_weights: self.noise_weights.clone(),
            noise_floor: self.noise_floor,
            noise_relative: self.noise_relative,
        })
    }
}

fn read_uncalibrated(path: &Path, flip: bool) -> Result<PabOpto> {
    let opts = ReadOptions {
        flip,
        raw: RawHandling::Uncalibrated,
    };
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    Ok(pabopto::read(
        BufReader::new(file),
        &path.display().to_string(),
        &opts,
    )?)
}

impl Calibrator {
    /// Calibrates one parsed file (read with raw values kept raw); prints the reader's and
    /// the calibration's warnings, naming the file.
    pub fn apply(&self, p: &mut PabOpto, name: &str) -> Result<Calibration> {
        if let Some(u) = &self.reference_unit {
            calibration::check_reference_unit(p, name, u)?;
        }
        let r = calibration::calibrate(p, name, self.calibration.as_ref(), &self.policy)?;
        for w in &p.warnings {
            eprintln!("warning: {name}: {w}");
        }
        for w in &r.warnings {
            eprintln!("warning: {name}: {w}");
        }
        Ok(r.applied)
    }

    /// Reads and calibrates every file (in parallel; each is streamed); returns the sets and
    /// what their values are in.
    pub fn read_sets(&self, files: &[PathBuf]) -> Result<(Vec<IncidentSet>, &'static str)> {
        let r = self.read(files)?;
        Ok((r.sets, r.units))
    }

    /// As [`Calibrator::read_sets`], with the noise weighting the files call for.
    pub fn read(&self, files: &[PathBuf]) -> Result<ReadSets> {
        // The one reading path for files (parallel, streamed): raw values kept raw, then
        // calibrated here file by file.
        let opts = ReadOptions {
            flip: self.flip,
            raw: RawHandling::Uncalibrated,
        };
        let mut read = goniod::store::pabopto_io::read_files(files, &opts)?;
        let applied = read
            .iter_mut()
            .map(|r| self.apply(&mut r.data, &r.name))
            .collect::<Result<Vec<_>>>()?;
        let units = units_of(applied.iter());
        if units == RELATIVE_UNITS {
            eprintln!(
                "note: values are in {RELATIVE_UNITS} (raw detector signal, no flux reference)"
            );
        }
        let any_raw = applied.iter().any(|c| *c != Calibration::AsMeasured);
        let noise = match (self.noise_weights.as_str(), any_raw) {
            ("on", _) | ("auto", true) => {
                // Given terms are in the file's unit; the fit works in calibrated DSF.
                let scale = applied
                    .iter()
                    .find(|c| **c != Calibration::AsMeasured)
                    .map_or(1.0, Calibration::scale);
                NoiseWeighting::Model {
                    floor: self.noise_floor.map(|f| f * scale),
                    relative: self.noise_relative,
                }
            }
            _ => NoiseWeighting::Off,
        };
        Ok(ReadSets {
            sets: read.into_iter().map(|r| r.data.set).collect(),
            units,
            noise,
        })
    }
}

/// The units of a data set: relative if any file was calibrated relatively.
pub fn units_of<'a>(applied: impl IntoIterator<Item = &'a Calibration>) -> &'static str {
    if applied.into_iter().any(Calibration::is_relative) {
        RELATIVE_UNITS
    } else {
        ABSOLUTE_UNITS
    }
}
