//! `shoal`: the command-line front end of the Shoal fleet localization backend.
//!
//! Each subcommand is a thin layer over the library crates (`shoal-protocol`,
//! `shoal-agents`, `shoal-estimator`): argument parsing, console output and process setup
//! (logging, runtime) live here, the work lives in the libraries.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[global_allocator]
static GLOBAL: heap::CountingMiMalloc = heap::CountingMiMalloc;

mod agents_cmd;
mod analyze_cmd;
mod bench_cmd;
mod bench_load;
mod demo_cmd;
mod estimator_cmd;
mod fleet_publish;
mod heap;
mod identify_cmd;
mod log_cmd;
mod outputs;
mod proc_stats;
mod replay_cmd;
mod schema_cmd;
mod signals;
mod sim_args;
mod sim_cmd;
mod soak_cmd;
mod train_cmd;
mod zenoh_args;

/// The subcommands that later work adds, shown in `--help` so that users see the plan.
const PLAN: &str = "";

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
    /// Train the neural process model (shoal-neural) from MCAP logs, or sweep activations
    /// x optimisers.
    Train(train_cmd::TrainArgs),
    /// Metrics, tables and plots from an MCAP log: accuracy against ground truth, outage
    /// and fix windows, NEES and innovation statistics, gating counts.
    Analyze(analyze_cmd::AnalyzeArgs),
    /// The fleet estimator service: EKFs per vehicle over Zenoh, estimates, statistics,
    /// MCAP log.
    Estimator(estimator_cmd::EstimatorArgs),
    /// One-command demo: simulated vehicles, the estimator and a summary table, in one
    /// process.
    Demo(demo_cmd::DemoArgs),
    /// Benchmark: a load generator against the estimator on this machine (realistic and
    /// saturation phases); writes bench.json.
    Bench(bench_cmd::BenchArgs),
    /// Soak: hours of realistic traffic with vehicles joining and leaving and malformed
    /// messages; judges memory, loss and latency after a warm-up; writes soak.json.
    Soak(soak_cmd::SoakArgs),
    /// Batch identification of the hydrodynamic coefficients from an MCAP log: writes a
    /// vehicle-description fragment with standard deviations and verdicts.
    Identify(identify_cmd::IdentifyArgs),
    /// Re-run the estimator on a logged MCAP with any models, coefficients or filter
    /// settings, as fast as possible; writes a new log that `shoal analyze` reads.
    Replay(replay_cmd::ReplayArgs),
    /// Tools for MCAP logs: `shoal log recover in.mcap out.mcap` rewrites a log whose
    /// writer did not finish as a complete, indexed file.
    Log(log_cmd::LogArgs),
    /// The load generator of `shoal bench` (internal).
    #[command(hide = true)]
    BenchLoad(bench_load::LoadArgs),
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
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Colour codes only for a person at a terminal, not in a redirected log.
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

fn main() -> ExitCode {
    heap::disable_transparent_huge_pages();
    let cli = Cli::parse();
    init_tracing(cli.log.as_deref());
    let result = match cli.command {
        Command::Schema(args) => schema_cmd::run(&args),
        Command::Sim(args) => sim_cmd::run(&args),
        Command::Agents(args) => agents_cmd::run(&args),
        Command::Train(args) => train_cmd::run(&args),
        Command::Analyze(args) => analyze_cmd::run(&args),
        Command::Estimator(args) => estimator_cmd::run(&args),
        Command::Demo(args) => demo_cmd::run(&args),
        Command::Bench(args) => bench_cmd::run(&args),
        Command::Soak(args) => soak_cmd::run(&args),
        Command::Identify(args) => identify_cmd::run(&args),
        Command::Replay(args) => replay_cmd::run(&args),
        Command::Log(args) => log_cmd::run(&args),
        Command::BenchLoad(args) => bench_load::run_load(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", error_line(&err));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes on one line, each cause once: an error whose message already
/// quotes its source (`cannot read x: No such file or directory`) does not repeat it.
fn error_line(err: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if line.contains(text.as_str()) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line
}
