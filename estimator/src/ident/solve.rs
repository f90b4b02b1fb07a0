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

/// The upper-triangular factor `[R | z]` of the weighted, scaled window (`R` 13 x 13, `z`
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
    /// Mutable access to the `rows x 14` matrix `[A | b]` to fill (contents unspecified).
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

/// Small dense least squares `min ||A x - b||` by faer QR of `[A | b]` and back
/// substitution; also returns `R^-1` (for the covariance `R^-1 R^-T`). `None` when `R` is
/// singular.
fn small_lstsq(a: &Mat<f64>, b: &[f64]) -> Option<(Vec<f64>, Mat<f64>)> {
    let (m, n) = (a.nrows(), a.ncols());
    let mut aug = Mat::<f64>::zeros(m.max(n + 1), n + 1);
    for i in 0..m {
        for j in 0..n {
            aug[(i, j)] = a[(i, j)];
        }
        aug[(i, n)] = b[i];
    }
    let (mm, nn) = (aug.nrows(), n + 1);
    let bs = recommended_block_size::<f64>(mm, nn);
    let mut q_coeff = Mat::<f64>::zeros(bs, nn.min(mm));
    let mut buf = MemBuffer::new(qr_in_place_scratch::<f64>(
        mm,
        nn,
        bs,
        Par::Seq,
        Default::default(),
    ));
    qr_in_place(
        aug.as_mut(),
        q_coeff.as_mut(),
        Par::Seq,
        MemStack::new(&mut buf),
        Default::default(),
    );
    let scale = (0..n).map(|i| aug[(i, i)].abs()).fold(0.0, f64::max);
    if (0..n).any(|i| aug[(i, i)].abs() <= 1e-13 * scale.max(1e-300)) {
        return None;
    }
    // Back substitution for x and for R^-1 (upper triangular).
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let mut s = aug[(i, n)];
        for j in i + 1..n {
            s -= aug[(i, j)] * x[j];
        }
        x[i] = s / aug[(i, i)];
    }
    let mut rinv = Mat::<f64>::zeros(n, n);
    for c in 0..n {
        for i in (0..=c).rev() {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for j in i + 1..=c {
                s -= aug[(i, j)] * rinv[(j, c)];
            }
            rinv[(i, c)] = s / aug[(i, i)];
        }
    }
    Some((x, rinv))
}

/// What one solve produced.
#[derive(Debug, Clone)]
pub(crate) struct Solution {
    /// Coefficients (SI).
    pub theta: [f64; N_PARAMS],
    /// Verdict per coefficient.
    pub status: [CoefficientStatus; N_PARAMS],
    /// Posterior standard deviation (data and prior), SI, before any inflation.
    pub std_dev: [f64; N_PARAMS],
    /// Data-only marginal standard deviation in prior units (infinite when unexcited):
    /// the quantity the excitation verdict thresholds.
    pub data_std_prior_units: [f64; N_PARAMS],
    /// Singular values of the data factor in prior units, descending.
    pub singular_values: Vec<f64>,
}

impl Factor {
    /// Errors-in-variables correction of the acceleration columns: with `G = R^T R` and
    /// `b = R^T z`, subtracts the regressor noise power `d[j]` from `G[j][j]` and adds the
    /// correlated part `c[j]` of the right-hand side, then refactors (Cholesky). Columns
    /// whose noise power exceeds `max_noise_fraction` of their total power are not
    /// corrected and reported in the returned mask (held by the caller).
    pub(crate) fn corrected(
        &self,
        d: &[f64; N_PARAMS],
        c: &[f64; N_PARAMS],
        max_noise_fraction: f64,
    ) -> (Factor, [bool; N_PARAMS]) {
        use nalgebra::{SMatrix, SVector};
        let r = SMatrix::<f64, N_PARAMS, N_PARAMS>::from_fn(|i, j| self.r[i][j]);
        let z = SVector::<f64, N_PARAMS>::from_fn(|i, _| self.z[i]);
        let mut g = r.transpose() * r;
        let mut b = r.transpose() * z;
        let mut hold = [false; N_PARAMS];
        for j in 0..N_PARAMS {
            if d[j] <= 0.0 {
                continue;
            }
            if d[j] > max_noise_fraction * g[(j, j)] {
                hold[j] = true;
            } else {
                g[(j, j)] -= d[j];
                b[j] += c[j];
            }
        }
        let Some(chol) = g.cholesky() else {
            return (self.clone(), hold);
        };
        let l = chol.l();
        let Some(zc) = l.solve_lower_triangular(&b) else {
            return (self.clone(), hold);
        };
        let mut out = Factor {
            r: [[0.0; N_PARAMS]; N_PARAMS],
            z: [0.0; N_PARAMS],
        };
        for i in 0..N_PARAMS {
            for j in i..N_PARAMS {
                out.r[i][j] = l[(j, i)];
            }
            out.z[i] = zc[i];
        }
        (out, hold)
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
fn singular_values(f: &Factor) -> Vec<f64> {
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
    let mut a = Mat::<f64>::zeros(N_PARAMS.max(n + 1), n + 1);
    for i in 0..N_PARAMS {
        for (c, &j) in free.iter().enumerate() {
            a[(i, c)] = f.r[i][j];
        }
    }
    let (mm, nn) = (a.nrows(), n + 1);
    let bs = recommended_block_size::<f64>(mm, nn);
    let mut q_coeff = Mat::<f64>::zeros(bs, nn.min(mm));
    let mut buf = MemBuffer::new(qr_in_place_scratch::<f64>(
        mm,
        nn,
        bs,
        Par::Seq,
        Default::default(),
    ));
    qr_in_place(
        a.as_mut(),
        q_coeff.as_mut(),
        Par::Seq,
        MemStack::new(&mut buf),
        Default::default(),
    );
    let dmax = (0..n).map(|i| a[(i, i)].abs()).fold(0.0, f64::max);
    let floor = (1e-12 * dmax).max(1e-300);
    let diag = |i: usize| {
        let d = a[(i, i)];
        if d.abs() < floor { floor } else { d }
    };
    // R^-1 column by column (upper triangular); var_k = sum_c (R^-1)_kc^2.
    let mut rinv = vec![0.0; n * n];
    for c in 0..n {
        for i in (0..=c).rev() {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for j in i + 1..=c {
                s -= a[(i, j)] * rinv[j * n + c];
            }
            rinv[i * n + c] = s / diag(i);
        }
    }
    (0..n)
        .map(|k| (0..n).map(|c| rinv[k * n + c].powi(2)).sum::<f64>().sqrt())
        .collect()
}

/// The verdicts, the constrained ridge solve and the covariance.
///
/// * Excitation: backward elimination on the data-only marginal std (prior units): while
///   some free coefficients exceed the threshold, they are held at `held` and the rest
///   re-examined (conditional on the held values they can only become better determined).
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
    let singular_values = singular_values(f);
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
        // Hold every coefficient beyond the threshold at once, then look again: holding
        // some makes the rest better determined (each pass is one small SVD; one-by-one
        // elimination cost several times more for the same verdicts on the runs measured).
        let drop: Vec<usize> = (0..free.len()).filter(|&c| std_now[c] > thr).collect();
        if drop.is_empty() {
            break;
        }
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
        let nf = free.len();
        let mut a = Mat::<f64>::zeros(N_PARAMS + nf, nf);
        let mut b = vec![0.0; N_PARAMS + nf];
        for i in 0..N_PARAMS {
            let mut rhs = f.z[i];
            for j in 0..N_PARAMS {
                if !free.contains(&j) {
                    rhs -= f.r[i][j] * delta[j];
                }
            }
            b[i] = rhs;
            for (c, &j) in free.iter().enumerate() {
                a[(i, c)] = f.r[i][j];
            }
        }
        for c in 0..nf {
            a[(N_PARAMS + c, c)] = lam;
        }
        let Some((x, _)) = small_lstsq(&a, &b) else {
            break;
        };
        let mut violated = Vec::new();
        for (c, &j) in free.iter().enumerate() {
            delta[j] = x[c];
            let t = theta0[j] + scale[j] * x[c];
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

    // Posterior covariance with every coefficient free: (R^T R + lambda I)^-1, always finite.
    let mut a = Mat::<f64>::zeros(2 * N_PARAMS, N_PARAMS);
    for i in 0..N_PARAMS {
        for j in i..N_PARAMS {
            a[(i, j)] = f.r[i][j];
        }
        a[(N_PARAMS + i, i)] = lam;
    }
    let mut std_dev = [0.0; N_PARAMS];
    if let Some((_, rinv)) = small_lstsq(&a, &[0.0; 2 * N_PARAMS]) {
        for j in 0..N_PARAMS {
            let var: f64 = (0..N_PARAMS).map(|c| rinv[(j, c)] * rinv[(j, c)]).sum();
            std_dev[j] = var.sqrt() * scale[j];
        }
    } else {
        std_dev = *scale;
    }
    Solution {
        theta,
        status,
        std_dev,
        data_std_prior_units: data_std,
        singular_values,
    }
}
