//! `shoal sim` end to end: deterministic bytes, and a log that Python's `mcap` +
//! `mcap-ros2-support` read back completely from its own schemas.

use crate::support;

use std::path::Path;
use std::process::Command;

fn sim(out: &Path, seed: u64, extra: &[&str]) -> std::process::Output {
    sim_for(60, out, seed, extra)
}

fn sim_for(duration_s: u32, out: &Path, seed: u64, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args(["sim", "--quiet", "--duration"])
        .arg(duration_s.to_string())
        .arg("--seed")
        .arg(seed.to_string())
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("run shoal sim")
}

#[test]
fn same_seed_same_bytes_and_python_reads_every_message() {
    let dir = support::temp_dir("sim-cli");
    let fleet = [
        "--course",
        "be1,random",
        "--vehicles",
        "2",
        "--scenario",
        "dvl-outage",
    ];
    let (a, b, c) = (dir.join("a.mcap"), dir.join("b.mcap"), dir.join("c.mcap"));
    for (path, seed) in [(&a, 7), (&b, 7), (&c, 8)] {
        let out = sim(path, seed, &fleet);
        support::assert_success(&out, &format!("shoal sim --seed {seed}"));
    }
    let (a_bytes, b_bytes, c_bytes) = (
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        std::fs::read(&c).unwrap(),
    );
    assert!(a_bytes.len() > 100_000);
    assert!(a_bytes == b_bytes, "same seed must give identical files");
    assert!(a_bytes != c_bytes, "another seed must change the data");

    let out = support::run_python(
        &support::repo_root().join("tests/python/read_log.py"),
        &[a.to_str().unwrap()],
    );
    let report: serde_json::Value = serde_json::from_str(&out).unwrap();
    let counts = &report["counts"];
    for v in ["rov1", "rov2"] {
        let n = |stream: &str| {
            counts[format!("shoal/demo/vehicles/{v}/{stream}")]
                .as_u64()
                .unwrap_or(0)
        };
        // 60 s, both ends of each sensor's grid included.
        assert_eq!(n("telemetry/imu"), 3001, "{v}");
        assert_eq!(n("telemetry/dvl"), 421, "{v}");
        assert_eq!(n("telemetry/depth"), 601, "{v}");
        assert_eq!(n("telemetry/heading"), 601, "{v}");
        assert_eq!(n("telemetry/thrusters"), 3001, "{v}");
        assert_eq!(
            n("telemetry/fix"),
            6,
            "{v}: fixes at 0..50 s (the 60 s one is in flight)"
        );
        assert_eq!(n("truth"), 601, "{v}");
    }
    assert_eq!(
        counts["shoal/demo/vehicles/rov1/reference"], 1,
        "be1 has a path"
    );
    assert!(
        counts.get("shoal/demo/vehicles/rov2/reference").is_none(),
        "random has none"
    );
    // Acoustic fixes are logged at arrival, about 1 s after their stamp; the rest on time.
    let delay = &report["max_delay_ns"];
    let fix_delay = delay["shoal/demo/vehicles/rov1/telemetry/fix"]
        .as_u64()
        .unwrap();
    assert!(
        (1_000_000_000..1_100_000_000).contains(&fix_delay),
        "{fix_delay}"
    );
    assert_eq!(delay["shoal/demo/vehicles/rov1/telemetry/imu"], 0);
    // Specific force of a nearly level vehicle: about -g on the body z axis.
    let z = report["mean_imu_z"].as_f64().unwrap();
    assert!((z + 9.81).abs() < 0.5, "mean IMU z {z}");
    assert_eq!(report["metadata"]["shoal.sim"]["scenario"], "dvl-outage");
    assert!(
        report["schemas"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s == "shoal_msgs/msg/GroundTruth")
    );
}

#[test]
fn a_bad_vehicle_file_is_refused_naming_the_key() {
    let dir = support::temp_dir("sim-bad-vehicle");
    let good =
        std::fs::read_to_string(support::repo_root().join("deploy/vehicles/rexrov.toml")).unwrap();
    let bad = good.replacen("mass_kg = 1862.87", "mass_kg = -5.0", 1);
    assert_ne!(good, bad);
    let path = dir.join("bad.toml");
    std::fs::write(&path, bad).unwrap();
    let out = sim(
        &dir.join("x.mcap"),
        1,
        &["--vehicle", path.to_str().unwrap()],
    );
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("rigid_body.mass_kg"), "{stderr}");

    let typo = good.replacen("volume_m3", "volume_m4", 1);
    std::fs::write(&path, typo).unwrap();
    let out = sim(
        &dir.join("x.mcap"),
        1,
        &["--vehicle", path.to_str().unwrap()],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("volume_m4"),
        "{stderr}"
    );
}

/// `--duration` is the length of the `random` course too: its own default (300 s) would
/// otherwise end the set points and hold station for the rest of a longer run, and a
/// training log of "600 s of random course" would be half station keeping.
#[test]
fn the_random_course_lasts_the_whole_duration() {
    let dir = support::temp_dir("sim-random-duration");
    let out = dir.join("random.mcap");
    let run = sim_for(400, &out, 1, &["--course", "random"]);
    support::assert_success(&run, "shoal sim --course random");
    // Surge speed in the first and in the last 80 s: a random course keeps changing it,
    // a vehicle holding station sits at zero.
    let (mut early, mut late) = (Vec::new(), Vec::new());
    shoal_protocol::read_log(&out, |r| {
        if let shoal_protocol::LogEntry::Truth { truth, .. } = r.entry {
            let t_s = r.publish_time_ns as f64 * 1e-9;
            let u = truth.velocity_body_mps.x;
            if (20.0..100.0).contains(&t_s) {
                early.push(u);
            } else if t_s >= 320.0 {
                late.push(u);
            }
        }
    })
    .unwrap();
    let spread = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    assert!(
        early.len() > 500 && late.len() > 500,
        "{} {}",
        early.len(),
        late.len()
    );
    let (s_early, s_late) = (spread(&early), spread(&late));
    assert!(s_early > 0.1, "early surge sd {s_early}");
    assert!(
        s_late > 0.5 * s_early,
        "surge sd {s_late} m/s after 320 s against {s_early} before 100 s"
    );
}
