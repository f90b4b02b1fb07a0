//! PNG and SVG plots, drawn once per backend from the same code. Text uses the DejaVu Sans
//! font embedded in the crate, so PNGs look the same on every machine (the SVGs name the
//! font family and let the viewer render it).

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;

use crate::analyze::{AnalysisError, VehicleAnalysis};
use crate::compute::{normalized_innovation, secs};
use crate::metrics::VehicleMetrics;
use crate::report::write_file;

static FONT_TTF: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
const FONT: &str = "sans-serif";

/// Most points drawn per series: beyond a few thousand a line looks the same and the SVG
/// only grows.
const MAX_POINTS: usize = 4000;

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in: a failure here is a build defect, and the plots would
        // show no text rather than fail.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, FONT_TTF).is_ok();
    });
}

/// Distinct colours (matplotlib's tab10 without black/grey), one per model.
const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];
const TRUTH: RGBColor = RGBColor(0, 0, 0);
const REFERENCE: RGBColor = RGBColor(200, 200, 200);
const FIX: RGBColor = RGBColor(120, 120, 120);
const OUTAGE: RGBColor = RGBColor(255, 200, 200);
const GRID_BOLD: RGBColor = RGBColor(215, 215, 215);
const GRID_LIGHT: RGBColor = RGBColor(238, 238, 238);

fn model_color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

type DrawResult = Result<(), String>;

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// One figure, drawable on any backend.
trait Figure {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult;
}

/// Draws `fig` to `<stem>.png` and `<stem>.svg`.
fn save(fig: &impl Figure, stem: &Path) -> Result<Vec<PathBuf>, AnalysisError> {
    register_font();
    let (w, h) = fig.size();
    let png_path = stem.with_extension("png");
    let svg_path = stem.with_extension("svg");
    let plot_err = |path: &Path, message: String| AnalysisError::Plot {
        path: path.display().to_string(),
        message,
    };

    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        fig.draw(&root).map_err(|m| plot_err(&png_path, m))?;
        root.present()
            .map_err(|e| plot_err(&png_path, e.to_string()))?;
    }
    let png = encode_png(&rgb, w, h).map_err(|m| plot_err(&png_path, m))?;
    write_file(&png_path, &png)?;

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        fig.draw(&root).map_err(|m| plot_err(&svg_path, m))?;
        root.present()
            .map_err(|e| plot_err(&svg_path, e.to_string()))?;
    }
    write_file(&svg_path, svg.as_bytes())?;
    Ok(vec![png_path, svg_path])
}

fn encode_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(err)?;
    writer.write_image_data(rgb).map_err(err)?;
    writer.finish().map_err(err)?;
    Ok(out)
}

/// Every `k`-th element (and the last) so that at most [`MAX_POINTS`] remain.
fn decimate<T: Copy>(v: &[T]) -> Vec<T> {
    if v.len() <= MAX_POINTS {
        return v.to_vec();
    }
    let k = v.len().div_ceil(MAX_POINTS);
    let mut out: Vec<T> = v.iter().step_by(k).copied().collect();
    if !(v.len() - 1).is_multiple_of(k) {
        out.push(v[v.len() - 1]);
    }
    out
}

/// The plots of one vehicle into `dir`: trajectory, position error (with truth),
/// coefficients (when logged), innovation histograms (when logged).
pub(crate) fn vehicle_plots(
    vm: &VehicleMetrics,
    va: &VehicleAnalysis,
    dir: &Path,
) -> Result<Vec<PathBuf>, AnalysisError> {
    let mut files = Vec::new();
    let name = &vm.vehicle;
    let t0_ns = va.log.time_origin_ns();
    let models: Vec<String> = vm.models.iter().map(|m| m.model.clone()).collect();
    let traj = Trajectory {
        vm,
        va,
        models: &models,
    };
    if traj.has_data() {
        files.extend(save(&traj, &dir.join(format!("{name}_trajectory")))?);
    }
    if !va.errors.is_empty() {
        let fig = ErrorPlot {
            vm,
            va,
            models: &models,
            t0_ns,
        };
        files.extend(save(&fig, &dir.join(format!("{name}_error")))?);
    }
    if !va.log.coefficients.is_empty() {
        let fig = CoefficientPlot { vm, va, t0_ns };
        files.extend(save(&fig, &dir.join(format!("{name}_coefficients")))?);
    }
    if va.log.innovations.values().any(|v| !v.is_empty()) {
        let fig = InnovationPlot {
            vm,
            va,
            models: &models,
        };
        files.extend(save(&fig, &dir.join(format!("{name}_innovations")))?);
    }
    Ok(files)
}

fn title<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    text: &str,
) -> Result<DrawingArea<DB, Shift>, String> {
    root.fill(&WHITE).map_err(err)?;
    root.titled(text, (FONT, 26)).map_err(err)
}

fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> DrawResult {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(120, 120, 120))
        .label_font((FONT, 17))
        .margin(12)
        .draw()
        .map_err(err)
}

/// How a legend entry is drawn.
#[derive(Clone, Copy)]
enum Mark {
    Line(RGBColor, u32),
    Band(RGBColor),
    Cross(RGBColor),
    Dot(RGBColor),
    Tick(RGBColor),
}

/// Width of the legend strip right of a chart (px).
const LEGEND_W: u32 = 340;

/// Draws a legend in its own strip, so that it never hides data.
fn side_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, Mark)],
) -> DrawResult {
    let font = (FONT, 17).into_font();
    for (i, (label, mark)) in entries.iter().enumerate() {
        let y = 40 + 30 * i as i32;
        let (x0, x1) = (8, 40);
        match *mark {
            Mark::Line(c, w) => {
                area.draw(&PathElement::new(vec![(x0, y), (x1, y)], c.stroke_width(w)))
            }
            Mark::Band(c) => area.draw(&Rectangle::new([(x0, y - 8), (x1, y + 8)], c.filled())),
            Mark::Cross(c) => area.draw(&Cross::new(((x0 + x1) / 2, y), 6, c.stroke_width(2))),
            Mark::Dot(c) => area.draw(&Circle::new(((x0 + x1) / 2, y), 6, c.filled())),
            Mark::Tick(c) => area.draw(&PathElement::new(
                vec![((x0 + x1) / 2, y - 10), ((x0 + x1) / 2, y + 10)],
                c.stroke_width(1),
            )),
        }
        .map_err(err)?;
        area.draw(&Text::new(label.clone(), (x1 + 10, y - 9), font.clone()))
            .map_err(err)?;
    }
    Ok(())
}

/// Splits a line into runs at sharp turns (over about 100 degrees on screen) and drops
/// points on the same pixel as the previous one. Plotters draws a wide polyline as one
/// polygon with mitred joins, and a sharp reversal (an error dropping at a fix) would
/// otherwise be drawn as a spike far outside the data.
fn runs(points: &[(f64, f64)], to_px: impl Fn(&(f64, f64)) -> (i32, i32)) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut run: Vec<(f64, f64)> = Vec::new();
    let mut px: Vec<(i32, i32)> = Vec::new();
    for p in points {
        let q = to_px(p);
        if px.last() == Some(&q) {
            continue;
        }
        if let [.., a, b] = px[..] {
            let (u, v) = ((b.0 - a.0) as f64, (b.1 - a.1) as f64);
            let (w, z) = ((q.0 - b.0) as f64, (q.1 - b.1) as f64);
            let cos = (u * w + v * z) / ((u * u + v * v).sqrt() * (w * w + z * z).sqrt());
            if cos < -0.17 {
                // Start a new run at the turning point, so the line stays connected.
                let last = *run.last().expect("a run has the points of px");
                out.push(std::mem::take(&mut run));
                run.push(last);
                px = vec![b];
            }
        }
        run.push(*p);
        px.push(q);
    }
    if run.len() > 1 {
        out.push(run);
    }
    out
}

// ---------------------------------------------------------------------------------------
// Trajectory
// ---------------------------------------------------------------------------------------

struct Trajectory<'a> {
    vm: &'a VehicleMetrics,
    va: &'a VehicleAnalysis,
    models: &'a [String],
}

/// Bounds (east_min, east_max, north_min, north_max) of a set of (east, north) points.
fn bounds(points: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64, f64, f64)> {
    points.fold(None, |b, (x, y)| {
        if !(x.is_finite() && y.is_finite()) {
            return b;
        }
        Some(match b {
            None => (x, x, y, y),
            Some((x0, x1, y0, y1)) => (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
        })
    })
}

/// Ranges with the same metres per pixel on both axes, centred on the data, padded by 10 %.
pub(crate) fn equal_aspect(
    b: (f64, f64, f64, f64),
    plot_px: (u32, u32),
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (pw, ph) = (plot_px.0.max(1) as f64, plot_px.1.max(1) as f64);
    let (cx, cy) = (0.5 * (b.0 + b.1), 0.5 * (b.2 + b.3));
    let span_x = (b.1 - b.0).max(1.0) * 1.2;
    let span_y = (b.3 - b.2).max(1.0) * 1.2;
    let m_per_px = (span_x / pw).max(span_y / ph);
    let (hx, hy) = (0.5 * m_per_px * pw, 0.5 * m_per_px * ph);
    (cx - hx..cx + hx, cy - hy..cy + hy)
}

impl Trajectory<'_> {
    fn has_data(&self) -> bool {
        let l = &self.va.log;
        !l.truth.is_empty()
            || l.estimates.values().any(|e| !e.is_empty())
            || l.reference.as_ref().is_some_and(|r| !r.north_m.is_empty())
    }

    fn data_bounds(&self) -> (f64, f64, f64, f64) {
        let l = &self.va.log;
        let reference = l
            .reference
            .iter()
            .flat_map(|r| r.east_m.iter().copied().zip(r.north_m.iter().copied()));
        let truth = l.truth.iter().map(|t| (t.east_m, t.north_m));
        // The map frames what really happened; a diverged estimate is clipped rather than
        // shrinking everything else to a dot.
        bounds(reference.chain(truth))
            .or_else(|| {
                bounds(
                    l.estimates
                        .values()
                        .flatten()
                        .map(|e| (e.east_m, e.north_m))
                        .chain(l.fixes.iter().map(|f| (f.east_m, f.north_m))),
                )
            })
            .unwrap_or((-1.0, 1.0, -1.0, 1.0))
    }
}

impl Figure for Trajectory<'_> {
    fn size(&self) -> (u32, u32) {
        (1100 + LEGEND_W, 1000)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let l = &self.va.log;
        let course = self
            .vm
            .course
            .as_deref()
            .map(|c| format!(", course {c}"))
            .unwrap_or_default();
        let area = title(
            root,
            &format!("{} / {}: trajectory (map view){course}", l.fleet, l.vehicle),
        )?;
        let (w, _) = area.dim_in_pixel();
        let (plot, legend_area) = area.split_horizontally(w - LEGEND_W);
        let builder = || {
            let mut b = ChartBuilder::on(&plot);
            b.margin(20).x_label_area_size(60).y_label_area_size(85);
            b
        };
        // Measure the plotting area once, then fix equal metres per pixel on both axes.
        let probe = builder()
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)
            .map_err(err)?;
        let px = probe.plotting_area().dim_in_pixel();
        let (xr, yr) = equal_aspect(self.data_bounds(), px);
        let mut chart = builder().build_cartesian_2d(xr, yr).map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("east (m)")
            .y_desc("north (m)")
            .label_style((FONT, 16))
            .axis_desc_style((FONT, 19))
            .bold_line_style(GRID_BOLD)
            .light_line_style(GRID_LIGHT)
            .draw()
            .map_err(err)?;
        let mut legend: Vec<(String, Mark)> = Vec::new();

        if let Some(r) = &l.reference {
            let pts: Vec<(f64, f64)> = r
                .east_m
                .iter()
                .copied()
                .zip(r.north_m.iter().copied())
                .collect();
            let runs = runs(&decimate(&pts), |p| chart.backend_coord(p));
            // A wide light band under everything: visible even where the truth covers it.
            chart
                .draw_series(
                    runs.into_iter()
                        .map(|r| PathElement::new(r, REFERENCE.stroke_width(9))),
                )
                .map_err(err)?;
            legend.push(("reference path".into(), Mark::Line(REFERENCE, 9)));
        }
        for (i, model) in self.models.iter().enumerate() {
            let Some(est) = l.estimates.get(model) else {
                continue;
            };
            let c = model_color(i);
            let pts: Vec<(f64, f64)> = est.iter().map(|e| (e.east_m, e.north_m)).collect();
            let runs = runs(&decimate(&pts), |p| chart.backend_coord(p));
            chart
                .draw_series(
                    runs.into_iter()
                        .map(|r| PathElement::new(r, c.stroke_width(2))),
                )
                .map_err(err)?;
            let rmse = self
                .vm
                .accuracy_of(model)
                .map(|a| format!(" (RMSE {:.2} m)", a.rmse_horizontal_m))
                .unwrap_or_default();
            legend.push((format!("{model}{rmse}"), Mark::Line(c, 3)));
        }
        if !l.fixes.is_empty() {
            chart
                .draw_series(
                    decimate(&l.fixes)
                        .into_iter()
                        .map(|f| Cross::new((f.east_m, f.north_m), 5, FIX.stroke_width(2))),
                )
                .map_err(err)?;
            legend.push(("position fixes".into(), Mark::Cross(FIX)));
        }
        if let Some(t0) = l.truth.first() {
            // Truth last and thin: what everything else is compared with.
            let pts: Vec<(f64, f64)> = l.truth.iter().map(|t| (t.east_m, t.north_m)).collect();
            let runs = runs(&decimate(&pts), |p| chart.backend_coord(p));
            chart
                .draw_series(
                    runs.into_iter()
                        .map(|r| PathElement::new(r, TRUTH.stroke_width(1))),
                )
                .map_err(err)?;
            legend.push(("truth".into(), Mark::Line(TRUTH, 2)));
            chart
                .draw_series(std::iter::once(Circle::new(
                    (t0.east_m, t0.north_m),
                    7,
                    TRUTH.filled(),
                )))
                .map_err(err)?;
            legend.push(("start".into(), Mark::Dot(TRUTH)));
        }
        side_legend(&legend_area, &legend)
    }
}

// ---------------------------------------------------------------------------------------
// Position error over time
// ---------------------------------------------------------------------------------------

struct ErrorPlot<'a> {
    vm: &'a VehicleMetrics,
    va: &'a VehicleAnalysis,
    models: &'a [String],
    t0_ns: u64,
}

impl ErrorPlot<'_> {
    fn t(&self, stamp_ns: u64) -> f64 {
        secs(stamp_ns.saturating_sub(self.t0_ns))
    }

    #[allow(clippy::too_many_arguments)] // one call per axis type, both from `draw`
    fn draw_on<DB: DrawingBackend, Y>(
        &self,
        area: &DrawingArea<DB, Shift>,
        legend_area: &DrawingArea<DB, Shift>,
        x: std::ops::Range<f64>,
        y: Y,
        y_lo: f64,
        y_hi: f64,
        log_scale: bool,
    ) -> DrawResult
    where
        Y: AsRangedCoord<Value = f64>,
        Y::CoordDescType: ValueFormatter<f64>,
    {
        let mut chart = ChartBuilder::on(area)
            .margin(20)
            .x_label_area_size(60)
            .y_label_area_size(85)
            .build_cartesian_2d(x.clone(), y)
            .map_err(err)?;
        let y_desc = if log_scale {
            "horizontal position error (m, log scale)"
        } else {
            "horizontal position error (m)"
        };
        chart
            .configure_mesh()
            .x_desc("time since start of log (s)")
            .y_desc(y_desc)
            .label_style((FONT, 16))
            .axis_desc_style((FONT, 19))
            .bold_line_style(GRID_BOLD)
            .light_line_style(GRID_LIGHT)
            .draw()
            .map_err(err)?;
        let mut legend: Vec<(String, Mark)> = Vec::new();
        if !self.va.outages.is_empty() {
            chart
                .draw_series(self.va.outages.iter().map(|o| {
                    Rectangle::new(
                        [(self.t(o.start_ns), y_lo), (self.t(o.end_ns), y_hi)],
                        OUTAGE.mix(0.6).filled(),
                    )
                }))
                .map_err(err)?;
            legend.push(("DVL outage".into(), Mark::Band(OUTAGE)));
        }
        if !self.va.log.fixes.is_empty() {
            let fix = RGBColor(170, 170, 170);
            chart
                // Arrival is the receive (log) time: in a live log whose senders stamp on
                // another clock it can lie far outside the plotted stamps, and plotters
                // overflows mapping such a point to pixels. Only ticks on the axis are drawn.
                .draw_series(
                    self.va
                        .log
                        .fixes
                        .iter()
                        .map(|f| self.t(f.arrival_ns))
                        .filter(|t| x.contains(t))
                        .map(|t| {
                            PathElement::new(
                                vec![(t, y_lo), (t, y_hi)],
                                fix.mix(0.5).stroke_width(1),
                            )
                        }),
                )
                .map_err(err)?;
            legend.push(("position fix arrival".into(), Mark::Tick(fix)));
        }
        for (i, model) in self.models.iter().enumerate() {
            let Some(errs) = self.va.errors.get(model) else {
                continue;
            };
            let c = model_color(i);
            let pts: Vec<(f64, f64)> = errs
                .iter()
                .map(|e| (self.t(e.stamp_ns), e.error_m.max(y_lo)))
                .collect();
            let runs = runs(&decimate(&pts), |p| chart.backend_coord(p));
            chart
                .draw_series(
                    runs.into_iter()
                        .map(|r| PathElement::new(r, c.stroke_width(2))),
                )
                .map_err(err)?;
            let label = self
                .vm
                .accuracy_of(model)
                .map(|a| {
                    let outage = a
                        .outage_rmse_m
                        .map(|o| format!(", outage {o:.2}"))
                        .unwrap_or_default();
                    format!("{model}: RMSE {:.2} m{outage}", a.rmse_horizontal_m)
                })
                .unwrap_or_else(|| model.clone());
            legend.push((label, Mark::Line(c, 3)));
        }
        side_legend(legend_area, &legend)
    }
}

impl Figure for ErrorPlot<'_> {
    fn size(&self) -> (u32, u32) {
        (1200 + LEGEND_W, 700)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let area = title(
            root,
            &format!(
                "{} / {}: horizontal position error against ground truth",
                self.va.log.fleet, self.va.log.vehicle
            ),
        )?;
        let all: Vec<f64> = self
            .va
            .errors
            .values()
            .flatten()
            .map(|e| e.error_m)
            .collect();
        let t_end = self
            .va
            .errors
            .values()
            .filter_map(|e| e.last())
            .map(|e| self.t(e.stamp_ns))
            .fold(1.0, f64::max);
        let (w, _) = area.dim_in_pixel();
        let (area, legend_area) = area.split_horizontally(w - LEGEND_W);
        let max = all.iter().copied().fold(0.0, f64::max).max(1e-3);
        let median = crate::compute::percentile(&all, 0.5).max(1e-3);
        // One diverging model would flatten the others to the axis: switch to a log axis
        // when the largest error dwarfs the typical one.
        if max / median > 30.0 {
            let lo = (crate::compute::percentile(&all, 0.01) * 0.5).max(1e-3);
            let hi = max * 1.5;
            self.draw_on(
                &area,
                &legend_area,
                0.0..t_end,
                (lo..hi).log_scale(),
                lo,
                hi,
                true,
            )
        } else {
            let hi = max * 1.1;
            self.draw_on(&area, &legend_area, 0.0..t_end, 0.0..hi, 0.0, hi, false)
        }
    }
}

// ---------------------------------------------------------------------------------------
// Coefficient convergence
// ---------------------------------------------------------------------------------------

struct CoefficientPlot<'a> {
    vm: &'a VehicleMetrics,
    va: &'a VehicleAnalysis,
    t0_ns: u64,
}

impl Figure for CoefficientPlot<'_> {
    fn size(&self) -> (u32, u32) {
        let n = self.names().len().max(1) as u32;
        let cols = n.min(3);
        let rows = n.div_ceil(cols);
        (1500, 120 + 330 * rows)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let area = title(
            root,
            &format!(
                "{} / {}: identified coefficients (value and 1-sigma band; dots: adopted by the dynamic model)",
                self.vm.fleet, self.vm.vehicle
            ),
        )?;
        let names = self.names();
        let n = names.len().max(1);
        let cols = n.min(3);
        let rows = n.div_ceil(cols);
        let panels = area.split_evenly((rows, cols));
        let sets = &self.va.log.coefficients;
        for (name, panel) in names.iter().zip(panels.iter()) {
            // (t, value, std, adopted) of this coefficient in every set that has it.
            let series: Vec<(f64, f64, f64, bool)> = sets
                .iter()
                .filter_map(|c| {
                    let i = c.names.iter().position(|x| x == name)?;
                    Some((
                        secs(c.header.stamp_ns().saturating_sub(self.t0_ns)),
                        c.values[i],
                        c.std_devs[i],
                        c.adopted,
                    ))
                })
                .collect();
            let series = decimate(&series);
            let (Some(first), Some(last)) = (series.first(), series.last()) else {
                continue;
            };
            let mut lo = series.iter().map(|s| s.1).fold(f64::INFINITY, f64::min);
            let mut hi = series.iter().map(|s| s.1).fold(f64::NEG_INFINITY, f64::max);
            lo = lo.min(last.1 - 2.0 * last.2);
            hi = hi.max(last.1 + 2.0 * last.2);
            let pad = ((hi - lo) * 0.1).max(1e-9 * hi.abs().max(1.0));
            let (lo, hi) = (lo - pad, hi + pad);
            let t1 = if last.0 > first.0 {
                last.0
            } else {
                first.0 + 1.0
            };
            let mut chart = ChartBuilder::on(panel)
                .margin(12)
                .caption(name, (FONT, 20))
                .x_label_area_size(45)
                .y_label_area_size(95)
                .build_cartesian_2d(first.0..t1, lo..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("time since start of log (s)")
                .y_desc("value (SI)")
                .label_style((FONT, 14))
                .axis_desc_style((FONT, 15))
                .x_labels(6)
                .y_labels(6)
                .bold_line_style(GRID_BOLD)
                .light_line_style(GRID_LIGHT)
                .draw()
                .map_err(err)?;
            let c = model_color(0);
            let band: Vec<(f64, f64)> = series
                .iter()
                .map(|s| (s.0, (s.1 + s.2).min(hi)))
                .chain(series.iter().rev().map(|s| (s.0, (s.1 - s.2).max(lo))))
                .collect();
            chart
                .draw_series(std::iter::once(Polygon::new(band, c.mix(0.2).filled())))
                .map_err(err)?;
            let line: Vec<(f64, f64)> = series.iter().map(|s| (s.0, s.1)).collect();
            let runs = runs(&line, |p| chart.backend_coord(p));
            chart
                .draw_series(
                    runs.into_iter()
                        .map(|r| PathElement::new(r, c.stroke_width(2))),
                )
                .map_err(err)?;
            chart
                .draw_series(
                    series
                        .iter()
                        .filter(|s| s.3)
                        .map(|s| Circle::new((s.0, s.1), 3, RGBColor(214, 39, 40).filled())),
                )
                .map_err(err)?;
        }
        Ok(())
    }
}

impl CoefficientPlot<'_> {
    /// Coefficient names in order of first appearance.
    fn names(&self) -> Vec<String> {
        let mut names: Vec<String> = Vec::new();
        for c in &self.va.log.coefficients {
            for n in &c.names {
                if !names.contains(n) {
                    names.push(n.clone());
                }
            }
        }
        names
    }
}

// ---------------------------------------------------------------------------------------
// Innovation histograms
// ---------------------------------------------------------------------------------------

struct InnovationPlot<'a> {
    vm: &'a VehicleMetrics,
    va: &'a VehicleAnalysis,
    models: &'a [String],
}

/// Histogram range and bin width of normalised innovations.
const HIST_LIMIT: f64 = 5.0;
const HIST_BIN: f64 = 0.25;

impl InnovationPlot<'_> {
    fn kinds(&self) -> Vec<shoal_protocol::InnovationKind> {
        let mut kinds: Vec<_> = self
            .va
            .log
            .innovations
            .values()
            .flatten()
            .filter_map(|m| m.kind().ok())
            .collect();
        kinds.sort();
        kinds.dedup();
        kinds
    }
}

impl Figure for InnovationPlot<'_> {
    fn size(&self) -> (u32, u32) {
        let n = self.kinds().len().max(1) as u32;
        let cols = n.min(3);
        (1500, 120 + 420 * n.div_ceil(cols))
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let area = title(
            root,
            &format!(
                "{} / {}: normalised innovations y_i / sqrt(S_ii) (dashed: standard normal)",
                self.vm.fleet, self.vm.vehicle
            ),
        )?;
        let kinds = self.kinds();
        let cols = kinds.len().clamp(1, 3);
        let rows = kinds.len().div_ceil(cols).max(1);
        let panels = area.split_evenly((rows, cols));
        let bins = (2.0 * HIST_LIMIT / HIST_BIN).round() as usize;
        for (kind, panel) in kinds.iter().zip(panels.iter()) {
            // Density histogram per model.
            let mut hists: Vec<(usize, Vec<f64>, usize, usize, usize)> = Vec::new();
            for (i, model) in self.models.iter().enumerate() {
                let Some(ms) = self.va.log.innovations.get(model) else {
                    continue;
                };
                let ms: Vec<_> = ms.iter().filter(|m| m.kind().ok() == Some(*kind)).collect();
                if ms.is_empty() {
                    continue;
                }
                let z: Vec<f64> = ms
                    .iter()
                    .flat_map(|m| normalized_innovation(m))
                    .flatten()
                    .collect();
                let mut counts = vec![0usize; bins];
                let mut outside = 0;
                for v in &z {
                    let b = ((v + HIST_LIMIT) / HIST_BIN).floor();
                    if b >= 0.0 && (b as usize) < bins {
                        counts[b as usize] += 1;
                    } else {
                        outside += 1;
                    }
                }
                let norm = (z.len().max(1) as f64) * HIST_BIN;
                let gated = ms.iter().filter(|m| m.gated).count();
                hists.push((
                    i,
                    counts.iter().map(|c| *c as f64 / norm).collect(),
                    ms.len(),
                    gated,
                    outside,
                ));
            }
            let peak = hists
                .iter()
                .flat_map(|h| h.1.iter().copied())
                .fold(0.4f64, f64::max);
            let mut chart = ChartBuilder::on(panel)
                .margin(12)
                .caption(
                    format!(
                        "{} innovations (elements in {})",
                        kind.as_str(),
                        kind.unit()
                    ),
                    (FONT, 20),
                )
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(-HIST_LIMIT..HIST_LIMIT, 0.0..peak * 1.6)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_desc("normalised innovation (-)")
                .y_desc("probability density (-)")
                .label_style((FONT, 14))
                .axis_desc_style((FONT, 15))
                .bold_line_style(GRID_BOLD)
                .light_line_style(GRID_LIGHT)
                .draw()
                .map_err(err)?;
            let gauss: Vec<(f64, f64)> = (0..=200)
                .map(|k| {
                    let x = -HIST_LIMIT + k as f64 * 2.0 * HIST_LIMIT / 200.0;
                    (
                        x,
                        (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt(),
                    )
                })
                .collect();
            chart
                .draw_series(DashedLineSeries::new(gauss, 8, 5, TRUTH.stroke_width(2)))
                .map_err(err)?
                .label("N(0, 1)")
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], TRUTH.stroke_width(2))
                });
            for (i, density, count, gated, outside) in hists {
                let c = model_color(i);
                // Step outline: overlapping models stay readable, unlike filled bars.
                let mut steps = vec![(-HIST_LIMIT, 0.0)];
                for (b, d) in density.iter().enumerate() {
                    let x0 = -HIST_LIMIT + b as f64 * HIST_BIN;
                    steps.push((x0, *d));
                    steps.push((x0 + HIST_BIN, *d));
                }
                steps.push((HIST_LIMIT, 0.0));
                let beyond = if outside > 0 {
                    format!(", {outside} beyond ±{HIST_LIMIT}")
                } else {
                    String::new()
                };
                chart
                    .draw_series(LineSeries::new(steps, c.stroke_width(2)))
                    .map_err(err)?
                    .label(format!(
                        "{} (n={count}, gated {gated}{beyond})",
                        self.models[i]
                    ))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 24, y)], c.stroke_width(3))
                    });
            }
            legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_aspect_has_equal_scale() {
        let (x, y) = equal_aspect((0.0, 100.0, -10.0, 10.0), (800, 600));
        let sx = (x.end - x.start) / 800.0;
        let sy = (y.end - y.start) / 600.0;
        assert!((sx - sy).abs() < 1e-12, "{sx} {sy}");
        assert!(x.start < 0.0 && x.end > 100.0);
        assert!((y.start + y.end).abs() < 1e-9, "centred");
    }

    #[test]
    fn decimation_keeps_ends() {
        let v: Vec<usize> = (0..10_001).collect();
        let d = decimate(&v);
        assert!(d.len() <= MAX_POINTS + 1);
        assert_eq!(d[0], 0);
        assert_eq!(*d.last().unwrap(), 10_000);
        assert_eq!(decimate(&v[..10]), v[..10].to_vec());
    }
}
