//! Feeds arbitrary telemetry sequences (kinds, stamps ahead, behind, zero or repeated,
//! arbitrary values) to one vehicle's pipeline, as the estimator's workers do: screen, then
//! handle. It must never panic, and what it publishes must be finite.
#![no_main]

use std::sync::{Arc, OnceLock};

use libfuzzer_sys::fuzz_target;
use shoal_protocol::{Id, MsgHeader, Telemetry, TelemetryKind, VehicleDescription};
use shoal_service::{ModelKind, PipelineConfig, PipelineOutput, VehiclePipeline};

fn description() -> Arc<VehicleDescription> {
    static DESC: OnceLock<Arc<VehicleDescription>> = OnceLock::new();
    DESC.get_or_init(|| Arc::new(VehicleDescription::builtin_or_file("rexrov").unwrap()))
        .clone()
}

/// One message from 24 bytes: kind, how the stamp moves, receive-time step, and values.
fn message(chunk: &[u8], clock_ns: &mut u64, last_ns: u64, seq: u32) -> (Telemetry, u64) {
    let u = |i: usize| u64::from_le_bytes(chunk[i..i + 8].try_into().unwrap());
    let kind = TelemetryKind::ALL[usize::from(chunk[0]) % 6];
    let step = u(8) % 100_000_000;
    let stamp_ns = match chunk[1] % 16 {
        0 => 0,
        1 => u(8),
        2 => last_ns,
        3 => clock_ns.saturating_sub(u(8) % 100_000_000_000),
        _ => {
            *clock_ns += step;
            *clock_ns
        }
    };
    let header = MsgHeader::new(stamp_ns, seq);
    // Values straight from the bytes: the decoder decides what is valid.
    let f = |i: usize| f64::from_le_bytes(chunk[i..i + 8].try_into().unwrap());
    let v = shoal_protocol::Vector3 { x: f(16), y: f(8) % 20.0, z: f(16) % 10.0 };
    let msg = match kind {
        TelemetryKind::Imu => Telemetry::Imu(shoal_protocol::Imu {
            header,
            specific_force_body_mps2: v,
            angular_rate_body_radps: v,
            ..Default::default()
        }),
        TelemetryKind::Dvl => Telemetry::Dvl(shoal_protocol::Dvl {
            header,
            velocity_body_mps: v,
            bottom_lock: chunk[2] % 2 == 0,
            velocity_sigma_mps: v.z.abs(),
        }),
        TelemetryKind::Depth => Telemetry::Depth(shoal_protocol::Depth {
            header,
            pressure_pa: v.x.abs(),
            depth_m: v.y,
            depth_sigma_m: v.z.abs(),
        }),
        TelemetryKind::Heading => Telemetry::Heading(shoal_protocol::Heading {
            header,
            yaw_rad: v.y,
            yaw_sigma_rad: v.z.abs(),
        }),
        TelemetryKind::Fix => Telemetry::Fix(shoal_protocol::PositionFix {
            header,
            source: chunk[2] % 2,
            position_ned_m: shoal_protocol::Point { x: v.x, y: v.y, z: v.z },
            covariance_ned_m2: [v.z.abs(), 0.0, 0.0, 0.0, v.z.abs(), 0.0, 0.0, 0.0, v.z.abs()],
        }),
        TelemetryKind::Thrusters => Telemetry::Thrusters(shoal_protocol::ThrusterState {
            header,
            rotor_command: vec![v.y * 50.0; usize::from(chunk[2] % 10)],
            thrust_n: Vec::new(),
        }),
    };
    (msg, u64::from(chunk[3]) * 1_000_000)
}

fuzz_target!(|data: &[u8]| {
    let config = PipelineConfig {
        models: vec![ModelKind::Kinematic, ModelKind::KinematicIns, ModelKind::Dynamic],
        ..PipelineConfig::default()
    };
    let mut pipeline = VehiclePipeline::new(Id::new("v").unwrap(), description(), &config).unwrap();
    let (mut clock_ns, mut last_ns, mut receive_ns) = (1_000_000_000u64, 0u64, 0u64);
    let mut out = Vec::new();
    let mut bytes = Vec::new();
    for (seq, chunk) in data.chunks_exact(24).enumerate() {
        let (msg, receive_step) = message(chunk, &mut clock_ns, last_ns, seq as u32);
        last_ns = msg.stamp_ns();
        receive_ns += receive_step;
        // Only what the decoder lets through reaches a pipeline.
        if msg.encode_into(&mut bytes).is_err() || Telemetry::decode(msg.kind(), &bytes).is_err() {
            continue;
        }
        let verdict = pipeline.screen(&msg, receive_ns);
        out.clear();
        pipeline.handle_screened(verdict, &msg, &mut out);
        for o in &out {
            if let PipelineOutput::Estimate { estimate, .. } = o {
                let p = &estimate.odometry.pose.pose.position;
                assert!(p.x.is_finite() && p.y.is_finite() && p.z.is_finite(), "{estimate:?}");
            }
        }
    }
});
