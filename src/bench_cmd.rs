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

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use serde_json::json;
use shoal_protocol::{
    Depth, Dvl, FixSource, Heading, Id, Imu, MsgHeader, Point, PositionFix, Telemetry,
    TelemetryKind, ThrusterState, Vector3, keys,
};
use shoal_service::{
    EstimatorService, LatencyHistogram, OwnAll, ServiceConfig, ZenohSettings, wall_clock_ns,
};
use tracing::info;
use zenoh::qos::CongestionControl;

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

/// Arguments of the hidden `shoal bench-load` load generator.
#[derive(clap::Args, Debug)]
pub struct LoadArgs {
    /// Endpoint of the receiving side.
    #[arg(long)]
    connect: String,
    /// Synthetic vehicles.
    #[arg(long)]
    vehicles: usize,
    /// Seconds to publish.
    #[arg(long)]
    duration: f64,
    /// Publish as fast as possible instead of at the realistic rates.
    #[arg(long)]
    saturate: bool,
    /// Fleet id.
    #[arg(long, default_value = "bench")]
    fleet: String,
}

const FLEET: &str = "bench";
const WARMUP_S: f64 = 3.0;
/// Length of the realistic phase's latency windows (`latency_windows` in bench.json).
const LATENCY_WINDOW_S: f64 = 5.0;

/// utime + stime in seconds from a `/proc/.../stat` line (fields 14 and 15, counted after
/// the parenthesised command name, which may contain spaces).
fn stat_cpu_seconds(stat: &str) -> f64 {
    let after = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    // After ')' the state is field 3, so utime (14) is index 11 and stime (15) index 12.
    (ticks(11) + ticks(12)) / 100.0
}

/// CPU seconds (user + system) of this process, from /proc.
fn cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/self/stat").map_or(f64::NAN, |s| stat_cpu_seconds(&s))
}

/// CPU seconds per thread group of this process, from /proc/self/task: thread names with
/// their index removed (`shoal-worker-0` and `shoal-worker-1` are `shoal-worker`, Zenoh's
/// `rx-0` and `rx-1` are `rx`). On-CPU time does not count the time a thread waited for a
/// core, so the split says where the work goes even on a machine whose neighbours steal it.
fn thread_cpu_seconds() -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return out;
    };
    for task in tasks.flatten() {
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else {
            continue; // the thread ended
        };
        let name = stat
            .split_once('(')
            .and_then(|(_, rest)| rest.rsplit_once(')'))
            .map_or("", |(name, _)| name);
        let group = name
            .trim_end_matches(|c: char| c.is_ascii_digit())
            .trim_end_matches('-');
        let cpu = stat_cpu_seconds(&stat);
        if cpu.is_finite() {
            *out.entry(group.to_owned()).or_insert(0.0) += cpu;
        }
    }
    out
}

/// Microseconds of CPU per message for each thread group between two readings, for the
/// groups that used at least 1 % of the total.
fn cpu_us_per_message(
    a: &BTreeMap<String, f64>,
    b: &BTreeMap<String, f64>,
    messages: u64,
) -> BTreeMap<String, f64> {
    let used: BTreeMap<&String, f64> = b
        .iter()
        .map(|(k, v)| (k, v - a.get(k).copied().unwrap_or(0.0)))
        .collect();
    let total: f64 = used.values().sum();
    used.into_iter()
        .filter(|(_, v)| *v >= 0.01 * total && messages > 0)
        .map(|(k, v)| (k.clone(), 1e6 * v / messages as f64))
        .collect()
}

/// Machine-wide CPU time as (steal, total) jiffies from /proc/stat: on a shared VM the
/// hypervisor can take a large share of the cores ("steal"), which every figure of a run
/// then pays for, so the bench reports it.
fn machine_jiffies() -> (u64, u64) {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let fields: Vec<u64> = stat
        .lines()
        .next()
        .filter(|l| l.starts_with("cpu "))
        .map(|l| {
            l.split_whitespace()
                .skip(1)
                .filter_map(|v| v.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    // user nice system idle iowait irq softirq steal (guest time is inside user).
    let total = fields.iter().take(8).sum();
    (fields.get(7).copied().unwrap_or(0), total)
}

/// Percentage of the machine's CPU time stolen by the hypervisor between two readings.
fn steal_percent(a: (u64, u64), b: (u64, u64)) -> f64 {
    let total = b.1.saturating_sub(a.1);
    if total == 0 {
        return f64::NAN;
    }
    100.0 * b.0.saturating_sub(a.0) as f64 / total as f64
}

/// Resident set size and its peak, MiB, from /proc.
fn rss_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(f64::NAN, |kib| kib / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

fn spawn_load(
    endpoint: &str,
    vehicles: usize,
    duration_s: f64,
    saturate: bool,
) -> Result<std::process::Child> {
    let exe = std::env::current_exe().context("locating the shoal executable")?;
    let mut cmd = Command::new(exe);
    cmd.args(["bench-load", "--connect", endpoint])
        .args(["--vehicles", &vehicles.to_string()])
        .args(["--duration", &duration_s.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    if saturate {
        cmd.arg("--saturate");
    }
    cmd.spawn().context("starting the load generator")
}

/// What the generator reports when it exits.
struct LoadReport {
    published: u64,
    publish_seconds: f64,
    /// Wall-clock bounds of its publishing (the first and after the last message).
    publish_start_ns: u64,
    publish_end_ns: u64,
}

/// Waits for the generator and parses its report (`{"published": n, "publish_seconds": s,
/// "publish_start_ns": t0, "publish_end_ns": t1}`).
fn finish_load(child: std::process::Child) -> Result<LoadReport> {
    let out = child.wait_with_output()?;
    if !out.status.success() {
        bail!("load generator failed: {}", out.status);
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("load report {:?}", String::from_utf8_lossy(&out.stdout)))?;
    Ok(LoadReport {
        published: v["published"].as_u64().unwrap_or(0),
        publish_seconds: v["publish_seconds"].as_f64().unwrap_or(f64::NAN),
        publish_start_ns: v["publish_start_ns"].as_u64().unwrap_or(0),
        publish_end_ns: v["publish_end_ns"].as_u64().unwrap_or(0),
    })
}

fn session_config(listen: &str) -> Result<zenoh::Config> {
    let settings = ZenohSettings {
        listen: vec![listen.to_owned()],
        multicast_scouting: false,
        ..ZenohSettings::default()
    };
    Ok(settings.zenoh_config()?)
}

fn free_port() -> Result<u16> {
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

fn service_config(args: &BenchArgs, phase: &str) -> Result<ServiceConfig> {
    let base = match &args.config {
        Some(path) => ServiceConfig::load(path)?,
        None => ServiceConfig::default(),
    };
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
    let mut finished = tokio::task::spawn_blocking(move || finish_load(load));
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

async fn wait_received(service: &EstimatorService, published: u64) -> u64 {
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
        windows.push(json!({
            "end_s": wall0.elapsed().as_secs_f64(),
            "samples": w.count(),
            "p50_ms": w.quantile_ms(0.5),
            "p99_ms": w.quantile_ms(0.99),
        }));
        latency.merge(&w);
    };
    let mut finished = tokio::task::spawn_blocking(move || finish_load(load));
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
    let results = json!({
        "vehicles": args.vehicles,
        "mcap_logging": realistic_config.log.enabled,
        "innovations_logged": realistic_config.log.enabled && realistic_config.log.innovations,
        "realistic_seconds": measured_s,
        "ingest_msgs_per_s": ingest,
        "published": published,
        "received": report.stats.received,
        "lost": lost,
        "rejected": report.stats.rejected(),
        "dropped_overflow": report.stats.dropped_overflow,
        "dropped_late": report.stats.dropped_late,
        "estimates": report.stats.estimates,
        "logged": report.stats.logged,
        "latency_p50_ms": latency.quantile_ms(0.5),
        "latency_p99_ms": latency.quantile_ms(0.99),
        "latency_samples": latency.count(),
        "latency_windows": windows,
        "cpu_percent": cpu_percent,
        "cpu_us_per_msg_by_thread": by_thread,
        "rss_mib": rss,
        "rss_peak_mib": rss_peak,
        "saturation_seconds": sat_s,
        "saturation_published": sat_published,
        "saturation_received": sat_received,
        "saturation_lost": sat_published.saturating_sub(sat_report.stats.received),
        "saturation_ingest_msgs_per_s": sat_rate,
        "saturation_bare_published": bare_published,
        "saturation_bare_received": bare_received,
        "saturation_bare_msgs_per_s": bare_rate,
        "saturation_ratio": sat_rate / bare_rate,
        "saturation_steady_ingest_msgs_per_s": sat.steady_msgs_per_s,
        "saturation_steady_bare_msgs_per_s": bare.steady_msgs_per_s,
        "saturation_steady_ratio": steady_ratio,
        "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "steal_percent": steal,
        "saturation_steal_percent": sat_steal,
    });
    std::fs::write(&args.out, serde_json::to_string_pretty(&results)? + "\n")
        .with_context(|| format!("writing {}", args.out.display()))?;
    if !args.keep_logs {
        let _ = std::fs::remove_dir_all(&args.log_dir);
    }
    println!("{:<34} {:>14}", "metric", "value");
    for (k, v) in results.as_object().expect("object") {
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

/// One synthetic vehicle: a straight line at 1 m/s, 10 m deep, heading by index.
struct Synthetic {
    id: Id,
    keys: Vec<zenoh::pubsub::Publisher<'static>>,
    yaw_rad: f64,
    start: (f64, f64),
    seq: [u32; 6],
}

impl Synthetic {
    fn message(&mut self, kind: TelemetryKind, stamp_ns: u64, t_s: f64) -> Telemetry {
        let k = kind.index();
        let header = MsgHeader::new(stamp_ns, self.seq[k]);
        self.seq[k] = self.seq[k].wrapping_add(1);
        let (s, c) = self.yaw_rad.sin_cos();
        match kind {
            TelemetryKind::Imu => Telemetry::Imu(Imu {
                header,
                specific_force_body_mps2: Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: -9.81,
                },
                ..Default::default()
            }),
            TelemetryKind::Dvl => Telemetry::Dvl(Dvl {
                header,
                velocity_body_mps: Vector3 {
                    x: 1.0,
                    y: 0.0,
                    z: 0.0,
                },
                bottom_lock: true,
                velocity_sigma_mps: 0.015,
            }),
            TelemetryKind::Depth => Telemetry::Depth(Depth {
                header,
                pressure_pa: 101_325.0 + 1025.0 * 9.80665 * 10.0,
                depth_m: 10.0,
                depth_sigma_m: 0.05,
            }),
            TelemetryKind::Heading => Telemetry::Heading(Heading {
                header,
                yaw_rad: self.yaw_rad,
                yaw_sigma_rad: 0.01,
            }),
            TelemetryKind::Thrusters => Telemetry::Thrusters(ThrusterState {
                header,
                rotor_command: vec![0.0; 8],
                thrust_n: Vec::new(),
            }),
            TelemetryKind::Fix => Telemetry::Fix(PositionFix {
                header,
                source: FixSource::Acoustic.to_wire(),
                position_ned_m: Point {
                    x: self.start.0 + c * t_s,
                    y: self.start.1 + s * t_s,
                    z: 10.0,
                },
                covariance_ned_m2: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            }),
        }
    }
}

/// The schedule's tick: every rate is a whole number of ticks (IMU every 2, depth,
/// heading and thrusters every 10 at different phases, the fix every 1000) or, for the
/// 7 Hz DVL, an exact Bresenham spread.
const TICK_NS: u64 = 10_000_000;

/// What a vehicle publishes at `tick` of its own schedule. Vehicles run the schedule at
/// different phases (see `phase`), so the fleet's traffic is spread over every tick
/// instead of arriving as one burst per sensor period.
fn tick_kinds(tick: u64) -> impl Iterator<Item = TelemetryKind> {
    let due = |period: u64, phase: u64| tick % period == phase;
    let dvl = (tick * 7 / 100) != ((tick + 1) * 7 / 100);
    [
        (due(2, 0), TelemetryKind::Imu),
        (due(10, 1), TelemetryKind::Depth),
        (due(10, 4), TelemetryKind::Heading),
        (due(10, 7), TelemetryKind::Thrusters),
        (dvl, TelemetryKind::Dvl),
        (due(1000, 500), TelemetryKind::Fix),
    ]
    .into_iter()
    .filter_map(|(on, kind)| on.then_some(kind))
}

/// Vehicle `i`'s schedule phase, in ticks (spread over the fix period).
fn phase(i: usize) -> u64 {
    (i as u64).wrapping_mul(7919) % 1000
}

pub fn run_load(args: &LoadArgs) -> Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(load_async(args))
}

async fn load_async(args: &LoadArgs) -> Result<()> {
    let settings = ZenohSettings {
        connect: vec![args.connect.clone()],
        multicast_scouting: false,
        ..ZenohSettings::default()
    };
    let mut config = settings.zenoh_config()?;
    config
        .insert_json5("listen/endpoints", "[]")
        .map_err(crate::zenoh_args::zenoh_error)?;
    let session = zenoh::open(config)
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    let fleet = Id::new(args.fleet.as_str())?;
    let mut vehicles = Vec::with_capacity(args.vehicles);
    for i in 0..args.vehicles {
        let id = Id::new(format!("v{i}"))?;
        let mut pubs = Vec::new();
        for kind in TelemetryKind::ALL {
            // Declared, as `shoal agents` does: receivers then route by cached id.
            let key = session
                .declare_keyexpr(keys::telemetry(&fleet, &id, kind))
                .await
                .map_err(crate::zenoh_args::zenoh_error)?;
            pubs.push(
                session
                    .declare_publisher(key)
                    .congestion_control(CongestionControl::Block)
                    .await
                    .map_err(crate::zenoh_args::zenoh_error)?,
            );
        }
        vehicles.push(Synthetic {
            id,
            keys: pubs,
            yaw_rad: (i as f64 * 0.618_034).rem_euclid(1.0) * std::f64::consts::TAU
                - std::f64::consts::PI,
            start: ((i / 32) as f64 * 100.0, (i % 32) as f64 * 100.0),
            seq: [0; 6],
        });
    }
    // Let the subscriber's interest reach us before the first message.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let start = Instant::now();
    let t0_ns = wall_clock_ns();
    let mut published = 0u64;
    let mut buf = Vec::with_capacity(256);
    let end = Duration::from_secs_f64(args.duration);
    let n = vehicles.len();
    let mut tick = 0u64;
    while start.elapsed() < end {
        for (i, v) in vehicles.iter_mut().enumerate() {
            for kind in tick_kinds(tick + phase(i)) {
                // Stamped when sent, like a sensor driver that publishes each sample as
                // it is taken: the latency then counts transport, queueing and filtering,
                // not how late this (paced, shared-core) generator got to its schedule.
                let stamp_ns = wall_clock_ns();
                let t_s = (stamp_ns - t0_ns) as f64 * 1e-9;
                let msg = v.message(kind, stamp_ns, t_s);
                msg.encode_into(&mut buf)?;
                v.keys[kind.index()]
                    .put(buf.clone())
                    .await
                    .map_err(|e| anyhow!("{}: {e}", v.id))?;
                published += 1;
            }
            if !args.saturate && i % 64 == 63 {
                // Pace: this vehicle's slot in the tick.
                let due_ns = tick * TICK_NS + ((i as u64 + 1) * TICK_NS) / n as u64;
                tokio::time::sleep_until((start + Duration::from_nanos(due_ns)).into()).await;
            }
        }
        tick += 1;
        if !args.saturate {
            tokio::time::sleep_until((start + Duration::from_nanos(tick * TICK_NS)).into()).await;
        }
    }
    let publish_seconds = start.elapsed().as_secs_f64();
    let t1_ns = wall_clock_ns();
    // Give the last messages time to leave before closing the session.
    tokio::time::sleep(Duration::from_millis(500)).await;
    session
        .close()
        .await
        .map_err(crate::zenoh_args::zenoh_error)?;
    println!(
        "{}",
        json!({
            "published": published,
            "publish_seconds": publish_seconds,
            "publish_start_ns": t0_ns,
            "publish_end_ns": t1_ns,
        })
    );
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

    #[test]
    fn schedule_matches_the_realistic_rates_at_every_phase() {
        for i in [0, 1, 37, 999] {
            let mut counts = std::collections::BTreeMap::new();
            let mut imu_ticks = Vec::new();
            // 10 000 ticks = 100 s.
            for tick in 0..10_000 {
                for k in tick_kinds(tick + phase(i)) {
                    *counts.entry(k.as_str()).or_insert(0u32) += 1;
                    if k == TelemetryKind::Imu {
                        imu_ticks.push(tick);
                    }
                }
            }
            assert_eq!(counts["imu"], 5000, "vehicle {i}");
            assert_eq!(counts["dvl"], 700, "vehicle {i}");
            assert_eq!(counts["depth"], 1000, "vehicle {i}");
            assert_eq!(counts["heading"], 1000, "vehicle {i}");
            assert_eq!(counts["thrusters"], 1000, "vehicle {i}");
            assert_eq!(counts["fix"], 10, "vehicle {i}");
            // IMU every 20 ms, not in bursts.
            assert!(
                imu_ticks.windows(2).all(|w| w[1] - w[0] == 2),
                "vehicle {i}"
            );
        }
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

    #[test]
    fn proc_readings_are_numbers() {
        let (steal, total) = machine_jiffies();
        assert!(total > 0 && steal <= total);
        assert!(steal_percent((0, 100), (5, 200)) == 5.0);
        assert!(steal_percent((0, 100), (0, 100)).is_nan());
        assert!(cpu_seconds() >= 0.0);
        let line = "42 (rx-1) S 1 2 3 4 5 6 7 8 9 10 250 50 0 0";
        assert_eq!(stat_cpu_seconds(line), 3.0);
        assert_eq!(
            stat_cpu_seconds("42 (my (odd) name) S 1 2 3 4 5 6 7 8 9 10 1 2"),
            0.03
        );
        // This test's own threads are there, and the split divides the deltas.
        let threads = thread_cpu_seconds();
        assert!(!threads.is_empty() && threads.values().all(|v| *v >= 0.0));
        let a = BTreeMap::from([("rx".to_owned(), 1.0), ("idle".to_owned(), 5.0)]);
        let b = BTreeMap::from([
            ("rx".to_owned(), 3.0),
            ("idle".to_owned(), 5.0),
            ("shoal-logger".to_owned(), 1.0),
        ]);
        let split = cpu_us_per_message(&a, &b, 1_000_000);
        assert_eq!(split.len(), 2, "idle used nothing: {split:?}");
        assert_eq!((split["rx"], split["shoal-logger"]), (2.0, 1.0));
        let (rss, peak) = rss_mib();
        assert!(rss > 0.0 && peak >= rss);
    }
}
