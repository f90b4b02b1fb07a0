//! Thruster state: the rotor commands the vehicle sent, exactly (no thrust measurement).

use shoal_protocol::{MsgHeader, Telemetry, ThrusterState};

use super::{SensorModel, TimedTelemetry};
use crate::TruthSample;

/// Reports the rotor commands in effect at the sample time; `thrust_n` stays empty.
#[derive(Debug, Default)]
pub(crate) struct ThrusterStateSim {
    seq: u32,
}

impl SensorModel for ThrusterStateSim {
    fn measure(&mut self, truth: &TruthSample, rotor_commands: &[f64]) -> Option<TimedTelemetry> {
        let msg = ThrusterState {
            header: MsgHeader::new(truth.stamp_ns, self.seq),
            rotor_command: rotor_commands.to_vec(),
            thrust_n: Vec::new(),
        };
        self.seq = self.seq.wrapping_add(1);
        Some(TimedTelemetry::now(Telemetry::Thrusters(msg)))
    }
}
