//! The process-model interface every EKF process model implements (kinematic, dynamic,
//! neural), and the inputs they are driven by.
//!
//! State layout shared by all models (NED world, SNAME body, roll taken as zero except in
//! the INS model, which carries it):
//! index 0..8 = north_m, east_m, down_m, yaw_rad, u_mps, v_mps, w_mps, r_radps. Models may
//! append states after index 7; a model that carries the gyro z bias has it at index 8
//! ([`IX_GYRO_BIAS_Z`]), then its own states (accelerometer biases, water current), and a
//! model with a trim-pitch state has it last ([`ProcessModel::pitch_index`]); without one,
//! pitch is taken as zero too.
//! Measurement models read the first eight, plus the gyro bias for the yaw-rate update.

use nalgebra::{SMatrix, SVector, Vector3, Vector6};
use shoal_protocol::HydroCoefficients;

use crate::ModelError;

/// Index of north position (m).
pub const IX_NORTH: usize = 0;
/// Index of east position (m).
pub const IX_EAST: usize = 1;
/// Index of down position, i.e. depth (m).
pub const IX_DOWN: usize = 2;
/// Index of yaw (rad, from north, clockwise positive).
pub const IX_YAW: usize = 3;
/// Index of surge velocity u (m/s, body).
pub const IX_U: usize = 4;
/// Index of sway velocity v (m/s, body).
pub const IX_V: usize = 5;
/// Index of heave velocity w (m/s, body).
pub const IX_W: usize = 6;
/// Index of yaw rate r (rad/s, body).
pub const IX_R: usize = 7;
/// Number of states every model has.
pub const BASE_STATES: usize = 8;
/// Index of the gyro z bias b_gz (rad/s) in the models that carry it
/// ([`ProcessModel::gyro_bias_index`]); the gyro measures r + b_gz.
pub const IX_GYRO_BIAS_Z: usize = 8;

/// Inputs held constant between two telemetry messages (zero-order hold): the latest IMU
/// sample and the latest generalized thrust.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    /// Latest accelerometer specific force, body frame, m/s^2 (level at rest: (0, 0, -g)).
    pub specific_force_body_mps2: Vector3<f64>,
    /// Latest gyro rate (p, q, r), body frame, rad/s.
    pub angular_rate_body_radps: Vector3<f64>,
    /// Whether an IMU sample has been received.
    pub imu_valid: bool,
    /// Generalized thrust [X, Y, Z, K, M, N] (N, N m) from the latest rotor commands,
    /// through the vehicle's thruster model and allocation geometry.
    pub tau_body: Vector6<f64>,
    /// Whether a thruster state has been received.
    pub thrust_valid: bool,
}

/// A continuous-time process model x_dot = f(x, inputs) with its exact Jacobian.
pub trait ProcessModel<const N: usize>: Send + Clone {
    /// Model name as it appears in keys and logs (`kinematic`, `dynamic`, ...).
    fn name(&self) -> &str;

    /// The state derivative f(x, inputs) and its exact Jacobian df/dx (N x N).
    fn derivative(
        &self,
        x: &SVector<f64, N>,
        inputs: &Inputs,
    ) -> (SVector<f64, N>, SMatrix<f64, N, N>);

    /// Continuous-time process-noise spectral density Qc (N x N): the discretised noise
    /// over dt is about Qc dt.
    fn process_noise(&self) -> SMatrix<f64, N, N>;

    /// Initial standard deviations of the model's own states (index >= 8), used when a
    /// filter is (re)initialised; the base states' are set by the filter.
    fn initial_extra_sigma(&self) -> SVector<f64, N> {
        SVector::zeros()
    }

    /// Index of the gyro z-bias state, if the model carries one: the yaw-rate measurement is
    /// then r + b_gz instead of r. Default `None`.
    fn gyro_bias_index(&self) -> Option<usize> {
        None
    }

    /// Whether [`derivative`](Self::derivative) reads the IMU inputs (specific force, gyro
    /// rates, `imu_valid`). Default `true`. A model driven by thrust alone (Fossen, neural)
    /// returns `false`, and its filter then skips IMU samples outright unless gyro updates
    /// are on: no prediction to their stamps and nothing in the history. At 50 Hz they are
    /// more than half of a vehicle's messages, and predicting to them changed nothing but
    /// the integration grid.
    fn uses_imu(&self) -> bool {
        true
    }

    /// Index of the trim-pitch state (rad, nose up positive), if the model carries one:
    /// the pose kinematics then rotate the body velocity through it, and estimates report
    /// it. Default `None` (level: roll = pitch = 0).
    fn pitch_index(&self) -> Option<usize> {
        None
    }

    /// Index of the roll state (rad, starboard down positive), if the model carries one
    /// (the INS model); estimates then report it. Default `None` (roll taken as zero).
    fn roll_index(&self) -> Option<usize> {
        None
    }

    /// `Some(sigma)` when the model's attitude is driven by the gyro (the INS model): its
    /// filter then applies every gyro z sample as a measurement of r (+ b_gz) with this
    /// one-sigma noise, rad/s, whatever `EkfConfig::gyro_updates` and `gyro_sigma_radps`
    /// say. Default `None`: the filter's configuration decides.
    fn gyro_measurement_sigma(&self) -> Option<f64> {
        None
    }

    /// Replaces the model's hydrodynamic coefficients (added mass and damping: online
    /// identification). `Ok(true)` when the model took them, `Ok(false)` when it has none
    /// (the default: kinematic and neural models); on error the coefficients in force stay.
    fn set_hydrodynamics(&mut self, _hydro: &HydroCoefficients) -> Result<bool, ModelError> {
        Ok(false)
    }
}
