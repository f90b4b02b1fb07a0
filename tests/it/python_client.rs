//! The Python client example of docs/protocol.md, run against Shoal's codec over Zenoh on
//! loopback: Python publishes an IMU sample that we decode, and decodes one that we publish.

use crate::support;

use std::process::Stdio;
use std::time::{Duration, Instant};

use shoal_protocol::keys::{self, ParsedKey, VehicleStream, select};
use shoal_protocol::{Id, Imu, MsgHeader, Quaternion, Telemetry, TelemetryKind, Vector3, encode};

#[test]
fn protocol_doc_contains_the_example_verbatim() {
    let doc = std::fs::read_to_string(support::repo_root().join("docs/protocol.md")).unwrap();
    let example =
        std::fs::read_to_string(support::repo_root().join("docs/examples/zenoh_client.py"))
            .unwrap();
    assert!(
        doc.contains(example.trim()),
        "docs/protocol.md must quote docs/examples/zenoh_client.py in full"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_eclipse_zenoh_client_exchanges_imu_samples() {
    let python = support::python();
    let port = support::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");

    let config = support::zenoh_peer(Some(&endpoint), None);
    let session = zenoh::open(config).await.unwrap();

    let fleet = Id::new("pytest").unwrap();
    let us = Id::new("rs1").unwrap();
    let subscriber = session
        .declare_subscriber(select::fleet_telemetry(&fleet))
        .await
        .unwrap();

    let script = support::repo_root().join("docs/examples/zenoh_client.py");
    let child = tokio::process::Command::new(&python)
        .arg(&script)
        .args([
            "--connect",
            &endpoint,
            "--fleet",
            "pytest",
            "--vehicle",
            "py1",
            "--listen",
            "rs1",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let output = tokio::spawn(child.wait_with_output());

    let ours = Imu {
        header: MsgHeader::new(3_000_000_007, 9),
        specific_force_body_mps2: Vector3 {
            x: 1.5,
            y: -0.125,
            z: -9.7,
        },
        angular_rate_body_radps: Vector3 {
            x: 0.001,
            y: 0.002,
            z: -0.4,
        },
        has_orientation: true,
        ned_from_body: Quaternion::from_yaw(1.0),
    };
    let payload = encode(&ours).unwrap();
    let our_key = keys::telemetry(&fleet, &us, TelemetryKind::Imu);

    let deadline = Instant::now() + Duration::from_secs(30);
    let mut theirs = None;
    while !output.is_finished() && Instant::now() < deadline {
        session.put(&our_key, payload.clone()).await.unwrap();
        if let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(100), subscriber.recv_async()).await
        {
            let key = sample.key_expr().as_str().to_owned();
            let Ok(ParsedKey::Vehicle {
                vehicle: "py1",
                stream: VehicleStream::Telemetry(kind),
                ..
            }) = keys::parse(&key)
            else {
                continue;
            };
            let msg = Telemetry::decode(kind, &sample.payload().to_bytes()).unwrap();
            theirs.get_or_insert(msg);
        }
    }
    let output = output.await.unwrap().unwrap();
    support::assert_success(&output, "python client");

    // What Python sent, decoded by us: the values the example hard-codes.
    let Some(Telemetry::Imu(theirs)) = theirs else {
        panic!("no IMU from python: {theirs:?}")
    };
    assert_eq!(
        theirs.specific_force_body_mps2,
        Vector3 {
            x: 0.25,
            y: -0.5,
            z: -9.80665
        }
    );
    assert_eq!(
        theirs.angular_rate_body_radps,
        Vector3 {
            x: 0.01,
            y: -0.02,
            z: 0.3
        }
    );
    assert!(!theirs.has_orientation);
    assert_eq!(theirs.ned_from_body, Quaternion::IDENTITY);
    assert_eq!(theirs.header.stamp_ns() % 100_000_000, 0);
    assert!(theirs.header.stamp_ns() >= 12_500_000_000);

    // What we sent, decoded by Python.
    let printed: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(printed["key"], our_key.as_str());
    let imu = &printed["imu"];
    assert_eq!(imu["stamp_ns"], 3_000_000_007u64);
    assert_eq!(imu["seq"], 9);
    assert_eq!(
        imu["specific_force_body_mps2"],
        serde_json::json!([1.5, -0.125, -9.7])
    );
    assert_eq!(
        imu["angular_rate_body_radps"],
        serde_json::json!([0.001, 0.002, -0.4])
    );
    assert_eq!(imu["has_orientation"], true);
    let q = ours.ned_from_body;
    assert_eq!(
        imu["ned_from_body"],
        serde_json::json!([q.x, q.y, q.z, q.w])
    );
    session.close().await.unwrap();
}
