//! `shoal replay`: determinism, reproduction of a live run's estimates, other model sets,
//! truncated inputs, simulated runs.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use shoal_protocol::{Estimate, Innovation, LogEntry, RunLog};

fn shoal(args: &[&str]) -> (String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args(args)
        .output()
        .expect("run shoal");
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "shoal {args:?} failed:\n{out}\n{err}");
    (out, err)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A `shoal demo` live log (Zenoh in process, the estimator service), made once.
fn demo_log() -> &'static Path {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let dir = support::temp_dir("replay-demo");
        shoal(&[
            "demo",
            "--duration",
            "40",
            "--vehicles",
            "3",
            "--quiet",
            "--out",
            s(&dir),
        ]);
        support::demo_run_dir(&dir).join("fleet.mcap")
    })
}

fn replay(input: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["replay", s(input), "--out", s(out)];
    args.extend_from_slice(extra);
    shoal(&args).0
}

fn innovations(log: &RunLog) -> Vec<(String, String, Innovation)> {
    log.records
        .iter()
        .filter_map(|r| match &r.entry {
            LogEntry::Innovation {
                vehicle,
                model,
                innovation,
            } => Some((vehicle.to_string(), model.to_string(), innovation.clone())),
            _ => None,
        })
        .collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + a.abs().max(b.abs()))
}

fn numbers(e: &Estimate) -> Vec<f64> {
    let o = &e.odometry;
    let p = &o.pose.pose;
    let t = &o.twist.twist;
    let mut v = vec![
        p.position.x,
        p.position.y,
        p.position.z,
        p.orientation.x,
        p.orientation.y,
        p.orientation.z,
        p.orientation.w,
        t.linear.x,
        t.linear.y,
        t.linear.z,
        t.angular.z,
        e.current_north_mps,
        e.current_east_mps,
    ];
    v.extend_from_slice(&o.pose.covariance.0);
    v.extend_from_slice(&o.twist.covariance.0);
    v
}

/// Raw messages (topic, log time, publish time, bytes) of the given topics, in file order.
fn raw(path: &Path, keep: impl Fn(&str) -> bool) -> Vec<(String, u64, u64, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| keep(&m.channel.topic))
        .map(|m| {
            (
                m.channel.topic.clone(),
                m.log_time,
                m.publish_time,
                m.data.to_vec(),
            )
        })
        .collect()
}

#[test]
fn two_replays_give_identical_bytes_for_any_thread_count() {
    let dir = support::temp_dir("replay-determinism");
    let a = dir.join("a.mcap");
    let b = dir.join("b.mcap");
    let c = dir.join("c.mcap");
    replay(demo_log(), &a, &["--quiet"]);
    replay(demo_log(), &b, &["--quiet"]);
    replay(demo_log(), &c, &["--quiet", "--threads", "3"]);
    let a = std::fs::read(&a).unwrap();
    assert!(a == std::fs::read(&b).unwrap(), "two replays differ");
    assert!(
        a == std::fs::read(&c).unwrap(),
        "the thread count changed the output"
    );
}

#[test]
fn replay_of_a_live_log_reproduces_its_estimates() {
    let dir = support::temp_dir("replay-live");
    let out = dir.join("replay.mcap");
    let console = replay(demo_log(), &out, &[]);
    assert!(console.contains("the log's shoal.config"), "{console}");
    let live = RunLog::read(demo_log()).unwrap();
    let rep = RunLog::read(&out).unwrap();
    assert_eq!(rep.summary.truncated, None);

    // Every live estimate, by key and stamp, and nothing else.
    let (le, re) = (support::estimates(&live), support::estimates(&rep));
    assert!(le.len() > 500, "live estimates: {}", le.len());
    assert_eq!(
        le.keys().collect::<Vec<_>>(),
        re.keys().collect::<Vec<_>>(),
        "the same estimates (vehicle, model, stamp, seq)"
    );
    let mut worst = 0.0f64;
    for (k, l) in &le {
        let r = &re[k];
        assert_eq!(l.model, r.model);
        assert_eq!(l.odometry.child_frame_id, r.odometry.child_frame_id);
        for (a, b) in numbers(l).into_iter().zip(numbers(r)) {
            assert!(close(a, b), "{k:?}: {a} vs {b}");
            worst = worst.max((a - b).abs());
        }
    }
    eprintln!("largest difference live vs replay: {worst:e}");

    // Innovations: per vehicle and model, the same sequence.
    let (mut li, mut ri) = (innovations(&live), innovations(&rep));
    let order = |v: &mut Vec<(String, String, Innovation)>| {
        v.sort_by(|a, b| (&a.0, &a.1, a.2.header.seq).cmp(&(&b.0, &b.1, b.2.header.seq)));
    };
    order(&mut li);
    order(&mut ri);
    assert!(!li.is_empty(), "the live log has innovations");
    assert_eq!(li.len(), ri.len());
    for (l, r) in li.iter().zip(&ri) {
        assert_eq!(
            (&l.0, &l.1, l.2.header, l.2.kind),
            (&r.0, &r.1, r.2.header, r.2.kind)
        );
        assert_eq!(l.2.gated, r.2.gated);
        assert!(close(l.2.nis, r.2.nis), "{l:?} vs {r:?}");
    }

    // Telemetry, truth and reference paths: the original bytes and times, in log order.
    let copied =
        |t: &str| t.contains("/telemetry/") || t.ends_with("/truth") || t.ends_with("/reference");
    let (lt, rt) = (raw(demo_log(), copied), raw(&out, copied));
    assert!(lt.len() > 5000, "{}", lt.len());
    assert!(lt == rt, "copied messages differ from the source");

    // Metadata: the configuration in effect and what was replayed.
    let meta = &rep.summary.metadata;
    assert_eq!(meta["shoal.replay"]["source"], s(demo_log()));
    assert_eq!(meta["shoal.replay"]["models"], "kinematic,dynamic");
    assert!(meta["shoal.config"]["toml"].contains("[estimates]"));

    // Outputs are logged after their trigger, on the log clock (no wall clock).
    let last_telemetry = lt.iter().map(|m| m.1).max().unwrap();
    for m in raw(&out, |t| t.contains("/estimate/")) {
        assert!(
            m.1 <= last_telemetry + 1,
            "estimate logged at {} after the input",
            m.1
        );
    }
}

#[test]
fn replay_with_other_models_is_analyzable() {
    let dir = support::temp_dir("replay-models");
    let out = dir.join("other.mcap");
    replay(
        demo_log(),
        &out,
        &[
            "--quiet",
            "--models",
            "kinematic-nobias,kinematic-ins,dynamic-current,dynamic-gm",
            "--vehicle-config",
            "rexrov-nominal",
        ],
    );
    let analysis = shoal_analysis::analyze_file(&out).unwrap();
    let m = &analysis.metrics;
    assert_eq!(m.vehicles.len(), 3);
    for v in &m.vehicles {
        let models: Vec<&str> = v.models.iter().map(|m| m.model.as_str()).collect();
        assert_eq!(
            models,
            [
                "dynamic-current",
                "dynamic-gm",
                "kinematic-ins",
                "kinematic-nobias"
            ],
            "{}",
            v.vehicle
        );
        assert!(v.has_truth);
        for model in &v.models {
            assert!(model.estimates > 100, "{} {}", v.vehicle, model.model);
            let rmse = model.accuracy.as_ref().unwrap().rmse_horizontal_m;
            assert!(
                rmse.is_finite() && rmse < 20.0,
                "{} {}: {rmse}",
                v.vehicle,
                model.model
            );
        }
        assert!(v.estimator_stats.is_some(), "per-vehicle statistics");
    }
    let toml = &analysis.metrics.input.metadata;
    assert!(toml.iter().any(|n| n == "shoal.replay"), "{toml:?}");
}

#[test]
fn a_truncated_log_is_replayed_up_to_its_last_chunk() {
    let dir = support::temp_dir("replay-truncated");
    let cut = dir.join("cut.mcap");
    let bytes = std::fs::read(demo_log()).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let out = dir.join("out.mcap");
    let (console, stderr) = shoal(&["replay", s(&cut), "--out", s(&out)]);
    assert!(console.contains("truncated"), "{console}");
    assert!(stderr.contains("truncated"), "{stderr}");
    let log = RunLog::read(&out).unwrap();
    assert_eq!(log.summary.truncated, None, "the output is complete");
    let source = RunLog::read(&cut).unwrap();
    let telemetry = |l: &RunLog| {
        l.records
            .iter()
            .filter(|r| matches!(r.entry, LogEntry::Telemetry { .. }))
            .count()
    };
    assert!(telemetry(&source) > 1000);
    assert_eq!(telemetry(&log), telemetry(&source));
    assert!(!support::estimates(&log).is_empty());
    shoal_analysis::analyze_file(&out).unwrap();
}

#[test]
fn a_simulated_run_gets_estimates() {
    let dir = support::temp_dir("replay-sim");
    let sim = dir.join("sim.mcap");
    shoal(&[
        "sim",
        "--vehicles",
        "2",
        "--duration",
        "60",
        "--course",
        "be1,be2",
        "--quiet",
        "--out",
        s(&sim),
    ]);
    let out = dir.join("replay.mcap");
    let console = replay(&sim, &out, &[]);
    assert!(console.contains("the defaults"), "{console}");
    let analysis = shoal_analysis::analyze_file(&out).unwrap();
    for v in &analysis.metrics.vehicles {
        let models: Vec<&str> = v.models.iter().map(|m| m.model.as_str()).collect();
        assert_eq!(models, ["dynamic", "kinematic"]);
        for m in &v.models {
            assert!(m.accuracy.as_ref().unwrap().rmse_horizontal_m < 10.0);
        }
    }
    // The simulator's metadata is carried over.
    let log = RunLog::read(&out).unwrap();
    assert!(log.summary.metadata.contains_key("shoal.sim"));
}

/// What a vehicle's filters log carries its id (the `vehicle` span around its pipeline).
/// rov7 of this simulated fleet (BE1, `dvl-outage`) starts on an outlier fix 9.7 m off, so
/// the fixes of 10 and 20 s are gated. They agree with each other, and both of its filters
/// are re-anchored at 20 s instead of being reset at 30 s (docs/accuracy.md, "An outlier
/// as the first fix").
#[test]
fn a_filter_event_is_logged_with_its_vehicle() {
    let dir = support::temp_dir("replay-span");
    let sim = dir.join("sim.mcap");
    shoal(&[
        "sim",
        "--vehicles",
        "7",
        "--duration",
        "40",
        "--course",
        "be1,be2,be3",
        "--scenario",
        "dvl-outage",
        "--quiet",
        "--out",
        s(&sim),
    ]);
    let (_, stderr) = shoal(&["replay", s(&sim), "--out", s(&dir.join("replay.mcap"))]);
    // Without the terminal colours.
    let mut plain = String::new();
    let mut chars = stderr.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            chars.by_ref().find(|&c| c == 'm');
        } else {
            plain.push(c);
        }
    }
    let reanchored: Vec<&str> = plain
        .lines()
        .filter(|l| l.contains("EKF re-anchored"))
        .collect();
    assert_eq!(reanchored.len(), 2, "one per model:\n{plain}");
    for line in &reanchored {
        assert!(line.contains("vehicle{id=rov7}"), "{line}");
        assert!(line.contains("stamp_ns=20000000000"), "{line}");
    }
    assert!(!plain.contains("EKF diverged"), "{plain}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A replay's instance statistics sum the vehicles' stamp screen: a copy of the demo log
/// with every 40th IMU message written twice.
#[test]
fn a_replays_instance_statistics_sum_the_vehicles_stamp_screen() {
    use shoal_protocol::{LogOptions, McapLog};
    let dir = support::temp_dir("replay-duplicates");
    let input = dir.join("doubled.mcap");
    let bytes = std::fs::read(demo_log()).unwrap();
    let mut log = McapLog::create(&input, LogOptions::default()).unwrap();
    let (mut imu, mut doubled) = (0u64, 0u64);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        // ROS 2 names the type `shoal_msgs/msg/Imu`; the protocol `shoal_msgs/Imu`.
        let path = schema.name.replace("/msg/", "/");
        let mut write = || {
            log.write_payload(&m.channel.topic, &path, m.log_time, m.publish_time, &m.data)
                .unwrap();
        };
        write();
        if m.channel.topic.ends_with("/telemetry/imu") {
            imu += 1;
            if imu % 40 == 0 {
                write();
                doubled += 1;
            }
        }
    }
    log.finish().unwrap();
    let out = dir.join("out.mcap");
    replay(&input, &out, &["--quiet"]);
    let log = RunLog::read(&out).unwrap();
    // Each instance record against the vehicles' latest records before it.
    let mut per_vehicle = std::collections::BTreeMap::new();
    let mut pairs = Vec::new();
    for r in &log.records {
        match &r.entry {
            LogEntry::VehicleStats { vehicle, stats } => {
                per_vehicle.insert(vehicle.to_string(), stats.duplicates);
            }
            LogEntry::EstimatorStats { stats, .. } => {
                pairs.push((stats.dropped_duplicate, per_vehicle.values().sum::<u64>()));
            }
            _ => {}
        }
    }
    let &(last, summed) = pairs.last().expect("instance statistics");
    assert!(last > 0 && last <= doubled, "{pairs:?} of {doubled}");
    assert_eq!(last, summed, "{pairs:?}");
}
