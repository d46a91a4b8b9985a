//! Charts of a stability study (SVG through plotters): for one method and one perturbation
//! kind, each error's ([`error_chart`]) or parameter's ([`parameter_chart`]) median over
//! seeds against the perturbation level, with its interquartile band, and the levels the
//! study flagged unstable marked with a red cross.
//!
//! The y axis is logarithmic because the quantities differ by decades (a rel_rms of 0.3
//! beside a hemispherical error of 0.003; a lobe count of 600 beside a lobe-fit error of
//! 0.1); values below [`Y_FLOOR`] are drawn at the floor.

use crate::fit::stability::{quantities, Kind, Method, Role, Row, ERRORS};
use plotters::prelude::*;

/// The smallest error drawn (log axis).
pub const Y_FLOOR: f64 = 1e-4;

const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(23, 190, 207),
];

/// Why a chart could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum ChartError {
    #[error("no rows for {method} / {kind}")]
    NoRows { method: Method, kind: Kind },
    #[error("drawing the chart: {0}")]
    Draw(String),
}

fn draw_err<E: std::fmt::Debug>(e: E) -> ChartError {
    ChartError::Draw(format!("{e:?}"))
}

/// The error chart of `method` under perturbation `kind` from a study's rows (other rows are
/// ignored), as an SVG document. `title` names the material or data set.
pub fn error_chart(
    rows: &[Row],
    method: Method,
    kind: Kind,
    title: &str,
) -> Result<String, ChartError> {
    chart(
        rows,
        method,
        kind,
        title,
        "errors",
        &ERRORS,
        "error vs reference (unitless; log_rms in decades)",
    )
}

/// The chart of `method`'s parameters (Walter: roughnesses, index, weights; Ward: lobe counts
/// and lobe-fit errors) under perturbation `kind`.
pub fn parameter_chart(
    rows: &[Row],
    method: Method,
    kind: Kind,
    title: &str,
) -> Result<String, ChartError> {
    let names: Vec<&str> = quantities(method)
        .into_iter()
        .filter(|q| q.1 != Role::Error)
        .map(|q| q.0)
        .collect();
    let y = match method {
        Method::Walter => "fitted parameter (alpha, eta_o, weights: unitless)",
        Method::Ward => "lobes (count), peaks per incident (count), lobe-fit rel_rms",
    };
    chart(rows, method, kind, title, "parameters", &names, y)
}

fn chart(
    rows: &[Row],
    method: Method,
    kind: Kind,
    title: &str,
    what: &str,
    names: &[&str],
    y_desc: &str,
) -> Result<String, ChartError> {
    let mut rows: Vec<&Row> = rows
        .iter()
        .filter(|r| r.method == method && r.kind == kind)
        .collect();
    if rows.is_empty() {
        return Err(ChartError::NoRows { method, kind });
    }
    rows.sort_by(|a, b| a.level.total_cmp(&b.level));
    let xs: Vec<f64> = rows.iter().map(|r| kind.axis_value(r.level)).collect();
    let (x0, x1) = (xs[0], xs[xs.len() - 1]);
    let pad = ((x1 - x0) * 0.05).max(0.1);
    let (ymin, ymax) = data_range(&rows, names);
    // Headroom above the data (1.5 decades) keeps the legend clear of the lines.
    let (y0, y1) = ((ymin / 2.0).max(Y_FLOOR / 2.0), ymax * 30.0);
    let seeds = rows.iter().map(|r| r.trials).max().unwrap_or(0);

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (720, 440)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{title}: {method} {what} under {kind} (median, IQR over {seeds} seeds)"),
                ("sans-serif", 17),
            )
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(78)
            .build_cartesian_2d((x0 - pad)..(x1 + pad), (y0..y1).log_scale())
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(kind.unit())
            .y_desc(y_desc)
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .map_err(draw_err)?;
        for (ci, name) in names.iter().enumerate() {
            let pts = quantity_points(&rows, &xs, name);
            if !pts.is_empty() {
                draw_quantity(&mut chart, &pts, name, COLORS[ci % COLORS.len()])?;
            }
        }
        // A red cross at each unstable level.
        let marks = unstable_marks(&rows, &xs, names);
        chart
            .draw_series(marks.iter().map(|&p| Cross::new(p, 7, RED.stroke_width(2))))
            .map_err(draw_err)?
            .label("unstable level (IQR > median/2 or not converged)")
            .legend(|(x, y)| Cross::new((x + 10, y), 5, RED.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    Ok(svg)
}

/// The smallest first quartile and largest third quartile of `names` over `rows` (floored at
/// [`Y_FLOOR`]), or the default span when there is nothing to draw.
fn data_range(rows: &[&Row], names: &[&str]) -> (f64, f64) {
    let mut ymin = f64::INFINITY;
    let mut ymax = 0.0f64;
    for r in rows {
        for name in names {
            if let Some(s) = r.get(name).and_then(|q| q.stat) {
                ymin = ymin.min(s.q1.max(Y_FLOOR));
                ymax = ymax.max(s.q3.max(Y_FLOOR));
            }
        }
    }
    if !ymin.is_finite() || ymax <= 0.0 {
        (Y_FLOOR, 1.0)
    } else {
        (ymin, ymax)
    }
}

/// `(x, median, q1, q3)` of quantity `name` at each level that has it.
fn quantity_points(rows: &[&Row], xs: &[f64], name: &str) -> Vec<(f64, f64, f64, f64)> {
    rows.iter()
        .zip(xs)
        .filter_map(|(r, &x)| {
            r.get(name).and_then(|q| q.stat).map(|s| {
                (
                    x,
                    s.median.max(Y_FLOOR),
                    s.q1.max(Y_FLOOR),
                    s.q3.max(Y_FLOOR),
                )
            })
        })
        .collect()
}

/// One quantity: its IQR band, its median line (in the legend) and a dot per level.
fn draw_quantity<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, LogCoord<f64>>,
    >,
    pts: &[(f64, f64, f64, f64)],
    name: &str,
    color: RGBColor,
) -> Result<(), ChartError> {
    let mut band: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.3)).collect();
    band.extend(pts.iter().rev().map(|p| (p.0, p.2)));
    chart
        .draw_series(std::iter::once(Polygon::new(
            band,
            color.mix(0.18).filled(),
        )))
        .map_err(draw_err)?;
    chart
        .draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.1)),
            color.stroke_width(2),
        ))
        .map_err(draw_err)?
        .label(format!("{name} median (IQR band)"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    chart
        .draw_series(
            pts.iter()
                .map(|p| Circle::new((p.0, p.1), 3, color.filled())),
        )
        .map_err(draw_err)?;
    Ok(())
}

/// Unstable levels: a mark on each flagged quantity's median at that level, or on every
/// quantity of this chart when the level is flagged for something not drawn here
/// (non-convergence, failures, a quantity of the other chart).
fn unstable_marks(rows: &[&Row], xs: &[f64], names: &[&str]) -> Vec<(f64, f64)> {
    rows.iter()
        .zip(xs)
        .filter(|(r, _)| r.unstable())
        .flat_map(|(r, &x)| {
            names
                .iter()
                .filter(move |n| {
                    r.flags.iter().any(|f| f == *n)
                        || !r.flags.iter().any(|f| names.contains(&f.as_str()))
                })
                .filter_map(move |n| r.get(n).and_then(|q| q.stat))
                .map(move |s| (x, s.median.max(Y_FLOOR)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::stability::{summarise, Trial};

    fn row(level: f64, spread: f64) -> Row {
        let trials: Vec<Trial> = (0..5)
            .map(|s| Trial {
                method: Method::Ward,
                kind: Kind::Blind,
                level,
                seed: s,
                values: vec![0.1 * (1.0 + spread * s as f64); 7],
                converged: true,
                failed: None,
                seconds: 0.0,
            })
            .collect();
        let refs: Vec<&Trial> = trials.iter().collect();
        summarise(Method::Ward, Kind::Blind, level, &refs)
    }

    #[test]
    fn chart_has_axes_legend_and_marks() {
        let rows = vec![row(0.0, 0.01), row(5.0, 0.02), row(10.0, 1.0)];
        assert!(rows[2].unstable() && !rows[0].unstable());
        let svg = error_chart(&rows, Method::Ward, Kind::Blind, "test").unwrap();
        assert!(svg.starts_with("<svg") || svg.contains("<svg"));
        assert!(svg.contains("blind cone radius"));
        assert!(svg.contains("rel_rms median"));
        assert!(svg.contains("unstable level"));
        assert!(error_chart(&rows, Method::Walter, Kind::Blind, "x").is_err());
        let p = parameter_chart(&rows, Method::Ward, Kind::Blind, "test").unwrap();
        assert!(p.contains("lobes median") && p.contains("lobe-fit rel_rms"));
    }
}
