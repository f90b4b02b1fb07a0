//! The 4-DOF Fossen model written as a regression linear in the hydrodynamic coefficients.
//!
//! With the rigid body known, the model of [`DynamicModel`](crate::DynamicModel) reads, per
//! sample (velocity `nu = (u, v, w, r)`, acceleration `a = nu_dot`, thrust
//! `tau4 = (X, Y, Z, N)`, and the gyro's roll and pitch rates `p, q`):
//!
//! ```text
//! tau4 - [M_known a6 + C(M_known, nu6) nu6]_(u,v,w,r) - g4_xyn = Phi(nu, a, p, q) theta
//! ```
//!
//! where `M_known = M_RB + A_off` is the rigid body plus the prior added mass with the
//! identified entries (the four diagonal ones, the surge-sway coupling `X_vdot` and the
//! sway-yaw coupling `Y_rdot`) zeroed (held), `nu6 = (u, v, w, p, q, r)`, `C` the 6-DOF
//! momentum-form Coriolis matrix, and the rows of `Phi theta` are
//!
//! ```text
//! X:  X_udot u_dot - Y_vdot r v + Z_wdot q w + X_vdot (v_dot - r u) - Y_rdot r^2            - X_u u - X_uu |u| u
//! Y:  Y_vdot v_dot + X_udot r u - Z_wdot p w + X_vdot (u_dot + r v) + Y_rdot r_dot          - Y_v v - Y_vv |v| v
//! Z:  Z_wdot w_dot - X_udot q u + Y_vdot p v + X_vdot (p u - q v)   + Y_rdot p r            - Z_w w - Z_ww |w| w - Z_0
//! N:  N_rdot r_dot + (Y_vdot - X_udot) u v  + X_vdot (u^2 - v^2)    + Y_rdot (v_dot + u r)  - N_r r - N_rr |r| r
//! ```
//!
//! The `p`, `q` terms are the 6-DOF model's Coriolis terms that a level 4-DOF reduction
//! drops; the plant pitches and rolls as it manoeuvres, and without them the surge, sway
//! and heave added masses absorbed those forces (+9, +6, -9 % with perfect kinematics).
//!
//! Values follow the vehicle description's conventions: added mass as the entries of `M_A`
//! (the diagonal positive; `X_vdot` = `M_A[u][v]` = `M_A[v][u]` and `Y_rdot` = `M_A[v][r]`
//! = `M_A[r][v]`, any sign), damping negative, `Z_0` the constant heave force `W - B`
//! (plus any ballast error) on the right-hand side of the model. `X_vdot` is small (-6.9 kg
//! on RexROV) but its Coriolis yaw moment `X_vdot (u^2 - v^2)` is what the outage error
//! depends on most of all the coupling terms; `Y_rdot` (62.7 kg m) is the next, and left
//! out it is also what makes `X_vdot` five times less certain (docs/identification.md,
//! section 7). See `docs/identification.md` for the derivation.

// Index loops over parallel per-coefficient / per-DOF arrays read better than zips.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix6, UnitQuaternion, Vector3, Vector6};
use shoal_protocol::{HydroCoefficients, VehicleDescription};

/// Number of identified coefficients.
pub const N_PARAMS: usize = 15;

/// Coefficient names, in parameter order (as published in `Coefficients.names`).
pub const PARAM_NAMES: [&str; N_PARAMS] = [
    "X_udot", "Y_vdot", "Z_wdot", "N_rdot", "X_u", "Y_v", "Z_w", "N_r", "X_uu", "Y_vv", "Z_ww",
    "N_rr", "Z_0", "X_vdot", "Y_rdot",
];

/// SI units of each coefficient, for tables.
pub const PARAM_UNITS: [&str; N_PARAMS] = [
    "kg",
    "kg",
    "kg",
    "kg m^2",
    "N s/m",
    "N s/m",
    "N s/m",
    "N m s/rad",
    "N s^2/m^2",
    "N s^2/m^2",
    "N s^2/m^2",
    "N m s^2/rad^2",
    "N",
    "kg",
    "kg m",
];

/// Index of the heave bias `Z_0` (not part of [`HydroCoefficients`]).
pub const IX_HEAVE_BIAS: usize = 12;
/// Index of the surge-sway added-mass coupling `X_vdot` (`M_A[u][v]`, symmetric).
pub const IX_ADDED_MASS_UV: usize = 13;
/// Index of the sway-yaw added-mass coupling `Y_rdot` (`M_A[v][r]`, symmetric).
pub const IX_ADDED_MASS_VR: usize = 14;

/// The off-diagonal added masses' errors-in-variables terms: (coefficient, DOF row,
/// acceleration whose noise that row's regressor carries). `X_vdot` has `v_dot` in the surge
/// row and `u_dot` in the sway row; `Y_rdot` has `r_dot` in the sway row and `v_dot` in the
/// yaw row.
pub(crate) const CROSS_NOISE: [(usize, usize, usize); 4] = [
    (IX_ADDED_MASS_UV, 0, 1),
    (IX_ADDED_MASS_UV, 1, 0),
    (IX_ADDED_MASS_VR, 1, 3),
    (IX_ADDED_MASS_VR, 3, 1),
];

/// The 6-DOF index of each of the four retained DOF (u, v, w, r).
pub(crate) const DOF4: [usize; 4] = [0, 1, 2, 5];

/// Physical sign constraint of a coefficient.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Bound {
    /// Added mass on the diagonal: `>= 0`.
    NonNegative,
    /// Damping: `<= 0` (opposes motion).
    NonPositive,
    /// Heave bias and the off-diagonal added mass: any sign.
    Free,
}

pub(crate) fn bound(j: usize) -> Bound {
    match j {
        0..=3 => Bound::NonNegative,
        4..=11 => Bound::NonPositive,
        _ => Bound::Free,
    }
}

/// Coefficient vector of a description: diagonal added mass, damping on (u, v, w, r),
/// `Z_0 = W - B` from the rigid body and the surge-sway and sway-yaw added masses.
pub(crate) fn params_of(desc: &VehicleDescription) -> [f64; N_PARAMS] {
    let h = &desc.hydrodynamics;
    let a = h.added_mass_matrix();
    let g = desc.restoring_force(&UnitQuaternion::identity());
    let mut p = [0.0; N_PARAMS];
    for (k, &i) in DOF4.iter().enumerate() {
        p[k] = a[(i, i)];
        p[4 + k] = h.linear_damping[i];
        p[8 + k] = h.quadratic_damping[i];
    }
    p[IX_HEAVE_BIAS] = -g[2];
    p[IX_ADDED_MASS_UV] = a[(0, 1)];
    p[IX_ADDED_MASS_VR] = a[(1, 5)];
    p
}

/// `base` with the identified entries replaced by `params` (the heave bias is not part of
/// the hydrodynamic coefficients and is left out). The added-mass matrix is written
/// symmetrically, so `added_mass_matrix()` returns the identified entries exactly.
pub(crate) fn hydro_with(base: &HydroCoefficients, params: &[f64; N_PARAMS]) -> HydroCoefficients {
    let mut h = base.clone();
    for (k, &i) in DOF4.iter().enumerate() {
        h.added_mass[i][i] = params[k];
        h.linear_damping[i] = params[4 + k];
        h.quadratic_damping[i] = params[8 + k];
    }
    h.added_mass[0][1] = params[IX_ADDED_MASS_UV];
    h.added_mass[1][0] = params[IX_ADDED_MASS_UV];
    h.added_mass[1][5] = params[IX_ADDED_MASS_VR];
    h.added_mass[5][1] = params[IX_ADDED_MASS_VR];
    h
}

/// One regression sample: water-relative velocity (still water assumed), acceleration and
/// generalized thrust on (u, v, w, r), and the roll and pitch rates the 6-DOF terms of
/// the rows need (zero for a level vehicle).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// (u, v, w) m/s, r rad/s.
    pub nu: [f64; 4],
    /// (u_dot, v_dot, w_dot) m/s^2, r_dot rad/s^2.
    pub acc: [f64; 4],
    /// (X, Y, Z) N, N N m.
    pub tau: [f64; 4],
    /// Roll and pitch rates (p, q), rad/s.
    pub pq: [f64; 2],
    /// Their derivatives (p_dot, q_dot), rad/s^2.
    pub pq_dot: [f64; 2],
    /// Standard deviation (s) of the smoothing kernel the values are means under; 0 for
    /// instantaneous values. The velocity terms of the model are quadratic, and the mean
    /// of a product is not the product of the means: with `trend_s > 0` they are
    /// evaluated at `nu +- trend_s * nu_dot` and averaged (exact for a quadratic function
    /// of a signal that follows its trend through the window).
    pub trend_s: f64,
}

/// The known part of the model (rigid body, held off-diagonal added mass, level restoring).
#[derive(Debug, Clone)]
pub(crate) struct Physics {
    /// `M_RB + A_off`, 6 x 6: the inertia whose terms go to the known side.
    m_known: Matrix6<f64>,
    /// Level restoring on (u, v, N); heave's is the identified `Z_0`.
    restoring_xyn: [f64; 3],
}

/// Momentum-form Coriolis and centripetal force `C(M, nu) nu` of the 6-DOF model
/// (Fossen): `[nu2 x b1; nu1 x b1 + nu2 x b2]` with `b = M nu`.
fn coriolis6(m: &Matrix6<f64>, nu: &Vector6<f64>) -> Vector6<f64> {
    let b = m * nu;
    let n1 = Vector3::new(nu[0], nu[1], nu[2]);
    let n2 = Vector3::new(nu[3], nu[4], nu[5]);
    let b1 = Vector3::new(b[0], b[1], b[2]);
    let b2 = Vector3::new(b[3], b[4], b[5]);
    let f = n2.cross(&b1);
    let mo = n1.cross(&b1) + n2.cross(&b2);
    Vector6::new(f.x, f.y, f.z, mo.x, mo.y, mo.z)
}

impl Physics {
    pub(crate) fn new(desc: &VehicleDescription) -> Self {
        let m_rb = desc.mass_matrix_rigid_body();
        let mut a_off = desc.hydrodynamics.added_mass_matrix();
        for i in DOF4 {
            a_off[(i, i)] = 0.0;
        }
        for (i, j) in [(0, 1), (1, 5)] {
            a_off[(i, j)] = 0.0;
            a_off[(j, i)] = 0.0;
        }
        let g = desc.restoring_force(&UnitQuaternion::identity());
        Self {
            m_known: m_rb + a_off,
            restoring_xyn: [-g[0], -g[1], -g[5]],
        }
    }

    /// The inertia that multiplies each DOF's own acceleration on the known side
    /// (`M_RB + A_off` on the diagonal): the errors-in-variables correction needs it.
    pub(crate) fn known_inertia_diag(&self) -> [f64; 4] {
        std::array::from_fn(|d| self.known_inertia(d, d))
    }

    /// The known inertia multiplying DOF `k`'s acceleration in DOF `d`'s row.
    pub(crate) fn known_inertia(&self, d: usize, k: usize) -> f64 {
        self.m_known[(DOF4[d], DOF4[k])]
    }

    /// Velocity-noise power of every regressor entry, `sum_i var_i (d phi[d][j] / d nu_i)^2`
    /// to first order, for velocity noise variances `vel_var` on (u, v, w, r). Where a
    /// velocity is near zero and its noise is not (the sway speed on a straight run), a
    /// regressor such as the Munk moment's `u v` is mostly noise, and least squares would
    /// shrink its coefficient toward zero; the solve holds such a coefficient instead.
    /// (Not a correction: its cross terms would have to be carried per row and refit.)
    pub(crate) fn velocity_noise_power(
        &self,
        s: &Sample,
        vel_var: &[f64; 4],
    ) -> [[f64; N_PARAMS]; 4] {
        let [u, v, w, r] = s.nu;
        let [p, q] = s.pq;
        let [vu, vv, vw, vr] = *vel_var;
        // Power of an entry with partial derivatives (du, dv, dw, dr). The gyro's p and q
        // noise (a kernel mean of 50 Hz samples) is left out: it is far below the DVL's.
        let p4 = |du: f64, dv: f64, dw: f64, dr: f64| {
            vu * du * du + vv * dv * dv + vw * dw * dw + vr * dr * dr
        };
        let p3 = |du: f64, dv: f64, dr: f64| p4(du, dv, 0.0, dr);
        let mut n = [[0.0; N_PARAMS]; 4];
        // Surge: -r v, q w, -u, -|u| u, v_dot - r u, -r^2.
        n[0][1] = p3(0.0, -r, -v);
        n[0][2] = p4(0.0, 0.0, q, 0.0);
        n[0][4] = p3(-1.0, 0.0, 0.0);
        n[0][8] = p3(-2.0 * u.abs(), 0.0, 0.0);
        n[0][IX_ADDED_MASS_UV] = p3(-r, 0.0, -u);
        n[0][IX_ADDED_MASS_VR] = p3(0.0, 0.0, -2.0 * r);
        // Sway: r u, -p w, -v, -|v| v, u_dot + r v.
        n[1][0] = p3(r, 0.0, u);
        n[1][2] = p4(0.0, 0.0, -p, 0.0);
        n[1][5] = p3(0.0, -1.0, 0.0);
        n[1][9] = p3(0.0, -2.0 * v.abs(), 0.0);
        n[1][IX_ADDED_MASS_UV] = p3(0.0, r, v);
        // Heave: -q u, p v, -w, -|w| w, p u - q v, p r.
        n[2][0] = p3(-q, 0.0, 0.0);
        n[2][1] = p3(0.0, p, 0.0);
        n[2][6] = vw;
        n[2][10] = vw * 4.0 * w * w;
        n[2][IX_ADDED_MASS_UV] = p3(p, -q, 0.0);
        n[2][IX_ADDED_MASS_VR] = p3(0.0, 0.0, p);
        // Yaw: -u v, u v, -r, -|r| r, u^2 - v^2, v_dot + u r.
        n[3][0] = p3(-v, -u, 0.0);
        n[3][1] = p3(v, u, 0.0);
        n[3][7] = p3(0.0, 0.0, -1.0);
        n[3][11] = p3(0.0, 0.0, -2.0 * r.abs());
        n[3][IX_ADDED_MASS_UV] = p3(2.0 * u, -2.0 * v, 0.0);
        n[3][IX_ADDED_MASS_VR] = p3(r, 0.0, u);
        n
    }

    /// Left-hand side `y` (4) and regressor rows `phi` (4 x 15) of one sample.
    pub(crate) fn regress(&self, s: &Sample) -> ([f64; 4], [[f64; N_PARAMS]; 4]) {
        if s.trend_s <= 0.0 {
            return self.regress_at(s);
        }
        let shifted = |sign: f64| {
            let mut x = *s;
            let e = sign * s.trend_s;
            for i in 0..4 {
                x.nu[i] += e * s.acc[i];
            }
            for i in 0..2 {
                x.pq[i] += e * s.pq_dot[i];
            }
            x
        };
        let (y1, p1) = self.regress_at(&shifted(1.0));
        let (y2, p2) = self.regress_at(&shifted(-1.0));
        let y = std::array::from_fn(|d| 0.5 * (y1[d] + y2[d]));
        let phi = std::array::from_fn(|d| std::array::from_fn(|j| 0.5 * (p1[d][j] + p2[d][j])));
        (y, phi)
    }

    /// [`Physics::regress`] at the sample's values as they are.
    fn regress_at(&self, s: &Sample) -> ([f64; 4], [[f64; N_PARAMS]; 4]) {
        let [p, q] = s.pq;
        let nu6 = Vector6::new(s.nu[0], s.nu[1], s.nu[2], p, q, s.nu[3]);
        let a6 = Vector6::new(
            s.acc[0],
            s.acc[1],
            s.acc[2],
            s.pq_dot[0],
            s.pq_dot[1],
            s.acc[3],
        );
        let known6 = self.m_known * a6 + coriolis6(&self.m_known, &nu6);
        let rest = [
            self.restoring_xyn[0],
            self.restoring_xyn[1],
            0.0,
            self.restoring_xyn[2],
        ];
        let mut y = [0.0; 4];
        for d in 0..4 {
            y[d] = s.tau[d] - known6[DOF4[d]] + rest[d];
        }
        let [u, v, w, r] = s.nu;
        let [du, dv, dw, dr] = s.acc;
        let mut phi = [[0.0; N_PARAMS]; 4];
        // Surge.
        phi[0][0] = du;
        phi[0][1] = -r * v;
        phi[0][2] = q * w;
        phi[0][4] = -u;
        phi[0][8] = -u.abs() * u;
        phi[0][IX_ADDED_MASS_UV] = dv - r * u;
        phi[0][IX_ADDED_MASS_VR] = -r * r;
        // Sway.
        phi[1][0] = r * u;
        phi[1][1] = dv;
        phi[1][2] = -p * w;
        phi[1][5] = -v;
        phi[1][9] = -v.abs() * v;
        phi[1][IX_ADDED_MASS_UV] = du + r * v;
        phi[1][IX_ADDED_MASS_VR] = dr;
        // Heave (roll and pitch rates turn the surge and sway momenta into heave force).
        phi[2][0] = -q * u;
        phi[2][1] = p * v;
        phi[2][2] = dw;
        phi[2][IX_ADDED_MASS_UV] = p * u - q * v;
        phi[2][IX_ADDED_MASS_VR] = p * r;
        phi[2][6] = -w;
        phi[2][10] = -w.abs() * w;
        phi[2][IX_HEAVE_BIAS] = -1.0;
        // Yaw (Munk moment couples the surge and sway added masses).
        phi[3][0] = -u * v;
        phi[3][1] = u * v;
        phi[3][3] = dr;
        phi[3][7] = -r;
        phi[3][11] = -r.abs() * r;
        phi[3][IX_ADDED_MASS_UV] = u * u - v * v;
        phi[3][IX_ADDED_MASS_VR] = dv + u * r;
        (y, phi)
    }
}
