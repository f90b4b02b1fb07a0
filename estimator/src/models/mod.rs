//! EKF process models: the IMU-driven kinematic model (with and without accelerometer
//! biases), the strapdown INS (full attitude from the gyro, `ins.rs`) and the Fossen 4-DOF
//! dynamic model (still water, or with a water current), all implementing
//! [`ProcessModel`](crate::ProcessModel) with analytic Jacobians.
//!
//! # Shared kinematics
//!
//! Every model uses the same pose kinematics. The level form (roll = pitch = 0), used by
//! the plain kinematic baseline and the neural model:
//!
//! ```text
//! north_dot = u cos(yaw) - v sin(yaw)
//! east_dot  = u sin(yaw) + v cos(yaw)
//! down_dot  = w
//! yaw_dot   = r
//! ```
//!
//! (The INS has its own full-attitude kinematics, see [`InsModel`].) The bias-carrying
//! kinematic model and the dynamic models add a trim-pitch state theta
//! (a random walk, their last state) and rotate the body velocity through it (roll still 0;
//! see `pose_kinematics`): a cruising ROV holds about a degree of trim, which the level form
//! reads as a climb. The unmodelled roll enters as a small white "model error" on position
//! and yaw (configurable, see [`KinematicConfig`] and [`DynamicConfig`]).
//!
//! # Units of the noise settings
//!
//! Every `*_psd` setting is a one-sided continuous-time power spectral density, i.e. the
//! diagonal entry of `Qc`; over a step `dt` the state variance grows by about `psd * dt`.
//! A velocity state driven by white acceleration noise of density `sigma` m/s^2/sqrt(Hz) has
//! `psd = sigma^2` in (m/s^2)^2/Hz = m^2/s^3.

mod dynamic;
mod ins;
mod kinematic;
mod thrust;

#[cfg(test)]
mod tests;

pub use dynamic::{
    DynamicConfig, DynamicCurrentModel, DynamicGmModel, DynamicModel, GaussMarkovConfig,
    IX_ACCEL_ERROR, IX_CURRENT_E, IX_CURRENT_N, IX_PITCH_DYNAMIC, IX_PITCH_DYNAMIC_CURRENT,
    IX_PITCH_DYNAMIC_GM,
};
pub use ins::{IX_GYRO_BIAS_X, IX_GYRO_BIAS_Y, IX_PITCH_INS, IX_ROLL_INS, InsConfig, InsModel};
pub use kinematic::{
    IX_BIAS_X, IX_BIAS_Y, IX_BIAS_Z, IX_PITCH_KINEMATIC, KinematicBiasModel, KinematicConfig,
    KinematicModel,
};
pub use thrust::generalized_thrust;
// `pose_kinematics` (below) is public too: the neural model shares it.

use nalgebra::{SMatrix, SVector};
use shoal_protocol::ImuConfig;

use crate::model::{IX_DOWN, IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW};

/// The gyro z-bias state (index [`IX_GYRO_BIAS_Z`](crate::layout::IX_GYRO_BIAS_Z)) as the models carry
/// it: a random walk (`b_gz_dot` = white noise, so f and the Jacobian row are zero) whose
/// density is the IMU's bias random walk, and whose initial sigma covers the turn-on bias
/// plus the stationary part of the simulator's Gauss-Markov bias. A random walk rather than
/// the IMU's 1000 s Gauss-Markov process: over a run the turn-on bias dominates and does not
/// decay. Public so that models outside this crate (the neural one) carry the same state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GyroBias {
    /// Qc entry, (rad/s)^2/s.
    pub psd: f64,
    /// Initial sigma, rad/s.
    pub sigma0_radps: f64,
}

impl GyroBias {
    /// The state's figures from the IMU's; fails on a negative or non-finite figure.
    pub fn new(imu: &ImuConfig) -> Result<Self, ModelError> {
        check_psd(
            "imu.gyro_bias_random_walk_radps2_per_sqrt_hz",
            imu.gyro_bias_random_walk_radps2_per_sqrt_hz,
        )?;
        check_psd(
            "imu.gyro_turn_on_bias_sigma_radps",
            imu.gyro_turn_on_bias_sigma_radps,
        )?;
        let (psd, sigma0_radps) = bias_figures(
            imu.gyro_bias_random_walk_radps2_per_sqrt_hz,
            imu.gyro_bias_correlation_time_s,
            imu.gyro_turn_on_bias_sigma_radps,
        );
        Ok(Self { psd, sigma0_radps })
    }
}

/// The Qc entry and initial sigma of a bias state from an IMU's figures for it: its random
/// walk, the correlation time of its Gauss-Markov part (infinite or <= 0: none) and its
/// turn-on sigma. The initial sigma covers the turn-on bias plus the stationary part of the
/// Gauss-Markov bias.
pub(crate) fn bias_figures(random_walk: f64, tau_s: f64, turn_on_sigma: f64) -> (f64, f64) {
    let psd = random_walk * random_walk;
    let gm_var = if tau_s.is_finite() && tau_s > 0.0 {
        psd * tau_s / 2.0
    } else {
        0.0
    };
    (psd, (turn_on_sigma.powi(2) + gm_var).sqrt())
}

/// Why a process model could not be built or its coefficients replaced.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// A configuration value is out of range; `field` names it.
    #[error("{field} {message}")]
    InvalidConfig {
        /// The configuration field, e.g. `accel_psd[2]`.
        field: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// The 4-DOF inertia matrix `M4 = M_RB + M_A` (rows and columns u, v, w, r) is not
    /// symmetric positive definite, or contains non-finite values.
    #[error("the 4-DOF mass matrix (M_RB + M_A on u, v, w, r) is not positive definite")]
    MassMatrixNotPositiveDefinite,
    /// A hydrodynamic coefficient is not finite; `field` names it.
    #[error("{field} is not finite")]
    NonFinite {
        /// The coefficient, e.g. `linear_damping`.
        field: &'static str,
    },
}

/// Checks that a noise density is finite and non-negative.
pub(crate) fn check_psd(field: &'static str, value: f64) -> Result<(), ModelError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ModelError::InvalidConfig {
            field,
            message: format!("must be finite and >= 0, got {value}"),
        })
    }
}

/// Fills the pose rows (north, east, down, yaw) of `f` and of the Jacobian `j`, which the
/// caller passes zeroed. Returns `(sin(yaw), cos(yaw))` for reuse.
///
/// Level (`pitch_ix = None`): roll = pitch = 0. With a pitch-trim state at `pitch_ix`
/// (roll still 0, pitch theta), the body velocity is rotated by `Rz(yaw) Ry(theta)`:
///
/// ```text
/// north_dot =  cos(yaw) (cos(theta) u + sin(theta) w) - sin(yaw) v
/// east_dot  =  sin(yaw) (cos(theta) u + sin(theta) w) + cos(yaw) v
/// down_dot  = -sin(theta) u + cos(theta) w
/// yaw_dot   =  r / cos(theta)
/// theta_dot =  0                  (random walk)
/// ```
///
/// A cruising ROV holds a trim pitch of about a degree, which the level model turns into a
/// phantom climb of `u sin(theta)` (0.015 m/s at 1 m/s) that the depth updates keep
/// pulling back: a steady depth bias. Depth and DVL together make theta observable.
#[inline(always)]
pub fn pose_kinematics<const N: usize>(
    x: &SVector<f64, N>,
    f: &mut SVector<f64, N>,
    j: &mut SMatrix<f64, N, N>,
    pitch_ix: Option<usize>,
) -> (f64, f64) {
    let (s, c) = x[IX_YAW].sin_cos();
    let (u, v) = (x[IX_U], x[IX_V]);
    let Some(ip) = pitch_ix else {
        f[IX_NORTH] = u * c - v * s;
        f[IX_EAST] = u * s + v * c;
        f[IX_DOWN] = x[IX_W];
        f[IX_YAW] = x[IX_R];

        j[(IX_NORTH, IX_YAW)] = -u * s - v * c;
        j[(IX_NORTH, IX_U)] = c;
        j[(IX_NORTH, IX_V)] = -s;
        j[(IX_EAST, IX_YAW)] = u * c - v * s;
        j[(IX_EAST, IX_U)] = s;
        j[(IX_EAST, IX_V)] = c;
        j[(IX_DOWN, IX_W)] = 1.0;
        j[(IX_YAW, IX_R)] = 1.0;
        return (s, c);
    };
    let (st, ct) = x[ip].sin_cos();
    let (w, r) = (x[IX_W], x[IX_R]);
    // Forward speed in the horizontal plane, and its derivative in theta.
    let h = ct * u + st * w;
    let dh = -st * u + ct * w;
    f[IX_NORTH] = c * h - s * v;
    f[IX_EAST] = s * h + c * v;
    f[IX_DOWN] = -st * u + ct * w;
    f[IX_YAW] = r / ct;

    j[(IX_NORTH, IX_YAW)] = -s * h - c * v;
    j[(IX_NORTH, IX_U)] = c * ct;
    j[(IX_NORTH, IX_V)] = -s;
    j[(IX_NORTH, IX_W)] = c * st;
    j[(IX_NORTH, ip)] = c * dh;
    j[(IX_EAST, IX_YAW)] = c * h - s * v;
    j[(IX_EAST, IX_U)] = s * ct;
    j[(IX_EAST, IX_V)] = c;
    j[(IX_EAST, IX_W)] = s * st;
    j[(IX_EAST, ip)] = s * dh;
    j[(IX_DOWN, IX_U)] = -st;
    j[(IX_DOWN, IX_W)] = ct;
    j[(IX_DOWN, ip)] = -ct * u - st * w;
    j[(IX_YAW, IX_R)] = 1.0 / ct;
    j[(IX_YAW, ip)] = r * st / (ct * ct);
    (s, c)
}

/// Pitch-trim settings shared by the models that carry the state.
pub(crate) fn check_pitch(psd: f64, sigma0: f64) -> Result<(), ModelError> {
    check_psd("pitch_psd", psd)?;
    check_psd("initial_pitch_sigma_rad", sigma0)
}
