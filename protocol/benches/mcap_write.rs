//! MCAP writing: [`McapLog`] (our writer) against `mcap::Writer` with the same settings
//! (zstd level 1, single-threaded, 1 MiB chunks), on one second of the estimator's log at
//! 1000 vehicles: per vehicle 50 IMU, 7 DVL, 10 depth, 10 heading and 10 thruster
//! messages, 2 x 10 estimates and 50 innovations, interleaved across vehicles as they
//! arrive, in memory (no file I/O in either).
//!
//! `cargo bench -p shoal-protocol --bench mcap_write`

// `criterion_group!` defines an undocumented public function.
#![allow(missing_docs)]

use std::collections::BTreeMap;
use std::io::Cursor;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use shoal_protocol::{
    Depth, Dvl, Estimate, Heading, Imu, Innovation, LogOptions, McapLog, Message, MsgHeader,
    ThrusterState, Vector3, encode, schema_text,
};

struct Record {
    topic: String,
    msg_path: &'static str,
    schema: &'static str,
    stamp_ns: u64,
    payload: Vec<u8>,
}

fn record<M: Message>(topic: String, stamp_ns: u64, msg: &M) -> Record {
    Record {
        topic,
        msg_path: M::MSG_PATH,
        schema: schema_text::<M>(),
        stamp_ns,
        payload: encode(msg).expect("encodable"),
    }
}

/// One second of 1000 vehicles' log records, in arrival order.
fn one_second(vehicles: usize) -> Vec<Record> {
    let mut out = Vec::new();
    // 100 ticks of 10 ms; each kind at its rate, each vehicle every tick it is due.
    for tick in 0..100u64 {
        let stamp_ns = tick * 10_000_000;
        for v in 0..vehicles {
            let key = |k: &str| format!("shoal/bench/vehicles/v{v:04}/{k}");
            let h = MsgHeader::new(stamp_ns, tick as u32);
            // Varying values (compressibility like real data, not runs of zeros).
            let x = |k: u64| ((tick * 7919 + v as u64 * 104_729 + k) as f64 * 0.618).sin();
            let vec3 = |k: u64| Vector3 {
                x: x(k),
                y: x(k + 1),
                z: 9.81 + x(k + 2),
            };
            if tick % 2 == 0 {
                let imu = Imu {
                    header: h,
                    specific_force_body_mps2: vec3(1),
                    angular_rate_body_radps: vec3(4),
                    ..Default::default()
                };
                out.push(record(key("telemetry/imu"), stamp_ns, &imu));
                for m in ["kinematic", "dynamic"] {
                    let inn = Innovation {
                        header: h,
                        model: m.into(),
                        innovation: vec![x(10), x(11), x(12)],
                        innovation_covariance: (0..9).map(|k| x(20 + k).abs()).collect(),
                        ..Default::default()
                    };
                    if m == "kinematic" || tick % 4 == 0 {
                        out.push(record(key(&format!("innovation/{m}")), stamp_ns, &inn));
                    }
                }
            }
            if tick % 14 == 0 {
                let dvl = Dvl {
                    header: h,
                    velocity_body_mps: vec3(30),
                    ..Default::default()
                };
                out.push(record(key("telemetry/dvl"), stamp_ns, &dvl));
            }
            if tick % 10 == 0 {
                let depth = Depth {
                    header: h,
                    depth_m: 30.0 + x(40),
                    pressure_pa: 3e5 + x(41),
                    ..Default::default()
                };
                out.push(record(key("telemetry/depth"), stamp_ns, &depth));
                let heading = Heading {
                    header: h,
                    ..Default::default()
                };
                out.push(record(key("telemetry/heading"), stamp_ns, &heading));
                let thrusters = ThrusterState {
                    header: h,
                    rotor_command: (0..8).map(|k| x(50 + k)).collect(),
                    thrust_n: vec![],
                };
                out.push(record(key("telemetry/thrusters"), stamp_ns, &thrusters));
                for m in ["kinematic", "dynamic"] {
                    let mut est = Estimate {
                        header: h,
                        model: m.into(),
                        ..Default::default()
                    };
                    for k in 0..36 {
                        // A 4-DOF filter fills the x, y, z, yaw blocks; the rest stays 0.
                        if k % 7 == 0 || k < 3 {
                            est.odometry.pose.covariance.0[k] = x(60 + k as u64).abs();
                            est.odometry.twist.covariance.0[k] = x(100 + k as u64).abs();
                        }
                    }
                    est.odometry.pose.pose.position.x = 100.0 * x(140);
                    est.odometry.twist.twist.linear = vec3(141);
                    out.push(record(key(&format!("estimate/{m}")), stamp_ns, &est));
                }
            }
        }
    }
    out
}

fn write_ours(records: &[Record]) -> Vec<u8> {
    let mut out = Cursor::new(Vec::with_capacity(1 << 24));
    let mut log = McapLog::new(&mut out, LogOptions::default()).unwrap();
    for r in records {
        log.write_payload(&r.topic, r.msg_path, r.stamp_ns, r.stamp_ns, &r.payload)
            .unwrap();
    }
    log.finish().unwrap();
    out.into_inner()
}

fn write_with_the_mcap_crate(records: &[Record]) -> Vec<u8> {
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .compression_threads(0)
        .chunk_size(Some(1 << 20))
        .create(Cursor::new(Vec::with_capacity(1 << 24)))
        .unwrap();
    // What `McapLog` did on top of the crate: a topic -> channel map.
    let mut schemas = BTreeMap::new();
    let mut channels = std::collections::HashMap::new();
    let mut sequences = std::collections::HashMap::new();
    for r in records {
        let id = match channels.get(r.topic.as_str()) {
            Some(id) => *id,
            None => {
                let schema = match schemas.get(r.msg_path) {
                    Some(id) => *id,
                    None => {
                        let id = w.add_schema(r.msg_path, "ros2msg", r.schema.as_bytes());
                        let id = id.unwrap();
                        schemas.insert(r.msg_path, id);
                        id
                    }
                };
                let id = w
                    .add_channel(schema, &r.topic, "cdr", &BTreeMap::new())
                    .unwrap();
                channels.insert(r.topic.as_str(), id);
                id
            }
        };
        let seq: &mut u32 = sequences.entry(id).or_default();
        let header = mcap::records::MessageHeader {
            channel_id: id,
            sequence: *seq,
            log_time: r.stamp_ns,
            publish_time: r.stamp_ns,
        };
        *seq += 1;
        w.write_to_known_channel(&header, &r.payload).unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

fn bench(c: &mut Criterion) {
    let records = one_second(1000);
    let bytes: usize = records.iter().map(|r| r.payload.len()).sum();
    println!(
        "{} records, {:.1} MB of payload, {} channels",
        records.len(),
        bytes as f64 / 1e6,
        records
            .iter()
            .map(|r| r.topic.as_str())
            .collect::<std::collections::HashSet<_>>()
            .len()
    );
    let mut group = c.benchmark_group("mcap_write");
    group.sample_size(10);
    group.throughput(Throughput::Elements(records.len() as u64));
    let (ours, theirs) = (write_ours(&records), write_with_the_mcap_crate(&records));
    println!(
        "file size: McapLog {:.2} MB, mcap::Writer {:.2} MB",
        ours.len() as f64 / 1e6,
        theirs.len() as f64 / 1e6
    );
    group.bench_function("mcap_log", |b| b.iter(|| write_ours(&records)));
    group.bench_function("mcap_crate_writer", |b| {
        b.iter(|| write_with_the_mcap_crate(&records))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
