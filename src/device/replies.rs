//! Typed views of `OK` reply fields (docs/protocol.md §4). Pure; shared by driver and tests.

use crate::device::geometry::{Axis, AxisPositions};
use crate::device::goniometer::{
    AxisLimits, DetectorInfo, DeviceIdentity, DeviceStatus, Kinematics, LampReading, RangeMode,
    Reading, SampleStatus,
};
use crate::device::protocol::{field, field_f64, field_u64, DecodeError, Field};

/// `ID?`
pub fn identity(f: &[Field]) -> Result<DeviceIdentity, DecodeError> {
    Ok(DeviceIdentity {
        vendor: field(f, "vendor")?.to_string(),
        model: field(f, "model")?.to_string(),
        serial: field(f, "serial")?.to_string(),
        firmware: field(f, "fw")?.to_string(),
        protocol: field_u64(f, "proto")?
            .try_into()
            .map_err(|_| DecodeError::BadField {
                field: "proto".into(),
                detail: "too large".into(),
            })?,
    })
}

fn list(f: &[Field], key: &str) -> Result<Vec<f64>, DecodeError> {
    field(f, key)?
        .split(',')
        .map(|x| {
            x.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| DecodeError::BadField {
                    field: key.to_string(),
                    detail: format!("{x:?} is not a finite number"),
                })
        })
        .collect()
}

/// `LIMITS?`: `st=min,max,vmax,amax` per axis, `rate`, `settle`.
pub fn kinematics(f: &[Field]) -> Result<Kinematics, DecodeError> {
    let mut axes = Vec::new();
    for axis in Axis::ALL {
        let v = list(f, axis.code())?;
        if v.len() != 4 || v[0] > v[1] || v[2] <= 0.0 || v[3] <= 0.0 {
            return Err(DecodeError::BadField {
                field: axis.code().into(),
                detail: "expected min,max,vmax,amax with min <= max and positive rates".into(),
            });
        }
        axes.push(AxisLimits {
            axis,
            min: v[0],
            max: v[1],
            vmax: v[2],
            amax: v[3],
        });
    }
    Ok(Kinematics {
        axes,
        daq_rate_hz: field_f64(f, "rate")?,
        settle_s: field_f64(f, "settle")?,
    })
}

/// `DET?`
pub fn detector(f: &[Field]) -> Result<DetectorInfo, DecodeError> {
    Ok(DetectorInfo {
        gains: list(f, "gains")?,
        full_scale: field_f64(f, "fs")?,
        solid_angle_sr: field_f64(f, "sa")?,
        responsivity: field_f64(f, "resp")?,
        rel_noise: field_f64(f, "rel")?,
        dark_sd: field_f64(f, "dsd")?,
        shadow_deg: field_f64(f, "shadow")?,
    })
}

/// Axis fields `st sp dt dp` (`MOVE` replies, `STATUS?`).
pub fn positions(f: &[Field]) -> Result<AxisPositions, DecodeError> {
    let mut a = [0.0; 4];
    for ax in Axis::ALL {
        a[ax.index()] = field_f64(f, ax.code())?;
    }
    Ok(AxisPositions::from_array(a))
}

fn flag(f: &[Field], key: &str) -> Result<bool, DecodeError> {
    match field(f, key)? {
        "1" => Ok(true),
        "0" => Ok(false),
        o => Err(DecodeError::BadField {
            field: key.into(),
            detail: format!("{o:?} is not 0|1"),
        }),
    }
}

/// `STATUS?`
pub fn status(f: &[Field]) -> Result<(DeviceStatus, bool), DecodeError> {
    let range = match field(f, "range")? {
        "auto" => RangeMode::Auto,
        r => RangeMode::Fixed(r.parse().map_err(|_| DecodeError::BadField {
            field: "range".into(),
            detail: format!("{r:?} is not auto or a range index"),
        })?),
    };
    Ok((
        DeviceStatus {
            positions: positions(f)?,
            homed: flag(f, "homed")?,
            // MOVE and HOME reply when done, so a status reply can only see sweep motion.
            moving: flag(f, "sweeping")?,
            shutter_open: field(f, "shutter")? == "open",
            range,
            integration_ms: field_f64(f, "int")?,
        },
        flag(f, "sweeping")?,
    ))
}

/// Sample status letter.
pub fn sample_status(s: &str) -> Result<SampleStatus, DecodeError> {
    match s {
        "o" => Ok(SampleStatus::Ok),
        "s" => Ok(SampleStatus::Saturated),
        "b" => Ok(SampleStatus::Blind),
        o => Err(DecodeError::BadField {
            field: "st".into(),
            detail: format!("{o:?} is not o|s|b"),
        }),
    }
}

/// `READ`
pub fn reading(f: &[Field]) -> Result<Reading, DecodeError> {
    Ok(Reading {
        counts: field_f64(f, "c")?,
        range: field_u64(f, "r")?.min(255) as u8,
        status: sample_status(field(f, "st")?)?,
        time_s: field_f64(f, "t")?,
    })
}

/// `LAMP?`
pub fn lamp(f: &[Field]) -> Result<LampReading, DecodeError> {
    Ok(LampReading {
        current_a: field_f64(f, "a")?,
        time_s: field_f64(f, "t")?,
    })
}
