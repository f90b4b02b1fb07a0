//! The Fossen 4-DOF dynamic process model (surge, sway, heave, yaw), driven by thrust.
//!
//! # Equations (as implemented)
//!
//! SNAME body frame (x forward, y starboard, z down), NED world, roll = 0 and p = q = 0;
//! the dynamics are those of a level vehicle (the trim pitch only enters the kinematics). `nu = (u, v, w, r)` is the velocity over ground; with the water current
//! `(c_n, c_e)` (NED, m/s; zero for [`DynamicModel`]) the water-relative velocity is
//!
//! ```text
//! u_c = c_n cos(yaw) + c_e sin(yaw),   v_c = -c_n sin(yaw) + c_e cos(yaw)
//! nu_r = (u - u_c, v - v_c, w, r)
//! ```
//!
//! and
//!
//! ```text
//! M4 nu_dot = tau4 - c(M_RB, nu) - c(M_A, nu_r) + d(nu_r) + g4
//! ```
//!
//! * `M4`: rows and columns (u, v, w, r) of `M_RB + M_A` (6x6 from the vehicle description:
//!   rigid-body mass about the origin, general CG, and the symmetrised full added mass,
//!   off-diagonals among these four DOF included). Positive added-mass values: the inertia
//!   term is `m + A_ii`. Factored (Cholesky, then inverted once) in `new` and in
//!   [`ProcessModel::set_hydrodynamics`](crate::ProcessModel::set_hydrodynamics); a call costs one 4x4 product.
//! * Coriolis, Fossen's momentum (Kirchhoff) form, valid for `M_RB` (Theorem 3.2) and `M_A`
//!   (eq. 6.43): with the 6-DOF velocity `nu6 = (u, v, w, 0, 0, r)` and
//!   `[b1; b2] = M nu6`, `C(nu6) nu6 = [omega x b1; v x b1 + omega x b2]`. With
//!   `omega = (0, 0, r)` the four retained rows are
//!   `c(M, nu) = (-r b1_y, r b1_x, 0, u b1_y - v b1_x)` (the yaw row of `omega x b2`
//!   vanishes), where `b1 = M[0..3, (u, v, w, r)] nu` needs only the 3x4 block. For a diagonal
//!   `M_A` this is, on the right-hand side:
//!   surge `+m v r + A22 v_r r`, sway `-m u r - A11 u_r r`, heave 0, yaw
//!   `-(A22 - A11) u_r v_r` (the Munk moment; the rigid-body yaw term vanishes with the CG at
//!   the origin). The dropped roll and pitch rows are the 4-DOF reduction.
//! * Damping on each DOF: `d_i = (D_lin,i + D_quad,i |nu_r,i|) nu_r,i` with the negative
//!   coefficients of the description (the force the water applies; opposes motion).
//! * Restoring `g4 = -g(eta)` rows (u, v, w, r) at level attitude: heave `W - B = -(B - W)`
//!   (positive buoyancy pushes toward negative z, i.e. up); surge, sway and the yaw moment
//!   are zero when level.
//! * `tau4 = tau_body[(0, 1, 2, 5)]` (X, Y, Z, N) when `Inputs::thrust_valid`, else zero.
//!   [`generalized_thrust`](super::generalized_thrust) computes `tau_body` from rotor commands.
//! * Current (only [`DynamicCurrentModel`]): `c_n_dot = c_e_dot = 0`, a random walk.
//! * Gyro z bias `b_gz` (both models, index [`IX_GYRO_BIAS_Z`](crate::layout::IX_GYRO_BIAS_Z)): a
//!   random walk that does not enter the dynamics; the gyro, applied as a measurement of
//!   `r + b_gz`, then complements the thrust-driven prediction of r instead of pinning it to
//!   the biased gyro.
//! * Trim pitch `theta` (both models, the last state): a random walk that rotates the body
//!   velocity into NED (see `pose_kinematics`: the depth rate is `-sin(theta) u +
//!   cos(theta) w`), so a cruising vehicle's trim no longer reads as a climb. It is not fed
//!   back into the dynamics: at a degree of trim the restoring terms it adds
//!   (`(W - B) sin(theta)` in surge) are below a newton.
//! * As in the simulator (and UUV Simulator), the inertia term uses `nu_dot` for the added
//!   mass too; `M_A d(R^T v_c)/dt` of a vehicle turning in a current is neglected.
//!
//! The Jacobian is analytic: `dc/dnu'` of the Coriolis form, `D_lin + 2 D_quad |nu_r|` for
//! the damping, and the chain rule through `nu_r(yaw, u, v, c_n, c_e)`.
//!
//! # Process noise (diagonal Qc)
//!
//! position `position_psd`, yaw `yaw_psd`, u, v, w, r `accel_psd[0..4]` (the model error as
//! a white acceleration), current `current_psd` on each axis, gyro bias the IMU's bias random
//! walk squared (from the description's sensor suite), trim pitch `pitch_psd`. See
//! [`DynamicConfig`].
//!
//! # Coloured model error ([`DynamicGmModel`])
//!
//! Coefficients tens of percent off do not make a white acceleration error: at a steady
//! speed they make a bias, which follows the speed. A white density large enough to cover
//! it keeps the velocities' covariance far above their error whenever the coefficients are
//! right (the white models' full-state NEES sits below its band, docs/accuracy.md), and it
//! forgets at once what the DVL showed of the bias. `DynamicGmModel` adds per DOF
//! (u, v, w, r) a first-order Gauss-Markov acceleration error `a`,
//!
//! ```text
//! nu_dot = M4^-1 (...) + a,   a_dot = -a / tau + w_a,   Qc(a) = 2 sigma^2 / tau
//! ```
//!
//! and keeps on the velocities only the white floor `white_accel_psd` (the 4-DOF
//! structure's own error with the true coefficients, about 1e-5 (m/s^2)^2/Hz in surge).
//! The DVL makes `a` observable; in an outage its estimate decays with `tau`.

use nalgebra::{Matrix3x4, Matrix4, SMatrix, SVector, UnitQuaternion, Vector4};
use serde::{Deserialize, Serialize};
use shoal_protocol::{HydroCoefficients, VehicleDescription};

use super::{GyroBias, ModelError, check_pitch, check_psd, pose_kinematics};
use crate::model::{
    IX_DOWN, IX_EAST, IX_GYRO_BIAS_Z, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW, Inputs,
    ProcessModel,
};

/// Index of the north water current (m/s, NED) in [`DynamicCurrentModel`]'s state (after
/// the gyro z bias at [`IX_GYRO_BIAS_Z`](crate::layout::IX_GYRO_BIAS_Z)).
pub const IX_CURRENT_N: usize = 9;
/// Index of the east water current (m/s, NED) in [`DynamicCurrentModel`]'s state.
pub const IX_CURRENT_E: usize = 10;

/// The 6-DOF indices of the four retained DOF (u, v, w, r).
const DOF4: [usize; 4] = [0, 1, 2, 5];

/// Noise settings of the dynamic models.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicConfig {
    /// Model-error acceleration PSD on u, v, w ((m/s^2)^2/Hz) and r ((rad/s^2)^2/Hz).
    /// Default `[5e-3, 5e-3, 5e-3, 1e-3]` (about 0.07 m/s^2/sqrt(Hz) and
    /// 0.03 rad/s^2/sqrt(Hz)): coefficient errors of tens of percent at RexROV's speeds.
    pub accel_psd: [f64; 4],
    /// White velocity noise on each position axis (roll/pitch mismatch), m^2/s. Default 1e-4.
    pub position_psd: f64,
    /// White rate noise on yaw, rad^2/s. Default 1e-6.
    pub yaw_psd: f64,
    /// Random-walk PSD of each current component, (m/s)^2/s. Default 1e-5 (the current
    /// wanders about 0.1 m/s in 1000 s).
    pub current_psd: f64,
    /// Initial sigma of each current component, m/s. Default 0.3.
    pub initial_current_sigma_mps: f64,
    /// Random-walk PSD of the trim pitch, rad^2/s. Default 1e-6: the trim follows speed and
    /// ballast, which move it by well under a degree a minute (0.06 deg/sqrt(s)).
    pub pitch_psd: f64,
    /// Initial sigma of the trim pitch, rad. Default 0.035 (2 deg).
    pub initial_pitch_sigma_rad: f64,
    /// The coloured model error of [`DynamicGmModel`] (ignored by the other models).
    pub gauss_markov: GaussMarkovConfig,
}

/// First-order Gauss-Markov acceleration-error states of [`DynamicGmModel`], one per DOF
/// (u, v, w, r): `a_dot = -a / tau + w`, stationary standard deviation `sigma`, so that
/// `Qc = 2 sigma^2 / tau`. They stand for the slow, correlated part of the model error
/// (coefficients tens of percent off change the acceleration by a bias that follows the
/// speed), and the white `white_accel_psd` for the fast rest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GaussMarkovConfig {
    /// Stationary sigma of the acceleration error on u, v, w (m/s^2) and r (rad/s^2).
    pub sigma: [f64; 4],
    /// Correlation time of each, s.
    pub tau_s: [f64; 4],
    /// White model-error acceleration PSD left on u, v, w, r beside the Gauss-Markov
    /// states, as `DynamicConfig::accel_psd` for the white-only models.
    pub white_accel_psd: [f64; 4],
}

impl Default for GaussMarkovConfig {
    fn default() -> Self {
        Self {
            sigma: [0.02, 0.02, 0.02, 0.004],
            tau_s: [30.0, 30.0, 30.0, 30.0],
            white_accel_psd: [1e-5, 1e-5, 1e-5, 2e-6],
        }
    }
}

impl Default for DynamicConfig {
    fn default() -> Self {
        Self {
            accel_psd: [5e-3, 5e-3, 5e-3, 1e-3],
            position_psd: 1e-4,
            yaw_psd: 1e-6,
            current_psd: 1e-5,
            initial_current_sigma_mps: 0.3,
            pitch_psd: 1e-6,
            initial_pitch_sigma_rad: 0.035,
            gauss_markov: GaussMarkovConfig::default(),
        }
    }
}

impl DynamicConfig {
    fn validate(&self) -> Result<(), ModelError> {
        const NAMES: [&str; 4] = [
            "accel_psd[0]",
            "accel_psd[1]",
            "accel_psd[2]",
            "accel_psd[3]",
        ];
        for (name, &q) in NAMES.iter().zip(&self.accel_psd) {
            check_psd(name, q)?;
        }
        check_psd("position_psd", self.position_psd)?;
        check_psd("yaw_psd", self.yaw_psd)?;
        check_psd("current_psd", self.current_psd)?;
        check_psd("initial_current_sigma_mps", self.initial_current_sigma_mps)?;
        check_pitch(self.pitch_psd, self.initial_pitch_sigma_rad)
    }
}

/// Physics shared by both dynamic models.
#[derive(Debug, Clone, PartialEq)]
struct DynamicCore {
    hydro: HydroCoefficients,
    /// Rows (u, v, w, r) of M_RB.
    m_rb4: Matrix4<f64>,
    /// `M4^-1`, M4 = rows/cols (u, v, w, r) of M_RB + M_A.
    m4_inv: Matrix4<f64>,
    /// Rows 0..3, columns (u, v, w, r) of M_RB and M_A (for the momentum b1).
    p_rb: Matrix3x4<f64>,
    p_a: Matrix3x4<f64>,
    d_lin: Vector4<f64>,
    d_quad: Vector4<f64>,
    /// `-g(eta)` rows (u, v, w, r) at level attitude (heave: W - B).
    restoring: Vector4<f64>,
    /// The gyro z-bias state, from the description's IMU figures.
    gyro_bias: GyroBias,
}

/// Rows 0..3, columns (u, v, w, r) of a 6x6 matrix.
fn block3x4(m: &nalgebra::Matrix6<f64>) -> Matrix3x4<f64> {
    Matrix3x4::from_fn(|i, j| m[(i, DOF4[j])])
}

/// Rows and columns (u, v, w, r) of a 6x6 matrix.
fn block4(m: &nalgebra::Matrix6<f64>) -> Matrix4<f64> {
    Matrix4::from_fn(|i, j| m[(DOF4[i], DOF4[j])])
}

/// Coriolis rows `c(M, nu')` (left-hand side) and their Jacobian with respect to `nu'`.
#[inline(always)]
fn coriolis(p: &Matrix3x4<f64>, nu: &Vector4<f64>) -> (Vector4<f64>, Matrix4<f64>) {
    let b = p * nu;
    let (u, v, r) = (nu[0], nu[1], nu[3]);
    let c = Vector4::new(-r * b.y, r * b.x, 0.0, u * b.y - v * b.x);
    let mut jc = Matrix4::zeros();
    for k in 0..4 {
        jc[(0, k)] = -r * p[(1, k)];
        jc[(1, k)] = r * p[(0, k)];
        jc[(3, k)] = u * p[(1, k)] - v * p[(0, k)];
    }
    jc[(0, 3)] -= b.y;
    jc[(1, 3)] += b.x;
    jc[(3, 0)] += b.y;
    jc[(3, 1)] -= b.x;
    (c, jc)
}

impl DynamicCore {
    fn new(description: &VehicleDescription) -> Result<Self, ModelError> {
        let m_rb = description.mass_matrix_rigid_body();
        let g = description.restoring_force(&UnitQuaternion::identity());
        let mut core = Self {
            hydro: description.hydrodynamics.clone(),
            m_rb4: block4(&m_rb),
            m4_inv: Matrix4::zeros(),
            p_rb: block3x4(&m_rb),
            p_a: Matrix3x4::zeros(),
            d_lin: Vector4::zeros(),
            d_quad: Vector4::zeros(),
            restoring: Vector4::from_fn(|i, _| -g[DOF4[i]]),
            gyro_bias: GyroBias::new(&description.sensors.imu)?,
        };
        if !core
            .m_rb4
            .iter()
            .chain(core.restoring.iter())
            .all(|x| x.is_finite())
        {
            return Err(ModelError::NonFinite {
                field: "rigid_body",
            });
        }
        core.set_hydrodynamics(&description.hydrodynamics)?;
        Ok(core)
    }

    fn set_hydrodynamics(&mut self, hydro: &HydroCoefficients) -> Result<(), ModelError> {
        if !hydro.added_mass.iter().flatten().all(|x| x.is_finite()) {
            return Err(ModelError::NonFinite {
                field: "added_mass",
            });
        }
        if !hydro.linear_damping.iter().all(|x| x.is_finite()) {
            return Err(ModelError::NonFinite {
                field: "linear_damping",
            });
        }
        if !hydro.quadratic_damping.iter().all(|x| x.is_finite()) {
            return Err(ModelError::NonFinite {
                field: "quadratic_damping",
            });
        }
        let m_a = hydro.added_mass_matrix();
        let m4 = self.m_rb4 + block4(&m_a);
        let m4 = (m4 + m4.transpose()) * 0.5;
        let chol = m4
            .cholesky()
            .ok_or(ModelError::MassMatrixNotPositiveDefinite)?;
        let m4_inv = chol.inverse();
        if !m4_inv.iter().all(|x| x.is_finite()) {
            return Err(ModelError::MassMatrixNotPositiveDefinite);
        }
        let lin = hydro.linear_damping_vector();
        let quad = hydro.quadratic_damping_vector();
        self.m4_inv = m4_inv;
        self.p_a = block3x4(&m_a);
        self.d_lin = Vector4::from_fn(|i, _| lin[DOF4[i]]);
        self.d_quad = Vector4::from_fn(|i, _| quad[DOF4[i]]);
        self.hydro = hydro.clone();
        Ok(())
    }

    /// f and df/dx; the states after the gyro bias (8) are given by `extra`, the trim pitch
    /// is the last state (the gyro bias and the pitch have zero f and Jacobian row).
    #[inline(always)]
    fn derivative<const N: usize>(
        &self,
        x: &SVector<f64, N>,
        inputs: &Inputs,
        extra: &Extra,
    ) -> (SVector<f64, N>, SMatrix<f64, N, N>) {
        let with_current = matches!(extra, Extra::Current);
        let mut f = SVector::<f64, N>::zeros();
        let mut j = SMatrix::<f64, N, N>::zeros();
        let (s, c) = pose_kinematics(x, &mut f, &mut j, Some(N - 1));

        let nu = Vector4::new(x[IX_U], x[IX_V], x[IX_W], x[IX_R]);
        let (cn, ce) = if with_current {
            (x[IX_CURRENT_N], x[IX_CURRENT_E])
        } else {
            (0.0, 0.0)
        };
        let u_c = cn * c + ce * s;
        let v_c = -cn * s + ce * c;
        let nu_r = Vector4::new(nu[0] - u_c, nu[1] - v_c, nu[2], nu[3]);

        let tau = if inputs.thrust_valid {
            let t = &inputs.tau_body;
            Vector4::new(t[0], t[1], t[2], t[5])
        } else {
            Vector4::zeros()
        };
        let (c_rb, jc_rb) = coriolis(&self.p_rb, &nu);
        let (c_a, jc_a) = coriolis(&self.p_a, &nu_r);
        let abs_r = nu_r.abs();
        let damp_coef = self.d_lin + self.d_quad.component_mul(&abs_r);
        let damp = damp_coef.component_mul(&nu_r);
        let force = tau - c_rb - c_a + damp + self.restoring;
        let acc = self.m4_inv * force;

        // d force / d nu_r (through the water-relative terms) and / d nu (rigid body).
        let mut jf_r = -jc_a;
        for i in 0..4 {
            jf_r[(i, i)] += self.d_lin[i] + 2.0 * self.d_quad[i] * abs_r[i];
        }
        let ja_nu = self.m4_inv * (jf_r - jc_rb);

        const VEL: [usize; 4] = [IX_U, IX_V, IX_W, IX_R];
        for i in 0..4 {
            f[VEL[i]] = acc[i];
            for k in 0..4 {
                j[(VEL[i], VEL[k])] = ja_nu[(i, k)];
            }
        }
        if with_current {
            // d nu_r / d(yaw, c_n, c_e): only u_r and v_r depend on them.
            let ja_r = self.m4_inv * jf_r;
            for i in 0..4 {
                let (du, dv) = (ja_r[(i, 0)], ja_r[(i, 1)]);
                j[(VEL[i], IX_YAW)] = -v_c * du + u_c * dv;
                j[(VEL[i], IX_CURRENT_N)] = -c * du + s * dv;
                j[(VEL[i], IX_CURRENT_E)] = -s * du - c * dv;
            }
        }
        if let Extra::ModelError { inv_tau } = extra {
            for i in 0..4 {
                let ia = IX_ACCEL_ERROR + i;
                f[VEL[i]] += x[ia];
                j[(VEL[i], ia)] = 1.0;
                f[ia] = -x[ia] * inv_tau[i];
                j[(ia, ia)] = -inv_tau[i];
            }
        }
        (f, j)
    }

    fn process_noise<const N: usize>(
        &self,
        config: &DynamicConfig,
        extra: &Extra,
    ) -> SMatrix<f64, N, N> {
        let mut q = SMatrix::<f64, N, N>::zeros();
        q[(IX_NORTH, IX_NORTH)] = config.position_psd;
        q[(IX_EAST, IX_EAST)] = config.position_psd;
        q[(IX_DOWN, IX_DOWN)] = config.position_psd;
        q[(IX_YAW, IX_YAW)] = config.yaw_psd;
        let gm = &config.gauss_markov;
        let white = match extra {
            Extra::ModelError { .. } => &gm.white_accel_psd,
            _ => &config.accel_psd,
        };
        for (k, i) in [IX_U, IX_V, IX_W, IX_R].into_iter().enumerate() {
            q[(i, i)] = white[k];
        }
        q[(IX_GYRO_BIAS_Z, IX_GYRO_BIAS_Z)] = self.gyro_bias.psd;
        match extra {
            Extra::None => {}
            Extra::Current => {
                q[(IX_CURRENT_N, IX_CURRENT_N)] = config.current_psd;
                q[(IX_CURRENT_E, IX_CURRENT_E)] = config.current_psd;
            }
            Extra::ModelError { .. } => {
                for k in 0..4 {
                    q[(IX_ACCEL_ERROR + k, IX_ACCEL_ERROR + k)] =
                        2.0 * gm.sigma[k] * gm.sigma[k] / gm.tau_s[k];
                }
            }
        }
        q[(N - 1, N - 1)] = config.pitch_psd;
        q
    }
}

/// The states a dynamic model carries between the gyro bias and the trim pitch.
#[derive(Debug, Clone, PartialEq)]
enum Extra {
    None,
    /// The water current at [`IX_CURRENT_N`], [`IX_CURRENT_E`].
    Current,
    /// Gauss-Markov acceleration errors at [`IX_ACCEL_ERROR`]`..+4`, with `1 / tau`.
    ModelError {
        inv_tau: [f64; 4],
    },
}

/// Index of the first Gauss-Markov acceleration-error state (u; then v, w, r) in
/// [`DynamicGmModel`]'s state: m/s^2, rad/s^2 for r.
pub const IX_ACCEL_ERROR: usize = 9;
/// Index of the trim pitch in [`DynamicGmModel`]'s state (after the acceleration errors).
pub const IX_PITCH_DYNAMIC_GM: usize = 13;

/// Index of the trim pitch (rad, nose up positive) in [`DynamicModel`]'s state.
pub const IX_PITCH_DYNAMIC: usize = 9;
/// Index of the trim pitch in [`DynamicCurrentModel`]'s state (after the current).
pub const IX_PITCH_DYNAMIC_CURRENT: usize = 11;

// `DynamicCore::derivative` reads the pitch as the last state.
const _: () = assert!(IX_PITCH_DYNAMIC == DynamicModel::N - 1);
const _: () = assert!(IX_PITCH_DYNAMIC_CURRENT == DynamicCurrentModel::N - 1);

/// Fossen 4-DOF dynamic model in still water, with the gyro z bias at index 8 and the trim
/// pitch at 9, N = 10.
#[derive(Debug, Clone, PartialEq)]
pub struct DynamicModel {
    core: DynamicCore,
    q: SMatrix<f64, 10, 10>,
    pitch_sigma0: f64,
}

impl DynamicModel {
    /// State dimension.
    pub const N: usize = 10;

    /// Builds the model from a vehicle description (rigid body, hydrodynamics, buoyancy) and
    /// the noise settings. Fails when the 4-DOF mass matrix is not positive definite.
    pub fn new(
        description: &VehicleDescription,
        config: &DynamicConfig,
    ) -> Result<Self, ModelError> {
        config.validate()?;
        let core = DynamicCore::new(description)?;
        let q = core.process_noise::<10>(config, &Extra::None);
        Ok(Self {
            core,
            q,
            pitch_sigma0: config.initial_pitch_sigma_rad,
        })
    }

    /// The coefficients in force.
    pub fn hydrodynamics(&self) -> &HydroCoefficients {
        &self.core.hydro
    }
}

impl ProcessModel<10> for DynamicModel {
    /// Re-factors `M4` (one 4x4 product).
    fn set_hydrodynamics(&mut self, hydro: &HydroCoefficients) -> Result<bool, ModelError> {
        self.core.set_hydrodynamics(hydro).map(|()| true)
    }

    fn name(&self) -> &str {
        "dynamic"
    }

    fn derivative(
        &self,
        x: &SVector<f64, 10>,
        inputs: &Inputs,
    ) -> (SVector<f64, 10>, SMatrix<f64, 10, 10>) {
        self.core.derivative(x, inputs, &Extra::None)
    }

    fn process_noise(&self) -> SMatrix<f64, 10, 10> {
        self.q
    }

    fn initial_extra_sigma(&self) -> SVector<f64, 10> {
        let mut s = SVector::<f64, 10>::zeros();
        s[IX_GYRO_BIAS_Z] = self.core.gyro_bias.sigma0_radps;
        s[IX_PITCH_DYNAMIC] = self.pitch_sigma0;
        s
    }

    fn gyro_bias_index(&self) -> Option<usize> {
        Some(IX_GYRO_BIAS_Z)
    }

    fn pitch_index(&self) -> Option<usize> {
        Some(IX_PITCH_DYNAMIC)
    }

    fn uses_imu(&self) -> bool {
        false
    }
}

/// Fossen 4-DOF dynamic model with the gyro z bias at index 8, the water current
/// `c_n, c_e` (NED, m/s) at indices 9, 10 as random-walk states and the trim pitch at 11,
/// N = 12.
#[derive(Debug, Clone, PartialEq)]
pub struct DynamicCurrentModel {
    core: DynamicCore,
    q: SMatrix<f64, 12, 12>,
    current_sigma0: f64,
    pitch_sigma0: f64,
}

impl DynamicCurrentModel {
    /// State dimension.
    pub const N: usize = 12;

    /// Builds the model from a vehicle description and the noise settings. Fails when the
    /// 4-DOF mass matrix is not positive definite.
    pub fn new(
        description: &VehicleDescription,
        config: &DynamicConfig,
    ) -> Result<Self, ModelError> {
        config.validate()?;
        let core = DynamicCore::new(description)?;
        let q = core.process_noise::<12>(config, &Extra::Current);
        Ok(Self {
            core,
            q,
            current_sigma0: config.initial_current_sigma_mps,
            pitch_sigma0: config.initial_pitch_sigma_rad,
        })
    }

    /// The coefficients in force.
    pub fn hydrodynamics(&self) -> &HydroCoefficients {
        &self.core.hydro
    }
}

impl ProcessModel<12> for DynamicCurrentModel {
    /// Re-factors `M4` (one 4x4 product).
    fn set_hydrodynamics(&mut self, hydro: &HydroCoefficients) -> Result<bool, ModelError> {
        self.core.set_hydrodynamics(hydro).map(|()| true)
    }

    fn name(&self) -> &str {
        "dynamic-current"
    }

    fn derivative(
        &self,
        x: &SVector<f64, 12>,
        inputs: &Inputs,
    ) -> (SVector<f64, 12>, SMatrix<f64, 12, 12>) {
        self.core.derivative(x, inputs, &Extra::Current)
    }

    fn process_noise(&self) -> SMatrix<f64, 12, 12> {
        self.q
    }

    fn initial_extra_sigma(&self) -> SVector<f64, 12> {
        let mut s = SVector::<f64, 12>::zeros();
        s[IX_GYRO_BIAS_Z] = self.core.gyro_bias.sigma0_radps;
        s[IX_CURRENT_N] = self.current_sigma0;
        s[IX_CURRENT_E] = self.current_sigma0;
        s[IX_PITCH_DYNAMIC_CURRENT] = self.pitch_sigma0;
        s
    }

    fn pitch_index(&self) -> Option<usize> {
        Some(IX_PITCH_DYNAMIC_CURRENT)
    }

    fn gyro_bias_index(&self) -> Option<usize> {
        Some(IX_GYRO_BIAS_Z)
    }

    fn uses_imu(&self) -> bool {
        false
    }
}

/// Fossen 4-DOF dynamic model in still water with coloured model error: the gyro z bias at
/// index 8, first-order Gauss-Markov acceleration errors on u, v, w, r at
/// [`IX_ACCEL_ERROR`]`..=12` (added to the Fossen accelerations) and the trim pitch at 13,
/// N = 14. See [`GaussMarkovConfig`].
#[derive(Debug, Clone, PartialEq)]
pub struct DynamicGmModel {
    core: DynamicCore,
    extra: Extra,
    q: SMatrix<f64, 14, 14>,
    accel_error_sigma0: [f64; 4],
    pitch_sigma0: f64,
}

const _: () = assert!(IX_PITCH_DYNAMIC_GM == DynamicGmModel::N - 1);

impl DynamicGmModel {
    /// State dimension.
    pub const N: usize = 14;

    /// Builds the model from a vehicle description and the noise settings. Fails when the
    /// 4-DOF mass matrix is not positive definite or a Gauss-Markov setting is out of range.
    pub fn new(
        description: &VehicleDescription,
        config: &DynamicConfig,
    ) -> Result<Self, ModelError> {
        config.validate()?;
        let gm = &config.gauss_markov;
        let mut inv_tau = [0.0; 4];
        for k in 0..4 {
            check_psd(GM_SIGMA_NAMES[k], gm.sigma[k])?;
            check_psd(GM_WHITE_NAMES[k], gm.white_accel_psd[k])?;
            let tau = gm.tau_s[k];
            if !(tau.is_finite() && tau > 0.0) {
                return Err(ModelError::InvalidConfig {
                    field: GM_TAU_NAMES[k],
                    message: format!("must be finite and > 0, got {tau}"),
                });
            }
            inv_tau[k] = 1.0 / tau;
        }
        let core = DynamicCore::new(description)?;
        let extra = Extra::ModelError { inv_tau };
        let q = core.process_noise::<14>(config, &extra);
        Ok(Self {
            core,
            extra,
            q,
            accel_error_sigma0: gm.sigma,
            pitch_sigma0: config.initial_pitch_sigma_rad,
        })
    }

    /// The coefficients in force.
    pub fn hydrodynamics(&self) -> &HydroCoefficients {
        &self.core.hydro
    }
}

const GM_SIGMA_NAMES: [&str; 4] = [
    "gauss_markov.sigma[0]",
    "gauss_markov.sigma[1]",
    "gauss_markov.sigma[2]",
    "gauss_markov.sigma[3]",
];
const GM_TAU_NAMES: [&str; 4] = [
    "gauss_markov.tau_s[0]",
    "gauss_markov.tau_s[1]",
    "gauss_markov.tau_s[2]",
    "gauss_markov.tau_s[3]",
];
const GM_WHITE_NAMES: [&str; 4] = [
    "gauss_markov.white_accel_psd[0]",
    "gauss_markov.white_accel_psd[1]",
    "gauss_markov.white_accel_psd[2]",
    "gauss_markov.white_accel_psd[3]",
];

impl ProcessModel<14> for DynamicGmModel {
    /// Re-factors `M4` (one 4x4 product).
    fn set_hydrodynamics(&mut self, hydro: &HydroCoefficients) -> Result<bool, ModelError> {
        self.core.set_hydrodynamics(hydro).map(|()| true)
    }

    fn name(&self) -> &str {
        "dynamic-gm"
    }

    fn derivative(
        &self,
        x: &SVector<f64, 14>,
        inputs: &Inputs,
    ) -> (SVector<f64, 14>, SMatrix<f64, 14, 14>) {
        self.core.derivative(x, inputs, &self.extra)
    }

    fn process_noise(&self) -> SMatrix<f64, 14, 14> {
        self.q
    }

    fn initial_extra_sigma(&self) -> SVector<f64, 14> {
        let mut s = SVector::<f64, 14>::zeros();
        s[IX_GYRO_BIAS_Z] = self.core.gyro_bias.sigma0_radps;
        for k in 0..4 {
            s[IX_ACCEL_ERROR + k] = self.accel_error_sigma0[k];
        }
        s[IX_PITCH_DYNAMIC_GM] = self.pitch_sigma0;
        s
    }

    fn gyro_bias_index(&self) -> Option<usize> {
        Some(IX_GYRO_BIAS_Z)
    }

    fn pitch_index(&self) -> Option<usize> {
        Some(IX_PITCH_DYNAMIC_GM)
    }

    fn uses_imu(&self) -> bool {
        false
    }
}
