//! `shoal soak`: the estimator (in this process) under hours of realistic traffic from the
//! load generator (`shoal bench-load`, a child process) over Zenoh on loopback TCP, with
//! vehicles leaving and joining and a share of malformed messages, MCAP logging on. It
//! samples the estimator's memory and latency throughout and judges, after a warm-up:
//!
//! - **memory**: the level of resident memory at the end (the mean of the last tenth of
//!   the samples) is within `--rss-tolerance` (5 %) of its level right after the warm-up
//!   (the mean of the first tenth); the largest excursion is reported beside it;
//! - **loss**: every message is received, every well-formed one decoded and used, every
//!   malformed one rejected, nothing dropped (queues, admission, stamp screen, filter
//!   history, log);
//! - **latency**: the median p99 of the last quarter of the latency windows is at most
//!   twice that of the first quarter (plus 1 ms): no upward trend.
//!
//! It writes soak.json (docs/operations.md) and fails when a verdict does.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use serde_json::{Value, json};
use shoal_service::{EstimatorService, OwnAll, ServiceConfig};
use tracing::info;

use crate::bench_cmd::{LatencyWindow, base_config, free_port, session_config, wait_received};
use crate::bench_load::{self, LoadArgs};
use crate::heap::live_mib;
use crate::proc_stats::rss_mib;

const FLEET: &str = "soak";
/// Memory is sampled this often.
const RSS_PERIOD_S: f64 = 1.0;

/// Arguments of `shoal soak`.
#[derive(clap::Args, Debug)]
pub struct SoakArgs {
    /// Vehicles publishing at any time, at least 1.
    #[arg(long, default_value_t = 200, value_parser = crate::sim_args::vehicle_count)]
    vehicles: usize,

    /// Seconds of the run, warm-up included.
    #[arg(long, default_value_t = 3600.0, allow_negative_numbers = true)]
    duration: f64,

    /// Vehicles replaced per second: the longest-running one leaves (it stops publishing
    /// and is forgotten after --idle-timeout) and a vehicle with a new id joins.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    churn_per_s: f64,

    /// Percentage of malformed messages (truncated, or an unknown encapsulation).
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    malformed_percent: f64,

    /// The estimator's `idle_timeout_s`: seconds of silence after which a vehicle that
    /// left is forgotten.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    idle_timeout: f64,

    /// Seconds at the start that are not judged. Default: a sixth of the run, at least
    /// 30 s and at least twice --idle-timeout (the fleet the estimator holds is then
    /// steady: joins and forgettings balance).
    #[arg(long, allow_negative_numbers = true)]
    warmup: Option<f64>,

    /// Seconds per latency window. Default: a 24th of the run, 5 to 60 s.
    #[arg(long, allow_negative_numbers = true)]
    window: Option<f64>,

    /// Largest growth of resident memory after the warm-up, percent.
    #[arg(long, default_value_t = 5.0, allow_negative_numbers = true)]
    rss_tolerance: f64,

    /// Results file.
    #[arg(long, default_value = "soak.json")]
    out: PathBuf,

    /// Directory of the run's MCAP logs (removed afterwards unless --keep-logs).
    #[arg(long, default_value = "runs/soak")]
    log_dir: PathBuf,

    /// Keep the MCAP logs.
    #[arg(long)]
    keep_logs: bool,

    /// Estimator configuration (TOML, as for `shoal estimator --config`); the soak sets
    /// the fleet, instance, log directory and idle timeout. Default: the built-in defaults.
    #[arg(long)]
    config: Option<PathBuf>,
}

/// The settings of a run, derived from the arguments and checked.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Plan {
    duration_s: f64,
    warmup_s: f64,
    window_s: f64,
    malformed_every: u64,
}

impl Plan {
    fn new(args: &SoakArgs) -> Result<Self> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(args.duration) {
            bail!("--duration must be positive, not {}", args.duration);
        }
        if !args.churn_per_s.is_finite() || args.churn_per_s < 0.0 {
            bail!("--churn-per-s must be 0 or more, not {}", args.churn_per_s);
        }
        if !(0.0..=50.0).contains(&args.malformed_percent) {
            bail!(
                "--malformed-percent must be in 0..=50, not {}",
                args.malformed_percent
            );
        }
        if !(0.1..=86_400.0).contains(&args.idle_timeout) {
            bail!(
                "--idle-timeout must be in 0.1..=86400, not {}",
                args.idle_timeout
            );
        }
        if !positive(args.rss_tolerance) {
            bail!("--rss-tolerance must be positive");
        }
        let warmup_s = args
            .warmup
            .unwrap_or((args.duration / 6.0).max(30.0).max(2.0 * args.idle_timeout));
        let window_s = args
            .window
            .unwrap_or((args.duration / 24.0).clamp(5.0, 60.0));
        if !warmup_s.is_finite() || warmup_s < 0.0 || !positive(window_s) {
            bail!("--warmup must be 0 or more and --window positive");
        }
        if args.duration < warmup_s + 8.0 * window_s {
            bail!(
                "--duration {} s leaves fewer than 8 latency windows of {window_s} s after the {warmup_s} s warm-up",
                args.duration
            );
        }
        let malformed_every = if args.malformed_percent > 0.0 {
            (100.0 / args.malformed_percent).round() as u64
        } else {
            0
        };
        Ok(Self {
            duration_s: args.duration,
            warmup_s,
            window_s,
            malformed_every,
        })
    }
}

pub fn run(args: &SoakArgs) -> Result<()> {
    let plan = Plan::new(args)?;
    crate::outputs::check_file(&args.out, "--out")?;
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(run_async(args, plan))
}

fn service_config(args: &SoakArgs) -> Result<ServiceConfig> {
    let base = base_config(args.config.as_deref())?;
    let mut config = ServiceConfig {
        fleet: FLEET.into(),
        instance: "soak".into(),
        idle_timeout_s: args.idle_timeout,
        ..base
    };
    config.log.dir = args.log_dir.clone();
    Ok(config)
}

async fn run_async(args: &SoakArgs, plan: Plan) -> Result<()> {
    let config = service_config(args)?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    let session = zenoh::open(session_config(&endpoint)?)
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    let service =
        EstimatorService::start(session.clone(), config.clone(), Arc::new(OwnAll)).await?;
    info!(
        vehicles = args.vehicles,
        seconds = plan.duration_s,
        churn_per_s = args.churn_per_s,
        malformed_every = plan.malformed_every,
        "soak"
    );
    let load = bench_load::spawn(&LoadArgs {
        connect: endpoint,
        vehicles: args.vehicles,
        duration: plan.duration_s,
        saturate: false,
        fleet: FLEET.to_owned(),
        churn_per_s: args.churn_per_s,
        malformed_every: plan.malformed_every,
    })?;
    let start = Instant::now();
    let mut finished = tokio::task::spawn_blocking(move || bench_load::finish(load));
    let mut rss_tick = tokio::time::interval(Duration::from_secs_f64(RSS_PERIOD_S));
    let window = Duration::from_secs_f64(plan.window_s);
    let mut window_tick = tokio::time::interval_at((start + window).into(), window);
    // (seconds since start, RSS MiB, live heap MiB, vehicles held)
    let mut memory: Vec<(f64, f64, f64, u64)> = Vec::new();
    let mut windows: Vec<LatencyWindow> = Vec::new();
    let take_window = |service: &EstimatorService, windows: &mut Vec<LatencyWindow>| {
        let h = service.take_latency();
        windows.push(LatencyWindow::of(start.elapsed().as_secs_f64(), &h));
    };
    let mut vehicles_max = 0;
    let report = loop {
        tokio::select! {
            report = &mut finished => break report??,
            _ = rss_tick.tick() => {
                let vehicles = service.stats().vehicles;
                vehicles_max = vehicles_max.max(vehicles);
                memory.push((start.elapsed().as_secs_f64(), rss_mib().0, live_mib(), vehicles));
            }
            _ = window_tick.tick() => take_window(&service, &mut windows),
        }
    };
    let received = wait_received(&service, report.published).await;
    take_window(&service, &mut windows);
    let done = service.shutdown().await?;
    session
        .close()
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    let s = &done.stats;

    let judged = || memory.iter().filter(|(t, ..)| *t >= plan.warmup_s);
    let judged_rss: Vec<f64> = judged().map(|&(_, rss, ..)| rss).collect();
    let judged_heap: Vec<f64> = judged().map(|&(_, _, heap, _)| heap).collect();
    let memory_verdict = memory_verdict(&judged_rss, args.rss_tolerance);
    let heap_levels = levels(&judged_heap).map(Levels::to_json);
    let judged_windows: Vec<f64> = windows
        .iter()
        .filter(|w| w.end_s - plan.window_s >= plan.warmup_s && w.samples > 0)
        .map(|w| w.p99_ms)
        .collect();
    let latency_verdict = latency_verdict(&judged_windows);
    let valid = report.published - report.malformed;
    let loss = json!({
        "published": report.published,
        "received": s.received.max(received),
        "malformed_sent": report.malformed,
        "decoded": s.decoded,
        "rejected": s.rejected(),
        "dropped_overflow": s.dropped_overflow,
        "dropped_refused": s.dropped_refused,
        "dropped_late": s.dropped_late,
        "rejected_stamp": s.rejected_stamp,
        "dropped_duplicate": s.dropped_duplicate,
        "log_lost": s.log_lost,
    });
    let zero_loss = s.received == report.published
        && s.decoded == valid
        && s.rejected() == report.malformed
        && s.dropped_overflow == 0
        && s.dropped_refused == 0
        && s.dropped_late == 0
        && s.rejected_stamp == 0
        && s.dropped_duplicate == 0
        && s.log_lost == 0;
    let results = json!({
        "vehicles": args.vehicles,
        "duration_s": plan.duration_s,
        "publish_seconds": report.publish_seconds,
        "warmup_s": plan.warmup_s,
        "window_s": plan.window_s,
        "churn_per_s": args.churn_per_s,
        "malformed_every": plan.malformed_every,
        "idle_timeout_s": args.idle_timeout,
        "mcap_logging": config.log.enabled,
        "joined": report.joined,
        "vehicles_held_max": vehicles_max,
        "estimates": s.estimates,
        "logged": s.logged,
        "loss": loss,
        "zero_loss": zero_loss,
        "memory": memory_verdict,
        "heap": heap_levels,
        "latency": latency_verdict,
        "latency_windows": windows,
        "rss_samples": memory.iter().map(|&(t, rss, heap, vehicles)| json!({
            "t_s": t,
            "rss_mib": rss,
            "heap_mib": heap,
            "vehicles": vehicles,
        })).collect::<Vec<_>>(),
        "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
    });
    std::fs::write(&args.out, serde_json::to_string_pretty(&results)? + "\n")?;
    if !args.keep_logs {
        let _ = std::fs::remove_dir_all(&args.log_dir);
    }
    let memory_ok = results["memory"]["flat"].as_bool() == Some(true);
    let latency_ok = results["latency"]["stable"].as_bool() == Some(true);
    print_summary(&results);
    println!("written: {}", args.out.display());
    let mut failed = Vec::new();
    if !zero_loss {
        failed.push(format!("messages lost or miscounted: {}", results["loss"]));
    }
    if !memory_ok {
        failed.push(format!("memory grew: {}", results["memory"]));
    }
    if !latency_ok {
        failed.push(format!("latency rose: {}", results["latency"]));
    }
    if !failed.is_empty() {
        bail!("soak failed: {}", failed.join("; "));
    }
    Ok(())
}

/// Levels of a memory series after the warm-up: at its start (the mean of the first
/// tenth of the samples, at least 3), at its end (the last tenth) and its largest sample.
/// Levels, not single samples: a burst the estimator absorbs and frees again is not
/// growth, and shows as the largest excursion.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Levels {
    baseline_mib: f64,
    last_mib: f64,
    max_mib: f64,
}

impl Levels {
    fn drift_percent(&self) -> f64 {
        100.0 * (self.last_mib - self.baseline_mib) / self.baseline_mib
    }

    fn to_json(self) -> Value {
        json!({
            "baseline_mib": self.baseline_mib,
            "last_mib": self.last_mib,
            "max_mib": self.max_mib,
            "max_growth_percent": 100.0 * (self.max_mib - self.baseline_mib) / self.baseline_mib,
            "drift_percent": self.drift_percent(),
        })
    }
}

fn levels(samples_mib: &[f64]) -> Option<Levels> {
    if samples_mib.len() < 6 {
        return None;
    }
    let n = (samples_mib.len() / 10).max(3);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    Some(Levels {
        baseline_mib: mean(&samples_mib[..n]),
        last_mib: mean(&samples_mib[samples_mib.len() - n..]),
        max_mib: samples_mib.iter().copied().fold(f64::MIN, f64::max),
    })
}

/// Resident memory is flat when its level at the end is within the tolerance of its
/// level at the start of the judged part.
fn memory_verdict(rss_mib: &[f64], tolerance_percent: f64) -> Value {
    let Some(levels) = levels(rss_mib) else {
        return json!({ "flat": false, "reason": "fewer than 6 samples after the warm-up" });
    };
    let mut verdict = levels.to_json();
    verdict["tolerance_percent"] = json!(tolerance_percent);
    verdict["flat"] = json!(levels.drift_percent() <= tolerance_percent);
    verdict
}

/// The p99 of the latency windows after the warm-up: the median of the last quarter
/// against the median of the first quarter.
fn latency_verdict(p99_ms: &[f64]) -> Value {
    if p99_ms.len() < 8 {
        return json!({ "stable": false, "reason": "fewer than 8 windows after the warm-up" });
    }
    let quarter = p99_ms.len() / 4;
    let median = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let first = median(&p99_ms[..quarter]);
    let last = median(&p99_ms[p99_ms.len() - quarter..]);
    let max = p99_ms.iter().copied().fold(f64::MIN, f64::max);
    json!({
        "first_quarter_p99_ms": first,
        "last_quarter_p99_ms": last,
        "max_window_p99_ms": max,
        "median_window_p99_ms": median(p99_ms),
        "stable": last <= 2.0 * first + 1.0,
    })
}

fn print_summary(results: &Value) {
    let line = |k: &str, v: &Value| {
        let v = v
            .as_f64()
            .filter(|_| !v.is_u64())
            .map_or_else(|| v.to_string(), |x| format!("{x:.3}"));
        println!("{k:<34} {v:>14}");
    };
    println!("{:<34} {:>14}", "metric", "value");
    for (k, v) in results.as_object().expect("object") {
        match v {
            Value::Array(_) => {}
            Value::Object(inner) => {
                for (k2, v2) in inner {
                    line(&format!("{k}.{k2}"), v2);
                }
            }
            _ => line(k, v),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        soak: SoakArgs,
    }

    fn plan(args: &[&str]) -> Result<Plan> {
        let cli = Cli::try_parse_from(std::iter::once("soak").chain(args.iter().copied()))?;
        Plan::new(&cli.soak)
    }

    #[test]
    fn the_plan_scales_with_the_duration_and_refuses_what_cannot_be_judged() {
        let hour = plan(&[]).unwrap();
        assert_eq!(
            hour,
            Plan {
                duration_s: 3600.0,
                warmup_s: 600.0,
                window_s: 60.0,
                malformed_every: 100,
            }
        );
        let short = plan(&["--duration", "120"]).unwrap();
        assert_eq!((short.warmup_s, short.window_s), (30.0, 5.0));
        let slow_forgetting = plan(&["--duration", "600", "--idle-timeout", "60"]).unwrap();
        assert_eq!(slow_forgetting.warmup_s, 120.0);
        assert_eq!(
            plan(&["--malformed-percent", "0"]).unwrap().malformed_every,
            0
        );
        assert_eq!(
            plan(&["--malformed-percent", "5"]).unwrap().malformed_every,
            20
        );
        for bad in [
            &["--duration", "-5"][..],
            &["--duration", "60"],
            &["--malformed-percent", "60"],
            &["--churn-per-s", "-1"],
            &["--idle-timeout", "0"],
            &["--window", "0"],
        ] {
            assert!(plan(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn memory_is_flat_within_the_tolerance_of_its_start() {
        let flat: Vec<f64> = (0..100).map(|i| 100.0 + (i % 7) as f64 * 0.5).collect();
        let v = memory_verdict(&flat, 5.0);
        assert_eq!(v["flat"], true, "{v}");
        let growing: Vec<f64> = (0..100).map(|i| 100.0 + i as f64 * 0.1).collect();
        let v = memory_verdict(&growing, 5.0);
        assert_eq!(v["flat"], false, "{v}");
        assert!(v["drift_percent"].as_f64().unwrap() > 5.0);
        // A burst that is freed again is an excursion, not growth.
        let mut burst = flat.clone();
        burst[50] = 130.0;
        let v = memory_verdict(&burst, 5.0);
        assert_eq!(v["flat"], true, "{v}");
        assert!(v["max_growth_percent"].as_f64().unwrap() > 25.0);
        assert_eq!(memory_verdict(&[1.0; 5], 5.0)["flat"], false);
    }

    #[test]
    fn latency_is_stable_unless_its_late_windows_rise() {
        let steady = [5.0, 7.0, 6.0, 40.0, 5.0, 6.0, 7.0, 5.0];
        assert_eq!(latency_verdict(&steady)["stable"], true);
        let rising = [5.0, 6.0, 8.0, 10.0, 14.0, 18.0, 25.0, 30.0];
        assert_eq!(latency_verdict(&rising)["stable"], false);
        assert_eq!(latency_verdict(&[1.0; 4])["stable"], false);
    }
}
