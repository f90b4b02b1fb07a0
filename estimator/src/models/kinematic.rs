//! The kinematic (INS-like) process model: the accelerometer drives the body velocity.
//!
//! # Derivation
//!
//! With `v_b = (u, v, w)` the body velocity over ground, `R` the NED-from-body rotation and
//! `omega = (p, q, r)` the body rate, the NED acceleration is `a_n = R (v_b_dot + omega x v_b)`.
//! The accelerometer reads the specific force `f = R^T (a_n - g_n)` with `g_n = (0, 0, g)`
//! (NED, z down; level at rest `f = (0, 0, -g)`), so
//!
//! ```text
//! v_b_dot = f + R^T g_n - omega x v_b
//! ```
//!
//! With roll = pitch = 0 (`R^T g_n = (0, 0, g)`; [`KinematicBiasModel`] carries a trim
//! pitch theta, and then `R^T g_n = (-g sin(theta), 0, g cos(theta))`: u_dot gains
//! `-g sin(theta)` and w_dot reads `g cos(theta)`) and `omega = (0, 0, r)`,
//! `omega x v_b = (-r v, r u, 0)`, and with the measured specific force `f_m = f + b`
//! (accelerometer bias `b`):
//!
//! ```text
//! u_dot = f_x - b_x + r v
//! v_dot = f_y - b_y - r u
//! w_dot = f_z - b_z + g
//! r_dot = 0                 (random walk, corrected by the gyro measurement)
//! b_dot = -b / tau_b        (Gauss-Markov; tau_b = infinity gives a random walk, the default)
//! b_gz_dot = 0              (gyro z bias, random walk; bias model only)
//! ```
//!
//! # The gyro
//!
//! r has no dynamics of its own here, so what drives it (and through it yaw and the
//! `omega x v` term) is the gyro, applied at its 50 Hz rate as the measurement
//! `gyro_z = r + b_gz` (`EkfConfig::gyro_updates`): r follows the bias-corrected gyro to
//! within its noise. This is the gyro drive of an INS written as a measurement update, which
//! keeps one gyro path for every model and uses each sample once (driving yaw with the gyro
//! *and* applying it as a measurement would count it twice). The heading makes `b_gz`
//! observable: yaw integrates r, and the heading sees the integrated bias. The plain
//! [`KinematicModel`] has no bias states at all (the thesis' baseline): its gyro updates, if
//! enabled, pin r to the biased gyro.
//!
//! Without an IMU sample (`Inputs::imu_valid == false`) the specific force is taken as the
//! level-at-rest value `(0, 0, -g) + b`, i.e. the model coasts at constant velocity (apart
//! from the `omega x v` rotation) and the bias columns of the Jacobian are zero.
//!
//! # Process noise (diagonal Qc)
//!
//! * position: `position_psd` (m^2/s) each axis; yaw: `yaw_psd` (rad^2/s);
//! * u, v, w: `accel_noise_density^2 + model_error_accel_psd` ((m/s^2)^2/Hz), the first from
//!   [`ImuConfig::accel_noise_density_mps2_per_sqrt_hz`], the second the unmodelled tilt:
//!   gravity leaks through roll and pitch as `g sin(pitch)` (about 0.34 m/s^2 at 2 deg);
//! * r: `yaw_accel_psd` ((rad/s^2)^2/Hz), the yaw-rate random walk;
//! * accelerometer biases: `accel_bias_random_walk^2` ((m/s^3)^2/Hz) from
//!   [`ImuConfig::accel_bias_random_walk_mps3_per_sqrt_hz`];
//! * gyro z bias: `gyro_bias_random_walk^2` ((rad/s^2)^2/Hz) from
//!   [`ImuConfig::gyro_bias_random_walk_radps2_per_sqrt_hz`];
//! * trim pitch (bias model only): `pitch_psd` (rad^2/s), initial sigma
//!   `initial_pitch_sigma_rad`. The trim is observable through depth and DVL (the depth
//!   rate is `-sin(theta) u + cos(theta) w`), which separates it from the surge
//!   accelerometer bias it would otherwise be confused with.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};
use shoal_protocol::ImuConfig;

use super::ins::InsConfig;
use super::{GyroBias, ModelError, bias_figures, check_pitch, check_psd, pose_kinematics};
use crate::model::{
    BASE_STATES, IX_DOWN, IX_EAST, IX_GYRO_BIAS_Z, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW,
    Inputs, ProcessModel,
};

/// Index of the x accelerometer bias (m/s^2) in [`KinematicBiasModel`]'s state (after the
/// gyro z bias at [`IX_GYRO_BIAS_Z`](crate::layout::IX_GYRO_BIAS_Z)).
pub const IX_BIAS_X: usize = 9;
/// Index of the y accelerometer bias (m/s^2) in [`KinematicBiasModel`]'s state.
pub const IX_BIAS_Y: usize = 10;
/// Index of the z accelerometer bias (m/s^2) in [`KinematicBiasModel`]'s state.
pub const IX_BIAS_Z: usize = 11;
/// Index of the trim pitch (rad, nose up positive) in [`KinematicBiasModel`]'s state.
pub const IX_PITCH_KINEMATIC: usize = 12;

/// Noise and model settings of the kinematic models (the IMU's own figures come from
/// [`ImuConfig`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KinematicConfig {
    /// Gravity the accelerometer senses, m/s^2. Default 9.81.
    pub gravity_mps2: f64,
    /// Extra white acceleration noise on u, v, w for the model error (gravity leaking through
    /// unmodelled roll and pitch, 4-DOF reduction), (m/s^2)^2/Hz. Default 0.01
    /// (0.1 m/s^2/sqrt(Hz)).
    pub model_error_accel_psd: f64,
    /// Yaw-rate random walk (r_dot = white noise), (rad/s^2)^2/Hz. Default 2.5e-3
    /// (0.05 rad/s^2/sqrt(Hz)).
    pub yaw_accel_psd: f64,
    /// White velocity noise on each position axis (roll/pitch mismatch), m^2/s. Default 1e-4.
    pub position_psd: f64,
    /// White rate noise on yaw (yaw_dot = r holds only when level), rad^2/s. Default 1e-6.
    pub yaw_psd: f64,
    /// Accelerometer bias model of [`KinematicBiasModel`]: `None` (default) is a random walk
    /// (right for the constant turn-on bias), `Some(tau)` a first-order Gauss-Markov process
    /// with correlation time `tau` s.
    pub bias_correlation_time_s: Option<f64>,
    /// Random-walk PSD of the trim pitch of [`KinematicBiasModel`], rad^2/s. Default 1e-6
    /// (as `DynamicConfig::pitch_psd`).
    pub pitch_psd: f64,
    /// Initial sigma of the trim pitch, rad. Default 0.035 (2 deg).
    pub initial_pitch_sigma_rad: f64,
    /// The strapdown INS model's own settings (`[kinematic.ins]`); the fields above that it
    /// reads are `gravity_mps2`, `yaw_accel_psd` and `bias_correlation_time_s`.
    pub ins: InsConfig,
}

impl Default for KinematicConfig {
    fn default() -> Self {
        Self {
            gravity_mps2: 9.81,
            model_error_accel_psd: 0.01,
            yaw_accel_psd: 2.5e-3,
            position_psd: 1e-4,
            yaw_psd: 1e-6,
            bias_correlation_time_s: None,
            pitch_psd: 1e-6,
            initial_pitch_sigma_rad: 0.035,
            ins: InsConfig::default(),
        }
    }
}

impl KinematicConfig {
    /// Checks the shared settings (the INS model reads some of them too).
    pub(super) fn validate(&self) -> Result<(), ModelError> {
        if !(self.gravity_mps2.is_finite() && self.gravity_mps2 > 0.0) {
            return Err(ModelError::InvalidConfig {
                field: "gravity_mps2",
                message: format!("must be finite and > 0, got {}", self.gravity_mps2),
            });
        }
        check_psd("model_error_accel_psd", self.model_error_accel_psd)?;
        check_psd("yaw_accel_psd", self.yaw_accel_psd)?;
        check_psd("position_psd", self.position_psd)?;
        check_psd("yaw_psd", self.yaw_psd)?;
        check_pitch(self.pitch_psd, self.initial_pitch_sigma_rad)?;
        if let Some(tau) = self.bias_correlation_time_s
            && (tau.is_nan() || tau <= 0.0)
        {
            return Err(ModelError::InvalidConfig {
                field: "bias_correlation_time_s",
                message: format!("must be > 0 (or absent for a random walk), got {tau}"),
            });
        }
        Ok(())
    }
}

/// Shared part of both kinematic models: constants fixed at construction.
#[derive(Debug, Clone, PartialEq)]
struct KinematicCore {
    gravity: f64,
    /// `-1 / tau_b` (0 for a random walk).
    bias_decay: f64,
    /// Qc diagonal of the base states.
    q_base: SVector<f64, BASE_STATES>,
    /// Qc of each accelerometer-bias state.
    q_bias: f64,
    /// Initial sigma of each accelerometer-bias state.
    bias_sigma0: f64,
    /// The gyro z-bias state (bias model only).
    gyro_bias: GyroBias,
    /// Qc and initial sigma of the trim pitch (bias model only).
    q_pitch: f64,
    pitch_sigma0: f64,
}

impl KinematicCore {
    fn new(imu: &ImuConfig, config: &KinematicConfig) -> Result<Self, ModelError> {
        config.validate()?;
        check_psd(
            "imu.accel_noise_density_mps2_per_sqrt_hz",
            imu.accel_noise_density_mps2_per_sqrt_hz,
        )?;
        check_psd(
            "imu.accel_bias_random_walk_mps3_per_sqrt_hz",
            imu.accel_bias_random_walk_mps3_per_sqrt_hz,
        )?;
        let accel = imu.accel_noise_density_mps2_per_sqrt_hz.powi(2) + config.model_error_accel_psd;
        let mut q_base = SVector::<f64, BASE_STATES>::zeros();
        q_base[IX_NORTH] = config.position_psd;
        q_base[IX_EAST] = config.position_psd;
        q_base[IX_DOWN] = config.position_psd;
        q_base[IX_YAW] = config.yaw_psd;
        q_base[IX_U] = accel;
        q_base[IX_V] = accel;
        q_base[IX_W] = accel;
        q_base[IX_R] = config.yaw_accel_psd;
        let (q_bias, bias_sigma0) = bias_figures(
            imu.accel_bias_random_walk_mps3_per_sqrt_hz,
            imu.accel_bias_correlation_time_s,
            imu.accel_turn_on_bias_sigma_mps2,
        );
        let gyro_bias = GyroBias::new(imu)?;
        Ok(Self {
            gyro_bias,
            gravity: config.gravity_mps2,
            bias_decay: config.bias_correlation_time_s.map_or(0.0, |tau| -1.0 / tau),
            q_base,
            q_bias,
            bias_sigma0,
            q_pitch: config.pitch_psd,
            pitch_sigma0: config.initial_pitch_sigma_rad,
        })
    }

    /// f and df/dx; the accelerometer biases are read at 9..12 and the trim pitch at 12
    /// when `N == 13` (the gyro z bias at 8 and the pitch are random walks: zero f and
    /// Jacobian row; the gyro bias enters the yaw-rate measurement only).
    #[inline(always)]
    fn derivative<const N: usize>(
        &self,
        x: &SVector<f64, N>,
        inputs: &Inputs,
    ) -> (SVector<f64, N>, SMatrix<f64, N, N>) {
        let with_bias = N > IX_BIAS_Z;
        let pitch_ix = (N > IX_PITCH_KINEMATIC).then_some(IX_PITCH_KINEMATIC);
        let mut f = SVector::<f64, N>::zeros();
        let mut j = SMatrix::<f64, N, N>::zeros();
        pose_kinematics(x, &mut f, &mut j, pitch_ix);
        let (u, v, r) = (x[IX_U], x[IX_V], x[IX_R]);

        // Specific force corrected for the bias, plus gravity in the body frame (level, or
        // pitched: R^T g_n = (-g sin(theta), 0, g cos(theta))); without IMU: at rest.
        let (ax, ay, az) = if inputs.imu_valid {
            let sf = &inputs.specific_force_body_mps2;
            let (bx, by, bz) = if with_bias {
                (x[IX_BIAS_X], x[IX_BIAS_Y], x[IX_BIAS_Z])
            } else {
                (0.0, 0.0, 0.0)
            };
            match pitch_ix {
                Some(ip) => {
                    let (st, ct) = x[ip].sin_cos();
                    j[(IX_U, ip)] = -self.gravity * ct;
                    j[(IX_W, ip)] = -self.gravity * st;
                    (
                        sf.x - bx - self.gravity * st,
                        sf.y - by,
                        sf.z - bz + self.gravity * ct,
                    )
                }
                None => (sf.x - bx, sf.y - by, sf.z - bz + self.gravity),
            }
        } else {
            (0.0, 0.0, 0.0)
        };
        f[IX_U] = ax + r * v;
        f[IX_V] = ay - r * u;
        f[IX_W] = az;
        // f[IX_R] = 0: random walk.

        j[(IX_U, IX_V)] = r;
        j[(IX_U, IX_R)] = v;
        j[(IX_V, IX_U)] = -r;
        j[(IX_V, IX_R)] = -u;
        if with_bias {
            if inputs.imu_valid {
                j[(IX_U, IX_BIAS_X)] = -1.0;
                j[(IX_V, IX_BIAS_Y)] = -1.0;
                j[(IX_W, IX_BIAS_Z)] = -1.0;
            }
            for i in IX_BIAS_X..=IX_BIAS_Z {
                f[i] = self.bias_decay * x[i];
                j[(i, i)] = self.bias_decay;
            }
        }
        (f, j)
    }

    fn process_noise<const N: usize>(&self) -> SMatrix<f64, N, N> {
        let mut q = SMatrix::<f64, N, N>::zeros();
        for i in 0..BASE_STATES {
            q[(i, i)] = self.q_base[i];
        }
        if N > BASE_STATES {
            q[(IX_GYRO_BIAS_Z, IX_GYRO_BIAS_Z)] = self.gyro_bias.psd;
        }
        for i in IX_BIAS_X..N.min(IX_BIAS_Z + 1) {
            q[(i, i)] = self.q_bias;
        }
        if N > IX_PITCH_KINEMATIC {
            q[(IX_PITCH_KINEMATIC, IX_PITCH_KINEMATIC)] = self.q_pitch;
        }
        q
    }
}

/// Kinematic model without biases, N = 8: the raw accelerometer drives u, v, w.
#[derive(Debug, Clone, PartialEq)]
pub struct KinematicModel {
    core: KinematicCore,
    q: SMatrix<f64, 8, 8>,
}

impl KinematicModel {
    /// State dimension.
    pub const N: usize = 8;

    /// Builds the model from the IMU's noise figures and the model settings.
    pub fn new(imu: &ImuConfig, config: &KinematicConfig) -> Result<Self, ModelError> {
        let core = KinematicCore::new(imu, config)?;
        let q = core.process_noise::<8>();
        Ok(Self { core, q })
    }
}

impl ProcessModel<8> for KinematicModel {
    fn name(&self) -> &str {
        "kinematic-nobias"
    }

    fn derivative(
        &self,
        x: &SVector<f64, 8>,
        inputs: &Inputs,
    ) -> (SVector<f64, 8>, SMatrix<f64, 8, 8>) {
        self.core.derivative(x, inputs)
    }

    fn process_noise(&self) -> SMatrix<f64, 8, 8> {
        self.q
    }
}

// `KinematicCore::derivative` finds the pitch at this index when the state is long enough.
const _: () = assert!(IX_PITCH_KINEMATIC == KinematicBiasModel::N - 1);

/// Kinematic model with the gyro z bias `b_gz` (rad/s) at index 8, accelerometer biases
/// `b_x, b_y, b_z` (m/s^2) at indices 9..12 and the trim pitch (rad) at 12, N = 13.
#[derive(Debug, Clone, PartialEq)]
pub struct KinematicBiasModel {
    core: KinematicCore,
    q: SMatrix<f64, 13, 13>,
}

impl KinematicBiasModel {
    /// State dimension.
    pub const N: usize = 13;

    /// Builds the model from the IMU's noise figures and the model settings. The initial
    /// bias sigmas are the IMU's turn-on sigmas combined with the stationary sigmas of its
    /// Gauss-Markov biases.
    pub fn new(imu: &ImuConfig, config: &KinematicConfig) -> Result<Self, ModelError> {
        let core = KinematicCore::new(imu, config)?;
        let q = core.process_noise::<13>();
        Ok(Self { core, q })
    }
}

impl ProcessModel<13> for KinematicBiasModel {
    fn name(&self) -> &str {
        "kinematic"
    }

    fn derivative(
        &self,
        x: &SVector<f64, 13>,
        inputs: &Inputs,
    ) -> (SVector<f64, 13>, SMatrix<f64, 13, 13>) {
        self.core.derivative(x, inputs)
    }

    fn process_noise(&self) -> SMatrix<f64, 13, 13> {
        self.q
    }

    fn initial_extra_sigma(&self) -> SVector<f64, 13> {
        let mut s = SVector::<f64, 13>::zeros();
        s[IX_GYRO_BIAS_Z] = self.core.gyro_bias.sigma0_radps;
        for i in IX_BIAS_X..=IX_BIAS_Z {
            s[i] = self.core.bias_sigma0;
        }
        s[IX_PITCH_KINEMATIC] = self.core.pitch_sigma0;
        s
    }

    fn gyro_bias_index(&self) -> Option<usize> {
        Some(IX_GYRO_BIAS_Z)
    }

    fn pitch_index(&self) -> Option<usize> {
        Some(IX_PITCH_KINEMATIC)
    }
}
