//! Filter configuration ([`EkfConfig`]), deserialisable from the service's TOML/JSON.

use serde::{Deserialize, Serialize};

/// Chi-square 99.9 % quantile for 1 degree of freedom.
pub const CHI2_999_1: f64 = 10.828;
/// Chi-square 99.9 % quantile for 2 degrees of freedom.
pub const CHI2_999_2: f64 = 13.816;
/// Chi-square 99.9 % quantile for 3 degrees of freedom.
pub const CHI2_999_3: f64 = 16.266;

/// Configuration of one [`Ekf`](crate::Ekf). Every field has a default, so an empty
/// table is a valid configuration; unknown fields are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EkfConfig {
    /// Standard deviations of the base states when the filter (re)initialises.
    pub initial_sigma: InitialSigmas,
    /// Longest integration sub-step (s); longer predictions are split into equal
    /// sub-steps no longer than this. Default 0.05 s.
    pub max_substep_s: f64,
    /// Mahalanobis gating thresholds per measurement kind.
    pub gating: GateConfig,
    /// How far back (s) late measurements are still applied at their own stamp.
    /// Default 3 s; 0 drops every late measurement.
    pub history_s: f64,
    /// Bounds beyond which the filter counts as diverged and is reset.
    pub divergence: DivergenceBounds,
    /// Whether each IMU sample's gyro z is applied as a measurement of r + b_gz (of r alone
    /// for a model without the gyro-bias state). Default false: with the bias state it is
    /// safe (no lock-outs over 5 seeds x 3 courses x 2 scenarios) but gains at most 2.4 % in
    /// horizontal RMSE, within the seed spread (docs/accuracy.md), for 50 extra updates a
    /// second; heading at 10 Hz already carries r. On a model without the bias state it pins
    /// r to the biased gyro (turn-on bias 0.0087 rad/s) and the filter locks itself out.
    pub gyro_updates: bool,
    /// One-sigma noise of the gyro z measurement (rad/s). Default 0.005.
    pub gyro_sigma_radps: f64,
    /// Whether position fixes also update down (3-D fix); otherwise north/east only.
    /// Default true.
    pub fix_updates_down: bool,
    /// Whether a fix that passes the gate is weighed by the probability that it is an
    /// outlier, given the vehicle's outlier figures ([`Ekf::set_fix_outliers`](crate::Ekf::set_fix_outliers);
    /// the service sets them from the description's `sensors.acoustic`). Default true.
    pub robust_fixes: bool,
    /// Whether a filter initialised from a fix waits for a later fix to confirm it, and
    /// re-anchors its horizontal position when two later fixes agree with each other but
    /// not with it (the initial fix was an outlier; `anchor.rs`). Default true. Off, such
    /// a filter is caught only by `divergence.max_consecutive_gated_fixes`, three gated
    /// fixes later.
    pub confirm_initial_fix: bool,
    /// Whether, after a fix whose outlier probability is not negligible (at least
    /// [`MIN_FORK_PROBABILITY`](crate::MIN_FORK_PROBABILITY)), the filter also keeps two
    /// copies of itself from before that fix, one that never applies it and one that applies
    /// it in full; the next fix decides, and the first replaces the filter when it explains
    /// that fix better, weighed by the prior odds (`hypotheses.rs`). Needs `robust_fixes`
    /// and the vehicle's outlier figures. Default true. It costs up to two more filters
    /// while the copies are held, only after ambiguous fixes (in a DVL outage).
    pub fix_hypotheses: bool,
}

impl Default for EkfConfig {
    fn default() -> Self {
        Self {
            initial_sigma: InitialSigmas::default(),
            max_substep_s: 0.05,
            gating: GateConfig::default(),
            history_s: 3.0,
            divergence: DivergenceBounds::default(),
            gyro_updates: false,
            gyro_sigma_radps: 0.005,
            fix_updates_down: true,
            robust_fixes: true,
            confirm_initial_fix: true,
            fix_hypotheses: true,
        }
    }
}

impl EkfConfig {
    /// Checks that the numbers make sense (positive, finite).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = |v: f64, what: &'static str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ConfigError(what))
            }
        };
        let s = &self.initial_sigma;
        positive(s.horizontal_m, "initial_sigma.horizontal_m")?;
        positive(s.down_m, "initial_sigma.down_m")?;
        positive(s.yaw_rad, "initial_sigma.yaw_rad")?;
        positive(s.velocity_mps, "initial_sigma.velocity_mps")?;
        positive(s.heave_mps, "initial_sigma.heave_mps")?;
        positive(s.yaw_rate_radps, "initial_sigma.yaw_rate_radps")?;
        positive(self.max_substep_s, "max_substep_s")?;
        positive(self.gyro_sigma_radps, "gyro_sigma_radps")?;
        if !(self.history_s.is_finite() && self.history_s >= 0.0) {
            return Err(ConfigError("history_s"));
        }
        let g = &self.gating;
        for (v, what) in [
            (g.dvl, "gating.dvl"),
            (g.yaw_rate, "gating.yaw_rate"),
            (g.heading, "gating.heading"),
            (g.depth, "gating.depth"),
            (g.position_2d, "gating.position_2d"),
            (g.position_3d, "gating.position_3d"),
        ] {
            // +inf is allowed: it disables the gate of that kind.
            if v.is_nan() || v <= 0.0 {
                return Err(ConfigError(what));
            }
        }
        let d = &self.divergence;
        positive(d.max_position_var_m2, "divergence.max_position_var_m2")?;
        positive(
            d.max_velocity_var_m2ps2,
            "divergence.max_velocity_var_m2ps2",
        )?;
        positive(d.max_angle_var_rad2, "divergence.max_angle_var_rad2")?;
        positive(d.max_other_var, "divergence.max_other_var")?;
        Ok(())
    }
}

/// An invalid configuration value (names the field).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid EKF configuration: {0} must be positive and finite")]
pub struct ConfigError(pub &'static str);

/// Initial standard deviations of the base states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitialSigmas {
    /// North and east (m) when `position_from_fix` is off. Default 10.
    pub horizontal_m: f64,
    /// Initialise the position sigmas from the covariance the fix itself reports (default
    /// true): an outlier among the next fixes is then gated instead of being trusted as much
    /// as the first one (with 10 m an 11 m acoustic outlier at the second fix passed the gate
    /// and held the filter 11 m off until the gated-fix guard reset it). An outlier as the
    /// first fix is caught by the confirmation of `confirm_initial_fix`, or else by the
    /// gated-fix guard (`divergence.max_consecutive_gated_fixes`).
    pub position_from_fix: bool,
    /// Down (m). Default 2.
    pub down_m: f64,
    /// Yaw (rad), when no heading was seen before initialisation: the yaw is then set to 0
    /// but is unknown, so the default is pi. With a smaller value a vehicle whose first
    /// fix comes before its first heading had that heading (and every later one) gated as
    /// an outlier, dead-reckoned on the wrong yaw until its fixes were gated too, and was
    /// reset by the gated-fix guard (seen in `shoal bench` for the vehicles whose schedule
    /// starts with a fix, with 0.5).
    pub yaw_rad: f64,
    /// Surge and sway u, v (m/s). Default 0.5.
    pub velocity_mps: f64,
    /// Heave w (m/s). Default 0.2.
    pub heave_mps: f64,
    /// Yaw rate r (rad/s). Default 0.05.
    pub yaw_rate_radps: f64,
}

impl Default for InitialSigmas {
    fn default() -> Self {
        Self {
            horizontal_m: 10.0,
            position_from_fix: true,
            down_m: 2.0,
            yaw_rad: std::f64::consts::PI,
            velocity_mps: 0.5,
            heave_mps: 0.2,
            yaw_rate_radps: 0.05,
        }
    }
}

/// Chi-square thresholds on the squared Mahalanobis distance d^2 = nu^T S^-1 nu of the
/// innovation, per measurement kind. Defaults are the 99.9 % quantiles for the
/// measurement dimension (a consistent filter gates about 1 in 1000 good measurements).
/// `inf` disables one kind's gate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GateConfig {
    /// Master switch; false applies every finite measurement. Default true.
    pub enabled: bool,
    /// DVL velocity (3 dof). Default 16.266.
    pub dvl: f64,
    /// Gyro yaw rate (1 dof). Default 10.828.
    pub yaw_rate: f64,
    /// Heading (1 dof). Default 10.828.
    pub heading: f64,
    /// Depth (1 dof). Default 10.828.
    pub depth: f64,
    /// North/east position fix (2 dof). Default 13.816.
    pub position_2d: f64,
    /// North/east/down position fix (3 dof). Default 16.266.
    pub position_3d: f64,
}

impl Default for GateConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dvl: CHI2_999_3,
            yaw_rate: CHI2_999_1,
            heading: CHI2_999_1,
            depth: CHI2_999_1,
            position_2d: CHI2_999_2,
            position_3d: CHI2_999_3,
        }
    }
}

/// Divergence bounds on the covariance diagonal (besides non-finite or negative entries,
/// which always count as divergence).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DivergenceBounds {
    /// North, east, down variance (m^2). Default 1e6, i.e. (1 km)^2.
    pub max_position_var_m2: f64,
    /// u, v, w variance ((m/s)^2). Default 1e4, i.e. (100 m/s)^2.
    pub max_velocity_var_m2ps2: f64,
    /// Yaw and r variance (rad^2, (rad/s)^2). Default 1e4.
    pub max_angle_var_rad2: f64,
    /// Any model-specific state (index >= 8). Default 1e12.
    pub max_other_var: f64,
    /// Consecutive gated position fixes after which the filter counts as locked out (its
    /// covariance too small to accept the truth) and is reset to the next fix. Default 3:
    /// with 2 % outliers, three in a row happen once in 125 000 fixes. 0 disables it.
    pub max_consecutive_gated_fixes: u32,
}

impl Default for DivergenceBounds {
    fn default() -> Self {
        Self {
            max_position_var_m2: 1e6,
            max_velocity_var_m2ps2: 1e4,
            max_angle_var_rad2: 1e4,
            max_other_var: 1e12,
            max_consecutive_gated_fixes: 3,
        }
    }
}
