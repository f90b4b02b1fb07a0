//! The structure-exploiting kernels of the filter's hot path: covariance propagation with a
//! sparse transition matrix and the Joseph-form update as rank-m corrections. Both are the
//! textbook expressions rearranged, not approximations (the unit tests compare them with the
//! dense forms to 1e-12).
//!
//! Storage is nalgebra's column-major `[[f64; N]; N]`; P is symmetric, so its rows are its
//! columns and every product below runs over contiguous columns (axpy on `[f64; N]`).

use nalgebra::{SMatrix, SVector};

/// `y += a x` on one column.
#[inline(always)]
fn axpy<const N: usize>(y: &mut [f64; N], a: f64, x: &[f64; N]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// `a b` for small matrices (a gain times S or times an innovation), as column axpys:
/// column j is `sum_l b[l, j] a[:, l]`, l ascending. That is nalgebra's own order of
/// operations for `a * b` (so the same values, bit for bit up to the sign of a zero), without
/// its generic gemm's per-column call overhead, which was half of a measurement update.
#[inline(always)]
pub(crate) fn mul_small<const R: usize, const M: usize, const C: usize>(
    a: &SMatrix<f64, R, M>,
    b: &SMatrix<f64, M, C>,
) -> SMatrix<f64, R, C> {
    let mut out = SMatrix::<f64, R, C>::zeros();
    for (col, b_col) in out.data.0.iter_mut().zip(&b.data.0) {
        for (a_col, &b_lj) in a.data.0.iter().zip(b_col) {
            axpy(col, b_lj, a_col);
        }
    }
    out
}

/// The structural non-zero pattern of the Jacobian F and of `Phi = I + F h + F^2 h^2 / 2`,
/// kept by the filter across sub-steps: a model's Jacobian has the same pattern at every
/// state (about half of it zero), so the products below run over precomputed index lists
/// instead of testing every entry. The pattern only grows (an entry that is non-zero once
/// stays in it; multiplying by an entry that happens to be zero later is harmless), and is
/// rebuilt when F shows a new non-zero. Supports up to 64 states (one bit per row).
#[derive(Debug, Clone)]
pub(crate) struct Pattern<const N: usize> {
    /// Per column k of F: bit i set when F[i, k] may be non-zero.
    f_col_mask: [u64; N],
    /// Per column j of F: the rows k with F[k, j] non-zero (for F^2 = F F).
    f_col_idx: [[u8; N]; N],
    f_col_len: [usize; N],
    /// Per row j of Phi: the columns k with Phi[j, k] non-zero.
    phi_row_idx: [[u8; N]; N],
    phi_row_len: [usize; N],
    /// Per column k of Phi: the rows i with Phi[i, k] non-zero, ascending.
    phi_col_idx: [[u8; N]; N],
    phi_col_len: [usize; N],
}

impl<const N: usize> Default for Pattern<N> {
    fn default() -> Self {
        assert!(N <= 64, "the sparsity pattern holds up to 64 states");
        let mut pattern = Self {
            f_col_mask: [0; N],
            f_col_idx: [[0; N]; N],
            f_col_len: [0; N],
            phi_row_idx: [[0; N]; N],
            phi_row_len: [0; N],
            phi_col_idx: [[0; N]; N],
            phi_col_len: [0; N],
        };
        pattern.rebuild();
        pattern
    }
}

impl<const N: usize> Pattern<N> {
    /// Adds F's non-zeros to the pattern (branch-free scan; rebuilds the lists only when
    /// a new entry appears).
    #[inline(always)]
    fn update(&mut self, f: &SMatrix<f64, N, N>) {
        let mut grown = false;
        for (mask, col) in self.f_col_mask.iter_mut().zip(&f.data.0) {
            let seen = col
                .iter()
                .enumerate()
                .fold(0u64, |m, (i, &v)| m | (u64::from(v != 0.0) << i));
            grown |= seen & !*mask != 0;
            *mask |= seen;
        }
        if grown {
            self.rebuild();
        }
    }

    fn rebuild(&mut self) {
        // Row masks of F: bit k of row j set when F[j, k] may be non-zero.
        let mut f_row_mask = [0u64; N];
        for (k, &mask) in self.f_col_mask.iter().enumerate() {
            for (j, row) in f_row_mask.iter_mut().enumerate() {
                if mask >> j & 1 == 1 {
                    *row |= 1 << k;
                }
            }
        }
        for j in 0..N {
            let mut n = 0;
            for k in 0..N {
                if self.f_col_mask[j] >> k & 1 == 1 {
                    self.f_col_idx[j][n] = k as u8;
                    n += 1;
                }
            }
            self.f_col_len[j] = n;
            // Row j of Phi: the diagonal, row j of F, and row j of F F (rows m of F for
            // every m in row j of F).
            let mut phi_row = 1u64 << j | f_row_mask[j];
            for (m, row) in f_row_mask.iter().enumerate() {
                if f_row_mask[j] >> m & 1 == 1 {
                    phi_row |= row;
                }
            }
            let mut n = 0;
            for k in 0..N {
                if phi_row >> k & 1 == 1 {
                    self.phi_row_idx[j][n] = k as u8;
                    n += 1;
                }
            }
            self.phi_row_len[j] = n;
        }
        self.phi_col_len = [0; N];
        for i in 0..N {
            for &k in &self.phi_row_idx[i][..self.phi_row_len[i]] {
                let k = usize::from(k);
                self.phi_col_idx[k][self.phi_col_len[k]] = i as u8;
                self.phi_col_len[k] += 1;
            }
        }
    }

    /// `b Phi^T`: column j is `sum_k phi[j, k] b[:, k]` over the non-zeros of row j.
    #[inline(always)]
    fn mul_phi_transpose(
        &self,
        phi: &SMatrix<f64, N, N>,
        b: &SMatrix<f64, N, N>,
    ) -> SMatrix<f64, N, N> {
        let mut out = SMatrix::<f64, N, N>::zeros();
        let (phi_cols, b_cols) = (&phi.data.0, &b.data.0);
        for (j, col) in out.data.0.iter_mut().enumerate() {
            for &k in &self.phi_row_idx[j][..self.phi_row_len[j]] {
                let k = usize::from(k);
                axpy(col, phi_cols[k][j], &b_cols[k]);
            }
        }
        out
    }
}

/// One prediction sub-step of the covariance, exactly the textbook
/// `Phi P Phi^T + Qd` with [`discretise`](super::discretise)'s `Phi = I + F h + F^2 h^2 / 2`
/// and `Qd = (Phi Qc Phi^T + Qc) h / 2`, computed as
/// `Phi (P + Qc h / 2) Phi^T + Qc h / 2` (the same expression regrouped: two products with a
/// sparse Phi instead of five dense ones). Returns a symmetric result (upper triangle
/// mirrored).
///
/// Compiled twice: for the baseline x86-64 (SSE2, two lanes) and with AVX2 (four lanes),
/// chosen per call on the CPU's features (a cached atomic load). Every operation is an
/// element-wise multiply or add in the same order, with no reduction and no FMA (Rust never
/// contracts `a * b + c`), so both give the same bits: the filter's output does not depend
/// on the machine (tested).
pub(crate) fn propagate_covariance<const N: usize>(
    p: &SMatrix<f64, N, N>,
    f: &SMatrix<f64, N, N>,
    qc: &SMatrix<f64, N, N>,
    h: f64,
    pattern: &mut Pattern<N>,
) -> SMatrix<f64, N, N> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the only requirement of calling a `#[target_feature]` function is that
        // the CPU has the feature, which was just checked.
        #[allow(unsafe_code)]
        return unsafe { propagate_covariance_avx2(p, f, qc, h, pattern) };
    }
    propagate_covariance_portable(p, f, qc, h, pattern)
}

/// [`propagate_covariance`] compiled with AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn propagate_covariance_avx2<const N: usize>(
    p: &SMatrix<f64, N, N>,
    f: &SMatrix<f64, N, N>,
    qc: &SMatrix<f64, N, N>,
    h: f64,
    pattern: &mut Pattern<N>,
) -> SMatrix<f64, N, N> {
    propagate_covariance_portable(p, f, qc, h, pattern)
}

/// The body of [`propagate_covariance`], inlined into each compiled variant.
#[inline(always)]
pub(crate) fn propagate_covariance_portable<const N: usize>(
    p: &SMatrix<f64, N, N>,
    f: &SMatrix<f64, N, N>,
    qc: &SMatrix<f64, N, N>,
    h: f64,
    pattern: &mut Pattern<N>,
) -> SMatrix<f64, N, N> {
    pattern.update(f);
    // Phi = I + h F + (h^2 / 2) F F; column j of F F is sum_k F[k, j] F[:, k].
    let half_h2 = 0.5 * h * h;
    let f_cols = &f.data.0;
    let mut phi = SMatrix::<f64, N, N>::zeros();
    for (j, col) in phi.data.0.iter_mut().enumerate() {
        for &k in &pattern.f_col_idx[j][..pattern.f_col_len[j]] {
            let k = usize::from(k);
            axpy(col, half_h2 * f_cols[j][k], &f_cols[k]);
        }
        // Whole-column ops after the axpys: a scalar store into a column that vector loads
        // read next stalls store forwarding.
        axpy(col, h, &f_cols[j]);
        col[j] += 1.0;
    }
    let mut half_qd = *qc;
    let mut p_q = *p;
    for (hq, pq) in half_qd.data.0.iter_mut().zip(p_q.data.0.iter_mut()) {
        for (a, b) in hq.iter_mut().zip(pq.iter_mut()) {
            *a *= 0.5 * h;
            *b += *a;
        }
    }
    // T = P' Phi^T; U = T^T = Phi P' (P' symmetric); P_new = U Phi^T + Qc h / 2, its upper
    // triangle mirrored: symmetric by construction (whole-column axpys are cheaper than
    // computing only the triangle).
    let u = pattern.mul_phi_transpose(&phi, &p_q).transpose();
    let mut p_new = half_qd;
    let (phi_cols, u_cols) = (&phi.data.0, &u.data.0);
    for (j, col) in p_new.data.0.iter_mut().enumerate() {
        for &k in &pattern.phi_row_idx[j][..pattern.phi_row_len[j]] {
            let k = usize::from(k);
            axpy(col, phi_cols[k][j], &u_cols[k]);
        }
    }
    mirror_upper(p_new)
}

/// Copies the upper triangle onto the lower one.
#[inline(always)]
fn mirror_upper<const N: usize>(mut a: SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    for j in 0..N {
        for i in 0..j {
            a[(j, i)] = a[(i, j)];
        }
    }
    a
}

/// A measurement matrix H whose rows are unit vectors, or sums of two (every measurement
/// here reads one state; the gyro reads its rate plus its bias): row m is
/// `e[ix[m]] (+ e[plus[m]])`. P H^T is then columns of P, H P H^T a sub-block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Selector<const M: usize> {
    pub ix: [usize; M],
    pub plus: [Option<usize>; M],
}

impl<const M: usize> Selector<M> {
    /// Rows that each select one state.
    pub fn new(ix: [usize; M]) -> Self {
        Self {
            ix,
            plus: [None; M],
        }
    }

    /// `H v` for a vector or the M x M block `H C` of an N x C matrix.
    #[inline(always)]
    pub fn rows<const N: usize, const C: usize>(
        &self,
        v: &SMatrix<f64, N, C>,
    ) -> SMatrix<f64, M, C> {
        SMatrix::from_fn(|m, c| {
            let a = v[(self.ix[m], c)];
            match self.plus[m] {
                Some(b) => a + v[(b, c)],
                None => a,
            }
        })
    }

    /// `P H^T`: column m is column `ix[m]` of P (plus column `plus[m]`).
    #[inline(always)]
    pub fn p_ht<const N: usize>(&self, p: &SMatrix<f64, N, N>) -> SMatrix<f64, N, M> {
        let mut out = SMatrix::<f64, N, M>::zeros();
        let p_cols = &p.data.0;
        for (m, col) in out.data.0.iter_mut().enumerate() {
            *col = p_cols[self.ix[m]];
            if let Some(b) = self.plus[m] {
                axpy(col, 1.0, &p_cols[b]);
            }
        }
        out
    }

    /// The dense M x N matrix.
    #[cfg(test)]
    pub fn dense<const N: usize>(&self) -> SMatrix<f64, M, N> {
        let mut h = SMatrix::<f64, M, N>::zeros();
        for m in 0..M {
            h[(m, self.ix[m])] += 1.0;
            if let Some(b) = self.plus[m] {
                h[(m, b)] += 1.0;
            }
        }
        h
    }
}

/// The Joseph-form covariance update `(I - K H) P (I - K H)^T + K R K^T` for any gain K,
/// given `C = P H^T` and `S = H P H^T + R`. Expanded, it is
/// `P - K C^T - C K^T + K S K^T = P + (K S - C) K^T - K C^T`: 2m rank-one corrections
/// instead of two N x N x N products. No optimality of K is assumed (that would reduce it to
/// the non-Joseph `P - K C^T`), so the Joseph form's robustness to an inexact K is kept:
/// `K S - C` is the gain's own error. Returns a symmetric result (upper triangle mirrored).
#[inline(always)]
pub(crate) fn joseph_update<const N: usize, const M: usize>(
    p: &SMatrix<f64, N, N>,
    c: &SMatrix<f64, N, M>,
    s: &SMatrix<f64, M, M>,
    k: &SMatrix<f64, N, M>,
) -> SMatrix<f64, N, N> {
    let d = mul_small(k, s) - c;
    let mut out = *p;
    let (d_cols, k_cols, c_cols) = (&d.data.0, &k.data.0, &c.data.0);
    // Whole columns (cheaper than the triangle alone), the upper triangle mirrored:
    // symmetric by construction.
    for (j, col) in out.data.0.iter_mut().enumerate() {
        for m in 0..M {
            axpy(col, k_cols[m][j], &d_cols[m]);
            axpy(col, -c_cols[m][j], &k_cols[m]);
        }
    }
    mirror_upper(out)
}

/// Whether every entry is finite: `v * 0` is (+-)0 for a finite v and NaN for an infinity
/// or NaN, and a NaN survives a sum. Four independent partial sums (so the compiler can
/// vectorise and need not keep a serial chain); no early-exit branches.
#[inline(always)]
pub(crate) fn all_finite(values: &[f64]) -> bool {
    let mut lanes = [0.0f64; 4];
    let chunks = values.chunks_exact(4);
    let tail = chunks.remainder();
    for chunk in chunks {
        for (lane, v) in lanes.iter_mut().zip(chunk) {
            *lane += v * 0.0;
        }
    }
    for (lane, v) in lanes.iter_mut().zip(tail) {
        *lane += v * 0.0;
    }
    lanes.iter().sum::<f64>() == 0.0
}

/// Cholesky factor L (lower, `S = L L^T`) of a small symmetric matrix, or `None` when S is
/// not positive definite. Written out for the 1-3 dimensional measurements (nalgebra's
/// generic factorisation and solves were a quarter of an update).
#[inline(always)]
pub(crate) fn cholesky<const M: usize>(s: &SMatrix<f64, M, M>) -> Option<SMatrix<f64, M, M>> {
    let mut l = SMatrix::<f64, M, M>::zeros();
    for j in 0..M {
        let mut d = s[(j, j)];
        for k in 0..j {
            d -= l[(j, k)] * l[(j, k)];
        }
        // Also rejects NaN.
        if d.is_nan() || d <= 0.0 {
            return None;
        }
        let ljj = d.sqrt();
        l[(j, j)] = ljj;
        for i in j + 1..M {
            let mut v = s[(i, j)];
            for k in 0..j {
                v -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = v / ljj;
        }
    }
    Some(l)
}

/// Solves `X S = B` for X (`R x M`) with `S = L L^T`, i.e. `X = B S^-1`, by forward and back
/// substitution on B's columns (each an axpy over R rows).
#[inline(always)]
pub(crate) fn solve_right<const R: usize, const M: usize>(
    l: &SMatrix<f64, M, M>,
    b: &SMatrix<f64, R, M>,
) -> SMatrix<f64, R, M> {
    // X L L^T = B: first Y L^T = B (Y = X L), then X L = Y.
    // Y L^T = B: column j of B is sum_{k <= j} L[j, k] Y[:, k].
    let mut y = *b;
    for j in 0..M {
        for k in 0..j {
            let a = -l[(j, k)];
            let (head, tail) = y.data.0.split_at_mut(j);
            axpy(&mut tail[0], a, &head[k]);
        }
        let inv = 1.0 / l[(j, j)];
        y.data.0[j].iter_mut().for_each(|v| *v *= inv);
    }
    // X L = Y: column j of Y is sum_{k >= j} L[k, j] X[:, k].
    let mut x = y;
    for j in (0..M).rev() {
        for k in j + 1..M {
            let a = -l[(k, j)];
            let (head, tail) = x.data.0.split_at_mut(k);
            axpy(&mut head[j], a, &tail[0]);
        }
        let inv = 1.0 / l[(j, j)];
        x.data.0[j].iter_mut().for_each(|v| *v *= inv);
    }
    x
}

/// `x + f h + F f h^2 / 2`, the mean propagation matching Phi for a linear model.
#[inline(always)]
pub(crate) fn propagate_mean<const N: usize>(
    x: &SVector<f64, N>,
    f: &SVector<f64, N>,
    jac: &SMatrix<f64, N, N>,
    h: f64,
) -> SVector<f64, N> {
    x + f * h + (jac * f) * (0.5 * h * h)
}
