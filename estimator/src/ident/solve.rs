//! The least-squares core: one Householder QR (faer) of the weighted, scaled window, then
//! everything else on the small triangular factor: singular values for the excitation
//! verdicts, the ridge prior, the sign constraints and the parameter covariance.
//!
//! Parameters are solved in prior units `delta_j = (theta_j - theta0_j) / s_j`, where
//! `theta0` is the nominal (prior mean) and `s_j` the prior standard deviation. Rows are
//! divided by their residual sigma, so `R^T R` is the data's information in prior units:
//! a singular value of 1 means the data knows a direction as well as the prior does.

// Index loops over parallel per-coefficient / per-DOF arrays read better than zips.
#![allow(clippy::needless_range_loop)]

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::qr::no_pivoting::factor::{
    qr_in_place, qr_in_place_scratch, recommended_block_size,
};
use faer::linalg::svd::{ComputeSvdVectors, svd, svd_scratch};
use faer::{Mat, Par};
use shoal_protocol::CoefficientStatus;

use super::regressor::{Bound, N_PARAMS, bound};

/// Columns of the augmented matrix `[A | b]`.
const NA: usize = N_PARAMS + 1;

/// The upper-triangular factor `[R | z]` of the weighted, scaled window (`R` 15 x 15, `z`
/// = Q^T b): all the later steps need.
#[derive(Debug, Clone)]
pub(crate) struct Factor {
    pub r: [[f64; N_PARAMS]; N_PARAMS],
    pub z: [f64; N_PARAMS],
}

/// Reusable storage for the window QR (no allocation once warm).
pub(crate) struct QrWorkspace {
    a: Mat<f64>,
    q_coeff: Mat<f64>,
    scratch: MemBuffer,
    shape: (usize, usize),
}

impl std::fmt::Debug for QrWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QrWorkspace")
            .field("shape", &self.shape)
            .finish_non_exhaustive()
    }
}

impl Default for QrWorkspace {
    fn default() -> Self {
        Self {
            a: Mat::zeros(0, NA),
            q_coeff: Mat::zeros(1, NA),
            scratch: MemBuffer::new(faer::dyn_stack::StackReq::EMPTY),
            shape: (0, 0),
        }
    }
}

impl QrWorkspace {
    /// Mutable access to the `rows x 16` matrix `[A | b]` to fill (contents unspecified).
    pub(crate) fn matrix(&mut self, rows: usize) -> &mut Mat<f64> {
        // Never fewer rows than columns, so that R is square; extra rows are zero.
        let rows = rows.max(NA);
        if self.a.nrows() != rows {
            self.a.resize_with(rows, NA, |_, _| 0.0);
        }
        &mut self.a
    }

    /// Householder QR of the filled matrix, sequential (many vehicles refit side by side:
    /// parallelism belongs to the caller). Returns `[R | z]`.
    pub(crate) fn factor(&mut self) -> Factor {
        let (m, n) = (self.a.nrows(), NA);
        if self.shape != (m, n) {
            let bs = recommended_block_size::<f64>(m, n);
            self.q_coeff = Mat::zeros(bs, n.min(m));
            self.scratch = MemBuffer::new(qr_in_place_scratch::<f64>(
                m,
                n,
                bs,
                Par::Seq,
                Default::default(),
            ));
            self.shape = (m, n);
        }
        qr_in_place(
            self.a.as_mut(),
            self.q_coeff.as_mut(),
            Par::Seq,
            MemStack::new(&mut self.scratch),
            Default::default(),
        );
        let mut f = Factor {
            r: [[0.0; N_PARAMS]; N_PARAMS],
            z: [0.0; N_PARAMS],
        };
        for i in 0..N_PARAMS {
            for j in i..N_PARAMS {
                f.r[i][j] = self.a[(i, j)];
            }
            f.z[i] = self.a[(i, N_PARAMS)];
        }
        f
    }
}

/// Rows of the small dense problems: the 15 rows of `R` and up to 15 ridge rows.
const MR: usize = 2 * N_PARAMS;
/// A small dense matrix, row-major, at most `MR x NA` (fixed size: no allocation).
type Small = [[f64; NA]; MR];

/// In-place Householder QR of the leading `m x n` block of `a`, applying the reflections to
/// the columns up to `nc` (right-hand sides after column `n`). Leaves `R` in the upper
/// triangle and `Q^T b` in the extra columns. At 15 x 15 a fixed-size loop costs a
/// fraction of faer's dispatch and workspace set-up for the same arithmetic.
fn householder_qr(a: &mut Small, m: usize, n: usize, nc: usize) {
    for k in 0..n.min(m) {
        // Rows below `last` are zero in column k (the matrices here are triangular,
        // Hessenberg or triangular over a diagonal): the reflection leaves them alone.
        let Some(last) = (k..m).rev().find(|&i| a[i][k] != 0.0) else {
            continue;
        };
        if last == k {
            continue;
        }
        let mut norm2 = 0.0;
        for row in &a[k..=last] {
            norm2 += row[k] * row[k];
        }
        let x0 = a[k][k];
        let alpha = if x0 >= 0.0 {
            -norm2.sqrt()
        } else {
            norm2.sqrt()
        };
        // v = x - alpha e_k, stored in column k while the others are reflected.
        let vtv = 2.0 * (norm2 - alpha * x0);
        a[k][k] = x0 - alpha;
        for j in k + 1..nc {
            let mut s = 0.0;
            for row in &a[k..=last] {
                s += row[k] * row[j];
            }
            let f = 2.0 * s / vtv;
            for row in &mut a[k..=last] {
                row[j] -= f * row[k];
            }
        }
        a[k][k] = alpha;
        for row in &mut a[k + 1..=last] {
            row[k] = 0.0;
        }
    }
}

/// `R^-1` of the upper-triangular leading `n x n` block of `a`, diagonal entries of
/// magnitude below `floor` replaced by `floor`.
fn upper_inverse(a: &Small, n: usize, floor: f64) -> [[f64; N_PARAMS]; N_PARAMS] {
    let diag = |i: usize| {
        let d = a[i][i];
        if d.abs() < floor { floor } else { d }
    };
    let mut rinv = [[0.0; N_PARAMS]; N_PARAMS];
    for c in 0..n {
        for i in (0..=c).rev() {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for j in i + 1..=c {
                s -= a[i][j] * rinv[j][c];
            }
            rinv[i][c] = s / diag(i);
        }
    }
    rinv
}

/// Small dense least squares `min ||A x - b||` of the `m x n` matrix in `a` with `b` in
/// column `n`, by Householder QR and back substitution; also returns `R^-1` (for the
/// covariance `R^-1 R^-T`). `None` when `R` is singular.
fn small_lstsq(
    a: &mut Small,
    m: usize,
    n: usize,
) -> Option<([f64; N_PARAMS], [[f64; N_PARAMS]; N_PARAMS])> {
    householder_qr(a, m, n, n + 1);
    let scale = (0..n).map(|i| a[i][i].abs()).fold(0.0, f64::max);
    if (0..n).any(|i| a[i][i].abs() <= 1e-13 * scale.max(1e-300)) {
        return None;
    }
    let mut x = [0.0; N_PARAMS];
    for i in (0..n).rev() {
        let mut s = a[i][n];
        for j in i + 1..n {
            s -= a[i][j] * x[j];
        }
        x[i] = s / a[i][i];
    }
    Some((x, upper_inverse(a, n, 0.0)))
}

/// Ridge least squares in prior units over the coefficients in `free`, the others fixed at
/// their entries of `delta`: `min |R d - z|^2 + lam^2 |d_free|^2`. Returns `delta` with the
/// free entries replaced; `None` when the stacked system is singular.
fn ridge_over(
    f: &Factor,
    free: &[usize],
    delta: &[f64; N_PARAMS],
    lam: f64,
) -> Option<[f64; N_PARAMS]> {
    let nf = free.len();
    let mut a: Small = [[0.0; NA]; MR];
    for i in 0..N_PARAMS {
        let mut rhs = f.z[i];
        for j in 0..N_PARAMS {
            if !free.contains(&j) {
                rhs -= f.r[i][j] * delta[j];
            }
        }
        a[i][nf] = rhs;
        for (c, &j) in free.iter().enumerate() {
            a[i][c] = f.r[i][j];
        }
    }
    for c in 0..nf {
        a[N_PARAMS + c][c] = lam;
    }
    let (x, _) = small_lstsq(&mut a, N_PARAMS + nf, nf)?;
    let mut out = *delta;
    for (c, &j) in free.iter().enumerate() {
        out[j] = x[c];
    }
    Some(out)
}

/// What one solve produced.
#[derive(Debug, Clone)]
pub(crate) struct Solution {
    /// Coefficients (SI).
    pub theta: [f64; N_PARAMS],
    /// The ridge solution with every coefficient free of the excitation holds and the sign
    /// bounds (SI; only the columns held as mostly noise stay held): what the residuals of
    /// the next reweighting are taken against, so that the noise sigmas measure the noise
    /// and not the force of a held coefficient (holding it inflates the sigmas, which
    /// makes every data-only std worse, which keeps it held).
    pub theta_free: [f64; N_PARAMS],
    /// Verdict per coefficient.
    pub status: [CoefficientStatus; N_PARAMS],
    /// Posterior standard deviation (data and prior), SI, before any inflation.
    pub std_dev: [f64; N_PARAMS],
    /// Data-only marginal standard deviation in prior units (infinite when unexcited):
    /// the quantity the excitation verdict thresholds.
    pub data_std_prior_units: [f64; N_PARAMS],
}

/// A symmetric 15 x 15 matrix (normal equations; upper triangle authoritative).
pub(crate) type Normal = [[f64; N_PARAMS]; N_PARAMS];

/// Cholesky `G = R^T R` and `z = R^-T b`. Strict: `None` on a non-positive pivot. With
/// `semi_definite`, a pivot at or below `1e-14` of the largest diagonal (a direction the
/// data does not see) gives a zero row of `R` and of `z` instead, so `R^T R = G` still
/// holds for a positive semi-definite `G`.
fn cholesky(g: &Normal, b: &[f64; N_PARAMS], semi_definite: bool) -> Option<Factor> {
    let dmax = (0..N_PARAMS).map(|i| g[i][i]).fold(0.0, f64::max);
    let tol = 1e-14 * dmax;
    let mut out = Factor {
        r: [[0.0; N_PARAMS]; N_PARAMS],
        z: [0.0; N_PARAMS],
    };
    let r = &mut out.r;
    for j in 0..N_PARAMS {
        let mut s = g[j][j];
        for k in 0..j {
            s -= r[k][j] * r[k][j];
        }
        if s.is_nan() || s <= 0.0 || (semi_definite && s <= tol) {
            if semi_definite {
                continue;
            }
            return None;
        }
        let d = s.sqrt();
        r[j][j] = d;
        for i in j + 1..N_PARAMS {
            let mut t = g[j][i];
            for k in 0..j {
                t -= r[k][j] * r[k][i];
            }
            r[j][i] = t / d;
        }
        let mut t = b[j];
        for k in 0..j {
            t -= r[k][j] * out.z[k];
        }
        out.z[j] = t / d;
    }
    Some(out)
}

/// The regressor noise in the normal equations `G = A^T A`, `b = A^T y` (scaled,
/// weighted): `acc[j]`, the acceleration noise power of column `j`, with `acc_target[j]`
/// its correlated part of the right-hand side (corrected for), and `vel[j]`, the
/// velocity-noise power of column `j` (not corrected: only tested).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Noise {
    pub acc: [f64; N_PARAMS],
    pub acc_target: [f64; N_PARAMS],
    pub vel: [f64; N_PARAMS],
}

impl Default for Noise {
    fn default() -> Self {
        Self {
            acc: [0.0; N_PARAMS],
            acc_target: [0.0; N_PARAMS],
            vel: [0.0; N_PARAMS],
        }
    }
}

/// Largest share of a column's power that may be all noise (acceleration and velocity)
/// for its coefficient to be fitted: above it the coefficient is held.
pub(crate) const MAX_NOISE_FRACTION: f64 = 0.5;

/// Largest share of a column's power that may be *velocity* noise, which is not
/// corrected for: least squares shrinks a coefficient by about that share, so above it
/// the coefficient is held (at most a 10 % shrink of what is fitted).
pub(crate) const MAX_VELOCITY_NOISE_FRACTION: f64 = 0.1;

/// Errors-in-variables correction of the acceleration columns of the normal equations:
/// subtracts the acceleration noise power `noise.acc[j]` from `G[j][j]` and adds the
/// correlated part `noise.acc_target[j]` of the right-hand side, then factors (Cholesky).
/// Columns whose noise power exceeds [`MAX_NOISE_FRACTION`] of their total power, or whose
/// velocity-noise power exceeds [`MAX_VELOCITY_NOISE_FRACTION`] of it, are not corrected
/// and reported in the returned mask (held by the caller). `None` when the corrected
/// matrix is not positive definite (the caller falls back to the uncorrected factor).
fn corrected_factor(
    g: &Normal,
    b: &[f64; N_PARAMS],
    noise: &Noise,
) -> (Option<Factor>, [bool; N_PARAMS]) {
    let mut g = *g;
    let mut b = *b;
    let mut hold = [false; N_PARAMS];
    for j in 0..N_PARAMS {
        let (d, dv) = (noise.acc[j].max(0.0), noise.vel[j].max(0.0));
        if d + dv > MAX_NOISE_FRACTION * g[j][j] || dv > MAX_VELOCITY_NOISE_FRACTION * g[j][j] {
            hold[j] = true;
        } else if d > 0.0 {
            g[j][j] -= d;
            b[j] += noise.acc_target[j];
        }
    }
    (cholesky(&g, &b, false), hold)
}

impl Factor {
    /// The normal equations `R^T R`, `R^T z` of this factor.
    fn normal(&self) -> (Normal, [f64; N_PARAMS]) {
        let mut g = [[0.0; N_PARAMS]; N_PARAMS];
        let mut b = [0.0; N_PARAMS];
        for i in 0..N_PARAMS {
            for j in i..N_PARAMS {
                let mut s = 0.0;
                for k in 0..=i {
                    s += self.r[k][i] * self.r[k][j];
                }
                g[i][j] = s;
                g[j][i] = s;
            }
            for k in 0..=i {
                b[i] += self.r[k][i] * self.z[k];
            }
        }
        (g, b)
    }

    /// The errors-in-variables corrected factor of a QR factor (see [`corrected_factor`];
    /// this factor itself when the correction leaves the matrix indefinite).
    pub(crate) fn corrected(&self, noise: &Noise) -> (Factor, [bool; N_PARAMS]) {
        let (g, b) = self.normal();
        let (f, hold) = corrected_factor(&g, &b, noise);
        (f.unwrap_or_else(|| self.clone()), hold)
    }

    /// The errors-in-variables corrected factor of normal equations summed from blocks
    /// (see [`corrected_factor`]; the semi-definite Cholesky of the uncorrected matrix when
    /// the correction leaves it indefinite or the data leaves directions unseen).
    pub(crate) fn from_normal(
        g: &Normal,
        b: &[f64; N_PARAMS],
        noise: &Noise,
    ) -> (Factor, [bool; N_PARAMS]) {
        let (f, hold) = corrected_factor(g, b, noise);
        let f = f.unwrap_or_else(|| {
            cholesky(g, b, true).unwrap_or(Factor {
                r: [[0.0; N_PARAMS]; N_PARAMS],
                z: [0.0; N_PARAMS],
            })
        });
        (f, hold)
    }
}

/// Solver settings.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SolveSettings {
    /// Largest data-only marginal std (prior units) for a coefficient to count as excited.
    pub excitation_threshold: f64,
    /// Ridge weight of the prior rows (1 = prior std as configured).
    pub prior_weight: f64,
}

/// Singular values of the data factor, descending (faer SVD, values only).
pub(crate) fn singular_values(f: &Factor) -> Vec<f64> {
    let mut a = Mat::<f64>::zeros(N_PARAMS, N_PARAMS);
    for i in 0..N_PARAMS {
        for j in i..N_PARAMS {
            a[(i, j)] = f.r[i][j];
        }
    }
    let mut s = faer::diag::Diag::<f64>::zeros(N_PARAMS);
    let mut buf = MemBuffer::new(svd_scratch::<f64>(
        N_PARAMS,
        N_PARAMS,
        ComputeSvdVectors::No,
        ComputeSvdVectors::No,
        Par::Seq,
        Default::default(),
    ));
    match svd(
        a.as_ref(),
        s.as_mut(),
        None,
        None,
        Par::Seq,
        MemStack::new(&mut buf),
        Default::default(),
    ) {
        Ok(()) => (0..N_PARAMS).map(|i| s[i]).collect(),
        Err(_) => Vec::new(),
    }
}

/// Data-only marginal std (prior units) of each coefficient in `free`: the row norms of
/// `R_F^-1`, where `R_F` is the faer QR factor of `R[:, free]`. A (near) rank-deficient
/// column gets a diagonal floored at 1e-12 of the largest, so its std and those of the
/// coefficients it is confounded with come out huge (unexcited) rather than undefined.
fn marginal_data_std(f: &Factor, free: &[usize]) -> Vec<f64> {
    let n = free.len();
    let mut a: Small = [[0.0; NA]; MR];
    for i in 0..N_PARAMS {
        for (c, &j) in free.iter().enumerate() {
            a[i][c] = f.r[i][j];
        }
    }
    householder_qr(&mut a, N_PARAMS, n, n);
    let dmax = (0..n).map(|i| a[i][i].abs()).fold(0.0, f64::max);
    let floor = (1e-12 * dmax).max(1e-300);
    // R^-1 column by column (upper triangular); var_k = sum_c (R^-1)_kc^2.
    let rinv = upper_inverse(&a, n, floor);
    (0..n)
        .map(|k| (0..n).map(|c| rinv[k][c].powi(2)).sum::<f64>().sqrt())
        .collect()
}

/// The verdicts, the constrained ridge solve and the covariance.
///
/// * Excitation: backward elimination on the data-only marginal std (prior units): while
///   some free coefficients exceed the threshold, the worst (all far beyond it at once) is
///   held at `held` and the rest re-examined, so a coefficient whose partner is held can
///   become identifiable.
/// * Estimate: ridge least squares of the free coefficients toward the prior mean
///   (`delta = 0`) with the held ones fixed.
/// * Constraints: a free coefficient on the wrong side of its sign bound is fixed at the
///   bound (`Constrained`) and the rest re-solved (a small active-set loop).
///
/// `force_hold` marks coefficients held whatever their excitation (regressor dominated by
/// its own noise).
pub(crate) fn solve(
    f: &Factor,
    theta0: &[f64; N_PARAMS],
    scale: &[f64; N_PARAMS],
    held: &[f64; N_PARAMS],
    force_hold: &[bool; N_PARAMS],
    settings: SolveSettings,
) -> Solution {
    let mut status = [CoefficientStatus::Identified; N_PARAMS];
    for j in 0..N_PARAMS {
        if force_hold[j] {
            status[j] = CoefficientStatus::NotExcited;
        }
    }
    let mut free: Vec<usize> = (0..N_PARAMS).filter(|&j| !force_hold[j]).collect();
    let first_std = marginal_data_std(f, &(0..N_PARAMS).collect::<Vec<_>>());
    let first_std: Vec<f64> = free.iter().map(|&j| first_std[j]).collect();
    let mut data_std = [f64::INFINITY; N_PARAMS];
    for (c, &j) in free.iter().enumerate() {
        data_std[j] = first_std[c];
    }
    if free.len() < N_PARAMS {
        let s = marginal_data_std(f, &free);
        for (c, &j) in free.iter().enumerate() {
            data_std[j] = s[c];
        }
    }
    let thr = settings.excitation_threshold;
    let mut std_now: Vec<f64> = free.iter().map(|&j| data_std[j]).collect();
    loop {
        // Hold the coefficients far beyond the threshold at once (station keeping holds
        // almost all in one pass), otherwise only the worst, then look again: holding one
        // makes its partners better determined (e.g. `Y_vv` once `Y_v` is held).
        let over: Vec<usize> = (0..free.len()).filter(|&c| std_now[c] > thr).collect();
        if over.is_empty() {
            break;
        }
        let far: Vec<usize> = over
            .iter()
            .copied()
            .filter(|&c| std_now[c] > 3.0 * thr)
            .collect();
        let drop = if far.is_empty() {
            let worst = over
                .iter()
                .copied()
                .max_by(|&a, &b| std_now[a].total_cmp(&std_now[b]))
                .unwrap_or(over[0]);
            vec![worst]
        } else {
            far
        };
        for &c in drop.iter().rev() {
            status[free[c]] = CoefficientStatus::NotExcited;
            free.remove(c);
        }
        if free.is_empty() {
            break;
        }
        let s = marginal_data_std(f, &free);
        for (c, &j) in free.iter().enumerate() {
            data_std[j] = data_std[j].min(s[c]);
        }
        std_now = s;
    }

    let mut delta = [0.0; N_PARAMS];
    for j in 0..N_PARAMS {
        if status[j] == CoefficientStatus::NotExcited {
            delta[j] = (held[j] - theta0[j]) / scale[j];
        }
    }
    let lam = settings.prior_weight.sqrt();
    // Active-set loop over the sign constraints (at most one pass per coefficient).
    for _ in 0..=N_PARAMS {
        if free.is_empty() {
            break;
        }
        let Some(solved) = ridge_over(f, &free, &delta, lam) else {
            break;
        };
        delta = solved;
        let mut violated = Vec::new();
        for (c, &j) in free.iter().enumerate() {
            let t = theta0[j] + scale[j] * delta[j];
            let bad = match bound(j) {
                Bound::NonNegative => t < 0.0,
                Bound::NonPositive => t > 0.0,
                Bound::Free => false,
            };
            if bad {
                violated.push(c);
            }
        }
        if violated.is_empty() {
            break;
        }
        for &c in violated.iter().rev() {
            let j = free[c];
            status[j] = CoefficientStatus::Constrained;
            delta[j] = -theta0[j] / scale[j];
            free.remove(c);
        }
    }

    let mut theta = [0.0; N_PARAMS];
    for j in 0..N_PARAMS {
        theta[j] = theta0[j] + scale[j] * delta[j];
        if status[j] == CoefficientStatus::Constrained {
            theta[j] = 0.0;
        }
    }

    // Posterior covariance with every coefficient free: (R^T R + lambda I)^-1, always finite;
    // the same factorisation gives the free ridge solution.
    let mut a: Small = [[0.0; NA]; MR];
    for i in 0..N_PARAMS {
        for j in i..N_PARAMS {
            a[i][j] = f.r[i][j];
        }
        a[i][N_PARAMS] = f.z[i];
        a[N_PARAMS + i][i] = lam;
    }
    let mut std_dev = [0.0; N_PARAMS];
    let mut theta_free = theta;
    let noise_held = force_hold.iter().any(|&h| h);
    if let Some((x, rinv)) = small_lstsq(&mut a, 2 * N_PARAMS, N_PARAMS) {
        for j in 0..N_PARAMS {
            if !noise_held {
                theta_free[j] = theta0[j] + scale[j] * x[j];
            }
            let var: f64 = (0..N_PARAMS).map(|c| rinv[j][c] * rinv[j][c]).sum();
            std_dev[j] = var.sqrt() * scale[j];
        }
    } else {
        std_dev = *scale;
    }
    // A column held because it is mostly its own noise stays held in the free solution
    // too: free, its coefficient fits the noise that the acceleration regressor shares
    // with the known inertia term (`X_udot = -m` at station keeping) and the residuals
    // collapse.
    if noise_held {
        let not_noise: Vec<usize> = (0..N_PARAMS).filter(|&j| !force_hold[j]).collect();
        let mut fixed = [0.0; N_PARAMS];
        for j in 0..N_PARAMS {
            if force_hold[j] {
                fixed[j] = (held[j] - theta0[j]) / scale[j];
            }
        }
        let d = if not_noise.is_empty() {
            Some(fixed)
        } else {
            ridge_over(f, &not_noise, &fixed, lam)
        };
        if let Some(d) = d {
            theta_free = std::array::from_fn(|j| theta0[j] + scale[j] * d[j]);
        }
    }
    Solution {
        theta,
        theta_free,
        status,
        std_dev,
        data_std_prior_units: data_std,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The free ridge solution ignores the excitation holds and the bounds: with a diagonal
    /// data factor it is `delta_j = d_j z_j / (d_j^2 + 1)` for every coefficient, held or
    /// not, except a column held as mostly noise, which keeps its held value.
    #[test]
    fn free_solution_is_the_ridge_solution_with_every_coefficient_free() {
        let mut f = Factor {
            r: [[0.0; N_PARAMS]; N_PARAMS],
            z: [0.0; N_PARAMS],
        };
        for j in 0..N_PARAMS {
            // Coefficient 3 barely seen by the data (data-only std 20 prior sigmas): held.
            f.r[j][j] = if j == 3 { 0.05 } else { 10.0 + j as f64 };
            f.z[j] = 0.3 * (j as f64 - 7.0);
        }
        let theta0: [f64; N_PARAMS] = std::array::from_fn(|j| 100.0 + j as f64);
        let scale = [2.0; N_PARAMS];
        let run = |held: &[f64; N_PARAMS], noise: &[bool; N_PARAMS]| {
            let settings = SolveSettings {
                excitation_threshold: 0.2,
                prior_weight: 1.0,
            };
            solve(&f, &theta0, &scale, held, noise, settings)
        };
        // With a diagonal R, the ridge solution of each free coefficient on its own.
        let assert_ridge = |sol: &Solution, except: Option<usize>| {
            for j in (0..N_PARAMS).filter(|&j| Some(j) != except) {
                let d = f.r[j][j];
                let want = theta0[j] + scale[j] * d * f.z[j] / (d * d + 1.0);
                let got = sol.theta_free[j];
                assert!((got - want).abs() < 1e-9, "{j}: {got} vs {want}");
            }
        };
        let sol = run(&theta0, &[false; N_PARAMS]);
        assert_eq!(sol.status[3], CoefficientStatus::NotExcited);
        assert_eq!(sol.theta[3], theta0[3]);
        assert_ridge(&sol, None);
        assert_ne!(sol.theta_free[3], sol.theta[3]);

        // A column held as mostly noise stays at its held value in the free solution; the
        // others are the ridge solution given it (diagonal R: unchanged).
        let mut noise = [false; N_PARAMS];
        noise[5] = true;
        let held: [f64; N_PARAMS] = std::array::from_fn(|j| theta0[j] + 1.0);
        let sol = run(&held, &noise);
        assert_eq!(sol.theta_free[5], held[5]);
        assert_ridge(&sol, Some(5));
    }
}
