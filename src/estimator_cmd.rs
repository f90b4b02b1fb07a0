//! `shoal estimator`: the fleet estimator service (config file + command-line overrides).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use shoal_neural::Precision;
use shoal_service::{EstimatorService, ModelKind, OwnAll, ServiceConfig};
use tracing::{info, warn};

use crate::zenoh_args::ZenohArgs;

/// Arguments of `shoal estimator`.
#[derive(clap::Args, Debug)]
pub struct EstimatorArgs {
    /// Configuration file (TOML); deploy/estimator.toml lists every key with its default, and
    /// keys a file leaves out take the default. Without it, the defaults: those given below,
    /// and `idle_timeout_s` 300 s, `max_vehicles` sized for the machine, `stats_period_s` 1 s,
    /// `overflow` block, identification off, `stamps.max_future_s` and `stamps.max_past_s`
    /// 10 s, Zenoh peer mode with no endpoints and multicast scouting on. The options below
    /// override the file.
    #[arg(long)]
    config: Option<PathBuf>,

    /// Fleet to serve (overrides `fleet`). Default: demo.
    #[arg(long)]
    fleet: Option<String>,

    /// Instance id (overrides `instance`). Default: estimator.
    #[arg(long)]
    instance: Option<String>,

    /// Models, comma separated (overrides `estimates.models`): kinematic, kinematic-nobias,
    /// kinematic-ins, dynamic, dynamic-current, dynamic-gm, neural (needs --neural-model).
    /// Default: kinematic,dynamic.
    #[arg(long, value_delimiter = ',')]
    models: Vec<ModelKind>,

    /// Estimate rate per vehicle and model, Hz of the measurement clock (overrides
    /// `estimates.rate_hz`). Default: 10.
    #[arg(long)]
    rate: Option<f64>,

    /// Worker threads (overrides `workers`; 0 = one per core). Default: 0.
    #[arg(long)]
    workers: Option<usize>,

    /// Log directory, relative to the working directory (overrides `log.dir`). Default:
    /// runs/estimator (files fleet.mcap, fleet.1.mcap, ...).
    #[arg(long)]
    log_dir: Option<PathBuf>,

    /// Do not write an MCAP log (sets `log.enabled = false`). Default: the log is written.
    #[arg(long)]
    no_log: bool,

    /// Default vehicle description: built-in name or path (overrides `vehicles.default`).
    /// Default: rexrov.
    #[arg(long)]
    vehicle: Option<String>,

    /// Weights of the `neural` model, from `shoal train` (overrides `neural.model`).
    /// Default: none (required when the models include neural).
    #[arg(long)]
    neural_model: Option<PathBuf>,

    /// Arithmetic of the `neural` model's network evaluations: f32 or f64 (overrides
    /// `neural.precision`). Default: f32.
    #[arg(long)]
    neural_precision: Option<Precision>,

    #[command(flatten)]
    zenoh: ZenohArgs,
}

impl EstimatorArgs {
    /// The configuration: file (or defaults), then the command-line overrides.
    pub fn service_config(&self) -> Result<ServiceConfig> {
        let mut config = match &self.config {
            Some(path) => ServiceConfig::load(path)?,
            None => ServiceConfig::default(),
        };
        if let Some(f) = &self.fleet {
            config.fleet = f.clone();
        }
        if let Some(i) = &self.instance {
            config.instance = i.clone();
        }
        if !self.models.is_empty() {
            config.estimates.models = self.models.clone();
        }
        if let Some(r) = self.rate {
            config.estimates.rate_hz = r;
        }
        if let Some(w) = self.workers {
            config.workers = w;
        }
        if let Some(d) = &self.log_dir {
            config.log.dir = d.clone();
        }
        if self.no_log {
            config.log.enabled = false;
        }
        if let Some(v) = &self.vehicle {
            config.vehicles.default = v.clone();
        }
        if let Some(m) = &self.neural_model {
            config.neural.model = Some(m.clone());
        }
        if let Some(p) = self.neural_precision {
            config.neural.precision = p;
        }
        self.zenoh.apply(&mut config.zenoh);
        config.validate()?;
        Ok(config)
    }
}

pub fn run(args: &EstimatorArgs) -> Result<()> {
    let config = args.service_config()?;
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(async move {
            let session = zenoh::open(config.zenoh.zenoh_config()?)
                .await
                .map_err(crate::zenoh_args::zenoh_error)
                .context("opening the Zenoh session")?;
            let service =
                EstimatorService::start(session.clone(), config, Arc::new(OwnAll)).await?;
            let signal = watch(&service).await?;
            info!("{signal}: stopping, finishing the log");
            let report = service.shutdown().await?;
            let s = &report.stats;
            info!(
                received = s.received,
                decoded = s.decoded,
                rejected = s.rejected(),
                estimates = s.estimates,
                logged = s.logged,
                files = ?report.log.as_ref().map(|l| &l.files),
                "estimator stopped"
            );
            session
                .close()
                .await
                .map_err(crate::zenoh_args::zenoh_error)?;
            Ok(())
        })
}

/// Seconds between two status lines on a terminal.
const STATUS_PERIOD_S: u64 = 5;
/// Seconds without telemetry after which the estimator says what it listens on.
const SILENCE_WARNING_S: u64 = 10;

/// Runs until SIGINT or SIGTERM (returned): a one-line status every few seconds when
/// stderr is a terminal, and a warning, naming the fleet and key, while no telemetry comes.
async fn watch(service: &EstimatorService) -> Result<&'static str> {
    use std::io::IsTerminal;
    let terminal = std::io::stderr().is_terminal();
    let fleet = shoal_protocol::Id::new(service.config().fleet.as_str())?;
    let key = shoal_protocol::keys::select::fleet_telemetry(&fleet);
    let signal = crate::signals::shutdown();
    tokio::pin!(signal);
    let mut tick = tokio::time::interval(std::time::Duration::from_secs(STATUS_PERIOD_S));
    tick.tick().await;
    let started = std::time::Instant::now();
    let (mut last_received, mut last_tick, mut warned_silent) = (0u64, started, false);
    loop {
        tokio::select! {
            s = &mut signal => return s.context("waiting for a shutdown signal"),
            _ = tick.tick() => {}
        }
        let s = service.stats();
        let now = std::time::Instant::now();
        let rate = (s.received - last_received) as f64 / (now - last_tick).as_secs_f64();
        if s.received == 0 && !warned_silent && started.elapsed().as_secs() >= SILENCE_WARNING_S {
            warned_silent = true;
            warn!(
                "no telemetry in {} s: listening for fleet {fleet} on {key} (check --fleet and the Zenoh endpoints)",
                started.elapsed().as_secs()
            );
        }
        if terminal {
            let log_mib = service
                .log_file()
                .and_then(|f| f.parent().map(std::path::Path::to_path_buf))
                .map_or(0.0, |dir| dir_size_bytes(&dir) as f64 / (1 << 20) as f64);
            eprintln!(
                "vehicles {} | {:.0} msg/s | rejected {} | dropped {} | queue {} | estimates {} | log {:.1} MiB",
                s.vehicles,
                rate,
                s.rejected() + s.rejected_stamp,
                s.dropped_overflow + s.dropped_duplicate + s.dropped_refused,
                s.queue_depth,
                s.estimates,
                log_mib,
            );
        }
        (last_received, last_tick) = (s.received, now);
    }
}

/// Bytes of the files directly in `dir` (the log directory).
fn dir_size_bytes(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir).map_or(0, |entries| {
        entries
            .filter_map(|e| e.ok()?.metadata().ok())
            .filter(std::fs::Metadata::is_file)
            .map(|m| m.len())
            .sum()
    })
}
