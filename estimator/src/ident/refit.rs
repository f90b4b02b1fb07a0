//! The refit: weights (per-DOF sigma, Huber, noise correction), the solve and the
//! hand-over decision on the held-out rows.

use super::*;

/// Row weight below which a row is left out of the QR.
const TINY_WEIGHT: f64 = 1e-12;
/// Floor of the per-DOF residual sigma (noise-free data would otherwise divide by zero).
const MIN_SIGMA: f64 = 1e-6;

pub(super) fn huber_weight(x: f64, k: f64) -> f64 {
    let a = x.abs();
    if a <= k { 1.0 } else { k / a }
}

/// The IRLS weight of a row's residual `x` (in sigmas): Huber's, except for a row at rest,
/// which is never down-weighted. Its residual is its acceleration noise times the inertia,
/// and Huber would give the rows of larger noise the smaller weights: the weighted noise
/// power would fall below the `sum w^2 acc_var` that the errors-in-variables correction
/// removes, and the correction would inflate the added masses (offline over a log with
/// 600 s at rest after a 300 s course: Z_wdot +7 %, X_udot +3.7 % on average).
fn row_weight(x: f64, k: f64, at_rest: bool) -> f64 {
    if at_rest { 1.0 } else { huber_weight(x, k) }
}

/// Expected power of a row's acceleration noise `n` (variance `acc_var`) given the row's
/// residual in the same DOF, whose noise part is `inertia * n` among other errors of total
/// variance `sigma^2` (Gaussian conditioning): `acc_var (1 - rho^2) + (rho^2 residual /
/// inertia)^2` with `rho^2 = inertia^2 acc_var / sigma^2`, capped at 1 (all of the residual
/// is that noise). Averaged over rows with all weights 1 it is `acc_var` again.
pub(super) fn noise_power_given_residual(
    acc_var: f64,
    inertia: f64,
    residual: f64,
    sigma: f64,
) -> f64 {
    if !(inertia > 0.0 && sigma > 0.0) {
        return acc_var;
    }
    let rho2 = (inertia * inertia * acc_var / (sigma * sigma)).min(1.0);
    let mean = rho2 / inertia * residual;
    acc_var * (1.0 - rho2) + mean * mean
}

fn huber_loss(x: f64, k: f64) -> f64 {
    let a = x.abs();
    if a <= k {
        0.5 * a * a
    } else {
        k * a - 0.5 * k * k
    }
}

/// Median (upper middle element) of non-negative floats given by their bit patterns.
fn median_bits(v: &mut [u64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable(mid);
    f64::from_bits(*m)
}

impl Identifier {
    /// Refits when `refit_period_s` has passed since the last refit (the first call
    /// always refits). `now_ns` is the latest telemetry stamp. `None` when not due.
    pub fn refit_if_due(&mut self, now_ns: u64) -> Option<IdentUpdate> {
        let now = self.t_s(now_ns);
        if let Some(last) = self.last_refit_t_s
            && now - last < self.config.refit_period_s - 1e-9
        {
            return None;
        }
        Some(self.refit(now_ns))
    }

    /// Refits now (see [`Identifier::refit_if_due`]).
    pub fn refit(&mut self, now_ns: u64) -> IdentUpdate {
        let now = self.t_s(now_ns);
        self.last_refit_t_s = Some(now);
        self.stats.refits += 1;
        self.last_adopted = false;
        let split = now - self.config.holdout_s;
        let bias = self.gyro_bias.estimate_radps();

        // Fit rows: the oldest ones up to the split; the rest are held out.
        let n_fit = self.rows.partition_point(|r| r.t_s <= split);
        let regress = |row: &Row| {
            let mut s = row.sample;
            if row.r_from_gyro {
                s.nu[3] -= bias;
            }
            let (y, phi) = self.physics.regress(&s);
            Regressed {
                y,
                phi,
                t_s: row.t_s,
                acc_var: row.acc_var,
                vel_noise: self.physics.velocity_noise_power(&s, &row.vel_var),
                at_rest: row.at_rest,
            }
        };
        self.holdout.clear();
        self.scratch.clear();
        if self.full_window {
            self.holdout
                .extend(self.rows.iter().skip(n_fit).map(regress));
            self.scratch
                .extend(self.rows.iter().take(n_fit).map(regress));
        } else if n_fit >= self.config.min_fit_rows {
            self.cache.sync(
                &self.rows,
                n_fit,
                bias,
                &self.physics,
                &self.nominal,
                &self.scale,
            );
            debug_assert_eq!(self.cache.len(), n_fit);
        }
        let n_hold = self.rows.len() - n_fit;
        let n_hold_moving = self.rows.iter().skip(n_fit).filter(|r| !r.at_rest).count();
        self.last_fit_rows = n_fit;
        let mut update = IdentUpdate {
            stamp_ns: now_ns,
            adopted: false,
            decision: Decision::TooFewRows,
            hydrodynamics: hydro_with(&self.base_hydro, &self.in_force),
            heave_bias_n: self.in_force[IX_HEAVE_BIAS],
            fit_rows: n_fit,
            holdout_rows: n_hold,
        };
        if n_fit < self.config.min_fit_rows {
            return update;
        }

        let mut theta = self.fit.theta_free;
        let mut solution = None;
        for _ in 0..self.config.irls_iterations {
            let (factor, hold) = if self.full_window {
                self.factor_window(&theta)
            } else {
                self.factor_blocks(&theta)
            };
            let sol = solve::solve(
                &factor,
                &self.nominal,
                &self.scale,
                &self.in_force,
                &hold,
                SolveSettings {
                    excitation_threshold: self.config.excitation_threshold,
                    prior_weight: 1.0,
                },
            );
            theta = sol.theta_free;
            solution = Some((sol, factor));
        }
        let Some((sol, factor)) = solution else {
            return update;
        };
        self.fit = FitState {
            theta: sol.theta,
            theta_free: sol.theta_free,
            std_dev: sol.std_dev,
            status: sol.status,
            excitation: sol.data_std_prior_units,
            factor: Some(factor),
            singular_values: OnceLock::new(),
        };

        // Rate-limited candidate: a bounded step from the set in force.
        let mut candidate = self.in_force;
        let mut any = false;
        for j in 0..N_PARAMS {
            if sol.status[j] != CoefficientStatus::NotExcited {
                any = true;
                let max_step =
                    self.config.max_step_fraction * self.in_force[j].abs().max(self.scale[j]);
                candidate[j] =
                    self.in_force[j] + (sol.theta[j] - self.in_force[j]).clamp(-max_step, max_step);
            }
        }
        update.decision = if !any {
            Decision::NothingExcited
        } else if self
            .last_adoption_t_s
            .is_some_and(|t| now - t < self.config.min_adoption_interval_s)
        {
            Decision::RateLimited
        } else if n_hold_moving < self.config.min_holdout_rows || self.config.holdout_s <= 0.0 {
            Decision::NoHoldout
        } else {
            let candidate_cost = self.holdout_cost(&candidate);
            let in_force_cost = self.holdout_cost(&self.in_force);
            if candidate_cost < in_force_cost * (1.0 - self.config.min_improvement) {
                Decision::Adopted {
                    candidate_cost,
                    in_force_cost,
                }
            } else {
                Decision::NotBetter {
                    candidate_cost,
                    in_force_cost,
                }
            }
        };
        if matches!(update.decision, Decision::Adopted { .. }) {
            self.in_force = candidate;
            self.last_adoption_t_s = Some(now);
            self.last_adopted = true;
            self.stats.adoptions += 1;
            update.adopted = true;
            update.hydrodynamics = hydro_with(&self.base_hydro, &self.in_force);
            update.heave_bias_n = self.in_force[IX_HEAVE_BIAS];
        }
        update
    }

    /// Residual sigmas (stored) and the autocorrelation inflation from the residuals in
    /// `self.res` (fit rows, oldest first, times in `self.res_t`).
    pub(super) fn scale_and_inflation(&mut self) -> [f64; 4] {
        let k = self.config.huber_k;
        // Robust sigma per DOF (1.4826 MAD). The bit patterns of non-negative floats sort
        // as the numbers do: the median is selected on integers.
        for d in 0..4 {
            self.abs_buf.clear();
            self.abs_buf
                .extend(self.res.iter().map(|e| e[d].abs().to_bits()));
            self.sigma[d] = (1.4826 * median_bits(&mut self.abs_buf)).max(MIN_SIGMA);
        }
        // Lag-1 autocorrelation of the normalised residuals of consecutive rows: rows closer
        // than the model-error correlation time are not independent, and the variance of a
        // mean of AR(1) data is (1 + rho) / (1 - rho) times the independent one.
        let inv_sigma = self.sigma.map(|s| 1.0 / s);
        let (mut num, mut den) = ([0.0; 4], [0.0; 4]);
        let mut prev: Option<(f64, [f64; 4])> = None;
        let max_lag = 1.5 * self.config.row_period_s;
        for (e, &t) in self.res.iter().zip(&self.res_t) {
            let x: [f64; 4] = std::array::from_fn(|d| (e[d] * inv_sigma[d]).clamp(-k, k));
            let near = prev.filter(|(tp, _)| t - tp <= max_lag);
            for d in 0..4 {
                den[d] += x[d] * x[d];
                if let Some((_, xp)) = near {
                    num[d] += x[d] * xp[d];
                }
            }
            prev = Some((t, x));
        }
        std::array::from_fn(|d| {
            let rho = if den[d] > 0.0 {
                (num[d] / den[d]).clamp(0.0, 0.95)
            } else {
                0.0
            };
            (1.0 + rho) / (1.0 - rho)
        })
    }

    /// The full-window reference path: residual sigmas, Huber weights and the
    /// autocorrelation inflation from the residuals of `theta`, then the faer QR of the
    /// weighted, scaled fit rows (`self.scratch`), corrected for the noise of the
    /// acceleration regressors. Returns the factor and the coefficients to hold because
    /// their regressor is mostly noise.
    pub(super) fn factor_window(&mut self, theta: &[f64; N_PARAMS]) -> (Factor, [bool; N_PARAMS]) {
        let k = self.config.huber_k;
        let n_fit = self.scratch.len();
        self.res.clear();
        self.res_t.clear();
        for r in &self.scratch {
            self.res.push(std::array::from_fn(|d| {
                r.y[d] - (0..N_PARAMS).map(|j| r.phi[d][j] * theta[j]).sum::<f64>()
            }));
            self.res_t.push(r.t_s);
        }
        let inflation = self.scale_and_inflation();
        // Errors in variables: the acceleration a_d of DOF d is a regressor (column d) and,
        // times the known inertia m_d, part of the left-hand side, with the same noise n_d.
        // Least squares would shrink the added mass by about (m_d + A_d) var(n) / var(a);
        // the expected noise terms are removed from the normal equations instead. The
        // couplings X_vdot and Y_rdot carry *another* DOF's acceleration in their rows
        // (`CROSS_NOISE`): their own noise terms, correlated with the target through the
        // prior's value and the known inertia between the two DOF.
        let m_known = self.physics.known_inertia_diag();
        let mut noise = Noise::default();
        let a = self.qr.matrix(4 * n_fit);
        let mut i = 0;
        for (r, res) in self.scratch.iter().zip(&self.res) {
            for d in 0..4 {
                let e = res[d] / self.sigma[d];
                let w = row_weight(e, k, r.at_rest) / (self.sigma[d] * inflation[d].sqrt());
                if w < TINY_WEIGHT {
                    continue;
                }
                let mut b = r.y[d];
                for j in 0..N_PARAMS {
                    b -= r.phi[d][j] * self.nominal[j];
                    a[(i, j)] = r.phi[d][j] * self.scale[j] * w;
                }
                a[(i, N_PARAMS)] = b * w;
                let own_var = match self.config.noise_correction {
                    NoiseCorrection::Unconditional => r.acc_var[d],
                    NoiseCorrection::GivenResidual => noise_power_given_residual(
                        r.acc_var[d],
                        m_known[d] + theta[d],
                        res[d],
                        self.sigma[d],
                    ),
                };
                let nv = w * w * own_var;
                noise.acc[d] += self.scale[d] * self.scale[d] * nv;
                noise.acc_target[d] += self.scale[d] * (m_known[d] + self.nominal[d]) * nv;
                for &(j, row, kk) in &CROSS_NOISE {
                    if row == d {
                        let nv = w * w * r.acc_var[kk];
                        noise.acc[j] += self.scale[j] * self.scale[j] * nv;
                        noise.acc_target[j] += self.scale[j]
                            * (self.physics.known_inertia(d, kk) + self.nominal[j])
                            * nv;
                    }
                }
                for k in 0..DOF_NC[d] {
                    let j = DOF_COLS[d][k];
                    let p = blocks::scaled_noise(r.vel_noise[d][j], self.scale[j]);
                    noise.vel[j] += w * w * f64::from(p);
                }
                i += 1;
            }
        }
        for r in i..a.nrows() {
            for j in 0..=N_PARAMS {
                a[(r, j)] = 0.0;
            }
        }
        let factor = self.qr.factor();
        // Holds a coefficient whose regressor is mostly noise.
        factor.corrected(&noise)
    }

    /// The block path (default): the same weights as [`Identifier::factor_window`] from
    /// the residuals of the cached rows, and the weighted normal equations combined from
    /// the cached block sums (see the `blocks` module), corrected for the noise of the
    /// acceleration regressors and factored.
    pub(super) fn factor_blocks(&mut self, theta: &[f64; N_PARAMS]) -> (Factor, [bool; N_PARAMS]) {
        let k = self.config.huber_k;
        let delta: [f64; N_PARAMS] =
            std::array::from_fn(|j| (theta[j] - self.nominal[j]) / self.scale[j]);
        self.res.clear();
        self.res_t.clear();
        for r in self.cache.rows() {
            self.res
                .push(std::array::from_fn(|d| r.residual(d, &delta)));
            self.res_t.push(r.t_s);
        }
        let inflation = self.scale_and_inflation();
        let outliers = self
            .cache
            .classify(&self.res, &self.sigma, &inflation, k, TINY_WEIGHT);
        let inliers = self.cache.inlier_sums();
        let m_known = self.physics.known_inertia_diag();
        // Per DOF, `sum h^2 E[n^2 | residual]` over the rows (not cached: it moves with the
        // residuals at every refit; one pass over the rows).
        let given_residual = match self.config.noise_correction {
            NoiseCorrection::Unconditional => None,
            NoiseCorrection::GivenResidual => {
                let mut sums = [0.0; 4];
                for (r, res) in self.cache.rows().zip(&self.res) {
                    for d in 0..4 {
                        let h = row_weight(res[d] / self.sigma[d], k, r.at_rest);
                        if h / (self.sigma[d] * inflation[d].sqrt()) >= TINY_WEIGHT {
                            sums[d] += h
                                * h
                                * noise_power_given_residual(
                                    r.acc_var[d],
                                    m_known[d] + theta[d],
                                    res[d],
                                    self.sigma[d],
                                );
                        }
                    }
                }
                Some(sums)
            }
        };
        let mut g = [[0.0; N_PARAMS]; N_PARAMS];
        let mut gb = [0.0; N_PARAMS];
        let mut noise = Noise::default();
        for d in 0..4 {
            let w_inlier = 1.0 / (self.sigma[d] * inflation[d].sqrt());
            let c = w_inlier * w_inlier;
            let use_inliers = w_inlier >= TINY_WEIGHT;
            let nc = DOF_NC[d];
            let sum = |i: usize, j: usize| {
                outliers.s[d][i][j] + if use_inliers { inliers.s[d][i][j] } else { 0.0 }
            };
            for i in 0..nc {
                let ji = DOF_COLS[d][i];
                for jj in i..nc {
                    g[ji][DOF_COLS[d][jj]] += c * sum(i, jj);
                }
                gb[ji] += c * sum(i, nc);
            }
            let av = |kk: usize| {
                c * (outliers.av[d][kk] + if use_inliers { inliers.av[d][kk] } else { 0.0 })
            };
            let nv = match given_residual {
                Some(sums) => c * sums[d],
                None => av(d),
            };
            noise.acc[d] += self.scale[d] * self.scale[d] * nv;
            noise.acc_target[d] += self.scale[d] * (m_known[d] + self.nominal[d]) * nv;
            for &(j, row, kk) in &CROSS_NOISE {
                if row == d {
                    let nv = av(kk);
                    noise.acc[j] += self.scale[j] * self.scale[j] * nv;
                    noise.acc_target[j] +=
                        self.scale[j] * (self.physics.known_inertia(d, kk) + self.nominal[j]) * nv;
                }
            }
            for k in 0..nc {
                let vn = outliers.vn[d][k] + if use_inliers { inliers.vn[d][k] } else { 0.0 };
                noise.vel[DOF_COLS[d][k]] += c * vn;
            }
        }
        // DOF_COLS rows are ascending: the sums filled the upper triangle; mirror it.
        for i in 0..N_PARAMS {
            for j in 0..i {
                g[i][j] = g[j][i];
            }
        }
        // Holds a coefficient whose regressor is mostly noise.
        Factor::from_normal(&g, &gb, &noise)
    }

    /// Huber cost of the held-out rows taken in motion with coefficients `theta`, in
    /// residual sigmas (rows at rest are left out: see [`at_rest`]).
    pub(super) fn holdout_cost(&self, theta: &[f64; N_PARAMS]) -> f64 {
        let k = self.config.huber_k;
        if !self.full_window {
            let delta: [f64; N_PARAMS] =
                std::array::from_fn(|j| (theta[j] - self.nominal[j]) / self.scale[j]);
            return self
                .cache
                .held_out()
                .filter(|r| !r.at_rest)
                .map(|r| {
                    (0..4)
                        .map(|d| huber_loss(r.residual(d, &delta) / self.sigma[d], k))
                        .sum::<f64>()
                })
                .sum();
        }
        self.holdout
            .iter()
            .filter(|r| !r.at_rest)
            .map(|r| {
                (0..4)
                    .map(|d| {
                        let e = r.y[d] - (0..N_PARAMS).map(|j| r.phi[d][j] * theta[j]).sum::<f64>();
                        huber_loss(e / self.sigma[d], k)
                    })
                    .sum::<f64>()
            })
            .sum()
    }
}
