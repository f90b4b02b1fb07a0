//! The load generator of `shoal bench` and `shoal soak` (the hidden `shoal bench-load`,
//! a child process): synthetic vehicles publishing telemetry over Zenoh at realistic rates
//! or as fast as they can, optionally with vehicles leaving and joining (churn) and a share
//! of malformed messages. It reports what it sent as one JSON line on stdout at exit.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use serde_json::json;
use shoal_protocol::{
    Depth, Dvl, FixSource, Heading, Id, Imu, MsgHeader, Point, PositionFix, Telemetry,
    TelemetryKind, ThrusterState, Vector3, keys,
};
use shoal_service::{ZenohSettings, wall_clock_ns};
use zenoh::key_expr::KeyExpr;
use zenoh::qos::CongestionControl;

/// Arguments of the hidden `shoal bench-load` load generator.
#[derive(clap::Args, Debug, Clone)]
pub struct LoadArgs {
    /// Endpoint of the receiving side.
    #[arg(long)]
    pub connect: String,
    /// Synthetic vehicles publishing at any time.
    #[arg(long)]
    pub vehicles: usize,
    /// Seconds to publish.
    #[arg(long)]
    pub duration: f64,
    /// Publish as fast as possible instead of at the realistic rates.
    #[arg(long)]
    pub saturate: bool,
    /// Fleet id.
    #[arg(long, default_value = "bench")]
    pub fleet: String,
    /// Vehicles replaced per second: the longest-running one stops publishing (it leaves)
    /// and a vehicle with a new id takes its place (it joins).
    #[arg(long, default_value_t = 0.0)]
    pub churn_per_s: f64,
    /// Every Nth message is malformed (0: none): alternately cut to half its length and
    /// given an unknown encapsulation, on its own key.
    #[arg(long, default_value_t = 0)]
    pub malformed_every: u64,
}

/// Starts the generator.
pub fn spawn(args: &LoadArgs) -> Result<std::process::Child> {
    let exe = std::env::current_exe().context("locating the shoal executable")?;
    let mut cmd = Command::new(exe);
    cmd.args(["bench-load", "--connect", &args.connect])
        .args(["--vehicles", &args.vehicles.to_string()])
        .args(["--duration", &args.duration.to_string()])
        .args(["--fleet", &args.fleet])
        .args(["--churn-per-s", &args.churn_per_s.to_string()])
        .args(["--malformed-every", &args.malformed_every.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    if args.saturate {
        cmd.arg("--saturate");
    }
    cmd.spawn().context("starting the load generator")
}

/// What the generator reports when it exits.
pub struct LoadReport {
    /// Messages sent, malformed ones included.
    pub published: u64,
    pub malformed: u64,
    /// Distinct vehicle ids that published.
    pub joined: u64,
    pub publish_seconds: f64,
    /// Wall-clock bounds of its publishing (the first and after the last message).
    pub publish_start_ns: u64,
    pub publish_end_ns: u64,
}

/// Waits for the generator and parses its report.
pub fn finish(child: std::process::Child) -> Result<LoadReport> {
    let out = child.wait_with_output()?;
    if !out.status.success() {
        bail!("load generator failed: {}", out.status);
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("load report {:?}", String::from_utf8_lossy(&out.stdout)))?;
    Ok(LoadReport {
        published: v["published"].as_u64().unwrap_or(0),
        malformed: v["malformed"].as_u64().unwrap_or(0),
        joined: v["joined"].as_u64().unwrap_or(0),
        publish_seconds: v["publish_seconds"].as_f64().unwrap_or(f64::NAN),
        publish_start_ns: v["publish_start_ns"].as_u64().unwrap_or(0),
        publish_end_ns: v["publish_end_ns"].as_u64().unwrap_or(0),
    })
}

/// One synthetic vehicle: a straight line at 1 m/s, 10 m deep, heading by index.
struct Synthetic {
    id: Id,
    /// Declared key expressions, kept to be undeclared when the vehicle leaves.
    keys: Vec<KeyExpr<'static>>,
    publishers: Vec<zenoh::pubsub::Publisher<'static>>,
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

/// A malformed version of `valid` (the `n`th malformed message): cut to half its length,
/// or its encapsulation header replaced by one no CDR decoder knows.
fn malformed(valid: &[u8], n: u64) -> Vec<u8> {
    if n.is_multiple_of(2) {
        valid[..valid.len() / 2].to_vec()
    } else {
        let mut bytes = valid.to_vec();
        bytes[..2].copy_from_slice(&[0xFF, 0xFF]);
        bytes
    }
}

pub fn run_load(args: &LoadArgs) -> Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?
        .block_on(load_async(args))
}

/// Declares vehicle `n`'s publishers (as `shoal agents` does: receivers then route by
/// cached id).
async fn join(session: &zenoh::Session, fleet: &Id, n: u64) -> Result<Synthetic> {
    let id = Id::new(format!("v{n}"))?;
    let mut keys = Vec::new();
    let mut publishers = Vec::new();
    for kind in TelemetryKind::ALL {
        let key = session
            .declare_keyexpr(keys::telemetry(fleet, &id, kind))
            .await
            .map_err(crate::zenoh_args::zenoh_error)?;
        publishers.push(
            session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(crate::zenoh_args::zenoh_error)?,
        );
        keys.push(key);
    }
    let x = n as f64;
    Ok(Synthetic {
        id,
        keys,
        publishers,
        yaw_rad: (x * 0.618_034).rem_euclid(1.0) * std::f64::consts::TAU - std::f64::consts::PI,
        start: ((n / 32) as f64 * 100.0, (n % 32) as f64 * 100.0),
        seq: [0; 6],
    })
}

/// Undeclares a vehicle that leaves (its ids would otherwise stay taken in the session).
async fn leave(session: &zenoh::Session, v: Synthetic) -> Result<()> {
    for publisher in v.publishers {
        publisher
            .undeclare()
            .await
            .map_err(crate::zenoh_args::zenoh_error)?;
    }
    for key in v.keys {
        session
            .undeclare(key)
            .await
            .map_err(crate::zenoh_args::zenoh_error)?;
    }
    Ok(())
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
    for n in 0..args.vehicles as u64 {
        vehicles.push(join(&session, &fleet, n).await?);
    }
    let mut joined = args.vehicles as u64;
    // Let the subscriber's interest reach us before the first message.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let start = Instant::now();
    let t0_ns = wall_clock_ns();
    let (mut published, mut malformed_sent) = (0u64, 0u64);
    let mut buf = Vec::with_capacity(256);
    let end = Duration::from_secs_f64(args.duration);
    let n = vehicles.len();
    let mut tick = 0u64;
    // Slot of the next vehicle to leave: the one that joined longest ago.
    let mut next_leaving = 0usize;
    while start.elapsed() < end {
        let due_joins = (start.elapsed().as_secs_f64() * args.churn_per_s) as u64;
        while joined - (args.vehicles as u64) < due_joins && n > 0 {
            let newcomer = join(&session, &fleet, joined).await?;
            let left = std::mem::replace(&mut vehicles[next_leaving], newcomer);
            leave(&session, left).await?;
            joined += 1;
            next_leaving = (next_leaving + 1) % n;
        }
        for (i, v) in vehicles.iter_mut().enumerate() {
            for kind in tick_kinds(tick + phase(i)) {
                // Stamped when sent, like a sensor driver that publishes each sample as
                // it is taken: the latency then counts transport, queueing and filtering,
                // not how late this (paced, shared-core) generator got to its schedule.
                let stamp_ns = wall_clock_ns();
                let t_s = (stamp_ns - t0_ns) as f64 * 1e-9;
                let msg = v.message(kind, stamp_ns, t_s);
                msg.encode_into(&mut buf)?;
                published += 1;
                let payload = if args.malformed_every > 0 && published % args.malformed_every == 0 {
                    malformed_sent += 1;
                    malformed(&buf, malformed_sent)
                } else {
                    buf.clone()
                };
                v.publishers[kind.index()]
                    .put(payload)
                    .await
                    .map_err(|e| anyhow!("{}: {e}", v.id))?;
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
            "malformed": malformed_sent,
            "joined": joined,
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
    fn malformed_messages_never_decode() {
        let imu = Telemetry::Imu(Imu {
            header: MsgHeader::new(5, 1),
            ..Default::default()
        });
        let mut valid = Vec::new();
        imu.encode_into(&mut valid).unwrap();
        for n in 1..=4 {
            let bad = malformed(&valid, n);
            assert!(Telemetry::decode(TelemetryKind::Imu, &bad).is_err(), "{n}");
        }
        assert!(Telemetry::decode(TelemetryKind::Imu, &valid).is_ok());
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
}
