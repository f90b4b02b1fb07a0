//! The report directory: `metrics.json`, the CSV files, the plots, and the console table.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::analyze::{Analysis, AnalysisError};
use crate::compute::secs;
use crate::metrics::Metrics;
use crate::plots;

/// What [`write_report`] wrote.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReportFiles {
    /// Every file written, in order.
    pub files: Vec<PathBuf>,
}

/// Options of [`write_report`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReportOptions {
    /// Draw the plots (PNG and SVG); metrics and CSV are always written.
    pub plots: bool,
}

impl Default for ReportOptions {
    fn default() -> Self {
        Self { plots: true }
    }
}

pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), AnalysisError> {
    std::fs::write(path, bytes).map_err(|source| AnalysisError::Write {
        path: path.display().to_string(),
        source,
    })
}

pub(crate) fn create_dir(path: &Path) -> Result<(), AnalysisError> {
    std::fs::create_dir_all(path).map_err(|source| AnalysisError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// `metrics.json` text (pretty, trailing newline). Deterministic: same log, same bytes.
pub fn metrics_json(metrics: &Metrics) -> String {
    let mut s = serde_json::to_string_pretty(metrics).expect("metrics serialise");
    s.push('\n');
    s
}

/// Writes `metrics.json`, `metrics.csv`, `errors.csv`, `innovations.csv` and (with
/// `options.plots`) `plots/<fleet>/<vehicle>_*.{png,svg}` into `out_dir`, creating it.
pub fn write_report(
    analysis: &Analysis,
    out_dir: &Path,
    options: ReportOptions,
) -> Result<ReportFiles, AnalysisError> {
    create_dir(out_dir)?;
    let mut files = ReportFiles::default();
    let mut put = |name: &str, text: String| -> Result<(), AnalysisError> {
        let path = out_dir.join(name);
        write_file(&path, text.as_bytes())?;
        files.files.push(path);
        Ok(())
    };
    put("metrics.json", metrics_json(&analysis.metrics))?;
    put("metrics.csv", metrics_csv(&analysis.metrics))?;
    put("errors.csv", errors_csv(analysis))?;
    put("innovations.csv", innovations_csv(&analysis.metrics))?;
    if options.plots {
        for (vm, va) in analysis.metrics.vehicles.iter().zip(&analysis.vehicles) {
            let dir = out_dir.join("plots").join(&vm.fleet);
            create_dir(&dir)?;
            files.files.extend(plots::vehicle_plots(vm, va, &dir)?);
        }
    }
    Ok(files)
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

/// Columns of `metrics.csv`, one row per (fleet, vehicle, model).
pub const METRICS_CSV_COLUMNS: &[&str] = &[
    "fleet",
    "vehicle",
    "model",
    "estimates",
    "samples",
    "rmse_horizontal_m",
    "mean_error_m",
    "median_error_m",
    "p95_error_m",
    "max_error_m",
    "final_error_m",
    "mse_north_m2",
    "mse_east_m2",
    "rmse_down_m",
    "outage_rmse_m",
    "dead_reckoning_growth_rate_mps",
    "outage_dead_reckoning_growth_rate_mps",
    "nees_mean",
    "nees_fraction_inside_95",
    "fix_residual_rms_m",
    "innovations",
    "gated",
    "cross_track_mean_m",
];

/// `metrics.csv`: the scalar metrics of [`Metrics`], empty cells for `null`.
pub fn metrics_csv(m: &Metrics) -> String {
    let mut out = METRICS_CSV_COLUMNS.join(",");
    out.push('\n');
    for v in &m.vehicles {
        for model in &v.models {
            let a = model.accuracy.as_ref();
            let row = [
                v.fleet.clone(),
                v.vehicle.clone(),
                model.model.clone(),
                model.estimates.to_string(),
                a.map(|a| a.samples).unwrap_or(0).to_string(),
                opt(a.map(|a| a.rmse_horizontal_m)),
                opt(a.map(|a| a.mean_error_m)),
                opt(a.map(|a| a.median_error_m)),
                opt(a.map(|a| a.p95_error_m)),
                opt(a.map(|a| a.max_error_m)),
                opt(a.map(|a| a.final_error_m)),
                opt(a.map(|a| a.mse_north_m2)),
                opt(a.map(|a| a.mse_east_m2)),
                opt(a.map(|a| a.rmse_down_m)),
                opt(a.and_then(|a| a.outage_rmse_m)),
                opt(a.and_then(|a| a.dead_reckoning_growth_rate_mps)),
                opt(a.and_then(|a| a.outage_dead_reckoning_growth_rate_mps)),
                opt(model.nees.map(|n| n.mean)),
                opt(model.nees.map(|n| n.fraction_inside_95)),
                opt(model.fix_residuals.map(|f| f.rms_horizontal_m)),
                model
                    .innovations
                    .iter()
                    .map(|i| i.count)
                    .sum::<u64>()
                    .to_string(),
                model
                    .innovations
                    .iter()
                    .map(|i| i.gated)
                    .sum::<u64>()
                    .to_string(),
                opt(v.cross_track.map(|c| c.mean_m)),
            ];
            out.push_str(&row.join(","));
            out.push('\n');
        }
    }
    out
}

/// `errors.csv`: every error sample (the data behind the error plots).
pub fn errors_csv(a: &Analysis) -> String {
    let mut out = String::from(
        "fleet,vehicle,model,stamp_s,error_north_m,error_east_m,error_down_m,error_m,nees\n",
    );
    for va in &a.vehicles {
        for (model, errs) in &va.errors {
            for e in errs {
                let _ = writeln!(
                    out,
                    "{},{},{},{},{},{},{},{},{}",
                    va.log.fleet,
                    va.log.vehicle,
                    model,
                    secs(e.stamp_ns),
                    e.north_m,
                    e.east_m,
                    e.down_m,
                    e.error_m,
                    opt(e.nees)
                );
            }
        }
    }
    out
}

/// `innovations.csv`: one row per (fleet, vehicle, model, kind).
pub fn innovations_csv(m: &Metrics) -> String {
    let mut out = String::from(
        "fleet,vehicle,model,kind,unit,count,accepted,gated,gated_fraction,nis_dof,nis_mean,\
         nis_mean_bound_low,nis_mean_bound_high,nis_fraction_inside_95\n",
    );
    for v in &m.vehicles {
        for model in &v.models {
            for i in &model.innovations {
                let _ = writeln!(
                    out,
                    "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                    v.fleet,
                    v.vehicle,
                    model.model,
                    i.kind,
                    i.unit,
                    i.count,
                    i.accepted,
                    i.gated,
                    i.gated_fraction,
                    i.nis.dof,
                    i.nis.mean,
                    i.nis.mean_bound_low,
                    i.nis.mean_bound_high,
                    i.nis.fraction_inside_95
                );
            }
        }
    }
    out
}

fn cell(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(x) => format!("{x:.decimals$}"),
        None => "-".to_owned(),
    }
}

/// The console table: one line per vehicle and model, then the fleet summary and notes.
pub fn summary_table(m: &Metrics) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<12} {:<16} {:>7} {:>8} {:>9} {:>8} {:>8} {:>9} {:>9} {:>6} {:>9} {:>7} {:>7}",
        "vehicle",
        "model",
        "samples",
        "rmse_m",
        "outage_m",
        "final_m",
        "max_m",
        "mse_n_m2",
        "mse_e_m2",
        "nees",
        "fix_res_m",
        "gated",
        "xtrk_m"
    );
    for v in &m.vehicles {
        let xtrk = cell(v.cross_track.map(|c| c.mean_m), 3);
        if v.models.is_empty() {
            let _ = writeln!(
                out,
                "{:<12} {:<16} {:>7} {:>8} {:>9} {:>8} {:>8} {:>9} {:>9} {:>6} {:>9} {:>7} {:>7}",
                v.vehicle, "(no estimates)", "-", "-", "-", "-", "-", "-", "-", "-", "-", "-", xtrk
            );
        }
        for model in &v.models {
            let a = model.accuracy.as_ref();
            let gated: u64 = model.innovations.iter().map(|i| i.gated).sum();
            let _ = writeln!(
                out,
                "{:<12} {:<16} {:>7} {:>8} {:>9} {:>8} {:>8} {:>9} {:>9} {:>6} {:>9} {:>7} {:>7}",
                v.vehicle,
                model.model,
                a.map(|a| a.samples).unwrap_or(0),
                cell(a.map(|a| a.rmse_horizontal_m), 3),
                cell(a.and_then(|a| a.outage_rmse_m), 3),
                cell(a.map(|a| a.final_error_m), 3),
                cell(a.map(|a| a.max_error_m), 3),
                cell(a.map(|a| a.mse_north_m2), 4),
                cell(a.map(|a| a.mse_east_m2), 4),
                cell(model.nees.map(|n| n.mean), 2),
                cell(model.fix_residuals.map(|f| f.rms_horizontal_m), 3),
                if model.innovations.is_empty() {
                    "-".to_owned()
                } else {
                    gated.to_string()
                },
                xtrk
            );
        }
    }
    if m.vehicles.len() > 1 && !m.fleet.is_empty() {
        let _ = writeln!(out, "\nfleet: pooled over vehicles");
        for f in &m.fleet {
            let _ = writeln!(
                out,
                "  {:<16} vehicles {:>3}  rmse {:>8} m  outage {:>8} m  max {:>8} m  gated {}",
                f.model,
                f.vehicles,
                cell(f.rmse_horizontal_m, 3),
                cell(f.outage_rmse_m, 3),
                cell(f.max_error_m, 3),
                f.gated
            );
        }
    }
    for note in &m.notes {
        let _ = writeln!(out, "note: {note}");
    }
    out
}
