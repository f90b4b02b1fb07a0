//! The 6-DOF rigid-body simulator: Fossen's equations of motion, integrated with RK4.
//!
//! # Model
//!
//! With `nu = [v; omega]` the body velocity over ground (SNAME body frame: x forward,
//! y starboard, z down) and `eta` the NED position and attitude,
//!
//! ```text
//! (M_RB + M_A) nu_dot + C_RB(nu) nu + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau
//! eta_dot = J(eta) nu            (p_dot = R v,  q_dot = q (x) [0, omega] / 2)
//! ```
//!
//! * `M_RB` is the rigid-body mass matrix about the body origin (general CG `r_g`), `M_A` the
//!   full 6x6 added mass (symmetrised), both from the [`VehicleDescription`].
//! * Coriolis and centripetal terms use Fossen's (2011) momentum form, valid for any symmetric
//!   mass matrix `M = [[M11, M12], [M21, M22]]`: with `[a1; a2] = M nu`,
//!   `C(nu) = [[0, -S(a1)], [-S(a1), -S(a2)]]`, so `C(nu) nu = [w x a1; v x a1 + w x a2]`.
//!   This is eq. 6.43 for `C_A` (applied to `nu_r`) and Theorem 3.2 for `C_RB` (with `r_g`).
//!   Both are skew-symmetric, so they do no work: without damping and restoring forces the
//!   kinetic energy `nu^T M nu / 2` is conserved.
//! * `nu_r = nu - [R^T v_current; 0]` is the velocity relative to the water: damping
//!   `D(nu_r) nu_r = -(D_lin nu_r + D_quad |nu_r| nu_r)` (coefficients negative in the file)
//!   and the added-mass Coriolis act on it. As written above (and in UUV Simulator), the
//!   inertia term uses `nu_dot`; the `M_A d(R^T v_c)/dt` term of a rotating vehicle in a
//!   current is neglected.
//! * `g(eta)`: weight at the CG, buoyancy at the CB, fully submerged (Fossen eq. 4.6).
//!
//! The mass matrix is constant, so it is inverted once (Cholesky) when the model is built or
//! its hydrodynamics change; a step then costs four derivative evaluations of a few hundred
//! flops. Attitude is a unit quaternion `ned_from_body`, renormalised after every step.
//! Inputs (`tau`, current) are held constant over a step (zero-order hold); the caller picks
//! `dt` (100 Hz or faster).
//!
//! [`SimulatedVehicle`] puts the pieces together: [`ThrusterBank`] (allocation, rotors,
//! thrust), [`WaterCurrent`] and [`SixDofSimulator`], and produces a [`TruthSample`] with the
//! inertial acceleration that the IMU model needs.

use nalgebra::{Matrix3, Matrix6, Quaternion, SVector, UnitQuaternion, Vector3, Vector6};
use shoal_protocol::{HydroCoefficients, VehicleDescription};

use crate::{Allocation, ThrusterBank, TruthSample, WaterCurrent};

/// Errors building a dynamics model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    /// `M_RB + M_A` has no Cholesky factor (it is not symmetric positive definite).
    #[error("the mass matrix M_RB + M_A is not positive definite")]
    MassMatrixNotPositiveDefinite,
}

/// Kinematic and kinetic state of a rigid body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyState {
    /// Position of the body origin in NED, m.
    pub position_ned_m: Vector3<f64>,
    /// Attitude: rotates body-frame vectors into NED.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Linear velocity over ground (u, v, w), body frame, m/s.
    pub velocity_body_mps: Vector3<f64>,
    /// Angular rate (p, q, r), body frame, rad/s.
    pub angular_rate_body_radps: Vector3<f64>,
}

impl RigidBodyState {
    /// At rest at `position_ned_m`, level, heading `yaw_rad`.
    pub fn at_rest(position_ned_m: Vector3<f64>, yaw_rad: f64) -> Self {
        Self {
            position_ned_m,
            ned_from_body: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            velocity_body_mps: Vector3::zeros(),
            angular_rate_body_radps: Vector3::zeros(),
        }
    }

    /// The kinematic part of a truth sample.
    pub fn from_truth(truth: &TruthSample) -> Self {
        Self {
            position_ned_m: truth.position_ned_m,
            ned_from_body: truth.ned_from_body,
            velocity_body_mps: truth.velocity_body_mps,
            angular_rate_body_radps: truth.angular_rate_body_radps,
        }
    }

    /// Generalized velocity `nu = [u, v, w, p, q, r]`.
    pub fn nu(&self) -> Vector6<f64> {
        let (v, w) = (self.velocity_body_mps, self.angular_rate_body_radps);
        Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
    }

    /// Sets the generalized velocity from `nu = [u, v, w, p, q, r]`.
    pub fn set_nu(&mut self, nu: &Vector6<f64>) {
        self.velocity_body_mps = nu.fixed_rows::<3>(0).into_owned();
        self.angular_rate_body_radps = nu.fixed_rows::<3>(3).into_owned();
    }

    /// Velocity over ground in NED, m/s.
    pub fn velocity_ned_mps(&self) -> Vector3<f64> {
        self.ned_from_body * self.velocity_body_mps
    }
}

/// Packed integration state: position (3), quaternion w, x, y, z (4), nu (6).
type Packed = SVector<f64, 13>;

fn pack(s: &RigidBodyState) -> Packed {
    let q = s.ned_from_body.quaternion();
    let mut x = Packed::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&s.position_ned_m);
    x[3] = q.w;
    x[4] = q.i;
    x[5] = q.j;
    x[6] = q.k;
    x.fixed_rows_mut::<3>(7).copy_from(&s.velocity_body_mps);
    x.fixed_rows_mut::<3>(10)
        .copy_from(&s.angular_rate_body_radps);
    x
}

fn unpack(x: &Packed) -> RigidBodyState {
    RigidBodyState {
        position_ned_m: x.fixed_rows::<3>(0).into_owned(),
        ned_from_body: UnitQuaternion::from_quaternion(Quaternion::new(x[3], x[4], x[5], x[6])),
        velocity_body_mps: x.fixed_rows::<3>(7).into_owned(),
        angular_rate_body_radps: x.fixed_rows::<3>(10).into_owned(),
    }
}

/// Rotation matrix `ned_from_body` of the (not necessarily unit) quaternion (w, x, y, z).
#[inline]
fn rotation(w: f64, x: f64, y: f64, z: f64) -> Matrix3<f64> {
    let n2 = w * w + x * x + y * y + z * z;
    let s = 2.0 / n2;
    let (xx, yy, zz) = (x * x * s, y * y * s, z * z * s);
    let (xy, xz, yz) = (x * y * s, x * z * s, y * z * s);
    let (wx, wy, wz) = (w * x * s, w * y * s, w * z * s);
    Matrix3::new(
        1.0 - yy - zz,
        xy - wz,
        xz + wy,
        xy + wz,
        1.0 - xx - zz,
        yz - wx,
        xz - wy,
        yz + wx,
        1.0 - xx - yy,
    )
}

/// Constant parameters of the Fossen 6-DOF model, prepared for fast evaluation.
#[derive(Debug, Clone)]
pub struct FossenModel {
    m_rb: Matrix6<f64>,
    m_a: Matrix6<f64>,
    m_inv: Matrix6<f64>,
    d_lin: Vector6<f64>,
    d_quad: Vector6<f64>,
    r_g: Vector3<f64>,
    r_b: Vector3<f64>,
    weight_n: f64,
    buoyancy_n: f64,
}

impl FossenModel {
    /// Builds the model of `description` and factors its mass matrix.
    ///
    /// # Errors
    /// When `M_RB + M_A` is not positive definite (never for a validated description).
    pub fn new(description: &VehicleDescription) -> Result<Self, DynamicsError> {
        let rb = &description.rigid_body;
        let mut model = Self {
            m_rb: description.mass_matrix_rigid_body(),
            m_a: Matrix6::zeros(),
            m_inv: Matrix6::zeros(),
            d_lin: Vector6::zeros(),
            d_quad: Vector6::zeros(),
            r_g: rb.cg(),
            r_b: rb.cb(),
            weight_n: rb.weight_n(),
            buoyancy_n: rb.buoyancy_n(),
        };
        model.set_hydrodynamics(&description.hydrodynamics)?;
        Ok(model)
    }

    /// Replaces the added mass and damping (e.g. with identified coefficients) and re-factors
    /// the mass matrix. On error the model is unchanged.
    ///
    /// # Errors
    /// When the new `M_RB + M_A` is not positive definite.
    pub fn set_hydrodynamics(&mut self, hydro: &HydroCoefficients) -> Result<(), DynamicsError> {
        let m_a = hydro.added_mass_matrix();
        let m_inv = (self.m_rb + m_a)
            .cholesky()
            .ok_or(DynamicsError::MassMatrixNotPositiveDefinite)?
            .inverse();
        self.m_a = m_a;
        self.m_inv = (m_inv + m_inv.transpose()) * 0.5;
        self.d_lin = hydro.linear_damping_vector();
        self.d_quad = hydro.quadratic_damping_vector();
        Ok(())
    }

    /// Total mass matrix `M_RB + M_A`.
    pub fn mass_matrix(&self) -> Matrix6<f64> {
        self.m_rb + self.m_a
    }

    /// Weight, N.
    pub fn weight_n(&self) -> f64 {
        self.weight_n
    }

    /// Buoyancy, N.
    pub fn buoyancy_n(&self) -> f64 {
        self.buoyancy_n
    }

    /// Kinetic energy `nu^T (M_RB + M_A) nu / 2` of the body and the entrained water, J.
    pub fn kinetic_energy_j(&self, nu: &Vector6<f64>) -> f64 {
        0.5 * nu.dot(&(self.mass_matrix() * nu))
    }

    /// Potential energy of weight and buoyancy relative to the NED origin, J:
    /// `-W z_cg + B z_cb` (NED z down; weight pulls down, buoyancy up).
    pub fn potential_energy_j(&self, state: &RigidBodyState) -> f64 {
        let z_cg = state.position_ned_m.z + (state.ned_from_body * self.r_g).z;
        let z_cb = state.position_ned_m.z + (state.ned_from_body * self.r_b).z;
        -self.weight_n * z_cg + self.buoyancy_n * z_cb
    }

    /// `nu_dot` at `state` under body-frame generalized force `tau_body` (N, N m) and water
    /// current `current_ned_mps`.
    pub fn acceleration(
        &self,
        state: &RigidBodyState,
        tau_body: &Vector6<f64>,
        current_ned_mps: &Vector3<f64>,
    ) -> Vector6<f64> {
        let q = state.ned_from_body.quaternion();
        let r = rotation(q.w, q.i, q.j, q.k);
        self.nu_dot(
            &r,
            &state.velocity_body_mps,
            &state.angular_rate_body_radps,
            tau_body,
            current_ned_mps,
        )
    }

    #[inline]
    fn nu_dot(
        &self,
        ned_from_body: &Matrix3<f64>,
        v: &Vector3<f64>,
        w: &Vector3<f64>,
        tau: &Vector6<f64>,
        current_ned: &Vector3<f64>,
    ) -> Vector6<f64> {
        let current_body = ned_from_body.tr_mul(current_ned);
        let v_r = v - current_body;
        let nu = Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z);
        let nu_r = Vector6::new(v_r.x, v_r.y, v_r.z, w.x, w.y, w.z);

        // Coriolis, momentum form: C(nu) nu = [w x a1; v x a1 + w x a2], [a1; a2] = M nu.
        let p_rb = self.m_rb * nu;
        let p_a = self.m_a * nu_r;
        let (rb1, rb2) = (p_rb.fixed_rows::<3>(0), p_rb.fixed_rows::<3>(3));
        let (a1, a2) = (p_a.fixed_rows::<3>(0), p_a.fixed_rows::<3>(3));
        let cor_f = w.cross(&rb1) + w.cross(&a1);
        let cor_m = v.cross(&rb1) + w.cross(&rb2) + v_r.cross(&a1) + w.cross(&a2);

        // Restoring: g = -[f_g + f_b; r_g x f_g + r_b x f_b], f_g = W R^T e3, f_b = -B R^T e3.
        let down_body = Vector3::new(
            ned_from_body[(2, 0)],
            ned_from_body[(2, 1)],
            ned_from_body[(2, 2)],
        );
        let f_g = down_body * self.weight_n;
        let f_b = down_body * -self.buoyancy_n;
        let rest_f = f_g + f_b;
        let rest_m = self.r_g.cross(&f_g) + self.r_b.cross(&f_b);

        // Damping force the water applies (coefficients are negative).
        let damp = (self.d_lin + self.d_quad.component_mul(&nu_r.abs())).component_mul(&nu_r);

        let cor = Vector6::new(cor_f.x, cor_f.y, cor_f.z, cor_m.x, cor_m.y, cor_m.z);
        let rest = Vector6::new(rest_f.x, rest_f.y, rest_f.z, rest_m.x, rest_m.y, rest_m.z);
        // M nu_dot = tau - C nu - C_A nu_r - D nu_r - g = tau - cor + damp + rest.
        self.m_inv * (tau - cor + damp + rest)
    }

    /// Time derivative of the packed state.
    #[inline]
    fn derivative(&self, x: &Packed, tau: &Vector6<f64>, current_ned: &Vector3<f64>) -> Packed {
        let (qw, qx, qy, qz) = (x[3], x[4], x[5], x[6]);
        let r = rotation(qw, qx, qy, qz);
        let v = Vector3::new(x[7], x[8], x[9]);
        let w = Vector3::new(x[10], x[11], x[12]);
        let p_dot = r * v;
        let nu_dot = self.nu_dot(&r, &v, &w, tau, current_ned);
        let mut d = Packed::zeros();
        d[0] = p_dot.x;
        d[1] = p_dot.y;
        d[2] = p_dot.z;
        // q_dot = q (x) [0, w] / 2 (Hamilton product, w in the body frame).
        d[3] = 0.5 * (-qx * w.x - qy * w.y - qz * w.z);
        d[4] = 0.5 * (qw * w.x + qy * w.z - qz * w.y);
        d[5] = 0.5 * (qw * w.y - qx * w.z + qz * w.x);
        d[6] = 0.5 * (qw * w.z + qx * w.y - qy * w.x);
        d.fixed_rows_mut::<6>(7).copy_from(&nu_dot);
        d
    }
}

/// Integrates one rigid body with fixed-step RK4 and keeps the simulated clock.
#[derive(Debug, Clone)]
pub struct SixDofSimulator {
    model: FossenModel,
    x: Packed,
    state: RigidBodyState,
    stamp_ns: u64,
    tau_body: Vector6<f64>,
    current_ned_mps: Vector3<f64>,
}

impl SixDofSimulator {
    /// A simulator at `initial`, clock at 0.
    pub fn new(model: FossenModel, initial: RigidBodyState) -> Self {
        let mut sim = Self {
            model,
            x: Packed::zeros(),
            state: initial,
            stamp_ns: 0,
            tau_body: Vector6::zeros(),
            current_ned_mps: Vector3::zeros(),
        };
        sim.set_state(initial);
        sim
    }

    /// The model (coefficients).
    pub fn model(&self) -> &FossenModel {
        &self.model
    }

    /// Mutable access to the model, e.g. for [`FossenModel::set_hydrodynamics`].
    pub fn model_mut(&mut self) -> &mut FossenModel {
        &mut self.model
    }

    /// Current state.
    pub fn state(&self) -> &RigidBodyState {
        &self.state
    }

    /// Overwrites the state (the attitude is renormalised).
    pub fn set_state(&mut self, state: RigidBodyState) {
        self.x = pack(&state);
        self.renormalise();
        self.state = unpack(&self.x);
    }

    /// Simulated time, ns since the start.
    pub fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }

    /// Sets the simulated clock.
    pub fn set_stamp_ns(&mut self, stamp_ns: u64) {
        self.stamp_ns = stamp_ns;
    }

    fn renormalise(&mut self) {
        let n = (self.x[3] * self.x[3]
            + self.x[4] * self.x[4]
            + self.x[5] * self.x[5]
            + self.x[6] * self.x[6])
            .sqrt();
        if n > 0.0 && n.is_finite() {
            for i in 3..7 {
                self.x[i] /= n;
            }
        } else {
            self.x[3] = 1.0;
            self.x[4] = 0.0;
            self.x[5] = 0.0;
            self.x[6] = 0.0;
        }
    }

    /// Advances by `dt_s` seconds with RK4, holding `tau_body` (N, N m, body frame) and
    /// `current_ned_mps` constant over the step, then renormalises the attitude.
    ///
    /// # Panics
    /// When `dt_s` is not finite and positive.
    pub fn step(&mut self, dt_s: f64, tau_body: &Vector6<f64>, current_ned_mps: &Vector3<f64>) {
        assert!(
            dt_s.is_finite() && dt_s > 0.0,
            "time step must be > 0, got {dt_s}"
        );
        self.tau_body = *tau_body;
        self.current_ned_mps = *current_ned_mps;
        let m = &self.model;
        let x = &self.x;
        let k1 = m.derivative(x, tau_body, current_ned_mps);
        let k2 = m.derivative(&(x + k1 * (0.5 * dt_s)), tau_body, current_ned_mps);
        let k3 = m.derivative(&(x + k2 * (0.5 * dt_s)), tau_body, current_ned_mps);
        let k4 = m.derivative(&(x + k3 * dt_s), tau_body, current_ned_mps);
        self.x += (k1 + (k2 + k3) * 2.0 + k4) * (dt_s / 6.0);
        self.renormalise();
        self.state = unpack(&self.x);
        self.stamp_ns = self.stamp_ns.saturating_add((dt_s * 1e9).round() as u64);
    }

    /// Truth at the current state, with the acceleration evaluated under the inputs of the
    /// last step.
    pub fn truth_sample(&self) -> TruthSample {
        self.truth_sample_with(&self.tau_body, &self.current_ned_mps)
    }

    /// Truth at the current state, with the acceleration evaluated under `tau_body` and
    /// `current_ned_mps`: `accel_body_mps2 = v_dot + omega x v`.
    pub fn truth_sample_with(
        &self,
        tau_body: &Vector6<f64>,
        current_ned_mps: &Vector3<f64>,
    ) -> TruthSample {
        let s = &self.state;
        let nu_dot = self.model.acceleration(s, tau_body, current_ned_mps);
        let v_dot = nu_dot.fixed_rows::<3>(0).into_owned();
        TruthSample {
            stamp_ns: self.stamp_ns,
            position_ned_m: s.position_ned_m,
            ned_from_body: s.ned_from_body,
            velocity_body_mps: s.velocity_body_mps,
            angular_rate_body_radps: s.angular_rate_body_radps,
            accel_body_mps2: v_dot + s.angular_rate_body_radps.cross(&s.velocity_body_mps),
            current_ned_mps: *current_ned_mps,
        }
    }
}

/// One simulated vehicle: thrusters, water current and rigid-body dynamics.
///
/// Per [`SimulatedVehicle::step`]: the hull feels the thrust of the rotor commands at the
/// start of the step and the current at that moment (zero-order hold), then the rotors and the
/// current advance by the same `dt`.
#[derive(Debug, Clone)]
pub struct SimulatedVehicle {
    dynamics: SixDofSimulator,
    thrusters: ThrusterBank,
    current: WaterCurrent,
}

impl SimulatedVehicle {
    /// A vehicle of `description` starting at `initial` (its stamp starts the clock), rotors
    /// at rest.
    ///
    /// # Errors
    /// When the mass matrix is not positive definite.
    pub fn new(
        description: &VehicleDescription,
        current: WaterCurrent,
        initial: &TruthSample,
    ) -> Result<Self, DynamicsError> {
        let mut dynamics = SixDofSimulator::new(
            FossenModel::new(description)?,
            RigidBodyState::from_truth(initial),
        );
        dynamics.set_stamp_ns(initial.stamp_ns);
        Ok(Self {
            dynamics,
            thrusters: ThrusterBank::new(&description.thrusters),
            current,
        })
    }

    /// Allocates a desired generalized force (body frame, N and N m) to the rotor set points.
    pub fn command_generalized_force(&mut self, tau_body: &Vector6<f64>) -> Allocation {
        self.thrusters.command_generalized_force(tau_body)
    }

    /// Sets the rotor set points directly (clamped to the thrust limit).
    ///
    /// # Panics
    /// When the slice length differs from the number of thrusters.
    pub fn set_rotor_setpoints(&mut self, setpoints: &[f64]) {
        self.thrusters.set_rotor_setpoints(setpoints);
    }

    /// Advances everything by `dt_s` seconds.
    ///
    /// # Panics
    /// When `dt_s` is not finite and positive.
    pub fn step(&mut self, dt_s: f64) {
        let tau = self.thrusters.generalized_force();
        let current = self.current.velocity_ned_mps();
        self.dynamics.step(dt_s, &tau, &current);
        self.thrusters.step(dt_s);
        self.current.step(dt_s);
    }

    /// The true state now, with the acceleration under the present thrust and current.
    pub fn truth(&self) -> TruthSample {
        self.dynamics.truth_sample_with(
            &self.thrusters.generalized_force(),
            &self.current.velocity_ned_mps(),
        )
    }

    /// The rotor commands, as a real vehicle would report them.
    pub fn rotor_commands(&self) -> &[f64] {
        self.thrusters.rotor_commands()
    }

    /// The thrusters.
    pub fn thrusters(&self) -> &ThrusterBank {
        &self.thrusters
    }

    /// Mutable access to the thrusters.
    pub fn thrusters_mut(&mut self) -> &mut ThrusterBank {
        &mut self.thrusters
    }

    /// The rigid-body simulator.
    pub fn dynamics(&self) -> &SixDofSimulator {
        &self.dynamics
    }

    /// Mutable access to the rigid-body simulator.
    pub fn dynamics_mut(&mut self) -> &mut SixDofSimulator {
        &mut self.dynamics
    }

    /// The water current.
    pub fn current(&self) -> &WaterCurrent {
        &self.current
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRUTH: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/vehicles/rexrov.toml"
    );
    const NOMINAL: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/vehicles/rexrov-nominal.toml"
    );

    fn load(path: &str) -> VehicleDescription {
        VehicleDescription::load(path).unwrap()
    }

    /// Volume set so that buoyancy equals weight.
    fn neutral(mut d: VehicleDescription) -> VehicleDescription {
        d.rigid_body.volume_m3 = d.rigid_body.mass_kg / d.rigid_body.fluid_density_kgpm3;
        d
    }

    fn surge_root(x_u: f64, x_uu: f64, thrust_n: f64) -> f64 {
        // X_uu u^2 + X_u u + T = 0 for u > 0; X_uu, X_u < 0.
        (-x_u - (x_u * x_u - 4.0 * x_uu * thrust_n).sqrt()) / (2.0 * x_uu)
    }

    fn surge(thrust_n: f64) -> Vector6<f64> {
        Vector6::new(thrust_n, 0.0, 0.0, 0.0, 0.0, 0.0)
    }

    #[test]
    fn steady_surge_speed_matches_the_damping_root() {
        // Nominal model (diagonal added mass): pure surge is an exact solution, so the speed
        // must settle on the root of X_u u + X_u|u| |u| u + T = 0.
        let d = neutral(load(NOMINAL));
        let h = &d.hydrodynamics;
        for thrust in [100.0, 500.0, 1500.0] {
            let expected = surge_root(h.linear_damping[0], h.quadratic_damping[0], thrust);
            let mut sim = SixDofSimulator::new(
                FossenModel::new(&d).unwrap(),
                RigidBodyState::at_rest(Vector3::new(0.0, 0.0, 20.0), 0.3),
            );
            for _ in 0..6000 {
                sim.step(0.01, &surge(thrust), &Vector3::zeros());
            }
            let u = sim.state().velocity_body_mps.x;
            assert!(
                ((u - expected) / expected).abs() < 1e-3,
                "T = {thrust}: u = {u}, expected {expected}"
            );
            // The vehicle goes straight along its heading.
            let v_ned = sim.state().velocity_ned_mps();
            assert!((v_ned.y.atan2(v_ned.x) - 0.3).abs() < 1e-6);
        }
        // Check the numbers themselves for one case: T = 500 N on the nominal model.
        assert!((surge_root(-70.0, -700.0, 500.0) - 0.796_632).abs() < 1e-6);
    }

    #[test]
    fn steady_surge_through_thrusters_and_rotors() {
        let d = neutral(load(NOMINAL));
        let h = &d.hydrodynamics;
        let thrust = 800.0;
        let expected = surge_root(h.linear_damping[0], h.quadratic_damping[0], thrust);
        let start = TruthSample::at_rest(Vector3::new(0.0, 0.0, 20.0), 0.0);
        let mut vehicle = SimulatedVehicle::new(&d, WaterCurrent::still(), &start).unwrap();
        let allocation = vehicle.command_generalized_force(&surge(thrust));
        assert!(!allocation.saturated);
        for _ in 0..6000 {
            vehicle.step(0.01);
        }
        let truth = vehicle.truth();
        let u = truth.velocity_body_mps.x;
        assert!(
            ((u - expected) / expected).abs() < 1e-3,
            "u = {u}, expected {expected}"
        );
        assert_eq!(truth.stamp_ns, 60_000_000_000);
        assert!(
            truth.accel_body_mps2.norm() < 1e-4,
            "steady: {}",
            truth.accel_body_mps2
        );
        let c = vehicle.rotor_commands();
        assert!(c[4] > 0.0 && c[6] < 0.0, "rotor commands {c:?}");
    }

    #[test]
    fn truth_model_is_directionally_unstable_in_open_loop_surge() {
        // RexROV's lateral added mass exceeds its axial one (1222 vs 780 kg), so the Munk
        // moment N = -(A_vv - A_uu) u v turns it broadside, and the small off-diagonal terms of
        // the full matrix (X_v_dot, X_r_dot) seed the sway: open-loop surge ends in a circle.
        // A controller must hold the heading; this is physics, not an integration error.
        let d = neutral(load(TRUTH));
        let mut sim = SixDofSimulator::new(
            FossenModel::new(&d).unwrap(),
            RigidBodyState::at_rest(Vector3::zeros(), 0.0),
        );
        for _ in 0..6000 {
            sim.step(0.01, &surge(500.0), &Vector3::zeros());
        }
        let nu = sim.state().nu();
        assert!(nu[5].abs() > 0.1, "turning: r = {}", nu[5]);
        assert!(nu[1].abs() > 0.1, "side-slipping: v = {}", nu[1]);
        assert!(
            nu[0] > 0.0 && nu[0] < 0.769,
            "slower than straight-line: u = {}",
            nu[0]
        );
    }

    #[test]
    fn positively_buoyant_vehicle_rises_at_the_heave_terminal_speed() {
        let d = load(TRUTH);
        let net = d.net_buoyancy_n();
        assert!((net - 263.5).abs() < 0.05);
        let (z_w, z_ww) = (
            d.hydrodynamics.linear_damping[2],
            d.hydrodynamics.quadratic_damping[2],
        );
        // Heave balance with w < 0 (rising): Z_w w + Z_w|w| |w| w - (B - W) = 0, i.e. the
        // damping force (downward, > 0) equals the net buoyancy; |w| solves
        // -Z_w|w| w^2 - Z_w w = B - W.
        let w_mag = (z_w + (z_w * z_w - 4.0 * z_ww * net).sqrt()) / (-2.0 * z_ww);
        let w_expected = -w_mag;
        assert!((w_expected + 0.2298).abs() < 1e-3, "{w_expected}");

        let model = FossenModel::new(&d).unwrap();
        let start = RigidBodyState::at_rest(Vector3::new(0.0, 0.0, 50.0), 0.0);
        // Level start: no restoring moment, only the vertical net force.
        let a0 = model.acceleration(&start, &Vector6::zeros(), &Vector3::zeros());
        let restoring = d.restoring_force(&start.ned_from_body);
        assert!(restoring.fixed_rows::<3>(3).norm() < 1e-12);
        assert!((restoring[2] - net).abs() < 1e-9);
        assert!(a0[2] < 0.0, "accelerates upwards");

        let mut sim = SixDofSimulator::new(model, start);
        for _ in 0..3000 {
            sim.step(0.01, &Vector6::zeros(), &Vector3::zeros());
        }
        let s = sim.state();
        let z_dot = s.velocity_ned_mps().z;
        assert!(
            ((z_dot - w_expected) / w_expected).abs() < 0.02,
            "z_dot = {z_dot}, expected {w_expected}"
        );
        assert!(
            s.position_ned_m.z < 50.0 - 5.0,
            "it rose: z = {}",
            s.position_ned_m.z
        );
        let (roll, pitch, _) = s.ned_from_body.euler_angles();
        assert!(
            roll.abs() < 0.01 && pitch.abs() < 0.01,
            "stays nearly level"
        );
    }

    fn free_decay(d: &VehicleDescription, include_potential: bool) {
        let model = FossenModel::new(d).unwrap();
        let mut state = RigidBodyState::at_rest(Vector3::new(0.0, 0.0, 30.0), 1.0);
        state.set_nu(&Vector6::new(1.2, -0.4, 0.3, 0.25, -0.2, 0.4));
        let energy = |sim: &SixDofSimulator| {
            let s = sim.state();
            let kinetic = sim.model().kinetic_energy_j(&s.nu());
            if include_potential {
                kinetic + sim.model().potential_energy_j(s) - sim.model().potential_energy_j(&state)
            } else {
                kinetic
            }
        };
        let mut sim = SixDofSimulator::new(model, state);
        let e0 = energy(&sim);
        assert!(e0 > 1000.0, "{e0}");
        let mut previous = e0;
        for k in 0..4000 {
            sim.step(0.01, &Vector6::zeros(), &Vector3::zeros());
            let e = energy(&sim);
            assert!(e < previous, "energy rose at step {k}: {previous} -> {e}");
            previous = e;
        }
        assert!(previous < 0.01 * e0, "decayed: {previous} of {e0}");
    }

    #[test]
    fn free_decay_loses_mechanical_energy_monotonically() {
        // Neutral buoyancy, CB 0.3 m above the CG: kinetic plus hydrostatic potential energy
        // can only fall (C is skew-symmetric, damping dissipates).
        free_decay(&neutral(load(TRUTH)), true);
        // With CB at the CG there is no restoring moment at all: kinetic energy
        // nu^T M nu / 2 itself falls monotonically.
        let mut d = neutral(load(TRUTH));
        d.rigid_body.cb_body_m = [0.0; 3];
        free_decay(&d, false);
    }

    #[test]
    fn coriolis_does_no_work_without_damping() {
        let mut d = neutral(load(TRUTH));
        d.rigid_body.cg_body_m = [0.05, -0.02, 0.1]; // general r_g
        d.hydrodynamics.linear_damping = [0.0; 6];
        d.hydrodynamics.quadratic_damping = [0.0; 6];
        d.rigid_body.cb_body_m = d.rigid_body.cg_body_m;
        let model = FossenModel::new(&d).unwrap();
        let mut state = RigidBodyState::at_rest(Vector3::zeros(), 0.0);
        state.set_nu(&Vector6::new(0.8, 0.3, -0.2, 0.3, -0.1, 0.5));
        let nu_dot = model.acceleration(&state, &Vector6::zeros(), &Vector3::zeros());
        // dE/dt = nu^T M nu_dot = -nu^T C nu = 0.
        let power = state.nu().dot(&(model.mass_matrix() * nu_dot));
        assert!(power.abs() < 1e-9, "{power}");
    }

    fn gyro_test_vehicle() -> VehicleDescription {
        // Diagonal inertia and added mass, no damping, CB at CG, neutral: a pure yaw rate
        // is an exact, torque-free motion.
        let mut d = neutral(load(NOMINAL));
        d.rigid_body.inertia_cg_kgm2 = [[525.39, 0.0, 0.0], [0.0, 794.2, 0.0], [0.0, 0.0, 691.23]];
        d.rigid_body.cb_body_m = [0.0; 3];
        d.hydrodynamics.linear_damping = [0.0; 6];
        d.hydrodynamics.quadratic_damping = [0.0; 6];
        d
    }

    #[test]
    fn pure_yaw_rate_integrates_to_the_right_heading_with_unit_quaternion() {
        let d = gyro_test_vehicle();
        for (rate, seconds, expected) in [
            (0.1, 10.0, 1.0),
            (0.5, 10.0, 5.0 - 2.0 * std::f64::consts::PI),
            (-0.3, 7.0, -2.1),
        ] {
            let mut state = RigidBodyState::at_rest(Vector3::zeros(), 0.0);
            state.angular_rate_body_radps = Vector3::new(0.0, 0.0, rate);
            let mut sim = SixDofSimulator::new(FossenModel::new(&d).unwrap(), state);
            let dt = 0.01;
            let steps = (seconds / dt) as usize;
            for _ in 0..steps {
                sim.step(dt, &Vector6::zeros(), &Vector3::zeros());
                let norm = sim.state().ned_from_body.quaternion().norm();
                assert!((norm - 1.0).abs() < 1e-12, "{norm}");
            }
            let truth = sim.truth_sample();
            assert!(
                (truth.yaw_rad() - expected).abs() < 1e-9,
                "{} vs {expected}",
                truth.yaw_rad()
            );
            assert!((truth.angular_rate_body_radps.z - rate).abs() < 1e-12);
            let (roll, pitch, _) = truth.ned_from_body.euler_angles();
            assert!(roll.abs() < 1e-12 && pitch.abs() < 1e-12);
        }
    }

    #[test]
    fn quaternion_stays_unit_under_tumbling() {
        let d = neutral(load(TRUTH));
        let mut state = RigidBodyState::at_rest(Vector3::zeros(), 0.0);
        state.set_nu(&Vector6::new(0.5, 0.2, 0.1, 1.5, -1.0, 2.0));
        let mut sim = SixDofSimulator::new(FossenModel::new(&d).unwrap(), state);
        for _ in 0..2000 {
            sim.step(
                0.01,
                &Vector6::new(0.0, 0.0, 0.0, 300.0, 200.0, -100.0),
                &Vector3::zeros(),
            );
            let norm = sim.state().ned_from_body.quaternion().norm();
            assert!((norm - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn truth_acceleration_is_inertial_acceleration_of_the_origin() {
        // Yawing at constant rate while moving forward: circular motion, centripetal
        // acceleration omega x v = r u pointing to starboard (body y).
        let d = gyro_test_vehicle();
        let mut state = RigidBodyState::at_rest(Vector3::zeros(), 0.0);
        state.velocity_body_mps = Vector3::new(1.0, 0.0, 0.0);
        state.angular_rate_body_radps = Vector3::new(0.0, 0.0, 0.2);
        let sim = SixDofSimulator::new(FossenModel::new(&d).unwrap(), state);
        let truth = sim.truth_sample();
        // The momentum form couples surge and sway through added mass: v_dot != 0 in general,
        // but the total must equal the finite-difference of the NED velocity.
        let mut stepped = sim.clone();
        let dt = 1e-4;
        stepped.step(dt, &Vector6::zeros(), &Vector3::zeros());
        let v0 = sim.state().velocity_ned_mps();
        let v1 = stepped.state().velocity_ned_mps();
        let a_ned_fd = (v1 - v0) / dt;
        let a_ned = sim.state().ned_from_body * truth.accel_body_mps2;
        assert!((a_ned - a_ned_fd).norm() < 1e-3, "{a_ned} vs {a_ned_fd}");
        // Sway: (m + A_vv) v_dot = -(m + A_uu) r u, so a_y = r u (1 - (m + A_uu) / (m + A_vv)).
        let m = d.rigid_body.mass_kg;
        let expected = 0.2 * (1.0 - (m + 700.0) / (m + 1200.0));
        assert!(
            (truth.accel_body_mps2.y - expected).abs() < 1e-12,
            "{}",
            truth.accel_body_mps2
        );
        assert!(truth.accel_body_mps2.x.abs() < 1e-12 && truth.accel_body_mps2.z.abs() < 1e-12);
    }

    #[test]
    fn current_drifts_a_passive_vehicle_with_the_water() {
        let d = neutral(load(TRUTH));
        let current = Vector3::new(0.3, -0.2, 0.0);
        let mut sim = SixDofSimulator::new(
            FossenModel::new(&d).unwrap(),
            RigidBodyState::at_rest(Vector3::new(0.0, 0.0, 20.0), 0.7),
        );
        for _ in 0..50000 {
            sim.step(0.01, &Vector6::zeros(), &current);
        }
        let v = sim.state().velocity_ned_mps();
        assert!((v - current).norm() < 1e-3, "moves with the water: {v}");
        assert_eq!(sim.truth_sample().current_ned_mps, current);
    }

    #[test]
    fn identified_coefficients_can_replace_the_hydrodynamics() {
        let truth = load(TRUTH);
        let nominal = load(NOMINAL);
        let mut model = FossenModel::new(&truth).unwrap();
        model.set_hydrodynamics(&nominal.hydrodynamics).unwrap();
        assert_eq!(model.mass_matrix(), nominal.mass_matrix());
        let mut bad = nominal.hydrodynamics.clone();
        bad.added_mass[0][0] = -1.0e6;
        assert_eq!(
            model.set_hydrodynamics(&bad),
            Err(DynamicsError::MassMatrixNotPositiveDefinite)
        );
        assert_eq!(
            model.mass_matrix(),
            nominal.mass_matrix(),
            "unchanged on error"
        );
    }
}
