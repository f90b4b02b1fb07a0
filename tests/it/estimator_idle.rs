//! A vehicle that goes quiet is forgotten after the idle timeout (its filters, and the key
//! expressions the estimator declared for it), and estimated again from scratch when it
//! returns: `shoal agents` twice against one `shoal estimator`, separate processes on
//! loopback.

use crate::support;

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shoal_protocol::keys::{self, ParsedKey, VehicleStream};
use shoal_protocol::{Estimate, EstimatorStatistics, decode};
use support::{Proc, shoal};

fn agents(fleet: &str, connect: &str) -> Proc {
    shoal(&[
        "agents",
        "--fleet",
        fleet,
        "--vehicles",
        "1",
        "--course",
        "be1",
        "--speed",
        "10",
        "--duration",
        "30",
        "--warmup",
        "1",
        "--quiet",
        "--no-multicast",
        "--connect",
        connect,
    ])
}

#[derive(Default)]
struct Seen {
    /// model -> estimates of rov1, in arrival order.
    estimates: BTreeMap<String, Vec<Estimate>>,
    stats: Vec<EstimatorStatistics>,
}

async fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_vehicle_is_forgotten_and_estimated_again_when_it_returns() {
    let port = support::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let dir = support::temp_dir("estimator-idle");
    let config = dir.join("estimator.toml");
    std::fs::write(&config, "idle_timeout_s = 1.0\nstats_period_s = 0.2\n").unwrap();
    let fleet = "idle";
    let _estimator = shoal(&[
        "estimator",
        "--config",
        config.to_str().unwrap(),
        "--fleet",
        fleet,
        "--no-multicast",
        "--listen",
        &endpoint,
        "--no-log",
        "--rate",
        "5",
    ]);

    let session = zenoh::open(support::zenoh_peer(None, Some(&endpoint)))
        .await
        .unwrap();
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
                    vehicle: "rov1",
                    stream: VehicleStream::Estimate { model },
                    ..
                }) => seen
                    .estimates
                    .entry(model.to_owned())
                    .or_default()
                    .push(decode(&bytes).expect("estimates decode")),
                Ok(ParsedKey::Estimator { .. }) if key.ends_with("/stats") => {
                    seen.stats.push(decode(&bytes).expect("statistics decode"));
                }
                _ => {}
            }
        })
        .await
        .unwrap();
    wait_for(
        "the estimator's statistics",
        Duration::from_secs(20),
        || !seen.lock().unwrap().stats.is_empty(),
    )
    .await;

    // First visit: 30 simulated seconds at 10x.
    let mut first = agents(fleet, &endpoint);
    wait_for(
        "estimates of the first visit",
        Duration::from_secs(30),
        || seen.lock().unwrap().estimates.len() == 2,
    )
    .await;
    let status = first.0.wait().unwrap();
    assert!(status.success(), "agents: {status}");
    let first_count = |seen: &Seen| seen.estimates.values().map(Vec::len).sum::<usize>();
    wait_for(
        "the idle vehicle to be forgotten",
        Duration::from_secs(20),
        || {
            seen.lock()
                .unwrap()
                .stats
                .last()
                .is_some_and(|s| s.vehicles == 0)
        },
    )
    .await;
    let (after_first, peak) = {
        let seen = seen.lock().unwrap();
        (
            first_count(&seen),
            seen.stats.iter().map(|s| s.vehicles).max().unwrap(),
        )
    };
    assert_eq!(peak, 1, "one vehicle while it was publishing");
    assert!(
        after_first > 20,
        "{after_first} estimates in the first visit"
    );

    // Second visit: the same vehicle, its simulated clock back at zero. Only a fresh
    // filter (the old one was forgotten) accepts stamps that went backwards, and only
    // re-declared keys carry its telemetry in and its estimates out.
    let mut second = agents(fleet, &endpoint);
    wait_for(
        "estimates of the second visit",
        Duration::from_secs(30),
        || {
            let seen = seen.lock().unwrap();
            seen.estimates.values().all(|v| {
                v.last()
                    .is_some_and(|e| e.header.stamp.as_ns() < 20_000_000_000)
            }) && first_count(&seen) > after_first + 20
        },
    )
    .await;
    assert!(second.0.wait().unwrap().success());
    let seen = seen.lock().unwrap();
    for (model, estimates) in &seen.estimates {
        // Stamps restart: one backwards jump per model, at the return.
        let jumps = estimates
            .windows(2)
            .filter(|w| w[1].header.stamp.as_ns() < w[0].header.stamp.as_ns())
            .count();
        assert_eq!(jumps, 1, "{model}: stamps went back once, at the return");
    }
    assert!(
        seen.stats
            .iter()
            .rev()
            .take(3)
            .all(|s| s.received > 0 && s.rejected_key == 0),
        "{:?}",
        seen.stats.last()
    );
}
