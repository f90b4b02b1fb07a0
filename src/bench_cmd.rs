//! `shoal bench`: a load generator (a child process, `shoal bench-load`) against the fleet
//! estimator (in this process), over Zenoh on loopback TCP, in two phases:
//!
//! 1. **Realistic**: N synthetic vehicles at realistic rates (IMU 50 Hz, DVL 7, depth 10,
//!    heading 10, thrusters 10, fix 0.1), MCAP logging on: sustained ingest, loss, latency
//!    from measurement stamp to estimate publication, CPU and memory of the estimator.
//! 2. **Saturation**: the same vehicles publish as fast as they can, first to a bare Zenoh
//!    subscriber that only counts (the ceiling), then to the estimator.
//!
//! Stamps are wall-clock time, so latency is measured from the stamp (docs/performance.md).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use shoal_protocol::{Id, keys};
use shoal_service::{
    EstimatorService, LatencyHistogram, OwnAll, ServiceConfig, ZenohSettings, wall_clock_ns,
};
use tracing::info;

use crate::bench_load::{self, LoadArgs};
use crate::proc_stats::{
    cpu_seconds, cpu_us_per_message, machine_jiffies, rss_mib, steal_percent, thread_cpu_seconds,
};

/// Arguments of `shoal bench`.
#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// Synthetic vehicles, at least 1.
    #[arg(long, default_value_t = 1000, value_parser = crate::sim_args::vehicle_count)]
    vehicles: usize,

    /// Seconds of the realistic phase (after a warm-up of 3 s that is not measured).
    #[arg(long, default_value_t = 20.0)]
    duration: f64,

    /// Seconds of each saturation run (bare subscriber, then estimator).
    #[arg(long, default_value_t = 10.0)]
    saturation_duration: f64,

    /// Results file.
    #[arg(long, default_value = "bench.json")]
    out: PathBuf,

    /// Directory of the benchmark's MCAP logs (removed afterwards unless --keep-logs).
    #[arg(long, default_value = "runs/bench")]
    log_dir: PathBuf,

    /// Keep the MCAP logs.
    #[arg(long)]
    keep_logs: bool,

    /// Run the estimator without MCAP logging.
    #[arg(long)]
    no_log: bool,

    /// Estimator configuration (TOML, as for `shoal estimator --config`); the bench sets
    /// the fleet, instance and log directory. Default: the built-in defaults.
    #[arg(long)]
    config: Option<PathBuf>,
}

const FLEET: &str = "bench";
const WARMUP_S: f64 = 3.0;
/// Length of the realistic phase's latency windows (`latency_windows` in bench.json).
const LATENCY_WINDOW_S: f64 = 5.0;

fn spawn_load(
    endpoint: &str,
    vehicles: usize,
    duration_s: f64,
    saturate: bool,
) -> Result<std::process::Child> {
    bench_load::spawn(&LoadArgs {
        connect: endpoint.to_owned(),
        vehicles,
        duration: duration_s,
        saturate,
        fleet: FLEET.to_owned(),
        churn_per_s: 0.0,
        malformed_every: 0,
    })
}

pub(crate) fn session_config(listen: &str) -> Result<zenoh::Config> {
    let settings = ZenohSettings {
        listen: vec![listen.to_owned()],
        multicast_scouting: false,
        ..ZenohSettings::default()
    };
    Ok(settings.zenoh_config()?)
}

pub(crate) fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

pub fn run(args: &BenchArgs) -> Result<()> {
    if args.vehicles == 0
        || args.duration.is_nan()
        || args.duration <= 0.0
        || args.saturation_duration.is_nan()
        || args.saturation_duration <= 0.0
    {
        bail!("--vehicles, --duration and --saturation-duration must be positive");
    }
    crate::outputs::check_file(&args.out, "--out")?;
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(run_async(args))
}

/// The estimator configuration of `--config`, or the built-in defaults.
pub(crate) fn base_config(path: Option<&std::path::Path>) -> Result<ServiceConfig> {
    Ok(match path {
        Some(path) => ServiceConfig::load(path)?,
        None => ServiceConfig::default(),
    })
}

fn service_config(args: &BenchArgs, phase: &str) -> Result<ServiceConfig> {
    let base = base_config(args.config.as_deref())?;
    let mut config = ServiceConfig {
        fleet: FLEET.into(),
        instance: "bench".into(),
        ..base
    };
    config.log.enabled &= !args.no_log;
    config.log.dir = args.log_dir.join(phase);
    Ok(config)
}

/// One saturation run, as the generator reports it, plus the subscriber's steady rate.
struct SaturationRun {
    published: u64,
    seconds: f64,
    /// Messages per second received from [`WARMUP_S`] after the generator's first message
    /// to its last: the sustained rate, without a fresh estimator's first vehicle arrivals
    /// in it. `None` when the generator published for less than the warm-up plus 1 s.
    steady_msgs_per_s: Option<f64>,
}

/// Waits for a saturating generator, sampling `received` every 100 ms.
async fn saturation_run(
    load: std::process::Child,
    received: impl Fn() -> u64,
) -> Result<SaturationRun> {
    let mut finished = tokio::task::spawn_blocking(move || bench_load::finish(load));
    let mut series = vec![(wall_clock_ns(), received())];
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let report = loop {
        tokio::select! {
            report = &mut finished => break report??,
            _ = tick.tick() => series.push((wall_clock_ns(), received())),
        }
    };
    series.push((wall_clock_ns(), received()));
    let from_ns = report.publish_start_ns + (WARMUP_S * 1e9) as u64;
    let to_ns = report.publish_end_ns;
    let steady_msgs_per_s = (to_ns > from_ns + 1_000_000_000).then(|| {
        (count_at(&series, to_ns) - count_at(&series, from_ns)) / ((to_ns - from_ns) as f64 * 1e-9)
    });
    Ok(SaturationRun {
        published: report.published,
        seconds: report.publish_seconds,
        steady_msgs_per_s,
    })
}

/// The count at `t_ns`, interpolated linearly in a series of (time, count) samples in
/// time order (clamped to its ends).
fn count_at(series: &[(u64, u64)], t_ns: u64) -> f64 {
    let i = series.partition_point(|&(t, _)| t <= t_ns);
    match (i.checked_sub(1).map(|j| series[j]), series.get(i)) {
        (Some((t0, c0)), Some(&(t1, c1))) => {
            c0 as f64 + (c1 as f64 - c0 as f64) * (t_ns - t0) as f64 / (t1 - t0) as f64
        }
        (Some((_, c)), None) | (None, Some(&(_, c))) => c as f64,
        (None, None) => 0.0,
    }
}

pub(crate) async fn wait_received(service: &EstimatorService, published: u64) -> u64 {
    // Drained when nothing is queued and the count stops moving.
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut last = u64::MAX;
    loop {
        let s = service.stats();
        if (s.received >= published && s.queue_depth == 0) || Instant::now() > deadline {
            return s.received;
        }
        if s.received == last && s.queue_depth == 0 {
            tokio::time::sleep(Duration::from_millis(500)).await;
            if service.stats().received == last {
                return last;
            }
        }
        last = s.received;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// One latency window of a run (`bench.json`, `soak.json`).
#[derive(Debug, Clone, Serialize)]
pub(crate) struct LatencyWindow {
    /// Seconds from the start of the measured phase to the window's end.
    pub(crate) end_s: f64,
    /// Estimates in the window.
    pub(crate) samples: u64,
    pub(crate) p50_ms: f64,
    pub(crate) p99_ms: f64,
}

impl LatencyWindow {
    pub(crate) fn of(end_s: f64, h: &LatencyHistogram) -> Self {
        Self {
            end_s,
            samples: h.count(),
            p50_ms: h.quantile_ms(0.5),
            p99_ms: h.quantile_ms(0.99),
        }
    }
}

/// What `shoal bench` writes to `bench.json` (docs/performance.md lists the fields).
#[derive(Debug, Serialize)]
struct BenchResult {
    vehicles: usize,
    mcap_logging: bool,
    innovations_logged: bool,
    realistic_seconds: f64,
    ingest_msgs_per_s: f64,
    published: u64,
    received: u64,
    lost: u64,
    rejected: u64,
    dropped_overflow: u64,
    dropped_late: u64,
    estimates: u64,
    logged: u64,
    latency_p50_ms: f64,
    latency_p99_ms: f64,
    latency_samples: u64,
    latency_windows: Vec<LatencyWindow>,
    cpu_percent: f64,
    /// Thread name to CPU microseconds per received message.
    cpu_us_per_msg_by_thread: std::collections::BTreeMap<String, f64>,
    rss_mib: f64,
    rss_peak_mib: f64,
    saturation_seconds: f64,
    saturation_published: u64,
    saturation_received: u64,
    saturation_lost: u64,
    saturation_ingest_msgs_per_s: f64,
    saturation_bare_published: u64,
    saturation_bare_received: u64,
    saturation_bare_msgs_per_s: f64,
    saturation_ratio: f64,
    saturation_steady_ingest_msgs_per_s: Option<f64>,
    saturation_steady_bare_msgs_per_s: Option<f64>,
    saturation_steady_ratio: Option<f64>,
    cores: usize,
    steal_percent: f64,
    saturation_steal_percent: f64,
}

async fn run_async(args: &BenchArgs) -> Result<()> {
    let realistic_config = service_config(args, "realistic")?;
    // ---- phase 1: realistic ----
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = zenoh::open(session_config(&endpoint)?)
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    let service =
        EstimatorService::start(session.clone(), realistic_config.clone(), Arc::new(OwnAll))
            .await?;
    info!(
        vehicles = args.vehicles,
        seconds = args.duration,
        "realistic phase"
    );
    let load = spawn_load(&endpoint, args.vehicles, WARMUP_S + args.duration, false)?;
    tokio::time::sleep(Duration::from_secs_f64(WARMUP_S + 1.0)).await;
    service.reset_latency();
    let (cpu0, wall0, recv0) = (cpu_seconds(), Instant::now(), service.stats().received);
    let threads0 = thread_cpu_seconds();
    let jiffies0 = machine_jiffies();
    // Latency per window as well as over the phase: whether the p99 is a transient (the
    // backlog of a thousand vehicles arriving at once) or sustained.
    let mut latency = LatencyHistogram::default();
    let mut windows = Vec::new();
    let mut add_window = |latency: &mut LatencyHistogram, w: LatencyHistogram| {
        windows.push(LatencyWindow::of(wall0.elapsed().as_secs_f64(), &w));
        latency.merge(&w);
    };
    let mut finished = tokio::task::spawn_blocking(move || bench_load::finish(load));
    let window = Duration::from_secs_f64(LATENCY_WINDOW_S);
    let mut tick = tokio::time::interval_at((wall0 + window).into(), window);
    let published = loop {
        tokio::select! {
            report = &mut finished => break report??.published,
            _ = tick.tick() => add_window(&mut latency, service.take_latency()),
        }
    };
    let (cpu1, wall1) = (cpu_seconds(), Instant::now());
    let threads1 = thread_cpu_seconds();
    let steal = steal_percent(jiffies0, machine_jiffies());
    let received = wait_received(&service, published).await;
    let recv1 = service.stats().received;
    add_window(&mut latency, service.take_latency());
    let (rss, rss_peak) = rss_mib();
    let measured_s = (wall1 - wall0).as_secs_f64();
    let ingest = (recv1.min(received) - recv0) as f64 / measured_s;
    let cpu_percent = 100.0 * (cpu1 - cpu0) / measured_s;
    let by_thread = cpu_us_per_message(&threads0, &threads1, recv1.min(received) - recv0);
    let report = service.shutdown().await?;
    let lost = published.saturating_sub(report.stats.received);
    session
        .close()
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;

    // ---- phase 2a: saturation against a bare subscriber ----
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = zenoh::open(session_config(&endpoint)?)
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    let count = Arc::new(AtomicU64::new(0));
    let c = count.clone();
    let sub = session
        .declare_subscriber(keys::select::fleet_telemetry(
            &Id::new(FLEET).expect("valid"),
        ))
        .callback(move |_| {
            c.fetch_add(1, Ordering::Relaxed);
        })
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    info!("saturation phase: bare subscriber");
    let load = spawn_load(&endpoint, args.vehicles, args.saturation_duration, true)?;
    let c = count.clone();
    let bare = saturation_run(load, move || c.load(Ordering::Relaxed)).await?;
    let (bare_published, bare_s) = (bare.published, bare.seconds);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let bare_received = count.load(Ordering::Relaxed);
    sub.undeclare()
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    session
        .close()
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    let bare_rate = bare_received as f64 / bare_s;

    // ---- phase 2b: saturation against the estimator ----
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = zenoh::open(session_config(&endpoint)?)
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    let service = EstimatorService::start(
        session.clone(),
        service_config(args, "saturation")?,
        Arc::new(OwnAll),
    )
    .await?;
    info!("saturation phase: estimator");
    let load = spawn_load(&endpoint, args.vehicles, args.saturation_duration, true)?;
    let sat_jiffies0 = machine_jiffies();
    let sat = saturation_run(load, || service.stats().received).await?;
    let (sat_published, sat_s) = (sat.published, sat.seconds);
    let sat_steal = steal_percent(sat_jiffies0, machine_jiffies());
    let sat_received = wait_received(&service, sat_published).await;
    let sat_report = service.shutdown().await?;
    session
        .close()
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    let sat_rate = sat_received as f64 / sat_s;

    let steady_ratio = sat
        .steady_msgs_per_s
        .zip(bare.steady_msgs_per_s)
        .map(|(estimator, bare)| estimator / bare);
    let results = BenchResult {
        vehicles: args.vehicles,
        mcap_logging: realistic_config.log.enabled,
        innovations_logged: realistic_config.log.enabled && realistic_config.log.innovations,
        realistic_seconds: measured_s,
        ingest_msgs_per_s: ingest,
        published,
        received: report.stats.received,
        lost,
        rejected: report.stats.rejected(),
        dropped_overflow: report.stats.dropped_overflow,
        dropped_late: report.stats.dropped_late,
        estimates: report.stats.estimates,
        logged: report.stats.logged,
        latency_p50_ms: latency.quantile_ms(0.5),
        latency_p99_ms: latency.quantile_ms(0.99),
        latency_samples: latency.count(),
        latency_windows: windows,
        cpu_percent,
        cpu_us_per_msg_by_thread: by_thread,
        rss_mib: rss,
        rss_peak_mib: rss_peak,
        saturation_seconds: sat_s,
        saturation_published: sat_published,
        saturation_received: sat_received,
        saturation_lost: sat_published.saturating_sub(sat_report.stats.received),
        saturation_ingest_msgs_per_s: sat_rate,
        saturation_bare_published: bare_published,
        saturation_bare_received: bare_received,
        saturation_bare_msgs_per_s: bare_rate,
        saturation_ratio: sat_rate / bare_rate,
        saturation_steady_ingest_msgs_per_s: sat.steady_msgs_per_s,
        saturation_steady_bare_msgs_per_s: bare.steady_msgs_per_s,
        saturation_steady_ratio: steady_ratio,
        cores: std::thread::available_parallelism().map_or(0, |n| n.get()),
        steal_percent: steal,
        saturation_steal_percent: sat_steal,
    };
    std::fs::write(&args.out, serde_json::to_string_pretty(&results)? + "\n")
        .with_context(|| format!("writing {}", args.out.display()))?;
    if !args.keep_logs {
        let _ = std::fs::remove_dir_all(&args.log_dir);
    }
    println!("{:<34} {:>14}", "metric", "value");
    let table = serde_json::to_value(&results)?;
    for (k, v) in table.as_object().expect("a struct serialises to an object") {
        if let Some(windows) = v.as_array() {
            let p99: Vec<String> = windows
                .iter()
                .map(|w| format!("{:.1}", w["p99_ms"].as_f64().unwrap_or(f64::NAN)))
                .collect();
            println!("{:<34} {:>14}", "latency_p99_ms per window", p99.join(" "));
            continue;
        }
        let v = v
            .as_f64()
            .filter(|_| !v.is_u64())
            .map_or_else(|| v.to_string(), |x| format!("{x:.3}"));
        println!("{k:<34} {v:>14}");
    }
    println!("written: {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_are_interpolated_between_samples_and_clamped_outside() {
        let series = [(1_000, 10), (2_000, 30), (4_000, 30)];
        assert_eq!(count_at(&series, 1_500), 20.0);
        assert_eq!(count_at(&series, 2_000), 30.0);
        assert_eq!(count_at(&series, 3_000), 30.0);
        assert_eq!(count_at(&series, 500), 10.0);
        assert_eq!(count_at(&series, 9_000), 30.0);
        assert_eq!(count_at(&[], 9_000), 0.0);
    }

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        bench: BenchArgs,
    }

    #[test]
    fn config_file_settings_are_kept_and_bad_keys_named() {
        use clap::Parser;
        let dir = std::env::temp_dir().join(format!("shoal-bench-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.toml");
        std::fs::write(&good, "fleet = \"other\"\n[log]\ninnovations = false\n").unwrap();
        let cli = Cli::parse_from(["bench", "--config", good.to_str().unwrap()]);
        let c = service_config(&cli.bench, "realistic").unwrap();
        assert!(!c.log.innovations);
        assert!(c.log.enabled);
        // The bench's own fleet and directories win over the file's.
        assert_eq!(c.fleet.as_str(), FLEET);
        assert_eq!(c.log.dir, PathBuf::from("runs/bench/realistic"));
        let cli = Cli::parse_from(["bench", "--config", good.to_str().unwrap(), "--no-log"]);
        assert!(!service_config(&cli.bench, "x").unwrap().log.enabled);

        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[log]\ninnovation = false\n").unwrap();
        let cli = Cli::parse_from(["bench", "--config", bad.to_str().unwrap()]);
        let err = format!("{:#}", service_config(&cli.bench, "x").unwrap_err());
        assert!(err.contains("innovation"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
