//! Pressure sensor and the depth it derives.

use shoal_protocol::{Depth, MsgHeader, PressureConfig, Telemetry};

use super::{SensorModel, TimedTelemetry, normal};
use crate::{SimRng, TruthSample};

/// The pressure sensor: `p = p_surface + k z + noise`, and the depth it derives, `(p -
/// p_surface) / k`, so the depth noise is exactly the pressure noise over `k`.
#[derive(Debug)]
pub(crate) struct PressureSim {
    cfg: PressureConfig,
    rng: SimRng,
    seq: u32,
}

impl PressureSim {
    pub(crate) fn new(cfg: &PressureConfig, rng: SimRng) -> Self {
        Self {
            cfg: cfg.clone(),
            rng,
            seq: 0,
        }
    }
}

impl SensorModel for PressureSim {
    fn measure(&mut self, truth: &TruthSample, _rotor_commands: &[f64]) -> Option<TimedTelemetry> {
        let c = &self.cfg;
        let pressure_pa = c.surface_pressure_pa
            + c.hydrostatic_pa_per_m * truth.position_ned_m.z
            + c.pressure_sigma_pa * normal(&mut self.rng);
        let msg = Depth {
            header: MsgHeader::new(truth.stamp_ns, self.seq),
            pressure_pa,
            depth_m: (pressure_pa - c.surface_pressure_pa) / c.hydrostatic_pa_per_m,
            depth_sigma_m: c.depth_sigma_m(),
        };
        self.seq = self.seq.wrapping_add(1);
        Some(TimedTelemetry::now(Telemetry::Depth(msg)))
    }
}
