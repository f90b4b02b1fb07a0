//! `shoal estimator`: the fleet estimator service (config file + command-line overrides).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result, anyhow};
use shoal_neural::Precision;
use shoal_service::{EstimatorService, ModelKind, OwnAll, ServiceConfig};
use tracing::info;

use crate::zenoh_args::ZenohArgs;

/// Arguments of `shoal estimator`.
#[derive(clap::Args, Debug)]
pub struct EstimatorArgs {
    /// Configuration file (TOML); see deploy/estimator.toml. Without it, the defaults.
    #[arg(long)]
    config: Option<PathBuf>,

    /// Fleet to serve (overrides `fleet`).
    #[arg(long)]
    fleet: Option<String>,

    /// Instance id (overrides `instance`).
    #[arg(long)]
    instance: Option<String>,

    /// Models, comma separated (overrides `estimates.models`): kinematic, kinematic-nobias,
    /// kinematic-ins, dynamic, dynamic-current, dynamic-gm, neural (needs --neural-model).
    #[arg(long, value_delimiter = ',')]
    models: Vec<ModelKind>,

    /// Estimate rate per vehicle and model, Hz (overrides `estimates.rate_hz`).
    #[arg(long)]
    rate: Option<f64>,

    /// Worker threads (overrides `workers`; 0 = one per core).
    #[arg(long)]
    workers: Option<usize>,

    /// Log directory (overrides `log.dir`).
    #[arg(long)]
    log_dir: Option<PathBuf>,

    /// Do not write an MCAP log.
    #[arg(long)]
    no_log: bool,

    /// Default vehicle description: built-in name or path (overrides `vehicles.default`).
    #[arg(long)]
    vehicle: Option<String>,

    /// Weights of the `neural` model, from `shoal train` (overrides `neural.model`).
    #[arg(long)]
    neural_model: Option<PathBuf>,

    /// Arithmetic of the `neural` model's network evaluations: f32 (default) or f64 (overrides `neural.precision`).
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
                .map_err(|e| anyhow!("{e}"))
                .context("opening the Zenoh session")?;
            let service =
                EstimatorService::start(session.clone(), config, Arc::new(OwnAll)).await?;
            tokio::signal::ctrl_c()
                .await
                .context("waiting for Ctrl-C")?;
            info!("Ctrl-C: stopping, finishing the log");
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
            session.close().await.map_err(|e| anyhow!("{e}"))?;
            Ok(())
        })
}
