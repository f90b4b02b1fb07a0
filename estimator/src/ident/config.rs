//! The `[identification]` settings, their ranges, and why an identifier cannot be built.

use super::*;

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
