//! The simulator's true kinematic state at one instant: what every sensor model samples.

use nalgebra::{UnitQuaternion, Vector3};

/// True state of one vehicle at `stamp_ns`, as produced by the 6-DOF simulator and consumed by
/// the sensor models, the controller and the ground-truth publisher.
///
/// Frames: NED world (x north, y east, z down) and SNAME body (x forward, y starboard, z down).
#[derive(Debug, Clone, PartialEq)]
pub struct TruthSample {
    /// Simulated time since the start of the run, nanoseconds.
    pub stamp_ns: u64,
    /// Position of the body origin in NED, metres.
    pub position_ned_m: Vector3<f64>,
    /// Attitude: rotates body-frame vectors into NED.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Linear velocity over ground (u, v, w) in the body frame, m/s.
    pub velocity_body_mps: Vector3<f64>,
    /// Angular rate (p, q, r) in the body frame, rad/s.
    pub angular_rate_body_radps: Vector3<f64>,
    /// Inertial linear acceleration of the body origin, expressed in the body frame, m/s^2
    /// (`d(v)/dt + omega x v`, gravity not included). An accelerometer measures this minus
    /// gravity expressed in the body frame.
    pub accel_body_mps2: Vector3<f64>,
    /// Water current over ground in NED, m/s.
    pub current_ned_mps: Vector3<f64>,
}

impl TruthSample {
    /// A vehicle at rest at `position_ned_m`, heading `yaw_rad`, level.
    pub fn at_rest(position_ned_m: Vector3<f64>, yaw_rad: f64) -> Self {
        Self {
            stamp_ns: 0,
            position_ned_m,
            ned_from_body: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            velocity_body_mps: Vector3::zeros(),
            angular_rate_body_radps: Vector3::zeros(),
            accel_body_mps2: Vector3::zeros(),
            current_ned_mps: Vector3::zeros(),
        }
    }

    /// Yaw (heading from north, clockwise positive seen from above), radians in (-pi, pi].
    pub fn yaw_rad(&self) -> f64 {
        self.ned_from_body.euler_angles().2
    }
}
