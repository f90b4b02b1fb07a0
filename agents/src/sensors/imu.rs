//! IMU: specific force and angular rate with white noise, turn-on bias and Gauss-Markov bias.

use nalgebra::{UnitQuaternion, Vector3};
use shoal_protocol::{ImuConfig, MsgHeader, Quaternion, Telemetry};

use super::{SensorModel, TimedTelemetry, normal, normal3, to_msg_vector};
use crate::{SimRng, TruthSample};

/// One three-axis inertial channel (accelerometer or gyro), the model of RotorS' and UUV
/// Simulator's IMU plugin: `y = x + b_on + b + sigma_d n`, with the turn-on bias `b_on` drawn
/// once, and `b_{k+1} = phi b_k + sigma_b_d n` where `phi = exp(-dt / tau)` and
/// `sigma_b_d^2 = sigma_b^2 tau / 2 (1 - exp(-2 dt / tau))` (exact discretisation of the
/// first-order Gauss-Markov process; `tau = inf` gives the random walk `sigma_b sqrt(dt)`).
#[derive(Debug)]
pub(crate) struct InertialChannel {
    white_sigma: f64,
    phi: f64,
    bias_step_sigma: f64,
    turn_on_bias: Vector3<f64>,
    bias: Vector3<f64>,
    rng: SimRng,
}

impl InertialChannel {
    pub(crate) fn new(
        noise_density: f64,
        bias_random_walk: f64,
        correlation_time_s: f64,
        turn_on_sigma: f64,
        rate_hz: f64,
        mut rng: SimRng,
    ) -> Self {
        let dt = 1.0 / rate_hz;
        let turn_on_bias = normal3(&mut rng) * turn_on_sigma;
        let (phi, bias_step_sigma) = if correlation_time_s.is_finite() {
            let tau = correlation_time_s;
            (
                (-dt / tau).exp(),
                bias_random_walk * (-0.5 * tau * (-2.0 * dt / tau).exp_m1()).sqrt(),
            )
        } else {
            (1.0, bias_random_walk * dt.sqrt())
        };
        Self {
            white_sigma: noise_density * rate_hz.sqrt(),
            phi,
            bias_step_sigma,
            turn_on_bias,
            bias: Vector3::zeros(),
            rng,
        }
    }

    /// Advances the bias by one sample period and returns the corrupted measurement.
    pub(crate) fn measure(&mut self, truth: &Vector3<f64>) -> Vector3<f64> {
        let mut out = Vector3::zeros();
        for i in 0..3 {
            self.bias[i] = self.phi * self.bias[i] + self.bias_step_sigma * normal(&mut self.rng);
            out[i] = truth[i]
                + self.turn_on_bias[i]
                + self.bias[i]
                + self.white_sigma * normal(&mut self.rng);
        }
        out
    }

    /// Total bias (turn-on plus drifting part) as of the last sample.
    pub(crate) fn total_bias(&self) -> Vector3<f64> {
        self.turn_on_bias + self.bias
    }
}

/// The IMU at the body origin (no lever arm; Earth rotation not sensed).
#[derive(Debug)]
pub(crate) struct ImuSim {
    gravity_ned: Vector3<f64>,
    accel: InertialChannel,
    gyro: InertialChannel,
    has_orientation: bool,
    orientation_sigma_rad: f64,
    orientation_rng: SimRng,
    seq: u32,
}

impl ImuSim {
    pub(crate) fn new(cfg: &ImuConfig, seed: u64, vehicle_index: u32) -> Self {
        let rng = |name| crate::stream_rng(seed, vehicle_index, name);
        Self {
            gravity_ned: Vector3::new(0.0, 0.0, cfg.gravity_mps2),
            accel: InertialChannel::new(
                cfg.accel_noise_density_mps2_per_sqrt_hz,
                cfg.accel_bias_random_walk_mps3_per_sqrt_hz,
                cfg.accel_bias_correlation_time_s,
                cfg.accel_turn_on_bias_sigma_mps2,
                cfg.rate_hz,
                rng("sensors/imu/accel"),
            ),
            gyro: InertialChannel::new(
                cfg.gyro_noise_density_radps_per_sqrt_hz,
                cfg.gyro_bias_random_walk_radps2_per_sqrt_hz,
                cfg.gyro_bias_correlation_time_s,
                cfg.gyro_turn_on_bias_sigma_radps,
                cfg.rate_hz,
                rng("sensors/imu/gyro"),
            ),
            has_orientation: cfg.has_orientation,
            orientation_sigma_rad: cfg.orientation_sigma_rad,
            orientation_rng: rng("sensors/imu/orientation"),
            seq: 0,
        }
    }

    /// Specific force `f = a - R^T g` of the true motion, body frame.
    pub(crate) fn true_specific_force(&self, truth: &TruthSample) -> Vector3<f64> {
        truth.accel_body_mps2
            - truth
                .ned_from_body
                .inverse_transform_vector(&self.gravity_ned)
    }

    pub(crate) fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.accel.total_bias(), self.gyro.total_bias())
    }
}

impl SensorModel for ImuSim {
    fn measure(&mut self, truth: &TruthSample, _rotor_commands: &[f64]) -> Option<TimedTelemetry> {
        let f = self.accel.measure(&self.true_specific_force(truth));
        let w = self.gyro.measure(&truth.angular_rate_body_radps);
        let ned_from_body = if self.has_orientation {
            let err = normal3(&mut self.orientation_rng) * self.orientation_sigma_rad;
            let q = truth.ned_from_body * UnitQuaternion::from_scaled_axis(err);
            Quaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            }
        } else {
            Quaternion::IDENTITY
        };
        let msg = shoal_protocol::Imu {
            header: MsgHeader::new(truth.stamp_ns, self.seq),
            specific_force_body_mps2: to_msg_vector(&f),
            angular_rate_body_radps: to_msg_vector(&w),
            has_orientation: self.has_orientation,
            ned_from_body,
        };
        self.seq = self.seq.wrapping_add(1);
        Some(TimedTelemetry::now(Telemetry::Imu(msg)))
    }
}
