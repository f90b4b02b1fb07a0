//! `shoal agents` publishes telemetry over Zenoh that a Python `eclipse-zenoh` client decodes
//! with nothing but docs/protocol.md (its example client), and that our own subscriber sees
//! on every documented key.

use crate::support;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use shoal_protocol::keys::{self, ParsedKey, VehicleStream};
use shoal_protocol::{GroundTruth, Id, ReferencePath, Telemetry, TelemetryKind, decode};

struct Agents(std::process::Child);

impl Drop for Agents {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start_agents(port: u16) -> Agents {
    let child = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args([
            "agents",
            "--fleet",
            "zt",
            "--vehicles",
            "2",
            "--course",
            "be2,be3",
        ])
        .args([
            "--scenario",
            "dvl-outage",
            "--speed",
            "5",
            "--duration",
            "60",
            "--quiet",
        ])
        .args(["--no-multicast", "--warmup", "0.5", "--listen"])
        .arg(format!("tcp/127.0.0.1:{port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start shoal agents");
    Agents(child)
}

#[test]
fn python_client_decodes_agent_imu_using_the_documented_layout() {
    // First make sure the venv exists: creating it on a fresh machine takes longer than the
    // agents run.
    support::python();
    let port = support::free_port();
    let _agents = start_agents(port);
    let out = support::run_python(
        &support::repo_root().join("docs/examples/zenoh_client.py"),
        &[
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--fleet",
            "zt",
            "--vehicle",
            "py1",
            "--listen",
            "rov2",
        ],
    );
    let printed: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(printed["key"], "shoal/zt/vehicles/rov2/telemetry/imu");
    let f = &printed["imu"]["specific_force_body_mps2"];
    // Gravity on the body z axis of a nearly level vehicle, plus noise and turn-on bias.
    let z = f[2].as_f64().unwrap();
    assert!((z + 9.81).abs() < 1.5, "specific force z {z}");
    assert_eq!(printed["imu"]["has_orientation"], false);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_stream_arrives_on_its_key_and_decodes() {
    let port = support::free_port();
    let _agents = start_agents(port);
    let config = support::zenoh_peer(None, Some(&format!("tcp/127.0.0.1:{port}")));
    let session = zenoh::open(config).await.unwrap();
    let fleet = Id::new("zt").unwrap();
    let sub = session
        .declare_subscriber(format!("shoal/{fleet}/vehicles/**"))
        .await
        .unwrap();

    let mut seen = std::collections::BTreeSet::new();
    let mut last_seq = std::collections::HashMap::new();
    let deadline = Instant::now() + Duration::from_secs(40);
    // Six telemetry kinds (fixes come every 10 s simulated = 2 s wall), truth and reference,
    // for both vehicles.
    while seen.len() < 16 && Instant::now() < deadline {
        let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_secs(1), sub.recv_async()).await
        else {
            continue;
        };
        let key = sample.key_expr().as_str().to_owned();
        let payload = sample.payload().to_bytes();
        let Ok(ParsedKey::Vehicle {
            vehicle, stream, ..
        }) = keys::parse(&key)
        else {
            panic!("agents published on a key that does not parse: {key}");
        };
        let seq = match stream {
            VehicleStream::Telemetry(kind) => {
                Telemetry::decode(kind, &payload).unwrap().header().seq
            }
            VehicleStream::Truth => decode::<GroundTruth>(&payload).unwrap().header.seq,
            VehicleStream::Reference => {
                let path = decode::<ReferencePath>(&payload).unwrap();
                assert!(path.north_m.len() > 100, "a dense path");
                path.header.seq
            }
            other => panic!("unexpected stream {other:?}"),
        };
        if !matches!(stream, VehicleStream::Reference) {
            // Sequence numbers rise by one per key: nothing lost or reordered on loopback.
            if let Some(prev) = last_seq.insert(key.clone(), seq) {
                assert_eq!(seq, prev + 1, "{key}");
            }
        }
        seen.insert((vehicle.to_owned(), format!("{stream:?}")));
    }
    let kinds = TelemetryKind::ALL.len();
    assert_eq!(seen.len(), 2 * (kinds + 2), "streams seen: {seen:?}");
    session.close().await.unwrap();
}
