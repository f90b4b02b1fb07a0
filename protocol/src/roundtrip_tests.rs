//! Property tests: every message survives encode/decode unchanged, and no byte string makes
//! a decoder panic.

use proptest::prelude::*;

use crate::TelemetryKind;
use crate::codec::{DecodeError, Message, ValidationError, decode, encode};
use crate::messages::*;
use crate::telemetry::Telemetry;

fn finite() -> impl Strategy<Value = f64> {
    prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO
}

fn sigma() -> impl Strategy<Value = f64> {
    0.0..1e3f64
}

fn time() -> impl Strategy<Value = Time> {
    (any::<i32>(), 0u32..1_000_000_000).prop_map(|(sec, nanosec)| Time { sec, nanosec })
}

fn header() -> impl Strategy<Value = MsgHeader> {
    (time(), any::<u32>()).prop_map(|(stamp, seq)| MsgHeader { stamp, seq })
}

fn vec3() -> impl Strategy<Value = Vector3> {
    (finite(), finite(), finite()).prop_map(|(x, y, z)| Vector3 { x, y, z })
}

fn point() -> impl Strategy<Value = Point> {
    (finite(), finite(), finite()).prop_map(|(x, y, z)| Point { x, y, z })
}

fn quat() -> impl Strategy<Value = Quaternion> {
    (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64, 0.1..1.0f64).prop_map(|(x, y, z, w)| {
        let n = (x * x + y * y + z * z + w * w).sqrt();
        Quaternion {
            x: x / n,
            y: y / n,
            z: z / n,
            w: w / n,
        }
    })
}

fn text() -> impl Strategy<Value = String> {
    "[a-z0-9_/ ]{0,40}"
}

fn cov6() -> impl Strategy<Value = Covariance6> {
    prop::collection::vec(finite(), 36).prop_map(|v| Covariance6(v.try_into().unwrap()))
}

fn imu() -> impl Strategy<Value = Imu> {
    (header(), vec3(), vec3(), any::<bool>(), quat()).prop_map(|(header, f, w, has, q)| Imu {
        header,
        specific_force_body_mps2: f,
        angular_rate_body_radps: w,
        has_orientation: has,
        ned_from_body: q,
    })
}

fn dvl() -> impl Strategy<Value = Dvl> {
    (header(), vec3(), any::<bool>(), sigma()).prop_map(|(header, v, lock, s)| Dvl {
        header,
        velocity_body_mps: v,
        bottom_lock: lock,
        velocity_sigma_mps: s,
    })
}

fn depth() -> impl Strategy<Value = Depth> {
    (header(), finite(), finite(), sigma()).prop_map(|(header, p, d, s)| Depth {
        header,
        pressure_pa: p,
        depth_m: d,
        depth_sigma_m: s,
    })
}

fn heading() -> impl Strategy<Value = Heading> {
    (
        header(),
        -std::f64::consts::PI..=std::f64::consts::PI,
        sigma(),
    )
        .prop_map(|(header, y, s)| Heading {
            header,
            yaw_rad: y,
            yaw_sigma_rad: s,
        })
}

fn fix() -> impl Strategy<Value = PositionFix> {
    (header(), 0u8..2, point(), prop::collection::vec(sigma(), 9)).prop_map(
        |(header, src, p, c)| PositionFix {
            header,
            source: src,
            position_ned_m: p,
            covariance_ned_m2: c.try_into().unwrap(),
        },
    )
}

fn thrusters() -> impl Strategy<Value = ThrusterState> {
    (
        header(),
        prop::collection::vec(finite(), 0..=MAX_THRUSTERS),
        any::<bool>(),
    )
        .prop_map(|(header, cmd, with_thrust)| ThrusterState {
            header,
            thrust_n: if with_thrust {
                cmd.iter().map(|x| x * 0.5).collect()
            } else {
                Vec::new()
            },
            rotor_command: cmd,
        })
}

fn truth() -> impl Strategy<Value = GroundTruth> {
    (header(), point(), quat(), vec3(), vec3(), vec3()).prop_map(|(header, p, q, v, w, c)| {
        GroundTruth {
            header,
            position_ned_m: p,
            ned_from_body: q,
            velocity_body_mps: v,
            angular_rate_body_radps: w,
            current_ned_mps: c,
        }
    })
}

fn reference() -> impl Strategy<Value = ReferencePath> {
    (
        header(),
        text(),
        prop::collection::vec((finite(), finite(), finite()), 0..50),
    )
        .prop_map(|(header, course, pts)| ReferencePath {
            header,
            course,
            north_m: pts.iter().map(|p| p.0).collect(),
            east_m: pts.iter().map(|p| p.1).collect(),
            down_m: pts.iter().map(|p| p.2).collect(),
        })
}

fn odometry() -> impl Strategy<Value = Odometry> {
    (
        time(),
        text(),
        text(),
        point(),
        quat(),
        cov6(),
        vec3(),
        vec3(),
        cov6(),
    )
        .prop_map(|(stamp, frame_id, child, p, q, pc, l, a, tc)| Odometry {
            header: Header { stamp, frame_id },
            child_frame_id: child,
            pose: PoseWithCovariance {
                pose: Pose {
                    position: p,
                    orientation: q,
                },
                covariance: pc,
            },
            twist: TwistWithCovariance {
                twist: Twist {
                    linear: l,
                    angular: a,
                },
                covariance: tc,
            },
        })
}

fn estimate() -> impl Strategy<Value = Estimate> {
    (
        header(),
        text(),
        odometry(),
        any::<bool>(),
        finite(),
        finite(),
    )
        .prop_map(|(header, model, odometry, has, n, e)| Estimate {
            header,
            model,
            odometry,
            has_current: has,
            current_north_mps: n,
            current_east_mps: e,
        })
}

fn coefficients() -> impl Strategy<Value = Coefficients> {
    (
        header(),
        prop::collection::vec((text(), finite(), sigma(), 0u8..3), 0..20),
        any::<u32>(),
        any::<bool>(),
    )
        .prop_map(|(header, rows, window_rows, adopted)| Coefficients {
            header,
            names: rows.iter().map(|r| r.0.clone()).collect(),
            values: rows.iter().map(|r| r.1).collect(),
            std_devs: rows.iter().map(|r| r.2).collect(),
            status: rows.iter().map(|r| r.3).collect(),
            window_rows,
            adopted,
        })
}

fn vehicle_stats() -> impl Strategy<Value = VehicleStatistics> {
    (header(), any::<[u64; 9]>(), sigma(), sigma()).prop_map(|(header, c, p50, p99)| {
        VehicleStatistics {
            header,
            messages: c[0],
            accepted: c[1],
            gated: c[2],
            invalid: c[3],
            late_dropped: c[4],
            late_applied: c[5],
            latency_p50_ms: p50,
            latency_p99_ms: p99,
            rejected_stamp: c[6],
            duplicates: c[7],
            clock_resets: c[8],
        }
    })
}

fn estimator_stats() -> impl Strategy<Value = EstimatorStatistics> {
    (
        header(),
        text(),
        any::<u32>(),
        any::<[u64; 15]>(),
        any::<u32>(),
    )
        .prop_map(
            |(header, instance, vehicles, c, queue_depth)| EstimatorStatistics {
                header,
                instance,
                vehicles,
                received: c[0],
                decoded: c[1],
                rejected_key: c[2],
                rejected_truncated: c[3],
                rejected_encapsulation: c[4],
                rejected_oversize: c[5],
                rejected_non_finite: c[6],
                rejected_invalid: c[7],
                dropped_overflow: c[8],
                dropped_late: c[9],
                queue_depth,
                rejected_stamp: c[10],
                dropped_duplicate: c[11],
                clock_resets: c[12],
                dropped_refused: c[13],
                log_errors: c[14],
            },
        )
}

fn innovation() -> impl Strategy<Value = Innovation> {
    (
        header(),
        text(),
        0u8..5,
        prop::collection::vec(finite(), 1..=MAX_INNOVATION_DIM),
        sigma(),
        any::<bool>(),
    )
        .prop_flat_map(|(header, model, kind, y, nis, gated)| {
            let n = y.len();
            (
                Just((header, model, kind, y, nis, gated)),
                prop::collection::vec(finite(), n * n),
                prop::collection::vec(sigma(), n),
            )
        })
        .prop_map(|((header, model, kind, y, nis, gated), mut s, diag)| {
            let n = y.len();
            for (i, d) in diag.into_iter().enumerate() {
                s[i * n + i] = d;
            }
            Innovation {
                header,
                model,
                kind,
                innovation: y,
                innovation_covariance: s,
                nis,
                gated,
            }
        })
}

fn roundtrip<M: Message + PartialEq + std::fmt::Debug>(msg: &M) -> Result<(), TestCaseError> {
    let bytes = encode(msg).map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert_eq!(&bytes[..4], &[0u8, 1, 0, 0][..]);
    let back: M = decode(&bytes).map_err(|e| TestCaseError::fail(e.to_string()))?;
    prop_assert_eq!(&back, msg);
    // Every strict prefix is truncated, never a panic and never a success.
    for cut in [bytes.len() - 1, bytes.len() / 2, 5] {
        if cut < bytes.len() {
            prop_assert!(decode::<M>(&bytes[..cut]).is_err());
        }
    }
    Ok(())
}

proptest! {
    #[test] fn imu_roundtrips(m in imu()) { roundtrip(&m)?; }
    #[test] fn dvl_roundtrips(m in dvl()) { roundtrip(&m)?; }
    #[test] fn depth_roundtrips(m in depth()) { roundtrip(&m)?; }
    #[test] fn heading_roundtrips(m in heading()) { roundtrip(&m)?; }
    #[test] fn fix_roundtrips(m in fix()) { roundtrip(&m)?; }
    #[test] fn thrusters_roundtrip(m in thrusters()) { roundtrip(&m)?; }
    #[test] fn truth_roundtrips(m in truth()) { roundtrip(&m)?; }
    #[test] fn reference_roundtrips(m in reference()) { roundtrip(&m)?; }
    #[test] fn odometry_roundtrips(m in odometry()) { roundtrip(&m)?; }
    #[test] fn estimate_roundtrips(m in estimate()) { roundtrip(&m)?; }
    #[test] fn coefficients_roundtrip(m in coefficients()) { roundtrip(&m)?; }
    #[test] fn vehicle_stats_roundtrip(m in vehicle_stats()) { roundtrip(&m)?; }
    #[test] fn estimator_stats_roundtrip(m in estimator_stats()) { roundtrip(&m)?; }
    #[test] fn innovation_roundtrips(m in innovation()) { roundtrip(&m)?; }

    #[test]
    fn telemetry_enum_roundtrips(m in prop_oneof![
        imu().prop_map(Telemetry::Imu),
        dvl().prop_map(Telemetry::Dvl),
        depth().prop_map(Telemetry::Depth),
        heading().prop_map(Telemetry::Heading),
        fix().prop_map(Telemetry::Fix),
        thrusters().prop_map(Telemetry::Thrusters),
    ]) {
        let mut buf = Vec::new();
        m.encode_into(&mut buf).unwrap();
        prop_assert_eq!(Telemetry::decode(m.kind(), &buf).unwrap(), m);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        for kind in TelemetryKind::ALL {
            let _ = Telemetry::decode(kind, &bytes);
        }
        let _ = decode::<Estimate>(&bytes);
        let _ = decode::<Coefficients>(&bytes);
        let _ = decode::<ReferencePath>(&bytes);
        let _ = decode::<GroundTruth>(&bytes);
        let _ = decode::<EstimatorStatistics>(&bytes);
        let _ = decode::<VehicleStatistics>(&bytes);
        let _ = decode::<Odometry>(&bytes);
        let _ = decode::<Innovation>(&bytes);
    }
}

fn sample_imu() -> Imu {
    Imu {
        header: MsgHeader::new(1_500_000_000, 3),
        specific_force_body_mps2: Vector3 {
            x: 0.1,
            y: -0.2,
            z: -9.81,
        },
        angular_rate_body_radps: Vector3 {
            x: 0.0,
            y: 0.01,
            z: 0.2,
        },
        has_orientation: true,
        ned_from_body: Quaternion::from_yaw(0.5),
    }
}

#[test]
fn imu_wire_layout_is_the_documented_one() {
    // docs/protocol.md documents this exact layout for hand-written clients.
    let bytes = encode(&sample_imu()).unwrap();
    assert_eq!(bytes.len(), 4 + 12 + 4 + 48 + 1 + 7 + 32);
    assert_eq!(&bytes[4..8], &1i32.to_le_bytes());
    assert_eq!(&bytes[8..12], &500_000_000u32.to_le_bytes());
    assert_eq!(&bytes[12..16], &3u32.to_le_bytes());
    // uint32 seq ends at offset 12 of the CDR body, so the first float64 is padded to 16.
    assert_eq!(&bytes[16..20], &[0, 0, 0, 0]);
    assert_eq!(&bytes[20..28], &0.1f64.to_le_bytes());
    assert_eq!(bytes[68], 1);
    assert_eq!(&bytes[76..84], &0.0f64.to_le_bytes());
}

#[test]
fn typed_errors_for_each_kind_of_bad_input() {
    let good = encode(&sample_imu()).unwrap();

    assert!(matches!(
        decode::<Imu>(&good[..good.len() - 8]),
        Err(DecodeError::Truncated { .. })
    ));
    assert!(matches!(
        decode::<Imu>(&[]),
        Err(DecodeError::Encapsulation { .. })
    ));
    assert!(matches!(
        decode::<Imu>(&[0, 1]),
        Err(DecodeError::Encapsulation { .. })
    ));

    let mut be = good.clone();
    be[1] = 0x00; // CDR_BE
    assert!(matches!(
        decode::<Imu>(&be),
        Err(DecodeError::Encapsulation {
            header: [0, 0, 0, 0]
        })
    ));

    let mut trailing = good.clone();
    trailing.extend_from_slice(&[0xde, 0xad]);
    assert!(matches!(
        decode::<Imu>(&trailing),
        Err(DecodeError::TrailingBytes { count: 2 })
    ));
    let mut padded = good.clone();
    padded.extend_from_slice(&[0, 0]);
    assert_eq!(
        decode::<Imu>(&padded).unwrap(),
        sample_imu(),
        "alignment padding is accepted"
    );

    let huge = vec![0u8; crate::MAX_PAYLOAD_BYTES + 1];
    assert!(matches!(
        decode::<Imu>(&huge),
        Err(DecodeError::Oversize { .. })
    ));

    let mut nan = good.clone();
    nan[20..28].copy_from_slice(&f64::NAN.to_le_bytes());
    let err = decode::<Imu>(&nan).unwrap_err();
    assert!(matches!(
        err,
        DecodeError::Invalid(ValidationError::NonFinite {
            field: "specific_force_body_mps2"
        })
    ));
    assert_eq!(err.reason(), crate::RejectReason::NonFinite);

    let mut bad_bool = good.clone();
    bad_bool[68] = 7;
    assert!(matches!(
        decode::<Imu>(&bad_bool),
        Err(DecodeError::Malformed(_))
    ));

    let mut bad_nanos = good.clone();
    bad_nanos[8..12].copy_from_slice(&2_000_000_000u32.to_le_bytes());
    assert!(matches!(
        decode::<Imu>(&bad_nanos),
        Err(DecodeError::Invalid(ValidationError::InvalidValue { .. }))
    ));

    let mut fix = PositionFix {
        header: MsgHeader::new(0, 0),
        source: 1,
        ..Default::default()
    };
    let mut bytes = encode(&fix).unwrap();
    bytes[16] = 9; // source byte right after the header
    assert!(matches!(
        decode::<PositionFix>(&bytes),
        Err(DecodeError::Invalid(ValidationError::InvalidEnum {
            field: "source",
            value: 9
        }))
    ));
    fix.source = 5;
    assert!(encode(&fix).is_err(), "invalid messages are not encoded");

    // A sequence length prefix far beyond the payload: truncated, no huge allocation.
    let mut thr = encode(&ThrusterState {
        header: MsgHeader::new(0, 0),
        rotor_command: vec![1.0, 2.0],
        thrust_n: vec![],
    })
    .unwrap();
    thr[16..20].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(
        decode::<ThrusterState>(&thr),
        Err(DecodeError::Truncated { .. })
    ));

    // A well-formed but too long sequence: oversize.
    let long = ThrusterState {
        header: MsgHeader::new(0, 0),
        rotor_command: vec![0.0; MAX_THRUSTERS + 1],
        thrust_n: vec![],
    };
    let bytes = cdr_body(&long);
    let err = decode::<ThrusterState>(&bytes).unwrap_err();
    assert_eq!(err.reason(), crate::RejectReason::Oversize);
}

#[test]
fn innovation_validation() {
    let good = Innovation {
        header: MsgHeader::new(5, 1),
        model: "dynamic".into(),
        kind: InnovationKind::Position.to_wire(),
        innovation: vec![0.5, -0.25],
        innovation_covariance: vec![1.0, 0.1, 0.1, 2.0],
        nis: 0.3,
        gated: false,
    };
    assert_eq!(decode::<Innovation>(&encode(&good).unwrap()).unwrap(), good);
    assert_eq!(good.kind().unwrap(), InnovationKind::Position);
    assert_eq!(good.variance(1), 2.0);
    for k in InnovationKind::ALL {
        assert_eq!(InnovationKind::from_wire(k.to_wire()).unwrap(), k);
    }
    let invalid = |f: &dyn Fn(&mut Innovation)| {
        let mut m = good.clone();
        f(&mut m);
        m.validate().unwrap_err()
    };
    assert!(matches!(
        invalid(&|m| m.kind = 5),
        ValidationError::InvalidEnum {
            field: "kind",
            value: 5
        }
    ));
    assert!(matches!(
        invalid(&|m| m.innovation.clear()),
        ValidationError::InvalidValue {
            field: "innovation",
            ..
        }
    ));
    assert!(matches!(
        invalid(&|m| m.innovation = vec![0.0; 4]),
        ValidationError::TooLong {
            field: "innovation",
            ..
        }
    ));
    assert!(matches!(
        invalid(&|m| m.innovation_covariance.pop().map(drop).unwrap_or(())),
        ValidationError::InvalidValue {
            field: "innovation_covariance",
            ..
        }
    ));
    assert!(matches!(
        invalid(&|m| m.innovation_covariance[3] = -1.0),
        ValidationError::InvalidValue {
            field: "innovation_covariance",
            ..
        }
    ));
    assert!(matches!(
        invalid(&|m| m.nis = f64::NAN),
        ValidationError::NonFinite { field: "nis" }
    ));
    assert!(matches!(
        invalid(&|m| m.nis = -1.0),
        ValidationError::InvalidValue { field: "nis", .. }
    ));
}

/// Encodes without validation, to build inputs a correct encoder refuses to produce.
fn cdr_body<M: Message>(msg: &M) -> Vec<u8> {
    let mut out = crate::ENCAPSULATION_CDR_LE.to_vec();
    cdr_encoding::to_writer::<M, byteorder::LittleEndian, _>(&mut out, msg).unwrap();
    out
}

#[test]
fn mutated_buffers_never_panic() {
    // Deterministic xorshift so that a failure reproduces.
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut rand = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let seeds: Vec<(TelemetryKind, Vec<u8>)> = vec![
        (TelemetryKind::Imu, encode(&sample_imu()).unwrap()),
        (
            TelemetryKind::Thrusters,
            encode(&ThrusterState {
                header: MsgHeader::new(9, 1),
                rotor_command: vec![10.0; 8],
                thrust_n: vec![3.0; 8],
            })
            .unwrap(),
        ),
        (TelemetryKind::Fix, encode(&PositionFix::default()).unwrap()),
        (TelemetryKind::Dvl, encode(&Dvl::default()).unwrap()),
    ];
    let mut decoded_ok = 0;
    for i in 0..4000 {
        let (_, seed) = &seeds[i % seeds.len()];
        let mut buf = seed.clone();
        match rand() % 4 {
            0 => {
                let n = 1 + (rand() % 4) as usize;
                for _ in 0..n {
                    let at = (rand() as usize) % buf.len();
                    buf[at] = rand() as u8;
                }
            }
            1 => buf.truncate((rand() as usize) % (buf.len() + 1)),
            2 => buf.extend((0..(rand() % 16)).map(|_| rand() as u8)),
            _ => buf = (0..(rand() % 200)).map(|_| rand() as u8).collect(),
        }
        for kind in TelemetryKind::ALL {
            if Telemetry::decode(kind, &buf).is_ok() {
                decoded_ok += 1;
            }
        }
    }
    // Some single-byte mutations land in value bytes and still decode: the decoders are
    // exercised on both paths, not just rejecting everything at the header.
    assert!(
        decoded_ok > 100,
        "only {decoded_ok} mutated buffers decoded"
    );
}

/// Whether our quaternion and nalgebra's agree component by component to 1e-12.
fn same_quaternion(q: &Quaternion, r: &nalgebra::UnitQuaternion<f64>) -> bool {
    (q.w - r.w).abs() < 1e-12
        && (q.x - r.i).abs() < 1e-12
        && (q.y - r.j).abs() < 1e-12
        && (q.z - r.k).abs() < 1e-12
}

proptest! {
    /// `from_yaw_pitch` is nalgebra's ZYX Euler rotation with zero roll, and `yaw_rad`
    /// reads the yaw back.
    #[test]
    fn yaw_pitch_quaternion_matches_nalgebra(yaw in -3.1..3.1f64, pitch in -1.5..1.5f64) {
        let q = Quaternion::from_yaw_pitch(yaw, pitch);
        let r = nalgebra::UnitQuaternion::from_euler_angles(0.0, pitch, yaw);
        prop_assert!(same_quaternion(&q, &r), "{q:?} vs {r:?}");
        prop_assert!((q.yaw_rad() - yaw).abs() < 1e-9);
        prop_assert_eq!(Quaternion::from_yaw_pitch(yaw, 0.0), Quaternion::from_yaw(yaw));
    }

    /// `from_euler_zyx` is nalgebra's ZYX Euler rotation.
    #[test]
    fn euler_quaternion_matches_nalgebra(
        roll in -3.1..3.1f64,
        pitch in -1.5..1.5f64,
        yaw in -3.1..3.1f64,
    ) {
        let q = Quaternion::from_euler_zyx(roll, pitch, yaw);
        let r = nalgebra::UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        prop_assert!(same_quaternion(&q, &r), "{q:?} vs {r:?}");
        prop_assert!((q.yaw_rad() - yaw).abs() < 1e-9);
    }
}
