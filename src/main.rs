//! `shoal`: the command-line front end of the Shoal fleet localization backend.
//!
//! Each subcommand is a thin layer over the library crates (`shoal-protocol`,
//! `shoal-agents`, `shoal-estimator`): argument parsing, console output and process setup
//! (logging, runtime) live here, the work lives in the libraries.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod agents_cmd;
mod schema_cmd;
mod sim_args;
mod sim_cmd;
mod zenoh_args;

/// The subcommands that later work adds, shown in `--help` so that users see the plan.
const PLAN: &str = "\
Planned subcommands (not yet available):
  estimator  the fleet estimator service (EKF per vehicle, MCAP logging)
  demo       one-command demo: 6 vehicles, estimator, summary table
  replay     re-run the estimator on a logged MCAP with other models or settings
  analyze    metrics, tables and plots from an MCAP log
  identify   batch identification of hydrodynamic coefficients from a log
  train      train the neural process model from logs
  bench      load generator + estimator benchmark";

#[derive(Parser)]
#[command(
    name = "shoal",
    version,
    about = "Fleet localization backend for underwater vehicles",
    after_help = PLAN
)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), e.g. `info` or `shoal=debug`. Overrides RUST_LOG.
    #[arg(long, global = true)]
    log: Option<String>,

    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the ROS 2 message definitions (MCAP `ros2msg` schemas) of the protocol.
    Schema(schema_cmd::SchemaArgs),
    /// Simulate vehicles offline, as fast as possible, and write telemetry and ground truth
    /// to MCAP.
    Sim(sim_cmd::SimArgs),
    /// Run simulated vehicles that publish telemetry (and ground truth) over Zenoh.
    Agents(agents_cmd::AgentsArgs),
}

fn init_tracing(filter: Option<&str>) {
    use tracing_subscriber::EnvFilter;
    let filter = match filter {
        Some(f) => EnvFilter::new(f),
        // Zenoh logs every session open at info; keep its warnings only unless asked.
        None => {
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn"))
        }
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_tracing(cli.log.as_deref());
    let result = match cli.command {
        Command::Schema(args) => schema_cmd::run(&args),
        Command::Sim(args) => sim_cmd::run(&args),
        Command::Agents(args) => agents_cmd::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
