//! `shoal agents` and `shoal estimator` as separate processes on loopback: estimates arrive
//! and are accurate, state queries and the liveliness token answer, malformed payloads are
//! counted and dropped while estimates stay correct, a Python client following
//! docs/protocol.md gets estimates for a vehicle of its own, Ctrl-C finishes a log that Python
//! decodes, and `kill -9` leaves a log readable up to its last flush (with identification on,
//! whose coefficients reach a subscriber).

use crate::support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shoal_protocol::keys::{self, ParsedKey, VehicleStream};
use shoal_protocol::{
    Estimate, EstimatorStatistics, GroundTruth, Imu, LogEntry, MsgHeader, RunLog, Vector3, decode,
    encode,
};
use support::{Proc, shoal};

fn start_estimator(
    fleet: &str,
    listen: &str,
    connect: &str,
    log_dir: &Path,
    extra: &[&str],
) -> Proc {
    let mut args = vec![
        "estimator",
        "--fleet",
        fleet,
        "--no-multicast",
        "--listen",
        listen,
        "--connect",
        connect,
        "--log-dir",
        log_dir.to_str().unwrap(),
        "--rate",
        "5",
    ];
    args.extend_from_slice(extra);
    shoal(&args)
}

fn start_agents(fleet: &str, listen: &str, duration_s: &str, scenario: &str) -> Proc {
    shoal(&[
        "agents",
        "--fleet",
        fleet,
        "--vehicles",
        "2",
        "--course",
        "be1,be2",
        "--scenario",
        scenario,
        "--speed",
        "10",
        "--duration",
        duration_s,
        "--warmup",
        "3",
        "--quiet",
        "--no-multicast",
        "--listen",
        listen,
    ])
}

/// A test's own peer session, connected to the estimator and to the agents.
async fn open_client(est_ep: &str, agents_ep: &str) -> zenoh::Session {
    let mut config = support::zenoh_peer(None, None);
    config
        .insert_json5(
            "connect/endpoints",
            &format!(r#"["{est_ep}", "{agents_ep}"]"#),
        )
        .unwrap();
    zenoh::open(config).await.unwrap()
}

fn sigint(p: &Proc) {
    let status = Command::new("kill")
        .args(["-INT", &p.0.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

fn wait_exit(p: &mut Proc, timeout: Duration) -> std::process::ExitStatus {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(status) = p.0.try_wait().unwrap() {
            return status;
        }
        assert!(
            Instant::now() < deadline,
            "process did not exit in {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[derive(Default)]
struct Seen {
    /// (vehicle, model) -> estimates.
    estimates: BTreeMap<(String, String), Vec<Estimate>>,
    /// vehicle -> truth samples.
    truth: BTreeMap<String, Vec<GroundTruth>>,
    stats: Vec<EstimatorStatistics>,
}

/// Horizontal error of each estimate against the truth sample nearest in stamp.
fn errors(estimates: &[Estimate], truth: &[GroundTruth]) -> Vec<f64> {
    estimates
        .iter()
        .filter_map(|e| {
            let t_ns = e.header.stamp.as_ns();
            let i = truth.partition_point(|t| t.header.stamp.as_ns() < t_ns);
            let t = truth.get(i)?;
            if t.header.stamp.as_ns().abs_diff(t_ns) > 60_000_000 {
                return None;
            }
            let p = &e.odometry.pose.pose.position;
            Some(((p.x - t.position_ned_m.x).powi(2) + (p.y - t.position_ned_m.y).powi(2)).sqrt())
        })
        .collect()
}

fn rmse(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estimator_process_tracks_agents_and_survives_malformed_input() {
    let python = support::python(); // build the venv before anything time-limited
    let (est_port, agents_port) = (support::free_port(), support::free_port());
    let est_ep = format!("tcp/127.0.0.1:{est_port}");
    let agents_ep = format!("tcp/127.0.0.1:{agents_port}");
    let dir = support::temp_dir("estimator-zenoh");
    let fleet = "it";
    let mut estimator = start_estimator(fleet, &est_ep, &agents_ep, &dir, &[]);
    let _agents = start_agents(fleet, &agents_ep, "60", "nominal");

    let session = open_client(&est_ep, &agents_ep).await;
    let seen = Arc::new(Mutex::new(Seen::default()));
    let sink = seen.clone();
    let _sub = session
        .declare_subscriber(format!("shoal/{fleet}/**"))
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_owned();
            let bytes = sample.payload().to_bytes();
            let mut seen = sink.lock().unwrap();
            match keys::parse(&key) {
                Ok(ParsedKey::Vehicle {
                    vehicle,
                    stream: VehicleStream::Estimate { model },
                    ..
                }) => seen
                    .estimates
                    .entry((vehicle.to_owned(), model.to_owned()))
                    .or_default()
                    .push(decode(&bytes).expect("estimates decode")),
                Ok(ParsedKey::Vehicle {
                    vehicle,
                    stream: VehicleStream::Truth,
                    ..
                }) => seen
                    .truth
                    .entry(vehicle.to_owned())
                    .or_default()
                    .push(decode(&bytes).unwrap()),
                Ok(ParsedKey::Estimator { .. }) if key.ends_with("/stats") => {
                    seen.stats.push(decode(&bytes).unwrap());
                }
                _ => {}
            }
        })
        .await
        .unwrap();

    // The instance announces itself.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let replies = session
            .liveliness()
            .get(format!("shoal/{fleet}/estimators/*/alive"))
            .await
            .unwrap();
        let mut tokens = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                tokens.push(s.key_expr().as_str().to_owned());
            }
        }
        if tokens == [format!("shoal/{fleet}/estimators/estimator/alive")] {
            break;
        }
        assert!(Instant::now() < deadline, "no liveliness token: {tokens:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }

    // Wait for the first estimates, then inject bad payloads on a live vehicle's keys.
    let deadline = Instant::now() + Duration::from_secs(30);
    while seen.lock().unwrap().estimates.len() < 4 {
        assert!(
            Instant::now() < deadline,
            "no estimates from both vehicles and models"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let good = encode(&Imu {
        header: MsgHeader::new(1_000_000_000, 0),
        ..Default::default()
    })
    .unwrap();
    let mut nan = shoal_protocol::encode(&Imu {
        header: MsgHeader::new(1_000_000_000, 0),
        specific_force_body_mps2: Vector3 {
            x: 1.0,
            y: 0.0,
            z: 0.0,
        },
        ..Default::default()
    })
    .unwrap();
    // Overwrite specific_force.x (after 4 + 12 header bytes, aligned to 8 from the body
    // start: offset 4 + 16) with a NaN.
    nan[20..28].copy_from_slice(&f64::NAN.to_le_bytes());
    let mut big_endian = good.clone();
    big_endian[1] = 0x00;
    let bad: Vec<(String, Vec<u8>)> = vec![
        (
            format!("shoal/{fleet}/vehicles/rov1/telemetry/imu"),
            good[..good.len() - 9].to_vec(),
        ),
        (format!("shoal/{fleet}/vehicles/rov1/telemetry/imu"), nan),
        (
            format!("shoal/{fleet}/vehicles/rov2/telemetry/dvl"),
            big_endian,
        ),
        (
            format!("shoal/{fleet}/vehicles/ROV!/telemetry/imu"),
            good.clone(),
        ),
        (
            format!("shoal/{fleet}/vehicles/rov1/telemetry/sonar"),
            good.clone(),
        ),
    ];
    let rounds = 20u64;
    for _ in 0..rounds {
        for (key, payload) in &bad {
            session
                .put(key.as_str(), payload.clone())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .unwrap();
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // A state query answers with both models' current estimate (one reply per model on the
    // same key: consolidation must be off, as docs/protocol.md says).
    let replies = session
        .get(format!("shoal/{fleet}/vehicles/rov1/state"))
        .consolidation(zenoh::query::ConsolidationMode::None)
        .await
        .unwrap();
    let mut models = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        let est: Estimate = decode(&r.result().expect("state reply").payload().to_bytes()).unwrap();
        models.push(est.model);
    }
    models.sort();
    assert_eq!(models, ["dynamic", "kinematic"]);

    // A Python client following docs/protocol.md gets estimates for its own vehicle.
    let out = support::run_python(
        &support::repo_root().join("docs/examples/vehicle_client.py"),
        &[
            "--connect",
            &est_ep,
            "--fleet",
            fleet,
            "--vehicle",
            "py-auv",
        ],
    );
    let mut py_models = Vec::new();
    for line in out.lines() {
        let est: serde_json::Value = serde_json::from_str(line).unwrap();
        let p = &est["position_ned_m"];
        let (n, e, d) = (
            p[0].as_f64().unwrap(),
            p[1].as_f64().unwrap(),
            p[2].as_f64().unwrap(),
        );
        assert!(
            (n - 10.0).abs() < 1.5 && (e - 20.0).abs() < 1.5 && (d - 5.0).abs() < 1.0,
            "python vehicle estimate {est}"
        );
        assert_eq!(est["child_frame_id"], "py-auv/base_link");
        py_models.push(est["model"].as_str().unwrap().to_owned());
    }
    py_models.sort();
    assert_eq!(py_models, ["dynamic", "kinematic"]);

    // Let the agents finish (60 s simulated at 10x), then stop the estimator with Ctrl-C.
    tokio::time::sleep(Duration::from_secs(5)).await;
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let done = {
            let s = seen.lock().unwrap();
            s.truth.len() == 2
                && s.truth.values().all(|t| {
                    t.last()
                        .is_some_and(|t| t.header.stamp.as_ns() >= 59_000_000_000)
                })
        };
        if done {
            break;
        }
        assert!(Instant::now() < deadline, "agents did not finish");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    tokio::time::sleep(Duration::from_millis(1500)).await; // one more statistics period
    sigint(&estimator);
    let status = wait_exit(&mut estimator, Duration::from_secs(20));
    assert!(status.success(), "estimator exit {status}");

    let seen = seen.lock().unwrap();
    // Accuracy of the live estimates (nominal sensors, 60 s): both models track.
    for vehicle in ["rov1", "rov2"] {
        for model in ["kinematic", "dynamic"] {
            let est = &seen.estimates[&(vehicle.to_owned(), model.to_owned())];
            let errs = errors(est, &seen.truth[vehicle]);
            assert!(
                errs.len() > 200,
                "{vehicle}/{model}: {} matched estimates",
                errs.len()
            );
            let r = rmse(&errs);
            println!("{vehicle} {model}: {} estimates, rmse {r:.3} m", errs.len());
            assert!(r < 1.5, "{vehicle}/{model} rmse {r}");
            // Sequence numbers are gapless per key.
            for w in est.windows(2) {
                assert_eq!(w[1].header.seq, w[0].header.seq + 1);
            }
        }
    }
    // Every injected payload is counted under its reason, none lost silently.
    let last = seen.stats.last().expect("statistics published");
    assert_eq!(last.rejected_truncated, rounds, "{last:?}");
    assert_eq!(last.rejected_non_finite, rounds, "{last:?}");
    assert_eq!(last.rejected_encapsulation, rounds, "{last:?}");
    assert_eq!(last.rejected_key, 2 * rounds, "{last:?}");
    assert_eq!(last.dropped_overflow, 0);
    assert_eq!(
        last.received,
        last.decoded
            + last.rejected_truncated
            + last.rejected_non_finite
            + last.rejected_encapsulation
            + last.rejected_key
    );
    assert_eq!(last.vehicles, 3, "rov1, rov2, py-auv");

    // The finished log: complete, and Python's mcap + mcap-ros2-support decode every message.
    let log_path = dir.join("fleet.mcap");
    let log = RunLog::read(&log_path).unwrap();
    assert_eq!(log.summary.truncated, None);
    assert!(
        log.summary.undecodable.is_empty(),
        "{:?}",
        log.summary.undecodable
    );
    let mut kinds: BTreeMap<&str, usize> = BTreeMap::new();
    for r in &log.records {
        let k = match &r.entry {
            LogEntry::Telemetry { .. } => "telemetry",
            LogEntry::Truth { .. } => "truth",
            LogEntry::Reference { .. } => "reference",
            LogEntry::Estimate { .. } => "estimate",
            LogEntry::VehicleStats { .. } => "vehicle_stats",
            LogEntry::EstimatorStats { .. } => "estimator_stats",
            _ => "other",
        };
        *kinds.entry(k).or_default() += 1;
    }
    for k in [
        "telemetry",
        "truth",
        "reference",
        "estimate",
        "vehicle_stats",
        "estimator_stats",
    ] {
        assert!(
            kinds.get(k).copied().unwrap_or(0) > 0,
            "no {k} in the log: {kinds:?}"
        );
    }
    assert!(log.summary.metadata["shoal.config"]["toml"].contains("fleet = \"it\""));
    let out = Command::new(&python)
        .arg(support::repo_root().join("tests/python/decode_log.py"))
        .arg(&log_path)
        .output()
        .unwrap();
    support::assert_success(&out, "decode_log.py");
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(py["messages"].as_u64().unwrap(), log.records.len() as u64);
    assert_eq!(py["errors"].as_u64().unwrap(), 0, "{py}");
    assert_eq!(py["index_total"], py["messages"], "{py}");
    assert_eq!(py["index_split_ok"], true, "{py}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kill_9_leaves_a_log_readable_up_to_the_last_flush() {
    let (est_port, agents_port) = (support::free_port(), support::free_port());
    let est_ep = format!("tcp/127.0.0.1:{est_port}");
    let agents_ep = format!("tcp/127.0.0.1:{agents_port}");
    let dir = support::temp_dir("estimator-kill9");
    let config = dir.join("estimator.toml");
    // Identification on as well: its coefficients key is declared on first use, so this
    // run also checks that they reach a subscriber.
    std::fs::write(
        &config,
        "[log]\nflush_interval_s = 0.5\n\n[identification]\nenabled = true\n",
    )
    .unwrap();
    let mut estimator = start_estimator(
        "k9",
        &est_ep,
        &agents_ep,
        &dir,
        &["--config", config.to_str().unwrap()],
    );
    let _agents = start_agents("k9", &agents_ep, "120", "dvl-outage");
    let session = open_client(&est_ep, &agents_ep).await;
    let coefficients: Arc<Mutex<BTreeMap<String, usize>>> = Arc::default();
    let sink = coefficients.clone();
    let _sub = session
        .declare_subscriber("shoal/k9/vehicles/*/coefficients")
        .callback(move |sample| {
            if let Ok(ParsedKey::Vehicle {
                vehicle,
                stream: VehicleStream::Coefficients,
                ..
            }) = keys::parse(sample.key_expr().as_str())
            {
                decode::<shoal_protocol::Coefficients>(&sample.payload().to_bytes())
                    .expect("coefficients decode");
                *sink.lock().unwrap().entry(vehicle.to_owned()).or_default() += 1;
            }
        })
        .await
        .unwrap();
    let log_path = dir.join("fleet.mcap");
    // Wait until a good amount is flushed and both vehicles published coefficients, then
    // kill without warning.
    let deadline = Instant::now() + Duration::from_secs(40);
    let before_kill = loop {
        if let Ok(bytes) = std::fs::read(&log_path)
            && let Ok(s) = shoal_protocol::read_log_bytes(&bytes, |_| {})
            && s.records > 5000
            && coefficients.lock().unwrap().len() == 2
        {
            break s.records;
        }
        assert!(
            Instant::now() < deadline,
            "log did not grow or no coefficients: {:?}",
            coefficients.lock().unwrap()
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    estimator.0.kill().unwrap(); // SIGKILL
    estimator.0.wait().unwrap();
    let log = RunLog::read(&log_path).unwrap();
    let reason = log
        .summary
        .truncated
        .clone()
        .expect("a killed log has no footer");
    println!(
        "after kill -9: {} records ({before_kill} seen before), {reason}",
        log.records.len()
    );
    assert!(
        log.records.len() as u64 >= before_kill,
        "flushed data survives"
    );
    // Records are whole and in order per channel.
    let mut last: BTreeMap<String, u32> = BTreeMap::new();
    for r in &log.records {
        if let LogEntry::Telemetry { vehicle, telemetry } = &r.entry {
            let key = format!("{vehicle}/{}", telemetry.kind());
            let seq = telemetry.header().seq;
            if let Some(prev) = last.insert(key, seq) {
                assert!(seq > prev, "telemetry out of order after recovery");
            }
        }
    }
    assert!(
        log.records
            .iter()
            .any(|r| matches!(r.entry, LogEntry::Estimate { .. }))
    );
    session.close().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
