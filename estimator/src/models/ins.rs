//! The strapdown INS process model (`kinematic-ins`): full attitude from the gyro, gravity
//! removed through it, every noise density from the IMU's own figures.
//!
//! # Why a third kinematic model
//!
//! The level kinematic models take roll as zero and pitch as a slow trim, and cover the
//! gravity that leaks through the real, moving roll and pitch (`g sin(pitch)`: 0.17 m/s^2
//! per degree) with a white model-error density a hundred times the accelerometer's own
//! (`KinematicConfig::model_error_accel_psd`). That density is a judgement, not a sensor
//! figure, and on a vehicle whose truth holds a steady course the filter then claims more
//! error than it has (docs/accuracy.md, "Consistency"). An INS integrates the roll and
//! pitch rates instead, so gravity is removed where it is, and what is left to drive the
//! error is the IMU's noise and bias drift: the figures of its data sheet. This is the
//! kinematic baseline at its fairest, and the one whose covariance can be honest.
//!
//! # State (N = 16)
//!
//! The eight base states, the gyro z bias at 8, the accelerometer biases at 9..12 (as in
//! [`KinematicBiasModel`](super::KinematicBiasModel)), then roll `phi` at 12, the gyro x and
//! y biases at 13 and 14 and pitch `theta` last, at 15 (where
//! [`ProcessModel::pitch_index`] expects it). Yaw, pitch and roll are Z-Y-X Euler angles,
//! `ned_from_body = Rz(yaw) Ry(theta) Rx(phi)`.
//!
//! # Derivation
//!
//! With `p = p_m - b_gx`, `q = q_m - b_gy` the bias-corrected gyro rates (inputs) and r the
//! yaw-rate state:
//!
//! ```text
//! ned_dot   = Rz(yaw) Ry(theta) Rx(phi) (u, v, w)
//! phi_dot   = p + tan(theta) (q sin(phi) + r cos(phi))
//! theta_dot = q cos(phi) - r sin(phi)
//! yaw_dot   = (q sin(phi) + r cos(phi)) / cos(theta)
//! v_b_dot   = f_m - b_a + g (-sin(theta), cos(theta) sin(phi), cos(theta) cos(phi)) - omega x v_b
//! r_dot     = 0        (random walk; the gyro z sample is its measurement, see below)
//! b_dot     = -b / tau_b (accelerometer, as in the other kinematic models); gyro biases random walks
//! ```
//!
//! `omega = (p, q, r)`. Without an IMU sample the model coasts (p = q = 0, no specific
//! force): the body velocity only turns with r.
//!
//! # The gyro z
//!
//! r stays a state, as in every model (the measurement models read it), and the gyro z
//! sample is applied as its measurement `r + b_gz` at the IMU rate
//! ([`ProcessModel::gyro_measurement_sigma`]): this model's attitude comes from the gyro, so
//! it always uses it, with the per-sample sigma of the IMU's noise density.
//!
//! # Process noise (diagonal Qc), from the IMU's figures
//!
//! * u, v, w: `accel_noise_density^2` (+ `InsConfig::model_error_accel_psd`, default 0);
//! * roll, pitch: `gyro_noise_density^2` (the Euler-rate map is the identity to within
//!   the tangent of the pitch, 1.7 % at a degree);
//! * gyro and accelerometer biases: the IMU's bias random walks squared;
//! * r: `KinematicConfig::yaw_accel_psd`, the one density that is not a sensor figure:
//!   the yaw rate's own changes, between 50 Hz gyro samples;
//! * position and yaw: `InsConfig::position_psd` and `yaw_psd`, default 0: the kinematics
//!   are exact for a rigid body. The gyro noise reaches velocity through `omega x v` too;
//!   at 1 m/s that is 0.7 % of the accelerometer's density, left out.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};
use shoal_protocol::ImuConfig;

use super::kinematic::{IX_BIAS_X, IX_BIAS_Y, IX_BIAS_Z};
use super::{GyroBias, KinematicConfig, ModelError, bias_figures, check_psd};
use crate::model::{
    IX_DOWN, IX_EAST, IX_GYRO_BIAS_Z, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW, Inputs,
    ProcessModel,
};

/// Index of roll (rad, starboard down positive) in [`InsModel`]'s state.
pub const IX_ROLL_INS: usize = 12;
/// Index of the gyro x bias (rad/s) in [`InsModel`]'s state.
pub const IX_GYRO_BIAS_X: usize = 13;
/// Index of the gyro y bias (rad/s) in [`InsModel`]'s state.
pub const IX_GYRO_BIAS_Y: usize = 14;
/// Index of pitch (rad, nose up positive) in [`InsModel`]'s state.
pub const IX_PITCH_INS: usize = 15;

/// Settings of [`InsModel`] beyond the IMU's figures and the shared [`KinematicConfig`]
/// (`[kinematic.ins]` in the estimator config, [`KinematicConfig::ins`]). Every default is 0 or a prior: the model's noise is the IMU's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InsConfig {
    /// Extra white acceleration noise on u, v, w, (m/s^2)^2/Hz, for effects the IMU model
    /// leaves out (a lever arm, vibration). Default 0.
    pub model_error_accel_psd: f64,
    /// White velocity noise on each position axis, m^2/s. Default 0.
    pub position_psd: f64,
    /// White rate noise on yaw, rad^2/s. Default 0.
    pub yaw_psd: f64,
    /// Initial sigma of roll and pitch, rad. Default 0.035 (2 deg).
    pub initial_tilt_sigma_rad: f64,
}

impl Default for InsConfig {
    fn default() -> Self {
        Self {
            model_error_accel_psd: 0.0,
            position_psd: 0.0,
            yaw_psd: 0.0,
            initial_tilt_sigma_rad: 0.035,
        }
    }
}

/// The strapdown INS model, N = 16 (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct InsModel {
    gravity: f64,
    /// `-1 / tau_b` of the accelerometer biases (0 for a random walk).
    accel_bias_decay: f64,
    q: SMatrix<f64, 16, 16>,
    sigma0: SVector<f64, 16>,
    gyro_sigma_radps: f64,
}

impl InsModel {
    /// State dimension.
    pub const N: usize = 16;

    /// Builds the model from the IMU's figures, the kinematic settings it shares with the
    /// other kinematic models (gravity, yaw-rate density, accelerometer-bias model) and its
    /// own (`kinematic.ins`).
    pub fn new(imu: &ImuConfig, kinematic: &KinematicConfig) -> Result<Self, ModelError> {
        kinematic.validate()?;
        let config = &kinematic.ins;
        check_psd("ins.model_error_accel_psd", config.model_error_accel_psd)?;
        check_psd("ins.position_psd", config.position_psd)?;
        check_psd("ins.yaw_psd", config.yaw_psd)?;
        check_psd("ins.initial_tilt_sigma_rad", config.initial_tilt_sigma_rad)?;
        for (field, value) in [
            (
                "imu.gyro_noise_density_radps_per_sqrt_hz",
                imu.gyro_noise_density_radps_per_sqrt_hz,
            ),
            (
                "imu.accel_noise_density_mps2_per_sqrt_hz",
                imu.accel_noise_density_mps2_per_sqrt_hz,
            ),
            (
                "imu.accel_bias_random_walk_mps3_per_sqrt_hz",
                imu.accel_bias_random_walk_mps3_per_sqrt_hz,
            ),
        ] {
            check_psd(field, value)?;
        }
        if !(imu.rate_hz.is_finite() && imu.rate_hz > 0.0) {
            return Err(ModelError::InvalidConfig {
                field: "imu.rate_hz",
                message: format!("must be finite and > 0, got {}", imu.rate_hz),
            });
        }
        let gyro_bias = GyroBias::new(imu)?;
        let (accel_bias_q, accel_bias_sigma0) = bias_figures(
            imu.accel_bias_random_walk_mps3_per_sqrt_hz,
            imu.accel_bias_correlation_time_s,
            imu.accel_turn_on_bias_sigma_mps2,
        );
        let accel_q =
            imu.accel_noise_density_mps2_per_sqrt_hz.powi(2) + config.model_error_accel_psd;
        let tilt_q = imu.gyro_noise_density_radps_per_sqrt_hz.powi(2);

        let mut qd = SVector::<f64, 16>::zeros();
        qd[IX_NORTH] = config.position_psd;
        qd[IX_EAST] = config.position_psd;
        qd[IX_DOWN] = config.position_psd;
        qd[IX_YAW] = config.yaw_psd;
        qd[IX_U] = accel_q;
        qd[IX_V] = accel_q;
        qd[IX_W] = accel_q;
        qd[IX_R] = kinematic.yaw_accel_psd;
        qd[IX_GYRO_BIAS_Z] = gyro_bias.psd;
        qd[IX_GYRO_BIAS_X] = gyro_bias.psd;
        qd[IX_GYRO_BIAS_Y] = gyro_bias.psd;
        for i in IX_BIAS_X..=IX_BIAS_Z {
            qd[i] = accel_bias_q;
        }
        qd[IX_ROLL_INS] = tilt_q;
        qd[IX_PITCH_INS] = tilt_q;

        let mut sigma0 = SVector::<f64, 16>::zeros();
        for i in [IX_GYRO_BIAS_Z, IX_GYRO_BIAS_X, IX_GYRO_BIAS_Y] {
            sigma0[i] = gyro_bias.sigma0_radps;
        }
        for i in IX_BIAS_X..=IX_BIAS_Z {
            sigma0[i] = accel_bias_sigma0;
        }
        sigma0[IX_ROLL_INS] = config.initial_tilt_sigma_rad;
        sigma0[IX_PITCH_INS] = config.initial_tilt_sigma_rad;

        Ok(Self {
            gravity: kinematic.gravity_mps2,
            accel_bias_decay: kinematic
                .bias_correlation_time_s
                .map_or(0.0, |tau| -1.0 / tau),
            q: SMatrix::from_diagonal(&qd),
            sigma0,
            // Floored so that a noise-free IMU (a test set-up) still gives a proper update.
            gyro_sigma_radps: (imu.gyro_noise_density_radps_per_sqrt_hz * imu.rate_hz.sqrt())
                .max(1e-6),
        })
    }
}

/// `Rz(yaw) Ry(theta) Rx(phi)` and its three partial derivatives (yaw, theta, phi).
fn rotation_and_partials(phi: f64, theta: f64, yaw: f64) -> [Matrix3<f64>; 4] {
    let (sf, cf) = phi.sin_cos();
    let (st, ct) = theta.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    let rz = Matrix3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
    let drz = Matrix3::new(-sy, -cy, 0.0, cy, -sy, 0.0, 0.0, 0.0, 0.0);
    let ry = Matrix3::new(ct, 0.0, st, 0.0, 1.0, 0.0, -st, 0.0, ct);
    let dry = Matrix3::new(-st, 0.0, ct, 0.0, 0.0, 0.0, -ct, 0.0, -st);
    let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cf, -sf, 0.0, sf, cf);
    let drx = Matrix3::new(0.0, 0.0, 0.0, 0.0, -sf, -cf, 0.0, cf, -sf);
    [rz * ry * rx, drz * ry * rx, rz * dry * rx, rz * ry * drx]
}

impl ProcessModel<16> for InsModel {
    fn name(&self) -> &str {
        "kinematic-ins"
    }

    fn derivative(
        &self,
        x: &SVector<f64, 16>,
        inputs: &Inputs,
    ) -> (SVector<f64, 16>, SMatrix<f64, 16, 16>) {
        let mut f = SVector::<f64, 16>::zeros();
        let mut j = SMatrix::<f64, 16, 16>::zeros();
        let (phi, theta, yaw) = (x[IX_ROLL_INS], x[IX_PITCH_INS], x[IX_YAW]);
        let vb = Vector3::new(x[IX_U], x[IX_V], x[IX_W]);
        let (u, v, w, r) = (vb.x, vb.y, vb.z, x[IX_R]);

        // Position: the body velocity through the full rotation.
        let [rot, d_yaw, d_theta, d_phi] = rotation_and_partials(phi, theta, yaw);
        let ned = rot * vb;
        let (n_yaw, n_theta, n_phi) = (d_yaw * vb, d_theta * vb, d_phi * vb);
        for (row, ix) in [IX_NORTH, IX_EAST, IX_DOWN].into_iter().enumerate() {
            f[ix] = ned[row];
            j[(ix, IX_YAW)] = n_yaw[row];
            j[(ix, IX_PITCH_INS)] = n_theta[row];
            j[(ix, IX_ROLL_INS)] = n_phi[row];
            for (col, iv) in [IX_U, IX_V, IX_W].into_iter().enumerate() {
                j[(ix, iv)] = rot[(row, col)];
            }
        }

        // Attitude: Euler rates from the bias-corrected gyro (p, q) and the r state.
        let (p, q) = if inputs.imu_valid {
            let g = &inputs.angular_rate_body_radps;
            (g.x - x[IX_GYRO_BIAS_X], g.y - x[IX_GYRO_BIAS_Y])
        } else {
            (0.0, 0.0)
        };
        // d(p, q)/d(b_gx, b_gy) = -1 with an IMU sample, 0 without.
        let dpq = if inputs.imu_valid { -1.0 } else { 0.0 };
        let (sf, cf) = phi.sin_cos();
        let (st, ct) = theta.sin_cos();
        let tt = st / ct;
        let a = q * sf + r * cf; // body rate about the vertical, before the 1/cos(theta)
        let da_phi = q * cf - r * sf;
        f[IX_ROLL_INS] = p + tt * a;
        j[(IX_ROLL_INS, IX_ROLL_INS)] = tt * da_phi;
        j[(IX_ROLL_INS, IX_PITCH_INS)] = a / (ct * ct);
        j[(IX_ROLL_INS, IX_R)] = tt * cf;
        j[(IX_ROLL_INS, IX_GYRO_BIAS_X)] = dpq;
        j[(IX_ROLL_INS, IX_GYRO_BIAS_Y)] = dpq * tt * sf;
        f[IX_PITCH_INS] = q * cf - r * sf;
        j[(IX_PITCH_INS, IX_ROLL_INS)] = -a;
        j[(IX_PITCH_INS, IX_R)] = -sf;
        j[(IX_PITCH_INS, IX_GYRO_BIAS_Y)] = dpq * cf;
        f[IX_YAW] = a / ct;
        j[(IX_YAW, IX_ROLL_INS)] = da_phi / ct;
        j[(IX_YAW, IX_PITCH_INS)] = a * st / (ct * ct);
        j[(IX_YAW, IX_R)] = cf / ct;
        j[(IX_YAW, IX_GYRO_BIAS_Y)] = dpq * sf / ct;

        // Velocity: v_dot = f - b + R^T g_n - omega x v.
        if inputs.imu_valid {
            let sfm = &inputs.specific_force_body_mps2;
            let g = self.gravity;
            f[IX_U] = sfm.x - x[IX_BIAS_X] - g * st;
            f[IX_V] = sfm.y - x[IX_BIAS_Y] + g * ct * sf;
            f[IX_W] = sfm.z - x[IX_BIAS_Z] + g * ct * cf;
            j[(IX_U, IX_PITCH_INS)] = -g * ct;
            j[(IX_V, IX_PITCH_INS)] = -g * st * sf;
            j[(IX_V, IX_ROLL_INS)] = g * ct * cf;
            j[(IX_W, IX_PITCH_INS)] = -g * st * cf;
            j[(IX_W, IX_ROLL_INS)] = -g * ct * sf;
            j[(IX_U, IX_BIAS_X)] = -1.0;
            j[(IX_V, IX_BIAS_Y)] = -1.0;
            j[(IX_W, IX_BIAS_Z)] = -1.0;
        }
        // - omega x v = -(q w - r v, r u - p w, p v - q u)
        f[IX_U] += -q * w + r * v;
        f[IX_V] += -r * u + p * w;
        f[IX_W] += -p * v + q * u;
        j[(IX_U, IX_W)] = -q;
        j[(IX_U, IX_V)] = r;
        j[(IX_U, IX_R)] = v;
        j[(IX_U, IX_GYRO_BIAS_Y)] = -dpq * w;
        j[(IX_V, IX_U)] = -r;
        j[(IX_V, IX_W)] = p;
        j[(IX_V, IX_R)] = -u;
        j[(IX_V, IX_GYRO_BIAS_X)] = dpq * w;
        j[(IX_W, IX_V)] = -p;
        j[(IX_W, IX_U)] = q;
        j[(IX_W, IX_GYRO_BIAS_X)] = -dpq * v;
        j[(IX_W, IX_GYRO_BIAS_Y)] = dpq * u;

        for i in IX_BIAS_X..=IX_BIAS_Z {
            f[i] = self.accel_bias_decay * x[i];
            j[(i, i)] = self.accel_bias_decay;
        }
        (f, j)
    }

    fn process_noise(&self) -> SMatrix<f64, 16, 16> {
        self.q
    }

    fn initial_extra_sigma(&self) -> SVector<f64, 16> {
        self.sigma0
    }

    fn gyro_bias_index(&self) -> Option<usize> {
        Some(IX_GYRO_BIAS_Z)
    }

    fn pitch_index(&self) -> Option<usize> {
        Some(IX_PITCH_INS)
    }

    fn roll_index(&self) -> Option<usize> {
        Some(IX_ROLL_INS)
    }

    fn gyro_measurement_sigma(&self) -> Option<f64> {
        Some(self.gyro_sigma_radps)
    }
}
