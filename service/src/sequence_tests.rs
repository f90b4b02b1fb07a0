//! Arbitrary telemetry sequences (kinds, stamps far ahead, behind, zero or repeated, odd
//! values) fed to one vehicle's pipeline: it must never panic, its estimates stay finite,
//! and the stamp screen's counters add up.

use std::sync::Arc;

use shoal_protocol::{
    Depth, Dvl, Heading, Imu, MsgHeader, Point, PositionFix, Telemetry, TelemetryKind,
    ThrusterState, Vector3, VehicleDescription,
};

use crate::pipeline::{ModelKind, PipelineConfig, PipelineOutput, VehiclePipeline};

/// Deterministic xorshift, so that a failure reproduces.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Mostly ordinary values, sometimes extreme ones.
    fn value(&mut self) -> f64 {
        match self.next() % 16 {
            0 => 1e300,
            1 => -1e300,
            2 => 0.0,
            3 => f64::MIN_POSITIVE,
            _ => (self.next() % 20_001) as f64 / 1000.0 - 10.0,
        }
    }

    fn vector(&mut self) -> Vector3 {
        Vector3 {
            x: self.value(),
            y: self.value(),
            z: self.value(),
        }
    }
}

/// A stamp near the run's clock, or a jump, a zero, a repeat.
fn stamp(rng: &mut Rng, clock_ns: &mut u64, last_ns: u64) -> u64 {
    match rng.next() % 40 {
        0 => 0,
        1 => i32::MAX as u64 * 1_000_000_000,
        2 => last_ns,
        3 => clock_ns.saturating_sub(rng.next() % 60_000_000_000),
        4 => *clock_ns + rng.next() % 120_000_000_000,
        _ => {
            *clock_ns += rng.next() % 40_000_000;
            *clock_ns
        }
    }
}

fn message(rng: &mut Rng, kind: TelemetryKind, header: MsgHeader) -> Telemetry {
    match kind {
        TelemetryKind::Imu => Telemetry::Imu(Imu {
            header,
            specific_force_body_mps2: rng.vector(),
            angular_rate_body_radps: rng.vector(),
            ..Imu::default()
        }),
        TelemetryKind::Dvl => Telemetry::Dvl(Dvl {
            header,
            velocity_body_mps: rng.vector(),
            bottom_lock: !rng.next().is_multiple_of(4),
            velocity_sigma_mps: rng.value().abs(),
        }),
        TelemetryKind::Depth => Telemetry::Depth(Depth {
            header,
            pressure_pa: rng.value().abs() * 1e5,
            depth_m: rng.value(),
            depth_sigma_m: rng.value().abs(),
        }),
        TelemetryKind::Heading => Telemetry::Heading(Heading {
            header,
            yaw_rad: rng.value(),
            yaw_sigma_rad: rng.value().abs(),
        }),
        TelemetryKind::Fix => {
            let s = rng.value().abs();
            Telemetry::Fix(PositionFix {
                header,
                source: (rng.next() % 2) as u8,
                position_ned_m: Point {
                    x: rng.value() * 10.0,
                    y: rng.value() * 10.0,
                    z: rng.value(),
                },
                covariance_ned_m2: [s, 0.0, 0.0, 0.0, s, 0.0, 0.0, 0.0, s],
            })
        }
        TelemetryKind::Thrusters => {
            let n = (rng.next() % 10) as usize;
            Telemetry::Thrusters(ThrusterState {
                header,
                rotor_command: (0..n).map(|_| rng.value() * 100.0).collect(),
                thrust_n: Vec::new(),
            })
        }
    }
}

#[test]
fn arbitrary_message_sequences_never_panic_and_estimates_stay_finite() {
    let description = Arc::new(VehicleDescription::builtin_or_file("rexrov").unwrap());
    let config = PipelineConfig {
        models: vec![
            ModelKind::Kinematic,
            ModelKind::KinematicIns,
            ModelKind::Dynamic,
        ],
        ..PipelineConfig::default()
    };
    let mut out = Vec::new();
    let mut estimates = 0u64;
    for seed in 1..=8u64 {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15 ^ seed);
        let mut pipeline = VehiclePipeline::new(
            shoal_protocol::Id::new("v").unwrap(),
            description.clone(),
            &config,
        )
        .unwrap();
        let (mut clock_ns, mut last_ns, mut receive_ns) = (1_000_000_000u64, 0u64, 0u64);
        let mut screened = 0u64;
        for seq in 0..3000u32 {
            let kind = TelemetryKind::ALL[(rng.next() % 6) as usize];
            let stamp_ns = stamp(&mut rng, &mut clock_ns, last_ns);
            last_ns = stamp_ns;
            receive_ns += rng.next() % 30_000_000;
            let msg = message(&mut rng, kind, MsgHeader::new(stamp_ns, seq % 50));
            // Only what the decoder lets through reaches a pipeline.
            let mut bytes = Vec::new();
            if msg.encode_into(&mut bytes).is_err() || Telemetry::decode(kind, &bytes).is_err() {
                continue;
            }
            screened += 1;
            let verdict = pipeline.screen(&msg, receive_ns);
            out.clear();
            pipeline.handle_screened(verdict, &msg, &mut out);
            for o in &out {
                if let PipelineOutput::Estimate { estimate, .. } = o {
                    estimates += 1;
                    let p = &estimate.odometry.pose.pose.position;
                    assert!(
                        p.x.is_finite() && p.y.is_finite() && p.z.is_finite(),
                        "seed {seed}, message {seq}: {estimate:?}"
                    );
                }
            }
        }
        let c = pipeline.counters();
        assert_eq!(
            c.messages + c.rejected_stamp + c.duplicates,
            screened,
            "seed {seed}: every screened message handled or counted once: {c:?}"
        );
        assert!(c.rejected_stamp > 0, "seed {seed}: {c:?}");
    }
    assert!(
        estimates > 100,
        "the sequences reach the filters: {estimates} estimates"
    );
}
