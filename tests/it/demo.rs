//! `shoal demo`: same seed, same summary, and the summary's counts match its log.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;

use shoal_protocol::RunLog;

/// Runs a short demo into `out` and returns its run directory.
fn demo(out: &Path) -> PathBuf {
    let o = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args([
            "demo",
            "--duration",
            "30",
            "--vehicles",
            "3",
            "--seed",
            "11",
        ])
        .args(["--quiet", "--out"])
        .arg(out)
        .output()
        .expect("run shoal demo");
    support::assert_success(&o, "shoal demo");
    support::demo_run_dir(out)
}

#[test]
fn same_seed_gives_the_same_summary_and_its_counts_match_the_log() {
    let (a, b) = (
        demo(&support::temp_dir("demo-a")),
        demo(&support::temp_dir("demo-b")),
    );
    let summary_a = std::fs::read_to_string(a.join("summary.json")).unwrap();
    let summary_b = std::fs::read_to_string(b.join("summary.json")).unwrap();
    // Byte for byte: the run is seeded and nothing in the summary depends on timing.
    assert_eq!(summary_a, summary_b);

    let summary: serde_json::Value = serde_json::from_str(&summary_a).unwrap();
    let log = RunLog::read(a.join("fleet.mcap")).unwrap();
    assert!(log.summary.truncated.is_none());
    let messages = &summary["messages"];
    // Every record written, counted after the logger finished (it once raced the logger).
    assert_eq!(messages["logged"].as_u64().unwrap(), log.summary.records);
    let telemetry = log
        .records
        .iter()
        .filter(|r| matches!(r.entry, shoal_protocol::LogEntry::Telemetry { .. }))
        .count() as u64;
    assert_eq!(messages["received"].as_u64().unwrap(), telemetry);
    assert_eq!(messages["rejected"].as_u64().unwrap(), 0);
    assert_eq!(summary["vehicles"].as_array().unwrap().len(), 3);
}
