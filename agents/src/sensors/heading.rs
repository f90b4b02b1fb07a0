//! Heading sensor: true yaw plus white noise.

use shoal_protocol::{HeadingConfig, MsgHeader, Telemetry};

use super::{SensorModel, TimedTelemetry, normal, wrap_pi};
use crate::{SimRng, TruthSample};

/// The heading sensor: true yaw plus white noise, wrapped to (-pi, pi].
#[derive(Debug)]
pub(crate) struct HeadingSim {
    sigma_rad: f64,
    rng: SimRng,
    seq: u32,
}

impl HeadingSim {
    pub(crate) fn new(cfg: &HeadingConfig, rng: SimRng) -> Self {
        Self {
            sigma_rad: cfg.yaw_sigma_rad,
            rng,
            seq: 0,
        }
    }
}

impl SensorModel for HeadingSim {
    fn measure(&mut self, truth: &TruthSample, _rotor_commands: &[f64]) -> Option<TimedTelemetry> {
        let msg = shoal_protocol::Heading {
            header: MsgHeader::new(truth.stamp_ns, self.seq),
            yaw_rad: wrap_pi(truth.yaw_rad() + self.sigma_rad * normal(&mut self.rng)),
            yaw_sigma_rad: self.sigma_rad,
        };
        self.seq = self.seq.wrapping_add(1);
        Some(TimedTelemetry::now(Telemetry::Heading(msg)))
    }
}
