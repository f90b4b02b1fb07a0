//! `shoal sim` end to end: deterministic bytes, and a log that Python's `mcap` +
//! `mcap-ros2-support` read back completely from its own schemas.

mod support;

use std::path::Path;
use std::process::Command;

fn sim(out: &Path, seed: u64, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args(["sim", "--duration", "60", "--quiet", "--seed"])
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
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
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
            counts[format!("shoal/sim/vehicles/{v}/{stream}")]
                .as_u64()
                .unwrap_or(0)
        };
        // 60 s, both ends of each sensor's grid included.
        assert_eq!(n("telemetry/imu"), 3001, "{v}");
        assert_eq!(n("telemetry/dvl"), 421, "{v}");
        assert_eq!(n("telemetry/depth"), 601, "{v}");
        assert_eq!(n("telemetry/heading"), 601, "{v}");
        assert_eq!(n("telemetry/thrusters"), 601, "{v}");
        assert_eq!(
            n("telemetry/fix"),
            6,
            "{v}: fixes at 0..50 s (the 60 s one is in flight)"
        );
        assert_eq!(n("truth"), 601, "{v}");
    }
    assert_eq!(
        counts["shoal/sim/vehicles/rov1/reference"], 1,
        "be1 has a path"
    );
    assert!(
        counts.get("shoal/sim/vehicles/rov2/reference").is_none(),
        "random has none"
    );
    // Acoustic fixes are logged at arrival, about 1 s after their stamp; the rest on time.
    let delay = &report["max_delay_ns"];
    let fix_delay = delay["shoal/sim/vehicles/rov1/telemetry/fix"]
        .as_u64()
        .unwrap();
    assert!(
        (1_000_000_000..1_100_000_000).contains(&fix_delay),
        "{fix_delay}"
    );
    assert_eq!(delay["shoal/sim/vehicles/rov1/telemetry/imu"], 0);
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
