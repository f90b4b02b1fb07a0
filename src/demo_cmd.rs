//! `shoal demo`: the whole product in one process, with no router and no config. Simulated
//! vehicles publish over a Zenoh session, the fleet estimator (the same service as
//! `shoal estimator`) runs its filters and logs everything to MCAP, then the log is analysed
//! (the same code as `shoal analyze`) into a table and `summary.json`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use shoal_agents::{CourseSpec, FleetConfig, FleetSim, SensorPreset, layout_fleet};
use shoal_neural::Precision;
use shoal_protocol::{Id, VehicleDescription};
use shoal_service::{EstimatorService, ModelKind, OwnAll, ServiceConfig, ZenohSettings};
use tracing::info;

use crate::fleet_publish::FleetPublishers;

/// Arguments of `shoal demo`.
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Number of simulated vehicles, at least 1.
    #[arg(long, default_value_t = 6, value_parser = crate::sim_args::vehicle_count)]
    vehicles: usize,

    /// Courses, comma separated, assigned to vehicles in turn (be1, be2, be3, random, or a
    /// waypoint file).
    #[arg(long, value_delimiter = ',', default_value = "be1,be2,be3")]
    course: Vec<CourseSpec>,

    /// Sensor scenario: nominal, dvl-outage (DVL lost 120-210 s), surface-gps.
    #[arg(long, default_value = "dvl-outage")]
    scenario: SensorPreset,

    /// Simulated seconds.
    #[arg(long, default_value_t = 300.0, allow_negative_numbers = true)]
    duration: f64,

    /// Run seed: same seed, same simulation and the same estimates.
    #[arg(long, default_value_t = 7)]
    seed: u64,

    /// Directory under which `<time>/fleet.mcap` and `<time>/summary.json` are written.
    #[arg(long, default_value = "runs")]
    out: PathBuf,

    /// Models, comma separated: kinematic, kinematic-nobias, kinematic-ins, dynamic,
    /// dynamic-current, dynamic-gm, neural (needs --neural-model).
    #[arg(long, value_delimiter = ',', default_value = "kinematic,dynamic")]
    models: Vec<ModelKind>,

    /// Weights of the `neural` model, from `shoal train`.
    #[arg(long)]
    neural_model: Option<PathBuf>,

    /// Arithmetic of the `neural` model's network evaluations: f32 (default) or f64.
    #[arg(long)]
    neural_precision: Option<Precision>,

    /// Identify each vehicle's hydrodynamic coefficients online and hand them to the dynamic
    /// filter (see docs/identification.md); pair with `--estimator-vehicle rexrov-nominal`.
    /// The BE courses alone excite few coefficients: most stay held at the description's
    /// values (docs/identification.md, section 7).
    #[arg(long)]
    identify: bool,

    /// The description the estimator believes (its coefficients): built-in name or file.
    /// The simulated vehicles are always `rexrov`.
    #[arg(long, default_value = "rexrov")]
    estimator_vehicle: String,

    /// Pace the simulation at real time instead of as fast as possible.
    #[arg(long)]
    realtime: bool,

    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// UTC `YYYYMMDD-HHMMSS` of a Unix time (civil-from-days, Howard Hinnant's algorithm: no
/// date crate needed for one directory name).
fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        secs / 3600,
        secs % 3600 / 60,
        secs % 60
    )
}

/// A fresh run directory `<out>/<time>` (suffixed `-2`, `-3`, ... when taken).
fn run_dir(out: &Path) -> Result<PathBuf> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let base = out.join(utc_stamp(now));
    let mut dir = base.clone();
    let mut n = 1;
    while dir.exists() {
        n += 1;
        dir = PathBuf::from(format!("{}-{n}", base.display()));
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

pub fn run(args: &DemoArgs) -> Result<()> {
    if !(args.duration.is_finite() && args.duration > 0.0) {
        bail!("--duration must be a positive number of seconds");
    }
    if args.vehicles == 0 {
        bail!("--vehicles must be at least 1");
    }
    let dir = run_dir(&args.out)?;
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(run_async(args, &dir))
}

async fn run_async(args: &DemoArgs, dir: &Path) -> Result<()> {
    let fleet = Id::new("demo").expect("valid id");
    let truth_desc = VehicleDescription::builtin_or_file("rexrov")?;
    let vehicles = layout_fleet("rov", args.vehicles, &args.course, args.scenario)?;
    let courses: Vec<String> = vehicles
        .iter()
        .map(|v| String::from(v.course.clone()))
        .collect();
    let mut sim = FleetSim::new(&FleetConfig::new(
        vehicles,
        args.scenario,
        args.seed,
        truth_desc,
    ))?;

    // One in-process peer session, no listening socket, no scouting: nothing on the
    // network, nothing to clash with. Publisher and subscriber share the session; Zenoh
    // delivers locally.
    let zenoh = ZenohSettings {
        multicast_scouting: false,
        listen: Vec::new(),
        ..ZenohSettings::default()
    };
    let mut zconfig = zenoh.zenoh_config()?;
    zconfig
        .insert_json5("listen/endpoints", "[]")
        .map_err(crate::zenoh_args::zenoh_error)?;
    let session = zenoh::open(zconfig)
        .await
        .map_err(crate::zenoh_args::zenoh_error)
        .context("opening the Zenoh session")?;

    let mut config = ServiceConfig {
        fleet: fleet.to_string(),
        instance: "demo".into(),
        zenoh,
        ..ServiceConfig::default()
    };
    config.estimates.models = args.models.clone();
    config.neural.model = args.neural_model.clone();
    if let Some(p) = args.neural_precision {
        config.neural.precision = p;
    }
    config.identification.enabled = args.identify;
    config.vehicles.default = args.estimator_vehicle.clone();
    config.log.dir = dir.to_path_buf();
    config.log.file_name = "fleet.mcap".into();
    // Let the estimator wait for the simulation, never drop: same seed, same estimates.
    config.queue_capacity = 4096;
    let service = EstimatorService::start(session.clone(), config, Arc::new(OwnAll)).await?;
    let mut publishers = FleetPublishers::declare(&session, &fleet, &sim).await?;

    let end_ns = (args.duration * 1e9).round() as u64;
    let progress = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(end_ns / 1_000_000_000).with_style(
            ProgressStyle::with_template(
                "{bar:40.cyan/blue} {pos:>4}/{len} s simulated  {msg}  [{elapsed_precise}]",
            )
            .expect("valid template"),
        )
    };
    info!(
        vehicles = args.vehicles,
        scenario = %args.scenario,
        seed = args.seed,
        dir = %dir.display(),
        "demo running"
    );
    let start = Instant::now();
    publishers.publish_references().await?;
    let mut out = Vec::new();
    let stop = crate::signals::stop_flag();
    while sim.now_ns() < end_ns {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            // The log, the analysis and summary.json cover the part simulated.
            break;
        }
        out.clear();
        sim.step(&mut out);
        for e in &out {
            publishers.publish(e, true).await?;
        }
        let now_ns = sim.now_ns();
        if now_ns.is_multiple_of(1_000_000_000) {
            let s = service.stats();
            progress.set_position(now_ns / 1_000_000_000);
            progress.set_message(format!("{} msgs in, {} estimates", s.received, s.estimates));
            if now_ns.is_multiple_of(10_000_000_000) {
                publishers.publish_references().await?;
            }
        }
        if args.realtime {
            let due = start + Duration::from_nanos(now_ns);
            tokio::time::sleep_until(due.into()).await;
        }
    }
    // Everything published must have reached the estimator before it stops.
    let deadline = Instant::now() + Duration::from_secs(60);
    while service.stats().received < publishers.telemetry_published {
        if Instant::now() > deadline {
            bail!(
                "the estimator received {} of {} telemetry messages",
                service.stats().received,
                publishers.telemetry_published
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let report = service.shutdown().await?;
    progress.finish_and_clear();
    session
        .close()
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    let wall_s = start.elapsed().as_secs_f64();
    let log_path = report
        .log
        .as_ref()
        .and_then(|l| l.files.first().cloned())
        .ok_or_else(|| anyhow!("the estimator wrote no log"))?;

    let analysis = shoal_analysis::analyze_file(&log_path)
        .with_context(|| format!("analysing {}", log_path.display()))?;
    let summary = summary_json(&analysis.metrics, &courses, &sim, &report.stats);
    let summary_path = dir.join("summary.json");
    std::fs::write(
        &summary_path,
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .with_context(|| format!("writing {}", summary_path.display()))?;

    println!("{}", table(&summary));
    let s = &report.stats;
    println!(
        "{} vehicles, {:.0} s simulated in {wall_s:.1} s ({:.0}x real time); \
         {} telemetry messages received, {} rejected, {} estimates, {} logged",
        args.vehicles,
        args.duration,
        args.duration / wall_s,
        s.received,
        s.rejected(),
        s.estimates,
        s.logged
    );
    println!("log:     {}", log_path.display());
    println!("summary: {}", summary_path.display());
    println!(
        "next:    shoal analyze {} --out {}",
        log_path.display(),
        dir.join("report").display()
    );
    Ok(())
}

fn summary_json(
    metrics: &shoal_analysis::Metrics,
    courses: &[String],
    sim: &FleetSim,
    stats: &shoal_service::StatsSnapshot,
) -> serde_json::Value {
    let vehicles: Vec<_> = sim
        .ids()
        .iter()
        .zip(courses)
        .map(|(id, course)| {
            let v = metrics.vehicles.iter().find(|v| v.vehicle == id.as_str());
            let models: serde_json::Map<String, serde_json::Value> = v
                .map(|v| {
                    v.models
                        .iter()
                        .map(|m| {
                            let a = m.accuracy.as_ref();
                            (
                                m.model.clone(),
                                json!({
                                    "rmse_m": a.map(|a| a.rmse_horizontal_m),
                                    "outage_rmse_m": a.and_then(|a| a.outage_rmse_m),
                                    "final_error_m": a.map(|a| a.final_error_m),
                                    "max_error_m": a.map(|a| a.max_error_m),
                                    "estimates": m.estimates,
                                }),
                            )
                        })
                        .collect()
                })
                .unwrap_or_default();
            let coefficients = v.and_then(|v| v.coefficients.as_ref()).map(|c| {
                json!({
                    "updates": c.updates,
                    "adopted": c.adopted,
                    "last": c.last.iter().map(|x| json!({
                        "name": x.name, "value": x.value, "std_dev": x.std_dev, "status": x.status,
                    })).collect::<Vec<_>>(),
                })
            });
            json!({
                "id": id.as_str(),
                "course": course,
                "cross_track_mean_m": v.and_then(|v| v.cross_track.as_ref()).map(|c| c.mean_m),
                "models": models,
                "identification": coefficients,
            })
        })
        .collect();
    json!({
        "vehicles": vehicles,
        "messages": {
            "received": stats.received,
            "decoded": stats.decoded,
            "rejected": stats.rejected(),
            "estimates": stats.estimates,
            "logged": stats.logged,
        },
    })
}

fn table(summary: &serde_json::Value) -> String {
    let f = |v: &serde_json::Value| v.as_f64().map_or("-".to_string(), |x| format!("{x:.3}"));
    let mut s = format!(
        "{:<8} {:<7} {:<17} {:>8} {:>13} {:>9} {:>8} {:>9}\n",
        "vehicle", "course", "model", "rmse_m", "outage_rmse_m", "final_m", "max_m", "xtrack_m"
    );
    for v in summary["vehicles"].as_array().into_iter().flatten() {
        for (model, m) in v["models"].as_object().into_iter().flatten() {
            s += &format!(
                "{:<8} {:<7} {:<17} {:>8} {:>13} {:>9} {:>8} {:>9}\n",
                v["id"].as_str().unwrap_or("?"),
                v["course"].as_str().unwrap_or("?"),
                model,
                f(&m["rmse_m"]),
                f(&m["outage_rmse_m"]),
                f(&m["final_error_m"]),
                f(&m["max_error_m"]),
                f(&v["cross_track_mean_m"]),
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamps() {
        assert_eq!(utc_stamp(0), "19700101-000000");
        assert_eq!(utc_stamp(951_782_400), "20000229-000000");
        assert_eq!(utc_stamp(1_797_163_199), "20261213-115959");
    }
}
