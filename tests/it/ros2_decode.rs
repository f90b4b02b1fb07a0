//! Independent decoding: every message type is written with our CDR codec into an MCAP file
//! whose schemas are the `.msg` texts, then decoded by Python's `mcap-ros2-support` from
//! those texts alone. Every field must match what we encoded.

use crate::support;

use std::collections::BTreeMap;
use std::io::BufWriter;

use serde::Serialize;
use shoal_protocol::*;

/// Deterministic values that differ field by field, so a swapped or shifted field shows.
struct Values(u64);

impl Values {
    fn f(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 200.0
    }
    fn pos(&mut self) -> f64 {
        self.f().abs()
    }
    fn v3(&mut self) -> Vector3 {
        Vector3 {
            x: self.f(),
            y: self.f(),
            z: self.f(),
        }
    }
    fn p3(&mut self) -> Point {
        Point {
            x: self.f(),
            y: self.f(),
            z: self.f(),
        }
    }
    fn q(&mut self) -> Quaternion {
        let (x, y, z, w) = (self.f(), self.f(), self.f(), self.f());
        let n = (x * x + y * y + z * z + w * w).sqrt();
        Quaternion {
            x: x / n,
            y: y / n,
            z: z / n,
            w: w / n,
        }
    }
    fn header(&mut self, i: u32) -> MsgHeader {
        MsgHeader::new(1_700_000_000_123_456_789 + u64::from(i) * 1_000_003, 41 + i)
    }
    fn cov6(&mut self) -> Covariance6 {
        Covariance6(std::array::from_fn(|_| self.f()))
    }
}

struct Encoded {
    msg_path: &'static str,
    schema: &'static str,
    topic: String,
    payloads: Vec<Vec<u8>>,
    expected: Vec<serde_json::Value>,
}

fn collect<M: Message + Serialize>(msgs: Vec<M>) -> Encoded {
    Encoded {
        msg_path: M::MSG_PATH,
        schema: schema_text::<M>(),
        topic: format!("/{}", M::MSG_PATH),
        payloads: msgs
            .iter()
            .map(|m| encode(m).expect("valid sample"))
            .collect(),
        expected: msgs
            .iter()
            .map(|m| serde_json::to_value(m).unwrap())
            .collect(),
    }
}

fn samples() -> Vec<Encoded> {
    let mut r = Values(7);
    let n = 3u32;
    let mut out = Vec::new();
    out.push(collect(
        (0..n)
            .map(|i| Imu {
                header: r.header(i),
                specific_force_body_mps2: r.v3(),
                angular_rate_body_radps: r.v3(),
                has_orientation: i % 2 == 0,
                ned_from_body: r.q(),
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| Dvl {
                header: r.header(i),
                velocity_body_mps: r.v3(),
                bottom_lock: i != 1,
                velocity_sigma_mps: r.pos(),
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| Depth {
                header: r.header(i),
                pressure_pa: r.f(),
                depth_m: r.f(),
                depth_sigma_m: r.pos(),
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| Heading {
                header: r.header(i),
                yaw_rad: r.f() / 100.0,
                yaw_sigma_rad: r.pos(),
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| PositionFix {
                header: r.header(i),
                source: (i % 2) as u8,
                position_ned_m: r.p3(),
                covariance_ned_m2: std::array::from_fn(|_| r.pos()),
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| ThrusterState {
                header: r.header(i),
                rotor_command: (0..8).map(|_| r.f()).collect(),
                thrust_n: if i == 0 {
                    vec![]
                } else {
                    (0..8).map(|_| r.f()).collect()
                },
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| GroundTruth {
                header: r.header(i),
                position_ned_m: r.p3(),
                ned_from_body: r.q(),
                velocity_body_mps: r.v3(),
                angular_rate_body_radps: r.v3(),
                current_ned_mps: r.v3(),
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| {
                let len = 5 * i as usize;
                ReferencePath {
                    header: r.header(i),
                    course: format!("be{i}"),
                    north_m: (0..len).map(|_| r.f()).collect(),
                    east_m: (0..len).map(|_| r.f()).collect(),
                    down_m: (0..len).map(|_| r.f()).collect(),
                }
            })
            .collect(),
    ));
    let odometry = |r: &mut Values, i: u32| Odometry {
        header: Header {
            stamp: Time::from_ns(u64::from(i) * 7_000_000_001),
            frame_id: "ned".into(),
        },
        child_frame_id: format!("rov{i}/base_link"),
        pose: PoseWithCovariance {
            pose: Pose {
                position: r.p3(),
                orientation: r.q(),
            },
            covariance: r.cov6(),
        },
        twist: TwistWithCovariance {
            twist: Twist {
                linear: r.v3(),
                angular: r.v3(),
            },
            covariance: r.cov6(),
        },
    };
    out.push(collect((0..n).map(|i| odometry(&mut r, i)).collect()));
    out.push(collect(
        (0..n)
            .map(|i| Estimate {
                header: r.header(i),
                model: ["kinematic", "dynamic", "neural"][i as usize].into(),
                odometry: odometry(&mut r, i),
                has_current: i == 2,
                current_north_mps: r.f(),
                current_east_mps: r.f(),
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| {
                let names: Vec<String> = (0..(4 + i)).map(|k| format!("X_{k}")).collect();
                Coefficients {
                    header: r.header(i),
                    values: names.iter().map(|_| r.f()).collect(),
                    std_devs: names.iter().map(|_| r.pos()).collect(),
                    status: (0..names.len()).map(|k| (k % 3) as u8).collect(),
                    names,
                    window_rows: 1000 + i,
                    adopted: i == 1,
                }
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| {
                let dim = 1 + i as usize; // 1-, 2- and 3-element innovations
                Innovation {
                    header: r.header(i),
                    model: ["kinematic", "dynamic", "neural"][i as usize].into(),
                    kind: [0u8, 4, 3][i as usize],
                    innovation: (0..dim).map(|_| r.f()).collect(),
                    innovation_covariance: (0..dim * dim).map(|_| r.pos()).collect(),
                    nis: r.pos(),
                    gated: i == 1,
                }
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| VehicleStatistics {
                header: r.header(i),
                messages: 1 << 40 | u64::from(i),
                accepted: 2,
                gated: 3,
                invalid: 4,
                late_dropped: 5,
                late_applied: 6,
                latency_p50_ms: r.pos(),
                latency_p99_ms: r.pos(),
                rejected_stamp: 7,
                duplicates: 8,
                clock_resets: 9,
            })
            .collect(),
    ));
    out.push(collect(
        (0..n)
            .map(|i| EstimatorStatistics {
                header: r.header(i),
                instance: format!("est-{i}"),
                vehicles: 1000 + i,
                received: 11,
                decoded: 12,
                rejected_key: 13,
                rejected_truncated: 14,
                rejected_encapsulation: 15,
                rejected_oversize: 16,
                rejected_non_finite: 17,
                rejected_invalid: 18,
                dropped_overflow: 19,
                dropped_late: u64::MAX - u64::from(i),
                queue_depth: 20,
                rejected_stamp: 21,
                dropped_duplicate: 22,
                clock_resets: 23,
                dropped_refused: 24,
                log_errors: 25,
            })
            .collect(),
    ));
    out
}

#[test]
fn python_mcap_ros2_decodes_every_message_type_from_the_msg_text() {
    let dir = support::temp_dir("ros2-decode");
    let mcap_path = dir.join("all_types.mcap");
    let json_path = dir.join("expected.json");
    let samples = samples();

    let file = std::fs::File::create(&mcap_path).unwrap();
    let mut writer = mcap::Writer::new(BufWriter::new(file)).unwrap();
    let mut expected = BTreeMap::new();
    let mut schemas_seen = 0;
    for s in &samples {
        let schema_id = writer
            .add_schema(&ros2_type_name(s.msg_path), "ros2msg", s.schema.as_bytes())
            .unwrap();
        let channel = writer
            .add_channel(schema_id, &s.topic, "cdr", &BTreeMap::new())
            .unwrap();
        for (i, payload) in s.payloads.iter().enumerate() {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: i as u32,
                log_time: 1000 + i as u64,
                publish_time: 1000 + i as u64,
            };
            writer.write_to_known_channel(&header, payload).unwrap();
        }
        expected.insert(s.topic.clone(), s.expected.clone());
        schemas_seen += 1;
    }
    writer.finish().unwrap();
    drop(writer);
    std::fs::write(&json_path, serde_json::to_vec_pretty(&expected).unwrap()).unwrap();
    assert_eq!(schemas_seen, 14, "every message type is covered");

    let script = support::repo_root().join("tests/python/decode_mcap.py");
    let out = support::run_python(
        &script,
        &[mcap_path.to_str().unwrap(), json_path.to_str().unwrap()],
    );
    assert!(
        out.contains("matched 42 messages of 14 types"),
        "python said: {out}"
    );
}
