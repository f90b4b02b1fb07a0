//! DVL: body velocity over ground with white noise, and bottom-lock loss.

use shoal_protocol::{Dvl, DvlConfig, MsgHeader, Telemetry, Vector3};

use super::{SensorModel, TimedTelemetry, normal3, s_to_ns, to_msg_vector};
use crate::{SimRng, TruthSample};

/// The DVL. While bottom lock is lost it keeps publishing, with `bottom_lock = false` and a
/// zero velocity. Every ping draws the same random numbers whether or not lock is lost, so
/// an outage does not change the noise of the pings around it.
#[derive(Debug)]
pub(crate) struct DvlSim {
    sigma_mps: f64,
    outages_ns: Vec<(u64, u64)>,
    dropout_probability: f64,
    seabed_depth_m: Option<f64>,
    max_altitude_m: f64,
    rng: SimRng,
    seq: u32,
}

impl DvlSim {
    pub(crate) fn new(cfg: &DvlConfig, rng: SimRng) -> Self {
        Self {
            sigma_mps: cfg.velocity_sigma_mps,
            outages_ns: cfg
                .outages_s
                .iter()
                .map(|[start, duration]| {
                    let start = s_to_ns(*start);
                    (start, start.saturating_add(s_to_ns(*duration)))
                })
                .collect(),
            dropout_probability: cfg.dropout_probability,
            seabed_depth_m: cfg.seabed_depth_m,
            max_altitude_m: cfg.max_altitude_m,
            rng,
            seq: 0,
        }
    }

    fn in_outage(&self, stamp_ns: u64) -> bool {
        self.outages_ns
            .iter()
            .any(|&(start, end)| (start..end).contains(&stamp_ns))
    }

    fn in_range(&self, depth_m: f64) -> bool {
        match self.seabed_depth_m {
            None => true,
            Some(seabed) => {
                let altitude = seabed - depth_m;
                altitude > 0.0 && altitude <= self.max_altitude_m
            }
        }
    }
}

impl SensorModel for DvlSim {
    fn measure(&mut self, truth: &TruthSample, _rotor_commands: &[f64]) -> Option<TimedTelemetry> {
        use rand::Rng;
        let noise = normal3(&mut self.rng) * self.sigma_mps;
        let u: f64 = self.rng.random();
        let lock = u >= self.dropout_probability
            && !self.in_outage(truth.stamp_ns)
            && self.in_range(truth.position_ned_m.z);
        let msg = Dvl {
            header: MsgHeader::new(truth.stamp_ns, self.seq),
            velocity_body_mps: if lock {
                to_msg_vector(&(truth.velocity_body_mps + noise))
            } else {
                Vector3::default()
            },
            bottom_lock: lock,
            velocity_sigma_mps: self.sigma_mps,
        };
        self.seq = self.seq.wrapping_add(1);
        Some(TimedTelemetry::now(Telemetry::Dvl(msg)))
    }
}
