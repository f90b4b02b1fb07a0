//! Online identification of the hydrodynamic coefficients (issue 6).
//!
//! Per vehicle, an [`Identifier`] turns telemetry into regression rows of the 4-DOF Fossen
//! model (linear in added mass, linear and quadratic damping on surge, sway, heave and yaw,
//! and the heave bias `Z_0`; the rigid body is known), keeps a sliding window of them, and
//! about once a second re-solves a weighted least-squares problem with faer:
//!
//! 1. Rows: every `row_period_s` a local linear fit over `derivative_window_s` gives the
//!    velocity and its derivative (DVL, or IMU specific force: [`AccelerationSource`]), the
//!    yaw rate and its derivative (gyro, bias removed against the heading), the roll and
//!    pitch rates the 6-DOF Coriolis terms of the rows need (gyro, bias = running mean),
//!    and the generalized thrust from the rotor commands ([`generalized_thrust`]). Every
//!    value of a row is a mean under the exact kernel with which its DOF's slope averages
//!    the derivative (built from the fitted samples' times), and the quadratic velocity
//!    terms are averaged over the window's trend, so the smoothed signals obey the model.
//!    Rows are excluded when a thruster is near saturation or the DVL (bottom lock), IMU
//!    or thruster stream has a gap.
//! 2. Weights: per-DOF residual sigma (median absolute deviation) and Huber weights from the
//!    residuals against the previous refit's ridge solution free of the excitation holds
//!    (one reweighting step per refit, so the iteration continues across refits; a held
//!    coefficient's force would otherwise inflate the sigmas that keep it held), inflated
//!    for the residuals' lag-1 autocorrelation so the standard deviations are not
//!    optimistic. Rows taken at rest are never down-weighted (their residual is their
//!    acceleration noise, which the errors-in-variables correction assumes unweighted).
//! 3. Solve ([`solve`]): the weighted normal equations of the window, combined from cached
//!    per-block sums ([`blocks`]: each row is regressed once and only rows crossing the
//!    Huber threshold, entering or leaving are re-summed, so a refit costs
//!    O(blocks x params^2) plus a residual pass), corrected for the acceleration noise and
//!    factored; a coefficient whose regressor is mostly noise (more than half, or more
//!    than a tenth velocity noise, which is not corrected for) is held. On the 15 x 15 factor, QR marginals give each coefficient's data-only
//!    uncertainty (in units of its prior sigma; the SVD's singular values on demand).
//!    Coefficients the data does not pin down are held (`NotExcited`); the rest are solved
//!    with ridge rows toward the nominal values; a coefficient on the wrong side of its
//!    sign bound (added mass >= 0, damping <= 0) is fixed at the bound (`Constrained`).
//! 4. Hand-over: the newest `holdout_s` of rows are not fitted; a rate-limited step toward
//!    the new estimate is adopted only if it predicts those held-out rows better (Huber
//!    cost) than the coefficients in force, and not more often than
//!    `min_adoption_interval_s`. Held-out rows taken at rest do not count: their
//!    accelerations are noise only, on which a smaller inertia always predicts better.
//!
//! Nothing here does I/O: the service calls [`Identifier::observe`] for every telemetry
//! message, [`Identifier::refit_if_due`] about once a second, hands
//! [`IdentUpdate::hydrodynamics`] to [`DynamicModel::set_hydrodynamics`](crate::DynamicModel::set_hydrodynamics)
//! when [`IdentUpdate::adopted`], and publishes [`Identifier::report`]. The offline
//! `shoal identify` runs the same identifier over a log with [`IdentConfig::offline`].
//!
//! Assumptions: still water (the velocity over ground is the water-relative velocity),
//! small roll and pitch angles (the level restoring force), off-diagonal added mass other
//! than the surge-sway and sway-yaw couplings `X_vdot`, `Y_rdot` held at the description's
//! values. See `docs/identification.md`.

// Index loops over parallel per-coefficient / per-DOF arrays read better than zips.
#![allow(clippy::needless_range_loop)]

mod blocks;
mod regressor;
mod signals;
mod solve;

#[cfg(test)]
mod tests;

use std::collections::VecDeque;
use std::sync::OnceLock;

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use shoal_protocol::{
    CoefficientStatus, Coefficients, HydroCoefficients, MsgHeader, Telemetry, VehicleDescription,
};

pub use regressor::{
    IX_ADDED_MASS_UV, IX_ADDED_MASS_VR, IX_HEAVE_BIAS, N_PARAMS, PARAM_NAMES, PARAM_UNITS, Sample,
};

use blocks::{BlockCache, DOF_COLS, DOF_NC};
use regressor::{CROSS_NOISE, Physics, hydro_with, params_of};
use signals::{GyroBias, Stream};
use solve::{Factor, Noise, QrWorkspace, SolveSettings};

use crate::generalized_thrust;

/// Where the acceleration of a row comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AccelerationSource {
    /// Slope of a local linear fit of the DVL velocity (default: unbiased; see
    /// `docs/identification.md` for the comparison).
    Dvl,
    /// IMU specific force plus gravity (from the IMU attitude when it reports one, else
    /// level) minus `omega x v`; carries the accelerometer bias and, without attitude, the
    /// gravity leak of roll and pitch.
    Imu,
}

/// Where the velocity regressors of a row come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VelocitySource {
    /// Local fit of the DVL (u, v, w) and of the gyro r minus its bias against the heading
    /// (default: independent of any filter, aligned in time with the derivative).
    Sensors,
    /// The `filtered_body_velocity` passed to [`Identifier::observe`] (the dynamic filter's
    /// estimate), fitted over the same window; sensors when it is not supplied.
    Filter,
}

/// How the errors-in-variables correction counts the acceleration noise left in the
/// Huber-weighted normal equations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseCorrection {
    /// Each row's weight squared times the noise variance it was sampled with (default).
    /// Huber gives the smallest weights to the rows whose noise made their residual large,
    /// so this over-counts the noise left in the sums and inflates the added masses
    /// (docs/identification.md, section 6).
    Unconditional,
    /// Each row's weight squared times the expected noise power *given its residual*
    /// (Gaussian conditioning on the residual, whose noise part is the inertia times the
    /// acceleration noise): the noise the weighted sums actually hold. Removes the Huber
    /// bias of the added masses on a plant inside the model class; on RexROV it unmasks
    /// the 4-DOF structure's bias of Z_wdot, which the default's happens to cancel.
    GivenResidual,
}

/// Identification settings: the service's `[identification]` table. Every field has a
/// default; unknown fields are errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentConfig {
    /// Whether the service runs an identifier per vehicle (read by the service; the
    /// identifier itself ignores it). Default true.
    pub enabled: bool,
    /// Length of the regression window, s. Default 180.
    pub window_s: f64,
    /// Newest stretch of rows kept out of the fit to validate a new set against, s.
    /// Default 20; 0 disables adoption (offline use).
    pub holdout_s: f64,
    /// Time between refits, s. Default 1.
    pub refit_period_s: f64,
    /// Time between regression rows, s. Default 0.5.
    pub row_period_s: f64,
    /// Width of the local linear fit that gives each row's values and derivatives, s.
    /// Default 1.0 (7 DVL samples: derivative noise about 0.02 m/s^2 at 0.015 m/s).
    pub derivative_window_s: f64,
    /// Longest gap allowed between samples of a stream inside a row's window, s (the DVL
    /// without bottom lock is a gap). Default 0.4.
    pub max_sample_gap_s: f64,
    /// Rows are excluded while any thruster's thrust is at least this fraction of its
    /// limit (the allocation then no longer delivers the commanded force). Default 0.95.
    pub saturation_fraction: f64,
    /// Source of the accelerations. Default `dvl`.
    pub acceleration_source: AccelerationSource,
    /// Source of the velocities. Default `sensors`.
    pub velocity_source: VelocitySource,
    /// Prior standard deviation of each coefficient as a fraction of its nominal value
    /// (with a floor of 5 % of the rigid-body inertia in the same units). Default 0.5.
    pub prior_relative_sigma: f64,
    /// A coefficient is identified when the data alone fixes it to this fraction of its
    /// prior sigma or better (i.e. 10 % of nominal with the defaults); otherwise it is
    /// held. Default 0.2.
    pub excitation_threshold: f64,
    /// Huber threshold in residual sigmas. Default 1.345 (95 % efficiency on Gaussian data).
    pub huber_k: f64,
    /// Acceleration noise power removed from the weighted sums. Default `unconditional`.
    pub noise_correction: NoiseCorrection,
    /// Reweighting passes per refit (each a residual pass and a combine of the cached
    /// blocks). Default 1: the
    /// iteration continues across refits because the window barely moves in a second.
    pub irls_iterations: u32,
    /// Fewest rows in the fit part of the window for a refit. Default 60.
    pub min_fit_rows: usize,
    /// Fewest held-out rows to validate a hand-over. Default 10.
    pub min_holdout_rows: usize,
    /// Shortest time between two adoptions, s. Default 5.
    pub min_adoption_interval_s: f64,
    /// Largest change of a coefficient per adoption, as a fraction of the larger of its
    /// value in force and its prior sigma. Default 0.5.
    pub max_step_fraction: f64,
    /// Relative decrease of the held-out cost a new set must achieve. Default 0.
    pub min_improvement: f64,
    /// Window of the gyro-bias estimate against the heading, s. Default 120.
    pub gyro_bias_window_s: f64,
}

impl Default for IdentConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            window_s: 180.0,
            holdout_s: 20.0,
            refit_period_s: 1.0,
            row_period_s: 0.5,
            derivative_window_s: 1.0,
            max_sample_gap_s: 0.4,
            saturation_fraction: 0.95,
            acceleration_source: AccelerationSource::Dvl,
            velocity_source: VelocitySource::Sensors,
            prior_relative_sigma: 0.5,
            excitation_threshold: 0.2,
            huber_k: 1.345,
            noise_correction: NoiseCorrection::Unconditional,
            irls_iterations: 1,
            min_fit_rows: 60,
            min_holdout_rows: 10,
            min_adoption_interval_s: 5.0,
            max_step_fraction: 0.5,
            min_improvement: 0.0,
            gyro_bias_window_s: 120.0,
        }
    }
}

impl IdentConfig {
    /// Settings for a batch fit over a whole log of `duration_s`: the window spans the log,
    /// nothing is held out, and the final refit iterates the reweighting to convergence.
    pub fn offline(duration_s: f64) -> Self {
        Self {
            window_s: duration_s.max(1.0) + 10.0,
            holdout_s: 0.0,
            irls_iterations: 5,
            ..Self::default()
        }
    }

    /// Checks ranges; the error names the field.
    pub fn validate(&self) -> Result<(), IdentError> {
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(IdentError::InvalidConfig {
                    field,
                    message: format!("must be finite and > 0, got {v}"),
                })
            }
        };
        let non_negative = |field: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(IdentError::InvalidConfig {
                    field,
                    message: format!("must be finite and >= 0, got {v}"),
                })
            }
        };
        positive("window_s", self.window_s)?;
        non_negative("holdout_s", self.holdout_s)?;
        positive("refit_period_s", self.refit_period_s)?;
        positive("row_period_s", self.row_period_s)?;
        positive("derivative_window_s", self.derivative_window_s)?;
        positive("max_sample_gap_s", self.max_sample_gap_s)?;
        positive("prior_relative_sigma", self.prior_relative_sigma)?;
        positive("excitation_threshold", self.excitation_threshold)?;
        positive("huber_k", self.huber_k)?;
        non_negative("min_adoption_interval_s", self.min_adoption_interval_s)?;
        positive("max_step_fraction", self.max_step_fraction)?;
        positive("gyro_bias_window_s", self.gyro_bias_window_s)?;
        if !(self.saturation_fraction > 0.0 && self.saturation_fraction <= 1.0) {
            return Err(IdentError::InvalidConfig {
                field: "saturation_fraction",
                message: format!("must be in (0, 1], got {}", self.saturation_fraction),
            });
        }
        if !(0.0..1.0).contains(&self.min_improvement) {
            return Err(IdentError::InvalidConfig {
                field: "min_improvement",
                message: format!("must be in [0, 1), got {}", self.min_improvement),
            });
        }
        if self.irls_iterations == 0 {
            return Err(IdentError::InvalidConfig {
                field: "irls_iterations",
                message: "must be >= 1".into(),
            });
        }
        if self.min_fit_rows < N_PARAMS {
            return Err(IdentError::InvalidConfig {
                field: "min_fit_rows",
                message: format!("must be >= {N_PARAMS} (the number of coefficients)"),
            });
        }
        Ok(())
    }
}

/// Why an identifier could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentError {
    /// A configuration value is out of range.
    #[error("identification.{field} {message}")]
    InvalidConfig {
        /// The field, e.g. `window_s`.
        field: &'static str,
        /// What is wrong with it.
        message: String,
    },
    /// The nominal description is unusable as a prior (non-finite or unphysical values).
    #[error("nominal coefficient {name} = {value} is not a valid prior ({reason})")]
    InvalidPrior {
        /// Coefficient name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
}

/// What a refit decided about the hand-over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision {
    /// The new set predicts the held-out rows better: adopted.
    Adopted {
        /// Huber cost of the held-out rows with the new set.
        candidate_cost: f64,
        /// With the set that was in force.
        in_force_cost: f64,
    },
    /// Not better on the held-out rows: the set in force stays.
    NotBetter {
        /// Huber cost of the held-out rows with the new set.
        candidate_cost: f64,
        /// With the set in force.
        in_force_cost: f64,
    },
    /// Fewer fit rows than `min_fit_rows`: no fit.
    TooFewRows,
    /// Fewer held-out rows than `min_holdout_rows` with the vehicle moving (or `holdout_s =
    /// 0`): fitted, not adopted. Rows at rest do not count: they cannot tell two sets apart
    /// (their accelerations are noise, which favours the smaller inertia).
    NoHoldout,
    /// Every coefficient is held (no excitation): nothing to hand over.
    NothingExcited,
    /// The last adoption is younger than `min_adoption_interval_s`.
    RateLimited,
}

/// The outcome of one refit.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentUpdate {
    /// Refit time, ns.
    pub stamp_ns: u64,
    /// Whether [`IdentUpdate::hydrodynamics`] changed and should be handed to the dynamic
    /// model.
    pub adopted: bool,
    /// Why (or why not).
    pub decision: Decision,
    /// The coefficients in force after this refit (the description's hydrodynamics with
    /// the identified entries replaced): argument of `DynamicModel::set_hydrodynamics`.
    pub hydrodynamics: HydroCoefficients,
    /// Heave bias `Z_0` in force, N (`W - B` of the description until identified). Not part
    /// of [`HydroCoefficients`]; reported for the user to correct the ballast figures.
    pub heave_bias_n: f64,
    /// Rows fitted.
    pub fit_rows: usize,
    /// Rows held out for validation.
    pub holdout_rows: usize,
}

/// One coefficient as the identifier sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoefficientEstimate {
    /// Name (`X_u`, `X_udot`, ...).
    pub name: &'static str,
    /// SI unit.
    pub unit: &'static str,
    /// Latest estimate (the held value when not excited).
    pub value: f64,
    /// One-sigma standard deviation of `value` (data and prior).
    pub std_dev: f64,
    /// Verdict of the latest refit.
    pub status: CoefficientStatus,
    /// Value in force in the dynamic model.
    pub in_force: f64,
    /// Nominal value (prior mean).
    pub nominal: f64,
    /// Data-only standard deviation over the prior sigma (infinite when the data says
    /// nothing): identified when at most `excitation_threshold`.
    pub excitation_ratio: f64,
}

/// Row and refit counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct IdentStats {
    /// Rows added to the window.
    pub rows: u64,
    /// Rows skipped: DVL gap or no bottom lock.
    pub excluded_dvl: u64,
    /// Rows skipped: IMU gap.
    pub excluded_imu: u64,
    /// Rows skipped: thruster-state gap.
    pub excluded_thrusters: u64,
    /// Rows skipped: a thruster near saturation.
    pub excluded_saturation: u64,
    /// Rows taken with the vehicle at rest (velocities and accelerations within their
    /// noise): fitted with weight 1, but not used to validate a hand-over.
    pub rows_at_rest: u64,
    /// Refits run.
    pub refits: u64,
    /// Sets adopted.
    pub adoptions: u64,
}

#[derive(Debug, Clone, Copy)]
struct Row {
    /// Sequence number (consecutive in the window: rows leave only from the front).
    id: u64,
    t_s: f64,
    sample: Sample,
    /// Noise variance of each acceleration (from the fit geometry and the sensor sigma),
    /// for the errors-in-variables correction.
    acc_var: [f64; 4],
    /// Noise variance of each velocity (the kernel mean of the sensor's samples; zero
    /// when unknown, e.g. filter velocities), for the velocity-noise hold rule.
    vel_var: [f64; 4],
    /// Whether `sample.nu[3]` is the raw gyro (bias removed at refit time).
    r_from_gyro: bool,
    /// The vehicle was at rest in the row's window ([`at_rest`]): the row's accelerations
    /// are noise only, so it cannot validate a hand-over, and its weight stays 1
    /// ([`row_weight`]).
    at_rest: bool,
}

/// Velocities and accelerations within this many of their noise sigmas of zero, on every
/// DOF, make a row "at rest" ([`at_rest`]). At 4 sigmas a row of a vehicle truly at rest
/// is classed as moving with probability about 5e-4 (8 Gaussian values).
const REST_SIGMAS: f64 = 4.0;

/// Whether every value is within [`REST_SIGMAS`] noise sigmas of zero. `values` are the
/// sensor velocities (u, v, w, r, the gyro bias removed) and accelerations (u_dot, v_dot,
/// w_dot, r_dot) of a row, `vars` their noise variances; a value of unknown noise (a
/// variance of zero) never counts as at rest.
///
/// Why it matters: on a row at rest, the model says `(m + A) n = noise` for the
/// acceleration noise `n`, and a set with a smaller inertia `m + A` always predicts that
/// row better. Validated on such rows, the hand-over preferred ever smaller added masses:
/// after a course ended and the vehicle held station, the in-force Y_vdot went to -50 %
/// of the truth (one full rate-limited step) on seed 1007 (docs/identification.md,
/// section 8).
fn at_rest(values: &[f64; 8], vars: &[f64; 8]) -> bool {
    values
        .iter()
        .zip(vars)
        .all(|(x, v)| *v > 0.0 && x * x <= REST_SIGMAS * REST_SIGMAS * v)
}

/// One row regressed: left-hand side, regressor rows, time, acceleration noise variances
/// and the velocity-noise power of each regressor (unscaled).
#[derive(Debug, Clone, Copy)]
struct Regressed {
    y: [f64; 4],
    phi: [[f64; N_PARAMS]; 4],
    t_s: f64,
    acc_var: [f64; 4],
    vel_noise: [[f64; N_PARAMS]; 4],
    at_rest: bool,
}

/// Latest fit, per coefficient.
#[derive(Debug, Clone)]
struct FitState {
    theta: [f64; N_PARAMS],
    /// Reference of the next reweighting ([`solve::Solution::theta_free`]).
    theta_free: [f64; N_PARAMS],
    std_dev: [f64; N_PARAMS],
    status: [CoefficientStatus; N_PARAMS],
    excitation: [f64; N_PARAMS],
    /// The data factor the fit was solved on (for the singular values, on demand).
    factor: Option<Factor>,
    singular_values: OnceLock<Vec<f64>>,
}

/// Per-vehicle online identifier of the 15 hydrodynamic coefficients ([`PARAM_NAMES`]):
/// feed it every telemetry message ([`Identifier::observe`]), call
/// [`Identifier::refit_if_due`] about once a second, and hand adopted sets to the dynamic
/// filter. The method (regression, weights, excitation, hand-over) is described in
/// `docs/identification.md`.
#[derive(Debug)]
pub struct Identifier {
    config: IdentConfig,
    physics: Physics,
    base_hydro: HydroCoefficients,
    nominal: [f64; N_PARAMS],
    scale: [f64; N_PARAMS],
    in_force: [f64; N_PARAMS],
    fit: FitState,
    /// Residual sigma per DOF from the latest refit (N, N, N, N m).
    sigma: [f64; 4],
    gravity_mps2: f64,
    /// Latest DVL sigma per axis (m/s) and the gyro's per-sample white sigma (rad/s).
    dvl_sigma_mps: f64,
    gyro_sigma_radps: f64,
    desc: VehicleDescription,
    sat_thrust_n: f64,
    t0_ns: Option<u64>,
    latest_t_s: f64,
    next_row_t_s: Option<f64>,
    imu: Stream<6>,
    dvl: Stream<3>,
    thrusters: Stream<5>,
    filtered: Stream<4>,
    gyro_bias: GyroBias,
    rows: VecDeque<Row>,
    last_refit_t_s: Option<f64>,
    last_adoption_t_s: Option<f64>,
    last_adopted: bool,
    last_fit_rows: usize,
    stats: IdentStats,
    qr: QrWorkspace,
    /// Fit rows regressed at this refit (full-window reference path only).
    scratch: Vec<Regressed>,
    /// Held-out rows regressed at this refit.
    holdout: Vec<Regressed>,
    /// Cached normal-equation blocks of the fit rows (default path).
    cache: BlockCache,
    /// Residuals of the fit rows at the current coefficients, and their times.
    res: Vec<[f64; 4]>,
    res_t: Vec<f64>,
    abs_buf: Vec<u64>,
    /// Whether refits use the full-window reference path.
    full_window: bool,
    next_row_id: u64,
}

/// Row weight below which a row is left out of the QR.
const TINY_WEIGHT: f64 = 1e-12;
/// Floor of the per-DOF residual sigma (noise-free data would otherwise divide by zero).
const MIN_SIGMA: f64 = 1e-6;

/// `identified`, `not-excited` or `constrained`.
pub fn status_name(status: CoefficientStatus) -> &'static str {
    match status {
        CoefficientStatus::Identified => "identified",
        CoefficientStatus::NotExcited => "not-excited",
        CoefficientStatus::Constrained => "constrained",
    }
}

fn huber_weight(x: f64, k: f64) -> f64 {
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
fn noise_power_given_residual(acc_var: f64, inertia: f64, residual: f64, sigma: f64) -> f64 {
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
    /// An identifier for the vehicle `desc` (rigid body and thrusters taken as known, its
    /// hydrodynamics as the nominal prior and the initial set in force).
    pub fn new(desc: &VehicleDescription, config: IdentConfig) -> Result<Self, IdentError> {
        config.validate()?;
        let nominal = params_of(desc);
        for (j, &v) in nominal.iter().enumerate() {
            let reason = if !v.is_finite() {
                Some("not finite")
            } else {
                match regressor::bound(j) {
                    regressor::Bound::NonNegative if v < 0.0 => Some("added mass must be >= 0"),
                    regressor::Bound::NonPositive if v > 0.0 => Some("damping must be <= 0"),
                    _ => None,
                }
            };
            if let Some(reason) = reason {
                return Err(IdentError::InvalidPrior {
                    name: PARAM_NAMES[j],
                    value: v,
                    reason,
                });
            }
        }
        // Prior sigma: a fraction of the nominal, floored at 5 % of the rigid-body inertia of
        // the DOF in the coefficient's units (so a zero nominal is still free to move); for
        // the couplings, of the mass (X_vdot, kg) and of sqrt(m I_zz) (Y_rdot, kg m).
        let m_rb = desc.mass_matrix_rigid_body();
        let inertia = [m_rb[(0, 0)], m_rb[(1, 1)], m_rb[(2, 2)], m_rb[(5, 5)]];
        let mut scale = [0.0; N_PARAMS];
        for j in 0..N_PARAMS {
            let floor = match j {
                IX_HEAVE_BIAS => 0.01 * desc.weight_n(),
                IX_ADDED_MASS_UV => 0.05 * inertia[1],
                IX_ADDED_MASS_VR => 0.05 * (inertia[1] * inertia[3]).sqrt(),
                _ => 0.05 * inertia[j % 4],
            };
            scale[j] = (config.prior_relative_sigma * nominal[j].abs()).max(floor);
        }
        let sat_thrust_n = config.saturation_fraction * desc.thrusters.max_thrust_n;
        Ok(Self {
            physics: Physics::new(desc),
            base_hydro: desc.hydrodynamics.clone(),
            nominal,
            scale,
            in_force: nominal,
            fit: FitState {
                theta: nominal,
                theta_free: nominal,
                std_dev: scale,
                status: [CoefficientStatus::NotExcited; N_PARAMS],
                excitation: [f64::INFINITY; N_PARAMS],
                factor: None,
                singular_values: OnceLock::new(),
            },
            // Until the first refit: about 5 % of the inertia times 1 m/s^2.
            sigma: inertia.map(|m| 0.05 * m),
            gravity_mps2: desc.sensors.imu.gravity_mps2,
            dvl_sigma_mps: desc.sensors.dvl.velocity_sigma_mps,
            gyro_sigma_radps: desc.sensors.imu.gyro_white_sigma_radps(),
            desc: desc.clone(),
            sat_thrust_n,
            config,
            t0_ns: None,
            latest_t_s: f64::NEG_INFINITY,
            next_row_t_s: None,
            imu: Stream::default(),
            dvl: Stream::default(),
            thrusters: Stream::default(),
            filtered: Stream::default(),
            gyro_bias: GyroBias::default(),
            rows: VecDeque::new(),
            last_refit_t_s: None,
            last_adoption_t_s: None,
            last_adopted: false,
            last_fit_rows: 0,
            stats: IdentStats::default(),
            qr: QrWorkspace::default(),
            scratch: Vec::new(),
            holdout: Vec::new(),
            cache: BlockCache::default(),
            res: Vec::new(),
            res_t: Vec::new(),
            abs_buf: Vec::new(),
            full_window: false,
            next_row_id: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &IdentConfig {
        &self.config
    }

    /// Selects the full-window reference path: every refit regresses, weights and
    /// factors (one faer QR) every row of the window, as before the block cache. Same
    /// results to rounding (see `docs/identification.md`, section 3); about 20 times the
    /// cost. For tests and benchmarks.
    pub fn set_full_window_reference(&mut self, on: bool) {
        self.full_window = on;
    }

    fn t_s(&mut self, stamp_ns: u64) -> f64 {
        let t0 = *self.t0_ns.get_or_insert(stamp_ns);
        (stamp_ns as i128 - t0 as i128) as f64 * 1e-9
    }

    /// Feeds one telemetry message (call for every message of the vehicle, in stamp order).
    /// `filtered_body_velocity` is the dynamic filter's current (u, v, w, r) at the message
    /// stamp, used with [`VelocitySource::Filter`] (pass `None` otherwise or when the
    /// filter is not initialised). Depth and position fixes are ignored.
    pub fn observe(&mut self, telemetry: &Telemetry, filtered_body_velocity: Option<[f64; 4]>) {
        let t = self.t_s(telemetry.stamp_ns());
        match telemetry {
            Telemetry::Imu(m) => {
                let f = &m.specific_force_body_mps2;
                let w = &m.angular_rate_body_radps;
                let g_ned = Vector3::new(0.0, 0.0, self.gravity_mps2);
                let g_body = if m.has_orientation {
                    let q = &m.ned_from_body;
                    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                        q.w, q.x, q.y, q.z,
                    ));
                    q.inverse_transform_vector(&g_ned)
                } else {
                    g_ned
                };
                let x = [
                    f.x + g_body.x,
                    f.y + g_body.y,
                    f.z + g_body.z,
                    w.x,
                    w.y,
                    w.z,
                ];
                if x.iter().all(|v| v.is_finite()) {
                    self.imu.push(t, x);
                    self.gyro_bias.imu(t, w.z);
                    self.gyro_bias
                        .roll_pitch(t, w.x, w.y, self.config.gyro_bias_window_s);
                }
            }
            Telemetry::Dvl(m) => {
                let v = &m.velocity_body_mps;
                let x = [v.x, v.y, v.z];
                if m.bottom_lock && x.iter().all(|v| v.is_finite()) {
                    self.dvl.push(t, x);
                    if m.velocity_sigma_mps.is_finite() && m.velocity_sigma_mps > 0.0 {
                        self.dvl_sigma_mps = m.velocity_sigma_mps;
                    }
                }
            }
            Telemetry::Heading(m) => {
                if m.yaw_rad.is_finite() {
                    self.gyro_bias
                        .heading(t, m.yaw_rad, self.config.gyro_bias_window_s);
                }
            }
            Telemetry::Thrusters(m) => self.thruster_report(t, &m.rotor_command),
            Telemetry::Depth(_) | Telemetry::Fix(_) => {}
        }
        if let Some(v) = filtered_body_velocity
            && v.iter().all(|x| x.is_finite())
        {
            self.filtered.push(t, v);
        }
        if t > self.latest_t_s {
            self.latest_t_s = t;
        }
        self.build_due_rows();
    }

    /// Adds a ready-made regression sample at `stamp_ns` (for callers with their own
    /// velocity and acceleration estimates, and for tests with exact data). `sample.nu[3]`
    /// is taken as bias-free.
    pub fn observe_sample(&mut self, stamp_ns: u64, sample: &Sample) {
        let t = self.t_s(stamp_ns);
        let finite = sample
            .nu
            .iter()
            .chain(&sample.acc)
            .chain(&sample.tau)
            .chain(&sample.pq)
            .chain(&sample.pq_dot)
            .all(|v| v.is_finite());
        if finite {
            self.rows.push_back(Row {
                id: self.next_row_id,
                t_s: t,
                sample: *sample,
                acc_var: [0.0; 4],
                vel_var: [0.0; 4],
                r_from_gyro: false,
                // No noise variances: never at rest.
                at_rest: false,
            });
            self.stats.rows += 1;
            self.next_row_id += 1;
        }
        if t > self.latest_t_s {
            self.latest_t_s = t;
        }
        self.trim_rows();
    }

    fn half_window(&self) -> f64 {
        0.5 * self.config.derivative_window_s
    }

    fn build_due_rows(&mut self) {
        let h = self.half_window();
        let period = self.config.row_period_s;
        // Wait a little past the window so that every stream's samples up to its end are in.
        let margin = 0.25;
        let next = *self
            .next_row_t_s
            .get_or_insert(((self.latest_t_s + h) / period).ceil() * period);
        let mut t_c = next;
        while t_c + h + margin <= self.latest_t_s {
            self.try_build_row(t_c);
            t_c += period;
        }
        self.next_row_t_s = Some(t_c);
        let keep_from = t_c - h - 1.0;
        self.imu.trim_before(keep_from);
        self.dvl.trim_before(keep_from);
        self.thrusters.trim_before(keep_from);
        self.filtered.trim_before(keep_from);
        self.trim_rows();
    }

    fn trim_rows(&mut self) {
        let oldest = self.latest_t_s - self.config.window_s - self.config.holdout_s;
        while self.rows.front().is_some_and(|r| r.t_s < oldest) {
            self.rows.pop_front();
        }
    }

    /// A thruster report at `t`: the generalized thrust of the rotor commands in effect
    /// and whether any rotor is near its limit. Between reports the thrust is taken as
    /// linear (`Stream::mean_under`); reports slower than the controller's rate leave the
    /// thrust in between unknown (docs/identification.md, section 2).
    fn thruster_report(&mut self, t: f64, commands: &[f64]) {
        let set = &self.desc.thrusters;
        let tau = generalized_thrust(&self.desc, commands);
        let saturated = commands
            .iter()
            .any(|&c| set.thrust_from_command(c).abs() >= self.sat_thrust_n);
        self.thrusters.push(
            t,
            [
                tau[0],
                tau[1],
                tau[2],
                tau[5],
                f64::from(u8::from(saturated)),
            ],
        );
    }

    fn try_build_row(&mut self, t_c: f64) {
        let h = self.half_window();
        let gap = self.config.max_sample_gap_s;
        if !self.dvl.covers(t_c, h, gap) {
            self.stats.excluded_dvl += 1;
            return;
        }
        if !self.imu.covers(t_c, h, gap) {
            self.stats.excluded_imu += 1;
            return;
        }
        if !self.thrusters.covers(t_c, h, gap) {
            self.stats.excluded_thrusters += 1;
            return;
        }
        // The rotors lag their commands by a time constant: look a little further back.
        let lag = self.desc.thrusters.rotor_time_constant_s.max(0.0) * 3.0;
        if self
            .thrusters
            .any_in(t_c - h - lag, t_c + h, |x| x[4] > 0.5)
        {
            self.stats.excluded_saturation += 1;
            return;
        }
        let (Some(dvl), Some(imu), Some(dvl_kernel), Some(imu_kernel)) = (
            self.dvl.fit(t_c, h),
            self.imu.fit(t_c, h),
            self.dvl.slope_kernel(t_c, h),
            self.imu.slope_kernel(t_c, h),
        ) else {
            self.stats.excluded_dvl += 1;
            return;
        };
        // Each DOF's values are smoothed with the kernel of its acceleration (see
        // `Stream::mean_under`): surge, sway and heave with the DVL slope's (or the IMU's
        // when the specific force is the acceleration), yaw with the gyro slope's.
        let lin_kernel = match self.config.acceleration_source {
            AccelerationSource::Dvl => &dvl_kernel,
            AccelerationSource::Imu => &imu_kernel,
        };
        let (
            Some((dvl_k, dvl_mean_f)),
            Some((imu_k, imu_mean_f)),
            Some((thr_lin, _)),
            Some((thr_yaw, _)),
        ) = (
            self.dvl.mean_under(lin_kernel),
            self.imu.mean_under(&imu_kernel),
            self.thrusters.mean_under(lin_kernel),
            self.thrusters.mean_under(&imu_kernel),
        )
        else {
            self.stats.excluded_dvl += 1;
            return;
        };
        let mut r_from_gyro = true;
        let mut nu = [dvl_k[0], dvl_k[1], dvl_k[2], imu_k[5]];
        let dvl_mean_var = self.dvl_sigma_mps.powi(2) * dvl_mean_f;
        let mut vel_var = [
            dvl_mean_var,
            dvl_mean_var,
            dvl_mean_var,
            self.gyro_sigma_radps.powi(2) * imu_mean_f,
        ];
        if self.config.velocity_source == VelocitySource::Filter
            && self.filtered.covers(t_c, h, gap)
            && let (Some((f_lin, _)), Some((f_yaw, _))) = (
                self.filtered.mean_under(lin_kernel),
                self.filtered.mean_under(&imu_kernel),
            )
        {
            nu = [f_lin[0], f_lin[1], f_lin[2], f_yaw[3]];
            r_from_gyro = false;
            // The filter reports no covariance here: no velocity-noise hold.
            vel_var = [0.0; 4];
        }
        let dvl_var = self.dvl_sigma_mps.powi(2) / dvl_kernel.stt.max(1e-9);
        let (acc_lin, lin_var) = match self.config.acceleration_source {
            AccelerationSource::Dvl => ([dvl.slope[0], dvl.slope[1], dvl.slope[2]], dvl_var),
            AccelerationSource::Imu => {
                // v_dot = f + g_body - omega x v (body frame, IMU at the body origin); the
                // IMU's own kernel is `lin_kernel` here.
                let f = Vector3::new(imu_k[0], imu_k[1], imu_k[2]);
                let w = Vector3::new(imu_k[3], imu_k[4], imu_k[5]);
                let v = Vector3::new(nu[0], nu[1], nu[2]);
                let a = f - w.cross(&v);
                // Its noise (white accelerometer noise averaged over the window) is small
                // next to its bias, which no variance correction can remove.
                ([a.x, a.y, a.z], 0.0)
            }
        };
        let gyro_var = self.gyro_sigma_radps.powi(2) / imu_kernel.stt.max(1e-9);
        let pq_bias = self.gyro_bias.roll_pitch_estimate_radps();
        let sample = Sample {
            nu,
            acc: [acc_lin[0], acc_lin[1], acc_lin[2], imu.slope[5]],
            tau: [thr_lin[0], thr_lin[1], thr_lin[2], thr_yaw[3]],
            pq: [imu_k[3] - pq_bias[0], imu_k[4] - pq_bias[1]],
            pq_dot: [imu.slope[3], imu.slope[4]],
            trend_s: lin_kernel.std_s(),
        };
        // At rest, from the sensors whatever the sources: the DVL's kernel mean and slope,
        // the gyro's (bias removed) and its slope.
        let rest = at_rest(
            &[
                dvl_k[0],
                dvl_k[1],
                dvl_k[2],
                imu_k[5] - self.gyro_bias.estimate_radps(),
                dvl.slope[0],
                dvl.slope[1],
                dvl.slope[2],
                imu.slope[5],
            ],
            &[
                dvl_mean_var,
                dvl_mean_var,
                dvl_mean_var,
                self.gyro_sigma_radps.powi(2) * imu_mean_f,
                dvl_var,
                dvl_var,
                dvl_var,
                gyro_var,
            ],
        );
        if sample
            .nu
            .iter()
            .chain(&sample.acc)
            .chain(&sample.tau)
            .chain(&sample.pq)
            .chain(&sample.pq_dot)
            .all(|v| v.is_finite())
        {
            self.rows.push_back(Row {
                id: self.next_row_id,
                t_s: t_c,
                sample,
                acc_var: [lin_var, lin_var, lin_var, gyro_var],
                vel_var,
                r_from_gyro,
                at_rest: rest,
            });
            self.stats.rows_at_rest += u64::from(rest);
            self.stats.rows += 1;
            self.next_row_id += 1;
        }
    }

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
    fn scale_and_inflation(&mut self) -> [f64; 4] {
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
    fn factor_window(&mut self, theta: &[f64; N_PARAMS]) -> (Factor, [bool; N_PARAMS]) {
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
    fn factor_blocks(&mut self, theta: &[f64; N_PARAMS]) -> (Factor, [bool; N_PARAMS]) {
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
    fn holdout_cost(&self, theta: &[f64; N_PARAMS]) -> f64 {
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

    /// Every coefficient: latest estimate, standard deviation, verdict, value in force and
    /// nominal, in [`PARAM_NAMES`] order.
    pub fn coefficients(&self) -> [CoefficientEstimate; N_PARAMS] {
        std::array::from_fn(|j| CoefficientEstimate {
            name: PARAM_NAMES[j],
            unit: PARAM_UNITS[j],
            value: self.fit.theta[j],
            std_dev: self.fit.std_dev[j],
            status: self.fit.status[j],
            in_force: self.in_force[j],
            nominal: self.nominal[j],
            excitation_ratio: self.fit.excitation[j],
        })
    }

    /// The coefficients in force (what the last adoption handed over, nominal before).
    pub fn hydrodynamics_in_force(&self) -> HydroCoefficients {
        hydro_with(&self.base_hydro, &self.in_force)
    }

    /// The latest estimate as hydrodynamic coefficients (held ones at their held value),
    /// whether or not it was adopted: what the offline command writes.
    pub fn hydrodynamics_estimate(&self) -> HydroCoefficients {
        hydro_with(&self.base_hydro, &self.fit.theta)
    }

    /// Singular values of the latest refit's data factor in prior units (columns scaled
    /// by the prior sigmas, rows by the residual sigmas), descending: 1 means the data
    /// knows that direction as well as the prior.
    pub fn singular_values(&self) -> &[f64] {
        self.fit.singular_values.get_or_init(|| {
            self.fit
                .factor
                .as_ref()
                .map(solve::singular_values)
                .unwrap_or_default()
        })
    }

    /// The gyro z bias currently removed from the yaw rate, rad/s.
    pub fn gyro_bias_radps(&self) -> f64 {
        self.gyro_bias.estimate_radps()
    }

    /// Residual sigma per DOF (X, Y, Z in N, N in N m) of the latest refit.
    pub fn residual_sigma(&self) -> [f64; 4] {
        self.sigma
    }

    /// The window's regression samples with their stamps (ns), oldest first, the gyro bias
    /// removed as at the next refit: for diagnostics and for comparing acceleration sources.
    pub fn window_samples(&self) -> impl Iterator<Item = (u64, Sample)> + '_ {
        let bias = self.gyro_bias.estimate_radps();
        let t0 = self.t0_ns.unwrap_or(0) as f64;
        self.rows.iter().map(move |row| {
            let mut s = row.sample;
            if row.r_from_gyro {
                s.nu[3] -= bias;
            }
            ((t0 + row.t_s * 1e9).round().max(0.0) as u64, s)
        })
    }

    /// A vehicle-description fragment with the latest estimate: a `[hydrodynamics]` table
    /// that parses as [`HydroCoefficients`] (the description's off-diagonal added mass and
    /// roll/pitch entries kept), preceded by comments giving every coefficient's value,
    /// standard deviation and verdict, and the heave bias (which has no place in the
    /// table). `source` names where the data came from.
    pub fn description_fragment(&self, source: &str) -> String {
        #[derive(Serialize)]
        struct Fragment {
            hydrodynamics: HydroCoefficients,
        }
        let mut out = format!(
            "# Hydrodynamic coefficients identified by shoal from {source} ({} rows).\n",
            self.last_fit_rows
        );
        for line in [
            "# Paste the [hydrodynamics] table into the vehicle description.",
            "# Verdicts: identified = from the data; not-excited = the data does not pin it",
            "# down, held at the prior; constrained = the fit hit its sign bound.",
            "#",
        ] {
            out.push_str(line);
            out.push('\n');
        }
        out.push_str(&format!(
            "# {:<7} {:>14} {:>12}  {:<14} {:<12}\n",
            "name", "value", "std_dev", "unit", "verdict"
        ));
        for c in self.coefficients() {
            out.push_str(&format!(
                "# {:<7} {:>14.4} {:>12.4}  {:<14} {}\n",
                c.name,
                c.value,
                c.std_dev,
                c.unit,
                status_name(c.status)
            ));
        }
        out.push_str(&format!(
            "#\n# Z_0 is the constant heave force W - B, N (the description's rigid body gives {:.1}).\n",
            self.nominal[IX_HEAVE_BIAS]
        ));
        out.push_str(
            "# It is not part of [hydrodynamics]: if it differs, correct rigid_body.mass_kg or\n",
        );
        out.push_str("# volume_m3 (ballast).\n\n");
        let frag = Fragment {
            hydrodynamics: self.hydrodynamics_estimate(),
        };
        // Serialising plain arrays of finite numbers cannot fail.
        out.push_str(&toml::to_string(&frag).unwrap_or_default());
        out
    }

    /// Rows in the window (fit and held-out).
    pub fn window_rows(&self) -> usize {
        self.rows.len()
    }

    /// Counters.
    pub fn stats(&self) -> IdentStats {
        self.stats
    }

    /// The `shoal_msgs/Coefficients` message of the latest refit: values, standard
    /// deviations and verdicts per coefficient ([`PARAM_NAMES`] order), the number of fitted
    /// rows, and whether that refit adopted a new set. The sequence number is the refit count.
    pub fn report(&self, stamp_ns: u64) -> Coefficients {
        let c = self.coefficients();
        Coefficients {
            header: MsgHeader::new(stamp_ns, self.stats.refits as u32),
            names: c.iter().map(|e| e.name.to_string()).collect(),
            values: c.iter().map(|e| e.value).collect(),
            std_devs: c.iter().map(|e| e.std_dev).collect(),
            status: c.iter().map(|e| e.status.to_wire()).collect(),
            window_rows: u32::try_from(self.last_fit_rows).unwrap_or(u32::MAX),
            adopted: self.last_adopted,
        }
    }
}
