//! `shoal sim`: simulate vehicles offline, as fast as possible, into an MCAP file.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use shoal_agents::{FleetSim, SimEvent};
use shoal_protocol::{LogOptions, McapLog, Telemetry, TelemetryKind, keys};

use crate::sim_args::FleetArgs;

/// Arguments of `shoal sim`.
#[derive(clap::Args, Debug)]
pub struct SimArgs {
    #[command(flatten)]
    fleet: FleetArgs,

    /// Simulated duration, seconds.
    #[arg(long, default_value_t = 300.0, allow_negative_numbers = true)]
    duration: f64,

    /// Output MCAP file.
    #[arg(long, default_value = "run.mcap")]
    out: PathBuf,

    /// No progress bar and no table.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: &SimArgs) -> Result<()> {
    anyhow::ensure!(
        args.duration.is_finite() && args.duration > 0.0,
        "--duration must be a positive number of seconds"
    );
    let config = args.fleet.fleet_config(args.duration)?;
    let mut sim = FleetSim::new(&config)?;
    let fleet = &args.fleet.fleet;
    let ids = sim.ids().to_vec();

    let mut log = McapLog::create(&args.out, LogOptions::default())?;
    // No wall-clock time in here: the same seed must give the same bytes.
    log.write_metadata(
        "shoal.sim",
        BTreeMap::from([
            ("shoal_version".into(), env!("CARGO_PKG_VERSION").into()),
            ("fleet".into(), fleet.to_string()),
            ("courses".into(), args.fleet.course_names().join(",")),
            ("scenario".into(), args.fleet.scenario.to_string()),
            ("vehicles".into(), args.fleet.vehicles.to_string()),
            ("seed".into(), args.fleet.seed.to_string()),
            ("duration_s".into(), args.duration.to_string()),
            (
                "vehicle_description".into(),
                config.description.to_toml_string()?,
            ),
        ]),
    )?;
    let truth_keys: Vec<String> = ids.iter().map(|v| keys::truth(fleet, v)).collect();
    let telemetry_keys: Vec<[String; 6]> = ids
        .iter()
        .map(|v| TelemetryKind::ALL.map(|k| keys::telemetry(fleet, v, k)))
        .collect();
    for (i, path) in sim.reference_paths() {
        log.write(&keys::reference(fleet, &ids[i]), 0, 0, path)?;
    }

    let end_ns = (args.duration * 1e9).round() as u64;
    let progress = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(end_ns / 1_000_000_000).with_style(
            ProgressStyle::with_template(
                "{spinner} sim {pos}/{len} s [{bar:30}] {per_sec} ({eta} left)",
            )
            .expect("valid template")
            .progress_chars("=> "),
        )
    };
    let mut counts = vec![[0u64; 7]; ids.len()];
    let mut error = None;
    let mut last_second = 0;
    let mut out = Vec::new();
    let stop = crate::signals::stop_flag();
    while sim.now_ns() < end_ns && error.is_none() {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        out.clear();
        sim.step(&mut out);
        for e in &out {
            let result = match &e.event {
                SimEvent::Truth(t) => {
                    counts[e.vehicle][6] += 1;
                    log.write(&truth_keys[e.vehicle], e.arrival_ns, t.header.stamp_ns(), t)
                }
                SimEvent::Telemetry(msg) => {
                    let k = TelemetryKind::index(msg.kind());
                    counts[e.vehicle][k] += 1;
                    write_telemetry(&mut log, &telemetry_keys[e.vehicle][k], e.arrival_ns, msg)
                }
            };
            if let Err(err) = result {
                error = Some(err);
                break;
            }
        }
        let second = sim.now_ns() / 1_000_000_000;
        if second != last_second {
            last_second = second;
            progress.set_position(second);
        }
    }
    progress.finish_and_clear();
    if let Some(err) = error {
        return Err(err).context("writing the MCAP file");
    }
    let total = log.messages();
    log.finish().context("finishing the MCAP file")?;

    if !args.quiet {
        println!(
            "{:<10} {:<8} {:>7} {:>5} {:>6} {:>8} {:>4} {:>10} {:>6}",
            "vehicle", "course", "imu", "dvl", "depth", "heading", "fix", "thrusters", "truth"
        );
        for (i, id) in ids.iter().enumerate() {
            let c = &counts[i];
            let course = String::from(config.vehicles[i].course.clone());
            println!(
                "{:<10} {:<8} {:>7} {:>5} {:>6} {:>8} {:>4} {:>10} {:>6}",
                id.as_str(),
                course,
                c[0],
                c[1],
                c[2],
                c[3],
                c[4],
                c[5],
                c[6]
            );
        }
        println!("wrote {total} messages to {}", args.out.display());
    }
    Ok(())
}

fn write_telemetry<W: std::io::Write + std::io::Seek>(
    log: &mut McapLog<W>,
    topic: &str,
    arrival_ns: u64,
    msg: &Telemetry,
) -> Result<(), shoal_protocol::LogError> {
    let stamp = msg.stamp_ns();
    match msg {
        Telemetry::Imu(m) => log.write(topic, arrival_ns, stamp, m),
        Telemetry::Dvl(m) => log.write(topic, arrival_ns, stamp, m),
        Telemetry::Depth(m) => log.write(topic, arrival_ns, stamp, m),
        Telemetry::Heading(m) => log.write(topic, arrival_ns, stamp, m),
        Telemetry::Fix(m) => log.write(topic, arrival_ns, stamp, m),
        Telemetry::Thrusters(m) => log.write(topic, arrival_ns, stamp, m),
    }
}
