//! Online identification of the hydrodynamic coefficients.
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
//! [`IdentUpdate::hydrodynamics`] to [`ProcessModel::set_hydrodynamics`](crate::ProcessModel::set_hydrodynamics)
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
mod config;
mod refit;
mod regressor;
mod report;
mod rows;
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

pub use config::{AccelerationSource, IdentConfig, IdentError, NoiseCorrection, VelocitySource};
pub use report::status_name;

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
    /// the identified entries replaced): argument of `ProcessModel::set_hydrodynamics`.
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
    /// (see `row_weight` in the refit).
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
}
