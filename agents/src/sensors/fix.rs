//! Position fixes: acoustic (USBL-like, late, range-dependent, with outliers) and GPS (surface only).

use nalgebra::Vector3;
use rand::Rng;
use shoal_protocol::{
    AcousticFixConfig, FixSource, GpsConfig, MsgHeader, Point, PositionFix, Telemetry,
};

use super::{SensorModel, TimedTelemetry, normal3, s_to_ns};
use crate::{SimRng, TruthSample};

fn point(v: &Vector3<f64>) -> Point {
    Point {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn diagonal(n: f64, e: f64, d: f64) -> [f64; 9] {
    [n, 0.0, 0.0, 0.0, e, 0.0, 0.0, 0.0, d]
}

/// Acoustic fixes. With slant range `r` from the transceiver, each NED axis gets white noise
/// of `sigma(r) = sigma_base + fraction r`; with probability `outlier_probability` the fix is
/// also displaced horizontally by a uniform 5-20 m in a uniform direction (not flagged: the
/// reported covariance is the nominal `sigma(r)^2 I`). The fix is stamped at the measurement
/// time and arrives `r / c + processing_delay` later. Every fix draws the same six random
/// numbers, outlier or not.
#[derive(Debug)]
pub(crate) struct AcousticSim {
    cfg: AcousticFixConfig,
    transceiver: Vector3<f64>,
    rng: SimRng,
    seq: u32,
}

impl AcousticSim {
    pub(crate) fn new(cfg: &AcousticFixConfig, rng: SimRng) -> Self {
        Self {
            cfg: cfg.clone(),
            transceiver: Vector3::from(cfg.transceiver_position_ned_m),
            rng,
            seq: 0,
        }
    }
}

impl SensorModel for AcousticSim {
    fn measure(&mut self, truth: &TruthSample, _rotor_commands: &[f64]) -> Option<TimedTelemetry> {
        let c = &self.cfg;
        let range_m = (truth.position_ned_m - self.transceiver).norm();
        let sigma = c.sigma_m(range_m);
        let noise = normal3(&mut self.rng) * sigma;
        let outlier_draw: f64 = self.rng.random();
        let magnitude_draw: f64 = self.rng.random();
        let direction_draw: f64 = self.rng.random();
        let mut position = truth.position_ned_m + noise;
        if outlier_draw < c.outlier_probability {
            let magnitude = c.outlier_min_m + (c.outlier_max_m - c.outlier_min_m) * magnitude_draw;
            let (s, co) = (std::f64::consts::TAU * direction_draw).sin_cos();
            position.x += magnitude * co;
            position.y += magnitude * s;
        }
        let variance = sigma * sigma;
        let msg = PositionFix {
            header: MsgHeader::new(truth.stamp_ns, self.seq),
            source: FixSource::Acoustic.to_wire(),
            position_ned_m: point(&position),
            covariance_ned_m2: diagonal(variance, variance, variance),
        };
        self.seq = self.seq.wrapping_add(1);
        Some(TimedTelemetry {
            arrival_ns: truth.stamp_ns.saturating_add(s_to_ns(c.delay_s(range_m))),
            msg: Telemetry::Fix(msg),
        })
    }
}

/// GPS: fixes only while the body origin is shallower than `max_depth_m`. Every tick of its
/// schedule draws three numbers, published or not.
#[derive(Debug)]
pub(crate) struct GpsSim {
    cfg: GpsConfig,
    rng: SimRng,
    seq: u32,
}

impl GpsSim {
    pub(crate) fn new(cfg: &GpsConfig, rng: SimRng) -> Self {
        Self {
            cfg: cfg.clone(),
            rng,
            seq: 0,
        }
    }
}

impl SensorModel for GpsSim {
    fn measure(&mut self, truth: &TruthSample, _rotor_commands: &[f64]) -> Option<TimedTelemetry> {
        let c = &self.cfg;
        let n = normal3(&mut self.rng);
        if truth.position_ned_m.z >= c.max_depth_m {
            return None;
        }
        let (h, v) = (c.horizontal_sigma_m, c.vertical_sigma_m);
        let position = truth.position_ned_m + Vector3::new(h * n.x, h * n.y, v * n.z);
        let msg = PositionFix {
            header: MsgHeader::new(truth.stamp_ns, self.seq),
            source: FixSource::Gps.to_wire(),
            position_ned_m: point(&position),
            covariance_ned_m2: diagonal(h * h, h * h, v * v),
        };
        self.seq = self.seq.wrapping_add(1);
        Some(TimedTelemetry {
            arrival_ns: truth.stamp_ns.saturating_add(s_to_ns(c.latency_s)),
            msg: Telemetry::Fix(msg),
        })
    }
}
