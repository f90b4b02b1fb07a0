//! `shoal bench` end to end at a small size: both phases run, nothing is lost, and
//! bench.json carries the documented fields (docs/performance.md), including the latency
//! windows and the steady saturation rates.

use crate::support;

use std::process::Command;

#[test]
fn a_small_bench_writes_every_documented_field() {
    let dir = support::temp_dir("bench_cli");
    let out = dir.join("bench.json");
    let o = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args(["bench", "--vehicles", "4", "--duration", "6"])
        // Longer than the 3 s warm-up + 1 s, so that the steady rates exist.
        .args(["--saturation-duration", "6", "--out"])
        .arg(&out)
        .arg("--log-dir")
        .arg(dir.join("logs"))
        .output()
        .expect("run shoal bench");
    support::assert_success(&o, "shoal bench");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let num = |k: &str| {
        v[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing or not a number in {v}"))
    };
    assert_eq!(num("lost"), 0.0);
    assert_eq!(num("saturation_lost"), 0.0);
    assert_eq!(num("dropped_late"), 0.0);
    assert_eq!(num("dropped_overflow"), 0.0);
    assert!(num("published") > 0.0 && num("received") == num("published"));
    // 4 vehicles offer 4 x 87.1 msgs/s.
    let ingest = num("ingest_msgs_per_s");
    assert!((250.0..450.0).contains(&ingest), "ingest {ingest}");
    assert!(num("latency_p50_ms") <= num("latency_p99_ms"));
    for k in [
        "cpu_percent",
        "rss_mib",
        "saturation_ingest_msgs_per_s",
        "saturation_bare_msgs_per_s",
        "saturation_steady_ingest_msgs_per_s",
        "saturation_steady_bare_msgs_per_s",
    ] {
        assert!(num(k) > 0.0, "{k}");
    }
    let ratio = num("saturation_steady_ratio");
    let expected =
        num("saturation_steady_ingest_msgs_per_s") / num("saturation_steady_bare_msgs_per_s");
    assert!((ratio - expected).abs() < 1e-9 * expected);
    // One window per 5 s of the measured phase, plus the drain; their samples add up to
    // the phase's.
    let windows = v["latency_windows"].as_array().expect("latency_windows");
    assert!(windows.len() >= 2, "{windows:?}");
    let samples: u64 = windows.iter().map(|w| w["samples"].as_u64().unwrap()).sum();
    assert_eq!(samples, v["latency_samples"].as_u64().unwrap());
    assert!(samples > 0);
    let _ = std::fs::remove_dir_all(&dir);
}
