//! SVG charts of a comparison, drawn with plotters' SVG backend into strings.
//!
//! Every chart carries a title, axis labels with units and a legend, so it reads without the
//! report text. Candidate points are filled circles of radius [`POINT_RADIUS`], each with its
//! label beside it; the Pareto front is a black line through ringed points.

use crate::fit::compare::error::{summarise, ErrorKind};
use crate::fit::compare::map::HemiMap;
use crate::fit::compare::{candidates::Method, Comparison};
use plotters::prelude::*;
use thiserror::Error;

/// Radius of a candidate's point (legend markers are smaller, Pareto rings larger).
pub const POINT_RADIUS: i32 = 6;
const SIZE: (u32, u32) = (960, 640);
const FONT: &str = "sans-serif";

/// Why a chart could not be drawn.
#[derive(Debug, Error)]
pub enum ChartError {
    #[error("drawing {chart}: {message}")]
    Draw {
        chart: &'static str,
        message: String,
    },
    #[error("{chart}: no data to draw")]
    NoData { chart: &'static str },
}

fn err<E: std::fmt::Display>(chart: &'static str) -> impl Fn(E) -> ChartError {
    move |e| ChartError::Draw {
        chart,
        message: e.to_string(),
    }
}

/// Log-axis bounds around positive values, padded by a factor of 1.6 on each side.
fn log_bounds(v: &[f64]) -> (f64, f64) {
    let pos: Vec<f64> = v
        .iter()
        .copied()
        .filter(|x| x.is_finite() && *x > 0.0)
        .collect();
    let lo = pos.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = pos.iter().copied().fold(0.0, f64::max);
    if !lo.is_finite() || hi <= 0.0 {
        return (1e-3, 1.0);
    }
    let (lo, hi) = if hi / lo < 10.0 {
        let m = (lo * hi).sqrt();
        (m / 4.0, m * 4.0)
    } else {
        (lo, hi)
    };
    (lo / 1.6, hi * 1.6)
}

fn method_colour(m: Method) -> RGBColor {
    match m {
        Method::Walter => RGBColor(31, 119, 180),
        Method::Ward => RGBColor(214, 39, 40),
    }
}

fn floor_err(x: f64) -> f64 {
    if x.is_finite() {
        x.max(1e-6)
    } else {
        1e3
    }
}

/// Share of the plot's height (log scale) kept free of points above the highest one, where the
/// legend sits.
const LEGEND_BAND: f64 = 0.32;
/// Share of the plot's width (log scale) kept free right of the rightmost point, for its label.
const LABEL_BAND: f64 = 0.12;

/// The scatter's axis ranges: [`log_bounds`], then widened so that every point lies inside the
/// plot, its label fits right of it, and the top [`LEGEND_BAND`] of the plot (the legend's
/// place) holds no point.
fn scatter_bounds(xs: &[f64], ys: &[f64]) -> ((f64, f64), (f64, f64)) {
    let (x0, x1) = log_bounds(xs);
    let (y0, y1) = log_bounds(ys);
    let widen = |lo: f64, hi: f64, share: f64| {
        // In log space: hi' such that (hi' - hi) / (hi' - lo) = share.
        let (l, h) = (lo.ln(), hi.ln());
        ((h - share * l) / (1.0 - share)).exp()
    };
    (
        (x0, widen(x0, x1, LABEL_BAND)),
        (y0, widen(y0, y1, LEGEND_BAND)),
    )
}

/// An axis value for people: `0.001`, `0.25`, `12`, `3000`; powers of ten beyond that range.
pub fn tick_text(x: f64) -> String {
    let a = x.abs();
    if x == 0.0 {
        "0".into()
    } else if !(1e-4..1e5).contains(&a) {
        format!("{x:.0e}")
    } else {
        let s = format!("{x:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// rel_rms against one cost per candidate, both on log axes: one plotters builder chain
/// (axes, points, front line, labels, legend) over the same chart context.
fn scatter(
    c: &Comparison,
    chart_name: &'static str,
    title: &str,
    x_desc: &str,
    x_text: &dyn Fn(f64) -> String,
    cost: &dyn Fn(&crate::fit::compare::Candidate) -> f64,
    front: &[String],
) -> Result<String, ChartError> {
    if c.candidates.is_empty() {
        return Err(ChartError::NoData { chart: chart_name });
    }
    let e = err(chart_name);
    let pts: Vec<(f64, f64, &str, Method)> = c
        .candidates
        .iter()
        .map(|r| {
            (
                cost(r).max(1e-6),
                floor_err(r.error.rel_rms),
                r.label.as_str(),
                r.method,
            )
        })
        .collect();
    let xs: Vec<f64> = pts.iter().map(|p| p.0).collect();
    let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
    let ((x0, x1), (y0, y1)) = scatter_bounds(&xs, &ys);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(&e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 22))
            .margin(20)
            .x_label_area_size(55)
            .y_label_area_size(80)
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .map_err(&e)?;
        chart
            .configure_mesh()
            .x_label_formatter(&|x| x_text(*x))
            .y_label_formatter(&|y| tick_text(*y))
            .x_desc(x_desc)
            .y_desc(format!(
                "relative RMS error, {} (log scale)",
                if c.error_source == "truth" {
                    "against the true material"
                } else {
                    "against held-out measurements"
                }
            ))
            .axis_desc_style((FONT, 16))
            .draw()
            .map_err(&e)?;
        let path: Vec<(f64, f64)> = front
            .iter()
            .filter_map(|l| pts.iter().find(|p| p.2 == l).map(|p| (p.0, p.1)))
            .collect();
        chart
            .draw_series(LineSeries::new(path.clone(), BLACK.stroke_width(2)))
            .map_err(&e)?
            .label("Pareto front (no candidate is both cheaper and more accurate)")
            .legend(|(x, y)| {
                PathElement::new(vec![(x - 10, y), (x + 10, y)], BLACK.stroke_width(2))
            });
        chart
            .draw_series(
                path.iter()
                    .map(|&p| Circle::new(p, 10, BLACK.stroke_width(2))),
            )
            .map_err(&e)?;
        for (m, name) in [
            (Method::Walter, "Walter et al. 2007 fit"),
            (Method::Ward, "Ward et al. data-driven route"),
        ] {
            let col = method_colour(m);
            chart
                .draw_series(
                    pts.iter()
                        .filter(|p| p.3 == m)
                        .map(|p| Circle::new((p.0, p.1), POINT_RADIUS, col.filled())),
                )
                .map_err(&e)?
                .label(name)
                .legend(move |(x, y)| Circle::new((x, y), 5, col.filled()));
        }
        chart
            .draw_series(pts.iter().map(|p| {
                EmptyElement::at((p.0, p.1)) + Text::new(p.2.to_string(), (9, -14), (FONT, 13))
            }))
            .map_err(&e)?;
        legend(&mut chart, SeriesLabelPosition::UpperRight, 14).map_err(&e)?;
        root.present().map_err(&e)?;
    }
    Ok(svg)
}

/// Chart (a): error against compute time (fit plus building the file).
pub fn error_vs_time(c: &Comparison) -> Result<String, ChartError> {
    scatter(
        c,
        "error_vs_time",
        "Error against compute time, one point per candidate",
        "compute time: fit + file build [s] (log scale)",
        &tick_text,
        &|r| r.seconds,
        &c.pareto_time,
    )
}

/// Chart (b): error against storage.
pub fn error_vs_storage(c: &Comparison) -> Result<String, ChartError> {
    scatter(
        c,
        "error_vs_storage",
        "Error against storage, one point per candidate",
        "model file size [bytes] (log scale; 1 kB = 1000 bytes)",
        &|b| super::numbers::si_bytes(b.round().max(0.0) as u64),
        &|r| r.bytes as f64,
        &c.pareto_storage,
    )
}

/// The legend box every chart draws: white, framed, at `pos`.
fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    pos: SeriesLabelPosition,
    font_size: u32,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .position(pos)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, font_size))
        .draw()
}

/// The candidates on either Pareto front (every candidate if neither has one), at most 8.
fn on_the_fronts(c: &Comparison) -> Vec<&crate::fit::compare::Candidate> {
    let mut chosen: Vec<&crate::fit::compare::Candidate> = c
        .candidates
        .iter()
        .filter(|r| c.pareto_time.contains(&r.label) || c.pareto_storage.contains(&r.label))
        .collect();
    if chosen.is_empty() {
        chosen = c.candidates.iter().collect();
    }
    chosen.truncate(8);
    chosen
}

/// `values[candidate][direction]`: each candidate's rel_rms of `kind` at each measured
/// incident direction, `None` where it has no entry there.
fn per_direction(
    chosen: &[&crate::fit::compare::Candidate],
    dirs: &[crate::bsdf::Angles],
    kind: ErrorKind,
) -> Vec<Vec<Option<f64>>> {
    chosen
        .iter()
        .map(|r| {
            dirs.iter()
                .map(|a| {
                    let d = a.dir();
                    let es: Vec<_> = r
                        .per_incident
                        .iter()
                        .filter(|x| x.kind == kind && x.dir().angle_to(d) < 1e-6)
                        .collect();
                    (!es.is_empty()).then(|| summarise(es).rel_rms)
                })
                .collect()
        })
        .collect()
}

/// Chart (c): per-incident errors of the candidates on either Pareto front (at most 8), as
/// grouped bars per measured incident direction. One plotters builder chain over one chart
/// context (the candidates' selection is `on_the_fronts`, the bars' data `per_direction`).
pub fn per_incident(c: &Comparison) -> Result<String, ChartError> {
    let name = "per_incident";
    let e = err(name);
    let kind = if c.error_source == "truth" {
        ErrorKind::Truth
    } else {
        ErrorKind::Samples
    };
    let chosen = on_the_fronts(c);
    let dirs = &c.measured.incident;
    if dirs.is_empty() || chosen.is_empty() {
        return Err(ChartError::NoData { chart: name });
    }
    let values = per_direction(&chosen, dirs, kind);
    let ymax = values
        .iter()
        .flatten()
        .flatten()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let ymax = if ymax > 0.0 { ymax * 1.15 } else { 1.0 };
    let n = dirs.len();
    let labels: Vec<String> = dirs
        .iter()
        .map(|a| format!("θ{:.0} φ{:.0}", a.theta, a.phi))
        .collect();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(&e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "Error per measured incident direction ({})",
                    if kind == ErrorKind::Truth {
                        "against the true material"
                    } else {
                        "at held-out samples"
                    }
                ),
                (FONT, 22),
            )
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(80)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), 0f64..ymax)
            .map_err(&e)?;
        let fmt = |x: &f64| {
            let k = x.round();
            if (x - k).abs() < 1e-6 && k >= 0.0 && (k as usize) < labels.len() {
                labels[k as usize].clone()
            } else {
                String::new()
            }
        };
        chart
            .configure_mesh()
            .x_labels(n.min(40))
            .x_label_formatter(&fmt)
            .disable_x_mesh()
            .x_desc("incident direction (theta, phi) [deg]")
            .y_desc("relative RMS error [1]")
            .axis_desc_style((FONT, 16))
            .draw()
            .map_err(&e)?;
        let w = 0.8 / chosen.len() as f64;
        for (k, (r, vals)) in chosen.iter().zip(&values).enumerate() {
            let col = Palette99::pick(k).to_rgba();
            let bars = vals.iter().enumerate().filter_map(|(j, v)| {
                let v = (*v)?;
                let x0 = j as f64 - 0.4 + k as f64 * w;
                Some(Rectangle::new(
                    [(x0, 0.0), (x0 + w * 0.9, v.min(ymax))],
                    col.filled(),
                ))
            });
            chart
                .draw_series(bars)
                .map_err(&e)?
                .label(r.label.clone())
                .legend(move |(x, y)| {
                    Rectangle::new([(x - 6, y - 6), (x + 6, y + 6)], col.filled())
                });
        }
        legend(&mut chart, SeriesLabelPosition::UpperLeft, 14).map_err(&e)?;
        root.present().map_err(&e)?;
    }
    Ok(svg)
}

/// A blue-to-yellow ramp for `t` in 0..1.
fn ramp(t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    let stops = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let x = t * (stops.len() - 1) as f64;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let f = x - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    let mix = |p: f64, q: f64| (p + (q - p) * f).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Blue (negative) to white to red (positive) for `t` in -1..1.
fn diverging(t: f64) -> RGBColor {
    let t = t.clamp(-1.0, 1.0);
    let s = ((1.0 - t.abs()) * 255.0).round() as u8;
    if t >= 0.0 {
        RGBColor(255, s, s)
    } else {
        RGBColor(s, s, 255)
    }
}

/// Chart (d): measured, model and residual on the projected-solid-angle disk
/// (`r = sin θo`) for one incident direction. The three panels are drawn in one function:
/// they share the colour scale, the disk's cells and the SVG backend's borrow.
pub fn hemisphere_map(m: &HemiMap) -> Result<String, ChartError> {
    let name = "hemisphere_map";
    let e = err(name);
    let logv = |v: f64| v.max(1e-4).log10();
    let all: Vec<f64> = m
        .measured
        .iter()
        .chain(&m.model)
        .flatten()
        .map(|&v| logv(v))
        .collect();
    if all.is_empty() {
        return Err(ChartError::NoData { chart: name });
    }
    let lo = all.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = all
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max)
        .max(lo + 1e-3);
    let res = m.residual();
    let rmax = res
        .iter()
        .flatten()
        .map(|v| v.abs())
        .fold(0.0, f64::max)
        .max(1e-12);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1500, 620)).into_drawing_area();
        root.fill(&WHITE).map_err(&e)?;
        let root = root
            .titled(
                &format!(
                    "{} at incident {}: measured, {} and residual on the projected-solid-angle disk",
                    m.component, m.incident, m.model_label
                ),
                (FONT, 20),
            )
            .map_err(&e)?;
        let panels = root.split_evenly((1, 3));
        let cell = 2.0 / m.n as f64;
        let titles = [
            format!("measured: log10 BSDF [1/sr], {lo:.2} (dark) .. {hi:.2} (yellow)"),
            "model: log10 BSDF [1/sr], same scale".to_string(),
            format!("residual model − measured [1/sr], ±{rmax:.3} (blue − / red +)"),
        ];
        for (p, (panel, title)) in panels.iter().zip(&titles).enumerate() {
            let mut chart = ChartBuilder::on(panel)
                .caption(title, (FONT, 14))
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(50)
                .build_cartesian_2d(-1.05f64..1.05, -1.05f64..1.05)
                .map_err(&e)?;
            chart
                .configure_mesh()
                .disable_mesh()
                .x_desc("x = sin θo cos φo [1]")
                .y_desc("y = sin θo sin φo [1]")
                .axis_desc_style((FONT, 13))
                .draw()
                .map_err(&e)?;
            let vals: &[Option<f64>] = match p {
                0 => &m.measured,
                1 => &m.model,
                _ => &res,
            };
            let rects = vals.iter().enumerate().filter_map(|(k, v)| {
                let v = (*v)?;
                let (ix, iy) = (k % m.n, k / m.n);
                let x0 = -1.0 + ix as f64 * cell;
                let y0 = -1.0 + iy as f64 * cell;
                let col = if p < 2 {
                    ramp((logv(v) - lo) / (hi - lo))
                } else {
                    diverging(v / rmax)
                };
                Some(Rectangle::new(
                    [(x0, y0), (x0 + cell, y0 + cell)],
                    col.filled(),
                ))
            });
            chart.draw_series(rects).map_err(&e)?;
            let circle: Vec<(f64, f64)> = (0..=120)
                .map(|k| {
                    let a = k as f64 / 120.0 * std::f64::consts::TAU;
                    (a.cos(), a.sin())
                })
                .collect();
            chart
                .draw_series(LineSeries::new(circle, BLACK.stroke_width(1)))
                .map_err(&e)?
                .label("horizon (θo = 90°)")
                .legend(|(x, y)| PathElement::new(vec![(x - 10, y), (x + 10, y)], BLACK));
            legend(&mut chart, SeriesLabelPosition::LowerRight, 12).map_err(&e)?;
        }
        root.present().map_err(&e)?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_point_is_inside_and_below_the_legend_band() {
        for (xs, ys) in [
            (vec![0.5, 3.0, 40.0, 900.0], vec![0.0064, 0.386, 0.05, 0.2]),
            (vec![1e4, 1e4, 2e4], vec![0.3, 0.3, 0.31]),
            (vec![2.0e3, 7.2e5, 5.1e6], vec![1e-3, 1.0, 1e-2]),
        ] {
            let ((x0, x1), (y0, y1)) = scatter_bounds(&xs, &ys);
            let frac = |v: f64, lo: f64, hi: f64| (v.ln() - lo.ln()) / (hi.ln() - lo.ln());
            for (&x, &y) in xs.iter().zip(&ys) {
                let (fx, fy) = (frac(x, x0, x1), frac(y, y0, y1));
                assert!(fx > 0.0 && fx <= 1.0 - LABEL_BAND + 1e-9, "x {x}: {fx}");
                assert!(fy > 0.0 && fy <= 1.0 - LEGEND_BAND + 1e-9, "y {y}: {fy}");
            }
        }
    }

    #[test]
    fn axis_values_read_like_numbers() {
        assert_eq!(tick_text(100000.0), "1e5");
        assert_eq!(tick_text(0.25), "0.25");
        assert_eq!(tick_text(30.0), "30");
        assert_eq!(tick_text(0.001), "0.001");
        assert_eq!(super::super::numbers::si_bytes(100_000), "100.0 kB");
    }
}
