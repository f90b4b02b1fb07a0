//! Cached normal-equation blocks of the sliding window: what makes a 1 Hz refit cost
//! O(blocks x params^2) instead of O(rows x params^2).
//!
//! Each fit row is regressed once, when it enters the fit part of the window, into its
//! scaled, sparse form: per DOF `d` the regressor entries on the columns that DOF can touch
//! ([`DOF_COLS`], at most 8 of the 15) times the prior sigmas, and the target
//! `b = y - phi theta0`. Rows are grouped in blocks of [`BLOCK_ROWS`]; a block caches, per
//! DOF, `S_d = sum v v^T` (9 x 9, the target as the last column) and `sum acc_var` over its
//! Huber *inliers*, i.e. with Huber weight exactly 1.
//!
//! The refit weight of a row is `h / (sigma_d sqrt(infl_d))` with `h` the Huber weight of
//! its residual. Inliers have `h = 1`: their weight is common to the whole DOF and is
//! applied when the blocks are combined, so a change of the residual sigma or of the
//! autocorrelation inflation costs nothing. Outliers (`h = k sigma / |e| < 1`, a different
//! weight at every refit) are accumulated afresh from the cached rows each refit. A block
//! is re-summed only when a row crosses the Huber threshold, enters or leaves the window,
//! or was regressed with a gyro bias that has since moved by more than [`BIAS_TOL_RADPS`].
//! The weights are therefore exactly those of the full-window path (same residuals, same
//! sigma, same inflation), and the combined normal matrix equals `A^T A` of the full
//! window to rounding; the only approximation is the bias tolerance.

// Index loops over parallel per-coefficient / per-DOF arrays read better than zips.
#![allow(clippy::needless_range_loop)]

use std::collections::VecDeque;

use super::Row;
use super::refit::huber_weight;
use super::regressor::{N_PARAMS, Physics};

/// Rows per cached block (8 s of rows at the default 2 rows/s).
pub(crate) const BLOCK_ROWS: usize = 16;
/// A cached row is regressed again when the gyro bias estimate has moved by more than
/// this since (rad/s; 0.2 % of a typical yaw rate of 0.1 rad/s, a tenth of a percent of
/// the `N_rr` bias the correction removes).
pub(crate) const BIAS_TOL_RADPS: f64 = 2e-5;

/// Local columns of one DOF: up to 8 coefficients and the target.
pub(crate) const NL: usize = 9;

/// The coefficients each DOF's regressor row can touch (`usize::MAX` = unused), and how
/// many: see the table in `regressor`.
pub(crate) const DOF_COLS: [[usize; 8]; 4] = [
    [0, 1, 2, 4, 8, 13, 14, usize::MAX],
    [0, 1, 2, 5, 9, 13, 14, usize::MAX],
    [0, 1, 2, 6, 10, 12, 13, 14],
    [0, 1, 3, 7, 11, 13, 14, usize::MAX],
];
/// Number of used entries of each row of [`DOF_COLS`].
pub(crate) const DOF_NC: [usize; 4] = [7, 7, 8, 7];

/// One fit row, regressed and scaled.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CachedRow {
    /// Sequence number of the window row it came from.
    pub id: u64,
    pub t_s: f64,
    /// Per DOF: `phi[d][DOF_COLS[d][k]] * scale` for `k < DOF_NC[d]`, then the target
    /// `y[d] - phi[d] theta0` at index `DOF_NC[d]` (rest zero).
    pub v: [[f64; NL]; 4],
    pub acc_var: [f64; 4],
    /// Per DOF: the velocity-noise power of each local column, scaled like `v`
    /// (`Physics::velocity_noise_power` times `scale^2`). `f32`: it only feeds the hold
    /// test, and it is the largest part of a cached row otherwise.
    pub vel_noise: [[f32; NL]; 4],
    /// Huber inlier (weight exactly 1) at the last classification.
    pub inlier: [bool; 4],
    /// Gyro bias removed from the yaw rate when regressed (0 when not from the gyro).
    pub bias: f64,
    pub r_from_gyro: bool,
    /// The window row was taken at rest: never down-weighted, not used for validation.
    pub at_rest: bool,
}

impl CachedRow {
    /// Residual of DOF `d` at `delta` (coefficients in prior units relative to `theta0`).
    #[inline]
    pub fn residual(&self, d: usize, delta: &[f64; N_PARAMS]) -> f64 {
        let v = &self.v[d];
        let mut e = v[DOF_NC[d]];
        for k in 0..DOF_NC[d] {
            e -= v[k] * delta[DOF_COLS[d][k]];
        }
        e
    }
}

/// Per-DOF sums `S_d = sum h^2 v v^T` (upper triangle used), per acceleration `k`
/// `av[d][k] = sum h^2 acc_var[k]` (the off-diagonal added masses carry another axis'
/// acceleration noise in row `d`), and the local columns' velocity-noise power
/// `vn[d][k] = sum h^2 vel_noise[d][k]`.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct DofSums {
    pub s: [[[f64; NL]; NL]; 4],
    pub av: [[f64; 4]; 4],
    pub vn: [[f64; NL]; 4],
}

impl DofSums {
    /// Adds `h2 v v^T` of DOF `d` of `row`, and its noise terms.
    #[inline]
    pub fn add(&mut self, d: usize, row: &CachedRow, h2: f64) {
        let v = &row.v[d];
        let n = DOF_NC[d] + 1;
        let s = &mut self.s[d];
        for i in 0..n {
            let hv = h2 * v[i];
            for j in i..n {
                s[i][j] += hv * v[j];
            }
        }
        for k in 0..4 {
            self.av[d][k] += h2 * row.acc_var[k];
        }
        for k in 0..DOF_NC[d] {
            self.vn[d][k] += h2 * f64::from(row.vel_noise[d][k]);
        }
    }

    fn accumulate(&mut self, other: &DofSums) {
        for d in 0..4 {
            let n = DOF_NC[d] + 1;
            for i in 0..n {
                for j in i..n {
                    self.s[d][i][j] += other.s[d][i][j];
                }
            }
            for k in 0..4 {
                self.av[d][k] += other.av[d][k];
            }
            for k in 0..DOF_NC[d] {
                self.vn[d][k] += other.vn[d][k];
            }
        }
    }
}

#[derive(Debug, Clone, Default)]
struct Block {
    rows: Vec<CachedRow>,
    /// Sums over the Huber inliers of `rows`.
    inliers: DofSums,
    dirty: bool,
    /// Rank-one updates (rows crossing the Huber threshold) since the last re-sum.
    updates: u32,
}

/// A block is re-summed from its rows after this many rank-one updates, which bounds the
/// rounding left by adding and later subtracting the same `v v^T`.
const MAX_UPDATES: u32 = 64;

impl Block {
    fn resum(&mut self) {
        self.inliers = DofSums::default();
        for r in &self.rows {
            for d in 0..4 {
                if r.inlier[d] {
                    self.inliers.add(d, r, 1.0);
                }
            }
        }
        self.dirty = false;
        self.updates = 0;
    }
}

/// The cached fit part of the window.
#[derive(Debug, Default)]
pub(crate) struct BlockCache {
    blocks: VecDeque<Block>,
    /// Rows after the split (validation only), regressed once like the fit rows.
    held_out: VecDeque<CachedRow>,
    /// Rows regressed again because the bias moved (diagnostics).
    pub reregressed: u64,
    /// Blocks re-summed (diagnostics).
    pub resummed: u64,
}

/// A regressor's velocity-noise power in prior units, rounded as the cache stores it
/// (both solve paths use this, so that their hold decisions agree).
pub(crate) fn scaled_noise(power: f64, scale: f64) -> f32 {
    (power * scale * scale) as f32
}

/// Regresses and scales one window row.
pub(crate) fn cache_row(
    row: &Row,
    bias: f64,
    physics: &Physics,
    theta0: &[f64; N_PARAMS],
    scale: &[f64; N_PARAMS],
) -> CachedRow {
    let mut s = row.sample;
    let bias = if row.r_from_gyro { bias } else { 0.0 };
    s.nu[3] -= bias;
    let (y, phi) = physics.regress(&s);
    let noise = physics.velocity_noise_power(&s, &row.vel_var);
    let mut v = [[0.0; NL]; 4];
    let mut vel_noise = [[0.0; NL]; 4];
    for d in 0..4 {
        let mut b = y[d];
        for j in 0..N_PARAMS {
            b -= phi[d][j] * theta0[j];
        }
        for k in 0..DOF_NC[d] {
            let j = DOF_COLS[d][k];
            v[d][k] = phi[d][j] * scale[j];
            vel_noise[d][k] = scaled_noise(noise[d][j], scale[j]);
        }
        v[d][DOF_NC[d]] = b;
    }
    CachedRow {
        id: row.id,
        t_s: row.t_s,
        v,
        acc_var: row.acc_var,
        vel_noise,
        inlier: [true; 4],
        bias,
        r_from_gyro: row.r_from_gyro,
        at_rest: row.at_rest,
    }
}

impl BlockCache {
    /// Number of cached rows.
    pub fn len(&self) -> usize {
        self.blocks.iter().map(|b| b.rows.len()).sum()
    }

    /// Brings the cache to `rows` (ids consecutive, oldest first), of which the first
    /// `n_fit` are fitted and the rest held out: drops rows that left the window,
    /// regresses the rows that entered it and those whose bias is stale, and moves the
    /// rows that crossed the split from the held-out list into the blocks.
    pub fn sync(
        &mut self,
        rows: &VecDeque<Row>,
        n_fit: usize,
        bias: f64,
        physics: &Physics,
        theta0: &[f64; N_PARAMS],
        scale: &[f64; N_PARAMS],
    ) {
        let Some(front) = rows.front() else {
            self.blocks.clear();
            self.held_out.clear();
            return;
        };
        // Rows that left the window.
        while let Some(b) = self.blocks.front_mut() {
            let before = b.rows.len();
            b.rows.retain(|r| r.id >= front.id);
            if b.rows.is_empty() {
                self.blocks.pop_front();
                continue;
            }
            if b.rows.len() != before {
                b.dirty = true;
            }
            break;
        }
        while self.held_out.front().is_some_and(|r| r.id < front.id) {
            self.held_out.pop_front();
        }
        // The cache must be a prefix of the window, its fitted part within the fit rows
        // (the split only moves forward); otherwise (never in service) start over.
        let n_cached = self.len() + self.held_out.len();
        let consistent = n_cached <= rows.len()
            && self.len() <= n_fit
            && self
                .rows()
                .chain(&self.held_out)
                .next()
                .is_none_or(|r| r.id == front.id)
            && (n_cached == 0 || rows[n_cached - 1].id == front.id + n_cached as u64 - 1);
        if !consistent {
            self.blocks.clear();
            self.held_out.clear();
        }
        // Stale bias.
        for b in &mut self.blocks {
            let k0 = (b.rows[0].id - front.id) as usize;
            for (i, r) in b.rows.iter_mut().enumerate() {
                if r.r_from_gyro && (r.bias - bias).abs() > BIAS_TOL_RADPS {
                    let inlier = r.inlier;
                    *r = cache_row(&rows[k0 + i], bias, physics, theta0, scale);
                    r.inlier = inlier;
                    b.dirty = true;
                    self.reregressed += 1;
                }
            }
        }
        for r in &mut self.held_out {
            if r.r_from_gyro && (r.bias - bias).abs() > BIAS_TOL_RADPS {
                *r = cache_row(
                    &rows[(r.id - front.id) as usize],
                    bias,
                    physics,
                    theta0,
                    scale,
                );
                self.reregressed += 1;
            }
        }
        // New rows.
        let start = self.len() + self.held_out.len();
        for row in rows.iter().skip(start) {
            self.held_out
                .push_back(cache_row(row, bias, physics, theta0, scale));
        }
        // Rows that crossed the split.
        let mut fitted = self.len();
        while fitted < n_fit {
            let Some(r) = self.held_out.pop_front() else {
                break;
            };
            if self
                .blocks
                .back()
                .is_none_or(|b| b.rows.len() >= BLOCK_ROWS)
            {
                self.blocks.push_back(Block {
                    rows: Vec::with_capacity(BLOCK_ROWS),
                    ..Block::default()
                });
            }
            if let Some(b) = self.blocks.back_mut() {
                b.rows.push(r);
                b.dirty = true;
            }
            fitted += 1;
        }
    }

    /// The held-out rows, oldest first.
    pub fn held_out(&self) -> impl Iterator<Item = &CachedRow> + '_ {
        self.held_out.iter()
    }

    /// The cached rows, oldest first.
    pub fn rows(&self) -> impl Iterator<Item = &CachedRow> + '_ {
        self.blocks.iter().flat_map(|b| b.rows.iter())
    }

    /// Classifies every row as Huber inlier or outlier from its residual `res` (in
    /// [`BlockCache::rows`] order) over `sigma`, marks the blocks whose inlier set changed,
    /// and returns the outliers' sums `sum h^2 v v^T` (each DOF still to be divided by
    /// `sigma_d^2 infl_d`). Rows whose weight `h / (sigma sqrt(infl))` is below `tiny`
    /// are left out, as in the full-window path.
    pub fn classify(
        &mut self,
        res: &[[f64; 4]],
        sigma: &[f64; 4],
        infl: &[f64; 4],
        k: f64,
        tiny: f64,
    ) -> DofSums {
        let mut out = DofSums::default();
        let bound = sigma.map(|s| k * s);
        let mut i = 0;
        for b in &mut self.blocks {
            for r in &mut b.rows {
                for d in 0..4 {
                    // `huber_weight` is exactly 1 up to k sigma; a row at rest is never
                    // down-weighted (`row_weight`).
                    let inlier = r.at_rest || res[i][d].abs() <= bound[d];
                    if inlier != r.inlier[d] {
                        r.inlier[d] = inlier;
                        // Move the row between the cached inlier sums and the outliers.
                        if !b.dirty {
                            let sign = if inlier { 1.0 } else { -1.0 };
                            b.inliers.add(d, r, sign);
                            b.updates += 1;
                            if b.updates >= MAX_UPDATES {
                                b.dirty = true;
                            }
                        }
                    }
                    if !inlier {
                        let h = huber_weight(res[i][d] / sigma[d], k);
                        if h / (sigma[d] * infl[d].sqrt()) >= tiny {
                            out.add(d, r, h * h);
                        }
                    }
                }
                i += 1;
            }
        }
        out
    }

    /// Sum of every block's inlier sums (re-summing the dirty blocks first).
    pub fn inlier_sums(&mut self) -> DofSums {
        let mut total = DofSums::default();
        for b in &mut self.blocks {
            if b.dirty {
                b.resum();
                self.resummed += 1;
            }
            total.accumulate(&b.inliers);
        }
        total
    }
}
