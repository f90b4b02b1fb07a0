//! The measurement models and the generic Joseph-form Kalman update with Mahalanobis
//! gating, plus the time discretisation shared by the filter and its tests.

use std::f64::consts::{PI, TAU};

use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector3};

use super::config::EkfConfig;
use super::fast::{Selector, all_finite, cholesky, joseph_update, mul_small, solve_right};
use super::outliers::{FixOutliers, blend};
use crate::model::{IX_DOWN, IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW};

/// The measurement kinds, each with its own gate and counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeasurementKind {
    /// DVL body velocity (u, v, w).
    Dvl,
    /// Gyro z as a measurement of the yaw rate r (plus the gyro bias, where modelled).
    YawRate,
    /// Heading (yaw).
    Heading,
    /// Depth (down).
    Depth,
    /// Position fix (north, east and optionally down), acoustic or GPS.
    Position,
}

/// One measurement, without its stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measurement {
    /// Body velocity over ground (m/s) with a one-sigma noise per axis.
    Dvl {
        /// (u, v, w) (m/s).
        velocity_body_mps: Vector3<f64>,
        /// One-sigma noise (m/s), the same for each of the three axes (R = sigma^2 I).
        sigma_mps: f64,
    },
    /// Gyro z (rad/s): a measurement of r + b_gz when the model carries the gyro bias
    /// ([`ProcessModel::gyro_bias_index`](crate::ProcessModel::gyro_bias_index)), else of r.
    YawRate {
        /// Measured rate (rad/s).
        r_radps: f64,
        /// One-sigma noise (rad/s).
        sigma_radps: f64,
    },
    /// Heading (rad); the innovation is wrapped to (-pi, pi].
    Heading {
        /// Measured yaw (rad).
        yaw_rad: f64,
        /// One-sigma noise (rad).
        sigma_rad: f64,
    },
    /// Depth, positive down (m).
    Depth {
        /// Measured depth (m).
        depth_m: f64,
        /// One-sigma noise (m).
        sigma_m: f64,
    },
    /// Position fix in the local NED frame. Down is used only with
    /// [`EkfConfig::fix_updates_down`].
    Position {
        /// North, east, down (m).
        ned_m: Vector3<f64>,
        /// NED covariance (m^2); symmetrised before use.
        covariance_m2: Matrix3<f64>,
    },
}

impl Measurement {
    /// The kind (selects gate and counters).
    pub fn kind(&self) -> MeasurementKind {
        match self {
            Self::Dvl { .. } => MeasurementKind::Dvl,
            Self::YawRate { .. } => MeasurementKind::YawRate,
            Self::Heading { .. } => MeasurementKind::Heading,
            Self::Depth { .. } => MeasurementKind::Depth,
            Self::Position { .. } => MeasurementKind::Position,
        }
    }
}

/// Result of one Kalman update attempt: the candidate state, for the filter to check and
/// commit, or why there is none (x and P are never touched here).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum RawOutcome<const N: usize> {
    /// The updated x and P, both finite.
    Accepted(SVector<f64, N>, SMatrix<f64, N, N>, Innovation),
    Gated(Innovation),
    Invalid,
}

/// The innovation of one measurement update: y = z - h(x) (angles wrapped), its covariance
/// S = H P H^T + R and the normalised innovation squared y^T S^-1 y that the gate tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation {
    /// Measurement dimension (1 to 3).
    pub dim: usize,
    /// y, first `dim` entries used.
    pub innovation: [f64; 3],
    /// S, row-major `dim x dim`, first `dim * dim` entries used.
    pub covariance: [f64; 9],
    /// y^T S^-1 y.
    pub nis: f64,
}

impl Innovation {
    /// y as a slice of `dim` values.
    pub fn innovation(&self) -> &[f64] {
        &self.innovation[..self.dim]
    }

    /// S row-major as a slice of `dim * dim` values.
    pub fn covariance(&self) -> &[f64] {
        &self.covariance[..self.dim * self.dim]
    }

    /// The first `M` entries of y (`M` = `dim` where it matters).
    pub(crate) fn vector<const M: usize>(&self) -> SVector<f64, M> {
        SVector::from_fn(|i, _| self.innovation[i])
    }

    /// S as an `M x M` matrix (`M` = `dim`).
    pub(crate) fn matrix<const M: usize>(&self) -> SMatrix<f64, M, M> {
        SMatrix::from_fn(|i, j| self.covariance[i * M + j])
    }
}

/// Wraps an angle to (-pi, pi]; angles already in range are returned bit for bit.
pub fn wrap_angle(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// How a prediction over `dt_ns` is split: `n` equal sub-steps of `h` seconds, each at
/// most `max_substep_s` (n = 0 for dt = 0).
pub fn substep_plan(dt_ns: u64, max_substep_s: f64) -> (u32, f64) {
    if dt_ns == 0 {
        return (0, 0.0);
    }
    let dt = dt_ns as f64 * 1e-9;
    let n = (dt / max_substep_s).ceil().max(1.0);
    let n = if n > f64::from(u32::MAX) {
        u32::MAX
    } else {
        n as u32
    };
    (n, dt / f64::from(n))
}

/// Discretisation of one sub-step of length `dt` with continuous Jacobian `f` and noise
/// density `qc`: Phi = I + F dt + F^2 dt^2 / 2 and the trapezoidal
/// Qd = (Phi Qc Phi^T + Qc) dt / 2. The filter uses exactly this (and propagates the mean
/// as x + f dt + F f dt^2 / 2, which is Phi x for a linear model).
pub fn discretise<const N: usize>(
    f: &SMatrix<f64, N, N>,
    qc: &SMatrix<f64, N, N>,
    dt: f64,
) -> (SMatrix<f64, N, N>, SMatrix<f64, N, N>) {
    let phi = SMatrix::<f64, N, N>::identity() + f * dt + (f * f) * (0.5 * dt * dt);
    let qd = (phi * qc * phi.transpose() + qc) * (0.5 * dt);
    (phi, qd)
}

fn valid_sigma(s: f64) -> bool {
    s.is_finite() && s > 0.0
}

/// Applies `m` to (x, P) and returns the updated pair. Invalid input (non-finite values,
/// non-positive sigmas, non-PD S) gives [`RawOutcome::Invalid`]. `gyro_bias_ix` is the
/// model's gyro z-bias state, if any: the yaw-rate measurement is then r + b_gz.
pub(crate) fn apply_measurement<const N: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    m: &Measurement,
    cfg: &EkfConfig,
    gyro_bias_ix: Option<usize>,
    outliers: Option<&FixOutliers>,
) -> RawOutcome<N> {
    let g = &cfg.gating;
    let gate = |t: f64| if g.enabled { t } else { f64::INFINITY };
    match *m {
        Measurement::Dvl {
            velocity_body_mps,
            sigma_mps,
        } => {
            if !valid_sigma(sigma_mps) {
                return RawOutcome::Invalid;
            }
            let h = Selector::new([IX_U, IX_V, IX_W]);
            let r = Matrix3::identity() * (sigma_mps * sigma_mps);
            kalman_update(x, p, &velocity_body_mps, &h, &r, [false; 3], gate(g.dvl))
        }
        Measurement::YawRate {
            r_radps,
            sigma_radps,
        } => {
            let h = Selector {
                ix: [IX_R],
                plus: [gyro_bias_ix],
            };
            scalar(x, p, r_radps, sigma_radps, &h, false, gate(g.yaw_rate))
        }
        Measurement::Heading { yaw_rad, sigma_rad } => {
            let h = Selector::new([IX_YAW]);
            scalar(x, p, yaw_rad, sigma_rad, &h, true, gate(g.heading))
        }
        Measurement::Depth { depth_m, sigma_m } => {
            let h = Selector::new([IX_DOWN]);
            scalar(x, p, depth_m, sigma_m, &h, false, gate(g.depth))
        }
        Measurement::Position {
            ned_m,
            covariance_m2,
        } => {
            let c = (covariance_m2 + covariance_m2.transpose()) * 0.5;
            if cfg.fix_updates_down {
                if (0..3).any(|i| c[(i, i)].is_nan() || c[(i, i)] <= 0.0) {
                    return RawOutcome::Invalid;
                }
                let h = Selector::new([IX_NORTH, IX_EAST, IX_DOWN]);
                let raw = kalman_update(x, p, &ned_m, &h, &c, [false; 3], gate(g.position_3d));
                weigh_fix::<N, 3>(x, p, raw, outliers)
            } else {
                let c2: Matrix2<f64> = c.fixed_view::<2, 2>(0, 0).into_owned();
                if (0..2).any(|i| c2[(i, i)].is_nan() || c2[(i, i)] <= 0.0) {
                    return RawOutcome::Invalid;
                }
                let z = ned_m.xy();
                let h = Selector::new([IX_NORTH, IX_EAST]);
                let raw = kalman_update(x, p, &z, &h, &c2, [false; 2], gate(g.position_2d));
                weigh_fix::<N, 2>(x, p, raw, outliers)
            }
        }
    }
}

fn scalar<const N: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    z: f64,
    sigma: f64,
    h: &Selector<1>,
    angle: bool,
    gate: f64,
) -> RawOutcome<N> {
    if !valid_sigma(sigma) {
        return RawOutcome::Invalid;
    }
    let z = SVector::<f64, 1>::new(z);
    let r = SMatrix::<f64, 1, 1>::new(sigma * sigma);
    kalman_update(x, p, &z, h, &r, [angle], gate)
}

/// An accepted fix weighed by the probability that it is an outlier ([`FixOutliers`]).
fn weigh_fix<const N: usize, const M: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    raw: RawOutcome<N>,
    outliers: Option<&FixOutliers>,
) -> RawOutcome<N> {
    let (Some(o), RawOutcome::Accepted(x_full, p_full, innovation)) = (outliers, &raw) else {
        return raw;
    };
    let beta = o.outlier_probability(&innovation.vector::<M>(), &innovation.matrix::<M>());
    if beta <= 0.0 {
        return raw;
    }
    let (x_new, p_new) = blend(x, p, x_full, p_full, beta);
    // Finite like every accepted outcome (`kalman_update` checks its own), so that the
    // filter need not check again.
    if !(all_finite(x_new.as_slice()) && all_finite(p_new.as_slice())) {
        return RawOutcome::Invalid;
    }
    RawOutcome::Accepted(x_new, p_new, *innovation)
}

/// The Kalman update for a linear measurement z = H x + noise(R) with a selector H
/// ([`Selector`]): components flagged in `angle` have their innovation wrapped to
/// (-pi, pi]. K comes from a Cholesky solve of S = H P H^T + R (no explicit inverse); the
/// covariance uses the Joseph form (I - K H) P (I - K H)^T + K R K^T, evaluated as rank-m
/// corrections ([`joseph_update`]), and is symmetrised. Measurements with
/// d^2 = nu^T S^-1 nu above `gate` are rejected.
///
/// Dispatched like [`propagate_covariance`](super::fast::propagate_covariance): compiled
/// for AVX2 as well, with the same bits (element-wise operations and in-order reductions
/// only; tested).
pub(crate) fn kalman_update<const N: usize, const M: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    z: &SVector<f64, M>,
    h: &Selector<M>,
    r: &SMatrix<f64, M, M>,
    angle: [bool; M],
    gate: f64,
) -> RawOutcome<N> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the only requirement of calling a `#[target_feature]` function is that
        // the CPU has the feature, which was just checked.
        #[allow(unsafe_code)]
        return unsafe { kalman_update_avx2(x, p, z, h, r, angle, gate) };
    }
    kalman_update_portable(x, p, z, h, r, angle, gate)
}

/// [`kalman_update`] compiled with AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn kalman_update_avx2<const N: usize, const M: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    z: &SVector<f64, M>,
    h: &Selector<M>,
    r: &SMatrix<f64, M, M>,
    angle: [bool; M],
    gate: f64,
) -> RawOutcome<N> {
    kalman_update_portable(x, p, z, h, r, angle, gate)
}

/// The body of [`kalman_update`], inlined into each compiled variant.
#[inline(always)]
pub(crate) fn kalman_update_portable<const N: usize, const M: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    z: &SVector<f64, M>,
    h: &Selector<M>,
    r: &SMatrix<f64, M, M>,
    angle: [bool; M],
    gate: f64,
) -> RawOutcome<N> {
    if !(all_finite(z.as_slice()) && all_finite(r.as_slice())) {
        return RawOutcome::Invalid;
    }
    let mut nu = z - h.rows(x);
    for (i, is_angle) in angle.into_iter().enumerate() {
        if is_angle {
            nu[i] = wrap_angle(nu[i]);
        }
    }
    let c = h.p_ht(p);
    let s = h.rows(&c) + r;
    let s = (s + s.transpose()) * 0.5;
    let Some(l) = cholesky(&s) else {
        return RawOutcome::Invalid;
    };
    // d^2 = nu^T S^-1 nu = |L^-1 nu|^2; nu^T S^-1 comes from the same solve as K.
    let nu_s = solve_right(&l, &nu.transpose());
    let d2 = nu_s.dot(&nu.transpose());
    if !d2.is_finite() {
        return RawOutcome::Invalid;
    }
    let mut innovation = Innovation {
        dim: M,
        innovation: [0.0; 3],
        covariance: [0.0; 9],
        nis: d2,
    };
    for i in 0..M {
        innovation.innovation[i] = nu[i];
        for j in 0..M {
            innovation.covariance[i * M + j] = s[(i, j)];
        }
    }
    if d2 > gate {
        return RawOutcome::Gated(innovation);
    }
    // K = P H^T S^-1 = C S^-1.
    let k = solve_right(&l, &c);
    let x_new = x + mul_small(&k, &nu);
    let p_new = joseph_update(p, &c, &s, &k);
    if !(all_finite(x_new.as_slice()) && all_finite(p_new.as_slice())) {
        return RawOutcome::Invalid;
    }
    RawOutcome::Accepted(x_new, p_new, innovation)
}

/// The plain textbook update with dense products (what [`kalman_update`] computes, before
/// exploiting the structure of H), kept as the reference of the unit tests.
#[cfg(test)]
pub(crate) fn textbook_update<const N: usize, const M: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    z: &SVector<f64, M>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
) -> (SVector<f64, N>, SMatrix<f64, N, N>) {
    let pht = p * h.transpose();
    let s = h * pht + r;
    let s = (s + s.transpose()) * 0.5;
    let chol = s.cholesky().expect("S positive definite");
    let k: SMatrix<f64, N, M> = chol.solve(&pht.transpose()).transpose();
    let x_new = x + k * (z - h * x);
    let i_kh = SMatrix::<f64, N, N>::identity() - k * h;
    let p_new = i_kh * p * i_kh.transpose() + k * r * k.transpose();
    (x_new, (p_new + p_new.transpose()) * 0.5)
}
