//! The measurement models and the generic Joseph-form Kalman update with Mahalanobis
//! gating, plus the time discretisation shared by the filter and its tests.

use std::f64::consts::{PI, TAU};

use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector3};

use super::config::EkfConfig;
use crate::model::{IX_DOWN, IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW};

/// The measurement kinds, each with its own gate and counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeasurementKind {
    /// DVL body velocity (u, v, w).
    Dvl,
    /// Gyro z as a measurement of the yaw rate r.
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
        /// One-sigma noise per axis (m/s).
        sigma_mps: f64,
    },
    /// Yaw rate r (rad/s).
    YawRate {
        /// Measured r (rad/s).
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

/// Result of one Kalman update attempt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum RawOutcome {
    Accepted,
    Gated,
    Invalid,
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

fn selector<const M: usize, const N: usize>(idx: [usize; M]) -> SMatrix<f64, M, N> {
    let mut h = SMatrix::<f64, M, N>::zeros();
    for (row, col) in idx.into_iter().enumerate() {
        h[(row, col)] = 1.0;
    }
    h
}

fn valid_sigma(s: f64) -> bool {
    s.is_finite() && s > 0.0
}

/// Applies `m` to (x, P). Invalid input (non-finite values, non-positive sigmas, non-PD S)
/// leaves x and P untouched.
pub(crate) fn apply_measurement<const N: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    m: &Measurement,
    cfg: &EkfConfig,
) -> RawOutcome {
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
            let idx = [IX_U, IX_V, IX_W];
            let r = Matrix3::identity() * (sigma_mps * sigma_mps);
            linear_update(x, p, &velocity_body_mps, idx, &r, [false; 3], gate(g.dvl))
        }
        Measurement::YawRate {
            r_radps,
            sigma_radps,
        } => scalar(x, p, r_radps, sigma_radps, IX_R, false, gate(g.yaw_rate)),
        Measurement::Heading { yaw_rad, sigma_rad } => {
            scalar(x, p, yaw_rad, sigma_rad, IX_YAW, true, gate(g.heading))
        }
        Measurement::Depth { depth_m, sigma_m } => {
            scalar(x, p, depth_m, sigma_m, IX_DOWN, false, gate(g.depth))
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
                let idx = [IX_NORTH, IX_EAST, IX_DOWN];
                linear_update(x, p, &ned_m, idx, &c, [false; 3], gate(g.position_3d))
            } else {
                let c2: Matrix2<f64> = c.fixed_view::<2, 2>(0, 0).into_owned();
                if (0..2).any(|i| c2[(i, i)].is_nan() || c2[(i, i)] <= 0.0) {
                    return RawOutcome::Invalid;
                }
                let z = ned_m.xy();
                let idx = [IX_NORTH, IX_EAST];
                linear_update(x, p, &z, idx, &c2, [false; 2], gate(g.position_2d))
            }
        }
    }
}

fn scalar<const N: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    z: f64,
    sigma: f64,
    ix: usize,
    angle: bool,
    gate: f64,
) -> RawOutcome {
    if !valid_sigma(sigma) {
        return RawOutcome::Invalid;
    }
    let z = SVector::<f64, 1>::new(z);
    let r = SMatrix::<f64, 1, 1>::new(sigma * sigma);
    linear_update(x, p, &z, [ix], &r, [angle], gate)
}

fn linear_update<const N: usize, const M: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    z: &SVector<f64, M>,
    idx: [usize; M],
    r: &SMatrix<f64, M, M>,
    angle: [bool; M],
    gate: f64,
) -> RawOutcome {
    let h = selector::<M, N>(idx);
    let hx = h * *x;
    kalman_update(x, p, z, &hx, &h, r, angle, gate)
}

/// The generic (extended) Kalman update for a measurement z = h(x) + noise(R), with
/// `hx` = h(x) and `h` its Jacobian at x. Components flagged in `angle` have their
/// innovation wrapped to (-pi, pi]. K comes from a Cholesky solve of
/// S = H P H^T + R (no explicit inverse); the covariance uses the Joseph form
/// (I - K H) P (I - K H)^T + K R K^T and is symmetrised. Measurements with
/// d^2 = nu^T S^-1 nu above `gate` are rejected.
#[allow(clippy::too_many_arguments)]
pub(crate) fn kalman_update<const N: usize, const M: usize>(
    x: &mut SVector<f64, N>,
    p: &mut SMatrix<f64, N, N>,
    z: &SVector<f64, M>,
    hx: &SVector<f64, M>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
    angle: [bool; M],
    gate: f64,
) -> RawOutcome {
    let finite = |s: &[f64]| s.iter().all(|v| v.is_finite());
    if !(finite(z.as_slice())
        && finite(hx.as_slice())
        && finite(h.as_slice())
        && finite(r.as_slice()))
    {
        return RawOutcome::Invalid;
    }
    let mut nu = z - hx;
    for (i, is_angle) in angle.into_iter().enumerate() {
        if is_angle {
            nu[i] = wrap_angle(nu[i]);
        }
    }
    let pht = *p * h.transpose();
    let s = h * pht + r;
    let s = (s + s.transpose()) * 0.5;
    let Some(chol) = s.cholesky() else {
        return RawOutcome::Invalid;
    };
    let d2 = nu.dot(&chol.solve(&nu));
    if !d2.is_finite() {
        return RawOutcome::Invalid;
    }
    if d2 > gate {
        return RawOutcome::Gated;
    }
    // K = P H^T S^-1, i.e. K^T = S^-1 (H P) since S and P are symmetric.
    let k: SMatrix<f64, N, M> = chol.solve(&pht.transpose()).transpose();
    let x_new = *x + k * nu;
    let i_kh = SMatrix::<f64, N, N>::identity() - k * h;
    let p_new = i_kh * *p * i_kh.transpose() + k * r * k.transpose();
    let p_new = (p_new + p_new.transpose()) * 0.5;
    if !(finite(x_new.as_slice()) && finite(p_new.as_slice())) {
        return RawOutcome::Invalid;
    }
    *x = x_new;
    *p = p_new;
    RawOutcome::Accepted
}
