//! `shoal replay`: re-runs the estimator's pipelines on a logged MCAP with any models,
//! coefficients or filter settings (the work is in `shoal_service::replay`; this resolves
//! the settings, shows progress and prints where the time went).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use shoal_neural::Precision;
use shoal_protocol::{BUILTIN_VEHICLES, VehicleDescription};
use shoal_service::{
    ModelKind, ReplayReport, ReplaySettings, ReplaySource, ServiceConfig, VehicleSettings, replay,
};

/// Arguments of `shoal replay`.
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The MCAP log to replay (`shoal demo`, `shoal estimator`, `shoal sim`, a replay).
    #[arg(value_name = "LOG")]
    input: PathBuf,

    /// Output MCAP file (parent directories are created).
    #[arg(long)]
    out: PathBuf,

    /// Estimator configuration (TOML, see deploy/estimator.toml): models, rate, filter and
    /// noise settings, vehicle descriptions. Default: the log's own `shoal.config` record
    /// (the settings the live run used), else the defaults.
    #[arg(long)]
    config: Option<PathBuf>,

    /// Models, comma separated (overrides `estimates.models`): kinematic, kinematic-nobias,
    /// kinematic-ins, dynamic, dynamic-current, dynamic-gm, neural (needs --neural-model).
    #[arg(long, value_delimiter = ',')]
    models: Vec<ModelKind>,

    /// Weights of the `neural` model, from `shoal train` (overrides `neural.model`).
    #[arg(long)]
    neural_model: Option<PathBuf>,

    /// Arithmetic of the `neural` model's network evaluations: f32 (default) or f64 (overrides `neural.precision`).
    #[arg(long)]
    neural_precision: Option<Precision>,

    /// Vehicle descriptions (overrides `[vehicles]`): an estimator configuration whose
    /// `[vehicles]` rules are used, or one description (built-in name such as
    /// `rexrov-nominal`, or a description TOML, e.g. from `shoal identify`) for every vehicle.
    #[arg(long)]
    vehicle_config: Option<String>,

    /// Estimate rate per vehicle and model, Hz (overrides `estimates.rate_hz`).
    #[arg(long)]
    rate: Option<f64>,

    /// Pipeline threads the vehicles are partitioned over (0 = one per core). The output
    /// is the same bytes for any number.
    #[arg(long, default_value_t = 0)]
    threads: usize,

    /// No progress bar and no summary (warnings still go to stderr).
    #[arg(long)]
    quiet: bool,
}

/// `[vehicles]` from `--vehicle-config`: a configuration's rules, or one description for
/// every vehicle.
fn vehicle_settings(arg: &str) -> Result<VehicleSettings> {
    let one = |name: &str| VehicleSettings {
        default: name.to_owned(),
        by_id: Default::default(),
        patterns: Vec::new(),
    };
    if BUILTIN_VEHICLES.iter().any(|(b, _)| *b == arg) {
        return Ok(one(arg));
    }
    let path = Path::new(arg);
    if !path.is_file() {
        let names: Vec<_> = BUILTIN_VEHICLES.iter().map(|(b, _)| *b).collect();
        bail!(
            "--vehicle-config {arg}: no such file and not a built-in description ({})",
            names.join(", ")
        );
    }
    match ServiceConfig::load(path) {
        Ok(config) => Ok(config.vehicles),
        Err(config_err) => match VehicleDescription::builtin_or_file(arg) {
            Ok(_) => Ok(one(arg)),
            Err(desc_err) => bail!(
                "--vehicle-config {arg} is neither an estimator configuration ({config_err}) \
                 nor a vehicle description ({desc_err})"
            ),
        },
    }
}

impl ReplayArgs {
    /// The configuration: `--config`, else the log's, else the defaults; then the overrides.
    /// Also says where the base came from.
    fn service_config(&self, source: &ReplaySource) -> Result<(ServiceConfig, String)> {
        let (mut config, origin) = match (&self.config, source.logged_config()) {
            (Some(path), _) => (ServiceConfig::load(path)?, format!("{}", path.display())),
            (None, Some(logged)) => (
                logged.context("the log's shoal.config record does not parse")?,
                "the log's shoal.config (the live run's settings)".to_string(),
            ),
            (None, None) => (
                ServiceConfig::default(),
                "the defaults (the log has no shoal.config)".to_string(),
            ),
        };
        if !self.models.is_empty() {
            config.estimates.models = self.models.clone();
        }
        if let Some(r) = self.rate {
            config.estimates.rate_hz = r;
        }
        if let Some(m) = &self.neural_model {
            config.neural.model = Some(m.clone());
        }
        if let Some(p) = self.neural_precision {
            config.neural.precision = p;
        }
        if let Some(v) = &self.vehicle_config {
            config.vehicles = vehicle_settings(v)?;
        }
        config.validate()?;
        Ok((config, origin))
    }
}

fn progress_bar(source: &ReplaySource, quiet: bool) -> (ProgressBar, u64) {
    let span = source.log_time_span();
    if quiet {
        return (ProgressBar::hidden(), 0);
    }
    match span {
        Some((start, end)) if end > start => {
            let bar = ProgressBar::new((end - start).div_ceil(1_000_000)).with_style(
                ProgressStyle::with_template(
                    "{bar:40.cyan/blue} {percent:>3}% of the log replayed  \
                     [{elapsed_precise}<{eta_precise}]",
                )
                .expect("valid template"),
            );
            (bar, start)
        }
        _ => (ProgressBar::new_spinner(), 0),
    }
}

pub fn run(args: &ReplayArgs) -> Result<()> {
    let source = ReplaySource::open(&args.input)?;
    let (config, origin) = args.service_config(&source)?;
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let models: Vec<_> = config.estimates.models.iter().map(|m| m.id()).collect();
    if !args.quiet {
        println!(
            "replaying {} with models {} (settings: {origin})",
            args.input.display(),
            models.join(", ")
        );
    }
    let (bar, start_ns) = progress_bar(&source, args.quiet);
    let settings = ReplaySettings {
        config,
        threads: args.threads,
    };
    let on_progress = |log_ns: u64| bar.set_position(log_ns.saturating_sub(start_ns) / 1_000_000);
    let report = replay(&source, &args.out, &settings, &on_progress)
        .with_context(|| format!("replaying {}", args.input.display()))?;
    bar.finish_and_clear();
    if let Some(why) = &report.source.truncated {
        // On stderr as well, so that a script hears it.
        tracing::warn!(
            "{} is truncated ({why}); replayed {} telemetry messages up to the last complete chunk",
            args.input.display(),
            report.telemetry
        );
        if !args.quiet {
            println!(
                "note: the input is truncated; replayed up to its last complete chunk ({why})"
            );
        }
    }
    for u in &report.unusable {
        tracing::warn!("not replayed (telemetry copied, no estimates): {u}");
    }
    if report.telemetry == 0 {
        tracing::warn!(
            "{} holds no telemetry: nothing to estimate",
            args.input.display()
        );
    }
    if !args.quiet {
        print_summary(&report, &args.out, models.len());
    }
    Ok(())
}

fn print_summary(r: &ReplayReport, out: &Path, models: usize) {
    let t = &r.timings;
    println!(
        "replayed {} telemetry messages of {} vehicles x {models} models in {:.2} s: \
         {:.0} messages/s on {} threads",
        r.telemetry,
        r.vehicles,
        t.wall.as_secs_f64(),
        r.messages_per_second(),
        t.pipelines.len()
    );
    println!(
        "wrote {} messages to {}: {} estimates, {} innovations, {} coefficient sets, {} \
         statistics, {} truth/reference copied ({} outputs of the source not copied: \
         regenerated)",
        r.written,
        out.display(),
        r.estimates,
        r.innovations,
        r.coefficients,
        r.stats,
        r.copied,
        r.replaced
    );
    let pipelines: Vec<String> = t
        .pipelines
        .iter()
        .map(|d| format!("{:.2}", d.as_secs_f64()))
        .collect();
    println!(
        "busy time: read+decode {:.2} s, pipelines {} s, write+compress {:.2} s",
        t.read.as_secs_f64(),
        pipelines.join(" + "),
        t.write.as_secs_f64()
    );
    if !t.write_cpu.is_zero() {
        let us = |d: &std::time::Duration| d.as_secs_f64() * 1e6 / r.telemetry.max(1) as f64;
        let pipelines: Vec<String> = t
            .pipelines_cpu
            .iter()
            .map(|d| format!("{:.2}", us(d)))
            .collect();
        println!(
            "on-CPU per telemetry message: read+decode {:.2} us, pipelines {} us, \
             write+compress {:.2} us",
            us(&t.read_cpu),
            pipelines.join(" + "),
            us(&t.write_cpu)
        );
    }
    println!(
        "next:    shoal analyze {} --out {}",
        out.display(),
        out.with_file_name("report").display()
    );
}
