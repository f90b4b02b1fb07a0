//! `shoal agents`: simulated vehicles that publish their telemetry over Zenoh, in real time
//! or at a speed factor, with ground truth on its own key for evaluation.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use shoal_agents::FleetSim;
use tracing::info;

use crate::fleet_publish::FleetPublishers;
use crate::sim_args::FleetArgs;
use crate::zenoh_args::ZenohArgs;

/// Arguments of `shoal agents`.
#[derive(clap::Args, Debug)]
pub struct AgentsArgs {
    #[command(flatten)]
    fleet: FleetArgs,

    #[command(flatten)]
    zenoh: ZenohArgs,

    /// Simulated duration, seconds.
    #[arg(long, default_value_t = 300.0, allow_negative_numbers = true)]
    duration: f64,

    /// Simulated seconds per wall-clock second (1 = real time); 0 = as fast as possible.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,

    /// Seconds to wait after opening the session before the first message, so that
    /// subscribers can connect.
    #[arg(long, default_value_t = 1.0)]
    warmup: f64,

    /// Do not publish ground truth (a real deployment has none).
    #[arg(long)]
    no_truth: bool,

    /// No progress line.
    #[arg(long)]
    quiet: bool,
}

/// Simulated time between two publications of each reference path, for late subscribers.
const REFERENCE_PERIOD_NS: u64 = 10_000_000_000;

pub fn run(args: &AgentsArgs) -> Result<()> {
    anyhow::ensure!(
        args.duration.is_finite() && args.duration > 0.0,
        "--duration must be a positive number of seconds"
    );
    anyhow::ensure!(
        args.speed.is_finite() && args.speed >= 0.0,
        "--speed must be 0 (as fast as possible) or a positive factor"
    );
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(run_async(args))
}

async fn run_async(args: &AgentsArgs) -> Result<()> {
    let config = args.fleet.fleet_config(args.duration)?;
    let mut sim = FleetSim::new(&config)?;
    let session = args.zenoh.open().await?;
    let fleet = &args.fleet.fleet;
    let mut publishers = FleetPublishers::declare(&session, fleet, &sim).await?;
    let vehicles = sim.ids().len();
    info!(vehicles, fleet = %fleet, "agents ready");
    tokio::time::sleep(Duration::from_secs_f64(args.warmup.max(0.0))).await;

    let end_ns = (args.duration * 1e9).round() as u64;
    let progress = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new_spinner()
            .with_style(ProgressStyle::with_template("{spinner} {msg}").expect("valid template"))
    };
    let start = Instant::now();
    let mut next_reference_ns = 0;
    let mut out = Vec::new();
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    while sim.now_ns() < end_ns {
        if sim.now_ns() >= next_reference_ns {
            publishers.publish_references().await?;
            next_reference_ns += REFERENCE_PERIOD_NS;
        }
        out.clear();
        sim.step(&mut out);
        for e in &out {
            publishers.publish(e, !args.no_truth).await?;
        }
        let now_ns = sim.now_ns();
        if now_ns.is_multiple_of(1_000_000_000) {
            progress.set_message(format!(
                "sim {:.0}/{:.0} s, {} messages, {:.0} msg/s",
                now_ns as f64 * 1e-9,
                args.duration,
                publishers.telemetry_published + publishers.truth_published,
                publishers.telemetry_published as f64 / start.elapsed().as_secs_f64().max(1e-9)
            ));
            progress.tick();
        }
        if args.speed > 0.0 {
            let due = start + Duration::from_secs_f64(now_ns as f64 * 1e-9 / args.speed);
            tokio::select! {
                _ = tokio::time::sleep_until(due.into()) => {}
                _ = &mut ctrl_c => {
                    info!("interrupted");
                    break;
                }
            }
        }
    }
    progress.finish_and_clear();
    info!(
        telemetry = publishers.telemetry_published,
        truth = publishers.truth_published,
        sim_s = sim.now_ns() as f64 * 1e-9,
        wall_s = start.elapsed().as_secs_f64(),
        "agents done"
    );
    session
        .close()
        .await
        .map_err(crate::zenoh_args::zenoh_error)
        .context("closing the session")?;
    Ok(())
}
