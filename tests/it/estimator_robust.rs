//! The estimator as an operator and an attacker probe it, separate processes on loopback:
//! more vehicle ids than Zenoh has key-expression ids, vehicles beyond `max_vehicles`,
//! malformed payloads, and a vehicle whose stamps go bad, then recover.

use crate::support;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shoal_protocol::keys::{self, ParsedKey, VehicleStream};
use shoal_protocol::{
    Depth, Estimate, EstimatorStatistics, Heading, Id, Imu, Message, MsgHeader, Point, PositionFix,
    TelemetryKind, VehicleStatistics, decode, encode,
};
use support::{Proc, shoal};
use zenoh::qos::CongestionControl;

const S: u64 = 1_000_000_000;

#[derive(Default)]
struct Seen {
    /// vehicle -> estimates of the kinematic model, in arrival order.
    estimates: BTreeMap<String, Vec<Estimate>>,
    vehicle_stats: BTreeMap<String, VehicleStatistics>,
    stats: Option<EstimatorStatistics>,
}

async fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Waits until the estimator's latest statistics satisfy `done`.
async fn wait_for_stats(
    seen: &Mutex<Seen>,
    what: &str,
    timeout: Duration,
    done: impl Fn(&EstimatorStatistics) -> bool,
) {
    wait_for(what, timeout, || {
        seen.lock().unwrap().stats.as_ref().is_some_and(&done)
    })
    .await;
}

/// An estimator process (kinematic model, no log) on its own port, a session connected to
/// it that records what it publishes, and its first statistics seen.
struct Rig {
    _estimator: Proc,
    session: zenoh::Session,
    seen: Arc<Mutex<Seen>>,
    _sub: zenoh::pubsub::Subscriber<()>,
    fleet: Id,
}

async fn rig(config: &str, fleet: &str) -> Rig {
    let port = support::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let estimator = estimator(config, fleet, &endpoint, &format!("estimator-{fleet}"));
    let session = zenoh::open(support::zenoh_peer(None, Some(&endpoint)))
        .await
        .unwrap();
    let (seen, sub) = watch(&session, fleet).await;
    wait_for(
        "the estimator's statistics",
        Duration::from_secs(20),
        || seen.lock().unwrap().stats.is_some(),
    )
    .await;
    Rig {
        _estimator: estimator,
        session,
        seen,
        _sub: sub,
        fleet: Id::new(fleet).unwrap(),
    }
}

fn estimator(config: &str, fleet: &str, endpoint: &str, name: &str) -> Proc {
    let dir = support::temp_dir(name);
    let path = dir.join("estimator.toml");
    std::fs::write(&path, config).unwrap();
    shoal(&[
        "estimator",
        "--config",
        path.to_str().unwrap(),
        "--fleet",
        fleet,
        "--models",
        "kinematic",
        "--no-multicast",
        "--listen",
        endpoint,
        "--no-log",
        "--rate",
        "5",
    ])
}

async fn watch(
    session: &zenoh::Session,
    fleet: &str,
) -> (Arc<Mutex<Seen>>, zenoh::pubsub::Subscriber<()>) {
    let seen = Arc::new(Mutex::new(Seen::default()));
    let sink = seen.clone();
    let sub = session
        .declare_subscriber(format!("shoal/{fleet}/**"))
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_owned();
            let bytes = sample.payload().to_bytes();
            let mut seen = sink.lock().unwrap();
            match keys::parse(&key) {
                Ok(ParsedKey::Vehicle {
                    vehicle,
                    stream: VehicleStream::Estimate { .. },
                    ..
                }) => seen
                    .estimates
                    .entry(vehicle.to_owned())
                    .or_default()
                    .push(decode(&bytes).expect("estimates decode")),
                Ok(ParsedKey::Vehicle {
                    vehicle,
                    stream: VehicleStream::Stats,
                    ..
                }) => {
                    seen.vehicle_stats
                        .insert(vehicle.to_owned(), decode(&bytes).expect("stats decode"));
                }
                Ok(ParsedKey::Estimator { .. }) if key.ends_with("/stats") => {
                    seen.stats = Some(decode(&bytes).expect("statistics decode"));
                }
                _ => {}
            }
        })
        .await
        .unwrap();
    (seen, sub)
}

async fn put<M: Message>(
    session: &zenoh::Session,
    fleet: &Id,
    vehicle: &str,
    kind: TelemetryKind,
    msg: &M,
) {
    let key = keys::telemetry(fleet, &Id::new(vehicle).unwrap(), kind);
    session
        .put(key, encode(msg).unwrap())
        .congestion_control(CongestionControl::Block)
        .await
        .unwrap();
}

/// A short, well-formed run of one vehicle from `t0_ns`: a fix (the filter initialises on
/// it), then 2 s of IMU, heading and depth.
async fn fly(session: &zenoh::Session, fleet: &Id, vehicle: &str, t0_ns: u64, seq0: u32) {
    let fix = PositionFix {
        header: MsgHeader::new(t0_ns, seq0),
        position_ned_m: Point {
            x: 10.0,
            y: -5.0,
            z: 20.0,
        },
        covariance_ned_m2: [0.25, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.25],
        ..PositionFix::default()
    };
    put(session, fleet, vehicle, TelemetryKind::Fix, &fix).await;
    for i in 1..=100u32 {
        let t = t0_ns + u64::from(i) * 20_000_000;
        let mut imu = Imu {
            header: MsgHeader::new(t, seq0 + i),
            ..Imu::default()
        };
        imu.specific_force_body_mps2.z = -9.81;
        put(session, fleet, vehicle, TelemetryKind::Imu, &imu).await;
        if i % 5 == 0 {
            let heading = Heading {
                header: MsgHeader::new(t, seq0 + i),
                yaw_rad: 0.1,
                yaw_sigma_rad: 0.01,
            };
            put(session, fleet, vehicle, TelemetryKind::Heading, &heading).await;
            let depth = Depth {
                header: MsgHeader::new(t, seq0 + i),
                pressure_pa: 300_000.0,
                depth_m: 20.0,
                depth_sigma_m: 0.05,
            };
            put(session, fleet, vehicle, TelemetryKind::Depth, &depth).await;
        }
    }
}

/// More distinct vehicle ids than Zenoh has key-expression ids (u16, never reused): each
/// admitted vehicle once declared eight keys, each garbage id six, and past 65 535
/// declarations no message on a new key was delivered again. Now declarations stay within
/// the budget, and a new vehicle after 72 000 ids is estimated.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn seventy_thousand_vehicle_ids_never_lock_out_a_new_vehicle() {
    let Rig {
        session,
        seen,
        fleet,
        ..
    } = &rig(
        "idle_timeout_s = 1.0\nstats_period_s = 0.2\nmax_vehicles = 6000\n",
        "churn",
    )
    .await;

    // Waves of 4000 new ids, each sending one cheap message, 1 in 10 of them malformed;
    // between waves the previous wave goes idle and is evicted.
    let (waves, per_wave) = (18u32, 4000u32);
    for wave in 0..waves {
        for i in 0..per_wave {
            let vehicle = format!("v{wave}-{i}");
            let key = keys::telemetry(fleet, &Id::new(&vehicle).unwrap(), TelemetryKind::Depth);
            let payload = if i % 10 == 0 {
                vec![0xAB; 40]
            } else {
                let depth = Depth {
                    header: MsgHeader::new(S + u64::from(i), 0),
                    pressure_pa: 101_325.0,
                    depth_m: 1.0,
                    depth_sigma_m: 0.05,
                };
                encode(&depth).unwrap()
            };
            // Block, as agents publish: `put`'s default drops when the estimator's receive
            // queue is full, and a new vehicle's first message costs the estimator its key
            // declarations.
            session
                .put(key, payload)
                .congestion_control(CongestionControl::Block)
                .await
                .unwrap();
        }
        tokio::time::sleep(Duration::from_millis(1300)).await;
    }
    let sent = u64::from(waves * per_wave);
    wait_for_stats(seen, "every id received", Duration::from_secs(60), |s| {
        s.received >= sent
    })
    .await;

    // Once the churned vehicles are evicted (idle for 1 s after the estimator handled
    // them, however far behind it ran), a new vehicle is admitted and estimated.
    wait_for_stats(
        seen,
        "the churned vehicles evicted",
        Duration::from_secs(60),
        |s| s.vehicles == 0,
    )
    .await;
    fly(session, fleet, "fresh", 5 * S, 0).await;
    wait_for(
        "estimates of the new vehicle",
        Duration::from_secs(30),
        || {
            seen.lock()
                .unwrap()
                .estimates
                .get("fresh")
                .is_some_and(|e| !e.is_empty())
        },
    )
    .await;
    let stats = seen.lock().unwrap().stats.clone().unwrap();
    assert!(
        stats.rejected_truncated + stats.rejected_encapsulation >= sent / 10,
        "{stats:?}"
    );
    // Every well-formed message was handled, or refused while max_vehicles were held (the
    // callback admits a wave faster than the workers evict the last one).
    assert!(
        stats.decoded + stats.dropped_refused >= sent * 9 / 10,
        "{stats:?}"
    );
    session.close().await.unwrap();
}

/// `max_vehicles`: the vehicles beyond it are refused and counted, and admitted once
/// others leave.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vehicles_beyond_max_vehicles_are_refused_until_room_frees() {
    let Rig {
        session,
        seen,
        fleet,
        ..
    } = &rig(
        "idle_timeout_s = 1.0\nstats_period_s = 0.2\nmax_vehicles = 2\n",
        "capped",
    )
    .await;
    fly(session, fleet, "a", 5 * S, 0).await;
    fly(session, fleet, "b", 5 * S, 0).await;
    fly(session, fleet, "c", 5 * S, 0).await;
    // Which two are admitted depends on the workers' order (vehicles are sharded over
    // them); the third is refused, every message of it counted.
    wait_for("estimates of two vehicles", Duration::from_secs(20), || {
        seen.lock().unwrap().estimates.len() == 2
    })
    .await;
    wait_for_stats(seen, "the refusals counted", Duration::from_secs(10), |s| {
        s.dropped_refused >= 141
    })
    .await;
    let refused = {
        let seen = seen.lock().unwrap();
        let stats = seen.stats.as_ref().unwrap();
        // Every message of the refused one: one fix, 100 IMU, 20 heading and 20 depth.
        assert_eq!(stats.dropped_refused, 141, "{stats:?}");
        assert!(stats.vehicles <= 2, "{stats:?}");
        let refused: Vec<&str> = ["a", "b", "c"]
            .into_iter()
            .filter(|v| !seen.estimates.contains_key(*v))
            .collect();
        assert_eq!(refused.len(), 1, "{:?}", seen.estimates.keys());
        refused[0].to_owned()
    };
    // The two go idle and are evicted; the refused one is admitted now.
    wait_for_stats(seen, "the two evicted", Duration::from_secs(30), |s| {
        s.vehicles == 0
    })
    .await;
    fly(session, fleet, &refused, 10 * S, 1000).await;
    wait_for(
        "estimates of the refused vehicle",
        Duration::from_secs(20),
        || seen.lock().unwrap().estimates.contains_key(&refused),
    )
    .await;
    session.close().await.unwrap();
}

/// A vehicle whose description cannot be loaded is held (its place, counted as unusable)
/// until it goes idle, and then forgotten like any other: it once kept its slot forever.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unusable_vehicle_holds_its_place_until_idle_then_frees_it() {
    let dir = support::temp_dir("unusable-description");
    let description = dir.join("odd.toml");
    let valid = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/vehicles/rexrov.toml");
    std::fs::copy(valid, &description).unwrap();
    let config = format!(
        "idle_timeout_s = 3.0\nstats_period_s = 0.2\nmax_vehicles = 1\n[vehicles]\nby_id = {{ odd = {:?} }}\n",
        description.display().to_string()
    );
    let Rig {
        session,
        seen,
        fleet,
        ..
    } = &rig(&config, "unusable").await;
    // Valid when the estimator checked it at start, broken when the vehicle arrives.
    std::fs::write(&description, "not a description").unwrap();
    fly(session, fleet, "odd", 5 * S, 0).await;
    // Its worker takes it in well within this (the vehicles may be on different workers).
    tokio::time::sleep(Duration::from_millis(500)).await;
    fly(session, fleet, "good", 5 * S, 0).await;
    wait_for_stats(
        seen,
        "the good vehicle refused",
        Duration::from_secs(20),
        |s| s.dropped_refused >= 141,
    )
    .await;
    assert!(!seen.lock().unwrap().estimates.contains_key("good"));
    assert!(!seen.lock().unwrap().estimates.contains_key("odd"));
    // Idle for 3 s: forgotten, and its place is the good vehicle's.
    tokio::time::sleep(Duration::from_secs(4)).await;
    fly(session, fleet, "good", 10 * S, 1000).await;
    wait_for(
        "estimates of the good vehicle",
        Duration::from_secs(20),
        || seen.lock().unwrap().estimates.contains_key("good"),
    )
    .await;
    session.close().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// One fix stamped in 2038 used to move the filter's clock there (every later message then
/// "late"); duplicates were applied twice; a restarted agent's clock was never adopted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_stamps_and_duplicates_are_refused_and_a_new_clock_is_adopted() {
    let Rig {
        session,
        seen,
        fleet,
        ..
    } = &rig("stats_period_s = 0.2\n", "stamps").await;
    fly(session, fleet, "rov", 100 * S, 0).await;
    wait_for("first estimates", Duration::from_secs(20), || {
        seen.lock().unwrap().estimates.contains_key("rov")
    })
    .await;
    // A fix in 2038, a zero stamp, and a duplicate of the last IMU sample.
    let far = PositionFix {
        header: MsgHeader::new(i32::MAX as u64 * S, 500),
        covariance_ned_m2: [0.25, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 0.25],
        ..PositionFix::default()
    };
    put(session, fleet, "rov", TelemetryKind::Fix, &far).await;
    let zero = Heading {
        header: MsgHeader::new(0, 501),
        yaw_rad: 0.1,
        yaw_sigma_rad: 0.01,
    };
    put(session, fleet, "rov", TelemetryKind::Heading, &zero).await;
    let mut dup = Imu {
        header: MsgHeader::new(100 * S + 100 * 20_000_000, 100),
        ..Imu::default()
    };
    dup.specific_force_body_mps2.z = -9.81;
    put(session, fleet, "rov", TelemetryKind::Imu, &dup).await;
    // The vehicle goes on on its clock and is estimated as before.
    let before = seen.lock().unwrap().estimates["rov"].len();
    fly(session, fleet, "rov", 103 * S, 1000).await;
    wait_for(
        "estimates after the bad stamps",
        Duration::from_secs(20),
        || seen.lock().unwrap().estimates["rov"].len() >= before + 5,
    )
    .await;
    wait_for("the rejections counted", Duration::from_secs(10), || {
        seen.lock()
            .unwrap()
            .vehicle_stats
            .get("rov")
            .is_some_and(|s| s.rejected_stamp >= 2 && s.duplicates >= 1)
    })
    .await;
    // The agent restarts on a clock 50 s behind: adopted after the stated run (its 20th
    // message), and the filter initialises again at the next fix.
    let before = seen.lock().unwrap().estimates["rov"].len();
    fly(session, fleet, "rov", 55 * S, 0).await;
    fly(session, fleet, "rov", 57 * S, 200).await;
    wait_for(
        "estimates on the new clock",
        Duration::from_secs(20),
        || {
            let seen = seen.lock().unwrap();
            seen.estimates["rov"][before..]
                .iter()
                .any(|e| e.header.stamp.as_ns() < 60 * S)
        },
    )
    .await;
    // Statistics come every stats_period_s: wait for the ones after the reset.
    wait_for("the clock reset counted", Duration::from_secs(10), || {
        seen.lock().unwrap().vehicle_stats["rov"].clock_resets >= 1
    })
    .await;
    let stats = seen.lock().unwrap().vehicle_stats["rov"];
    assert_eq!(stats.clock_resets, 1, "{stats:?}");
    assert_eq!(
        stats.rejected_stamp,
        2 + 19,
        "2038, zero, then 19 of the new clock: {stats:?}"
    );
    assert_eq!(stats.duplicates, 1, "{stats:?}");
    session.close().await.unwrap();
}
