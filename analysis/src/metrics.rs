//! The `metrics.json` document: a stable interface (field names documented in
//! `docs/analysis.md` and pinned by a golden test). Add fields, never rename or remove
//! them; bump [`METRICS_SCHEMA`] on an incompatible change. A value that cannot be
//! computed (no ground truth, too few samples) is `null`, never NaN.

use serde::{Deserialize, Serialize};

/// The `schema` field of every `metrics.json`.
pub const METRICS_SCHEMA: &str = "shoal-analysis/metrics/v1";

/// The whole document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Always [`METRICS_SCHEMA`].
    pub schema: String,
    /// What was read.
    pub input: InputSummary,
    /// Human-readable remarks: truncation, missing truth or estimates.
    pub notes: Vec<String>,
    /// One entry per (fleet, vehicle), sorted.
    pub vehicles: Vec<VehicleMetrics>,
    /// One entry per model over all vehicles, sorted by model.
    pub fleet: Vec<FleetModelMetrics>,
}

/// The log that was analysed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InputSummary {
    /// The file name (without directories, so reports do not depend on where they ran).
    pub file: String,
    /// MCAP profile (`ros2` for Shoal logs).
    pub profile: String,
    /// Shoal messages decoded.
    pub records: u64,
    /// Messages on topics that are not Shoal keys.
    pub foreign_messages: u64,
    /// Messages on Shoal keys whose payload did not decode.
    pub undecodable_messages: u64,
    /// `null` for a complete file; otherwise why reading stopped (everything before was
    /// analysed).
    pub truncated: Option<String>,
    /// Names of the metadata records (`shoal.sim`, `shoal.config`, ...).
    pub metadata: Vec<String>,
}

/// Everything about one vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleMetrics {
    /// Fleet id.
    pub fleet: String,
    /// Vehicle id.
    pub vehicle: String,
    /// Course name of the reference path, if one was logged.
    pub course: Option<String>,
    /// Whether the log has ground truth for this vehicle.
    pub has_truth: bool,
    /// Ground-truth samples.
    pub truth_samples: u64,
    /// Telemetry messages.
    pub telemetry_messages: u64,
    /// Position fixes received.
    pub fixes: u64,
    /// Stamp of the first time-stamped datum of the vehicle (s): the plots' time origin.
    pub start_stamp_s: f64,
    /// Mean, RMS and max distance of the truth from the reference path (thesis "Total"),
    /// `null` without truth or reference.
    pub cross_track: Option<CrossTrack>,
    /// DVL outages (bottom lock lost, or no DVL message for over 1 s).
    pub dvl_outages: Vec<Window>,
    /// The last per-vehicle estimator statistics in the log, `null` if none.
    pub estimator_stats: Option<EstimatorStats>,
    /// Identified coefficients, `null` if none were logged.
    pub coefficients: Option<CoefficientSummary>,
    /// One entry per model, sorted by model id.
    pub models: Vec<ModelMetrics>,
}

impl VehicleMetrics {
    /// The accuracy figures of `model`, when the log has ground truth for them.
    pub fn accuracy_of(&self, model: &str) -> Option<&Accuracy> {
        self.models
            .iter()
            .find(|m| m.model == model)
            .and_then(|m| m.accuracy.as_ref())
    }
}

/// A time window, by measurement stamp.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Window {
    /// Start stamp (s).
    pub start_stamp_s: f64,
    /// End stamp (s).
    pub end_stamp_s: f64,
    /// `end - start` (s).
    pub duration_s: f64,
}

/// Distance of the true track from the reference path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CrossTrack {
    /// Truth samples used.
    pub samples: u64,
    /// Mean horizontal distance to the path polyline (m): the thesis' "Total".
    pub mean_m: f64,
    /// Root mean square (m).
    pub rms_m: f64,
    /// Largest (m).
    pub max_m: f64,
}

/// Cumulative per-vehicle counters (`shoal_msgs/VehicleStatistics`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)] // same names and meaning as the message fields
pub struct EstimatorStats {
    pub stamp_s: f64,
    pub messages: u64,
    pub accepted: u64,
    pub gated: u64,
    pub invalid: u64,
    pub late_dropped: u64,
    pub late_applied: u64,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
}

/// The identified coefficients over the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoefficientSummary {
    /// Coefficient sets logged.
    pub updates: u64,
    /// Sets handed to the dynamic model.
    pub adopted: u64,
    /// Stamp of the first set (s).
    pub first_stamp_s: f64,
    /// Stamp of the last set (s).
    pub last_stamp_s: f64,
    /// The last set, in its order.
    pub last: Vec<CoefficientValue>,
}

/// One coefficient of the last set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoefficientValue {
    /// Name (`X_u`, ...).
    pub name: String,
    /// Value (SI).
    pub value: f64,
    /// One-sigma standard deviation (SI).
    pub std_dev: f64,
    /// `identified`, `not_excited` or `constrained`.
    pub status: String,
}

/// One model of one vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelMetrics {
    /// Model id (the `<model>` of the key).
    pub model: String,
    /// Estimates in the log (distinct stamps).
    pub estimates: u64,
    /// Stamp of the first estimate (s), `null` if none.
    pub first_estimate_stamp_s: Option<f64>,
    /// Accuracy against ground truth, `null` without truth.
    pub accuracy: Option<Accuracy>,
    /// Horizontal-position NEES against ground truth, `null` without truth.
    pub nees: Option<ChiSquareStats>,
    /// Fix residuals (fix minus the a-priori estimate): needs no truth.
    pub fix_residuals: Option<FixResiduals>,
    /// Innovation statistics per measurement kind (from `innovation/<model>` messages),
    /// sorted by kind.
    pub innovations: Vec<InnovationStats>,
}

/// Errors of one model against ground truth, evaluated at each estimate stamp with the
/// truth interpolated linearly (no extrapolation, gaps over 1 s skipped).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Accuracy {
    /// Error samples.
    pub samples: u64,
    /// Horizontal RMSE (m).
    pub rmse_horizontal_m: f64,
    /// Mean horizontal error (m).
    pub mean_error_m: f64,
    /// Median horizontal error (m).
    pub median_error_m: f64,
    /// 95th percentile of the horizontal error (m, linear interpolation).
    pub p95_error_m: f64,
    /// Largest horizontal error (m).
    pub max_error_m: f64,
    /// Its stamp (s).
    pub max_error_stamp_s: f64,
    /// Horizontal error of the last sample (m).
    pub final_error_m: f64,
    /// Mean squared north error (m^2): the thesis' "X-Kalman".
    pub mse_north_m2: f64,
    /// Mean squared east error (m^2): the thesis' "Y-Kalman".
    pub mse_east_m2: f64,
    /// RMS of the down error (m).
    pub rmse_down_m: f64,
    /// Horizontal RMSE over the samples inside DVL outages (m), `null` without outages.
    pub outage_rmse_m: Option<f64>,
    /// Mean over fix intervals of the error growth rate (m/s): dead reckoning between fixes.
    pub dead_reckoning_growth_rate_mps: Option<f64>,
    /// The same over the fix intervals that start inside a DVL outage (m/s).
    pub outage_dead_reckoning_growth_rate_mps: Option<f64>,
    /// One entry per DVL outage.
    pub outages: Vec<WindowErrors>,
    /// One entry per fix interval: from a fix's arrival to the next one's (or the end).
    pub fix_intervals: Vec<WindowErrors>,
}

/// Errors inside one window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WindowErrors {
    /// Window start stamp (s).
    pub start_stamp_s: f64,
    /// Window end stamp (s).
    pub end_stamp_s: f64,
    /// Error samples inside.
    pub samples: u64,
    /// Horizontal RMSE (m), `null` without samples.
    pub rmse_m: Option<f64>,
    /// Largest error (m).
    pub max_error_m: Option<f64>,
    /// Error of the first sample (m).
    pub start_error_m: Option<f64>,
    /// Error of the last sample (m).
    pub final_error_m: Option<f64>,
    /// Least-squares slope of the error against time (m/s), `null` under 2 samples.
    pub growth_rate_mps: Option<f64>,
}

/// A normalised squared statistic (NEES or NIS) against its chi-square distribution.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChiSquareStats {
    /// Degrees of freedom of one sample (the largest, when dimensions differ).
    pub dof: u64,
    /// Samples.
    pub samples: u64,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// 95 % bounds of the mean of `samples` independent samples (too tight for
    /// time-correlated samples: read with `fraction_inside_95`).
    pub mean_bound_low: f64,
    /// Upper bound of the mean.
    pub mean_bound_high: f64,
    /// Whether `mean` lies inside its bounds.
    pub mean_inside_bounds: bool,
    /// Two-sided 95 % bounds of a single sample.
    pub sample_bound_low: f64,
    /// Upper bound of a single sample.
    pub sample_bound_high: f64,
    /// Fraction of samples inside their 95 % bounds (about 0.95 when consistent).
    pub fraction_inside_95: f64,
    /// Fraction above the upper bound (over-confident filter when well above 0.025).
    pub fraction_above_95: f64,
}

/// Position-fix residuals: the fix minus the model's latest estimate at or before the fix
/// stamp that was logged before the fix arrived (so the fix is not in it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FixResiduals {
    /// Fixes with an a-priori estimate within 1 s.
    pub count: u64,
    /// RMS horizontal residual (m).
    pub rms_horizontal_m: f64,
    /// Mean horizontal residual (m).
    pub mean_horizontal_m: f64,
    /// Largest (m).
    pub max_horizontal_m: f64,
    /// Mean north residual (m): a bias shows here.
    pub mean_north_m: f64,
    /// Mean east residual (m).
    pub mean_east_m: f64,
    /// Residuals normalised by estimate plus fix covariance, r' (P + R)^-1 r (2 dof).
    pub normalized: Option<ChiSquareStats>,
}

/// Innovations of one measurement kind of one model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InnovationStats {
    /// `dvl`, `yaw_rate`, `heading`, `depth` or `position`.
    pub kind: String,
    /// Unit of the innovation elements.
    pub unit: String,
    /// Updates attempted.
    pub count: u64,
    /// Applied.
    pub accepted: u64,
    /// Rejected by the gate.
    pub gated: u64,
    /// `gated / count`.
    pub gated_fraction: f64,
    /// NIS over all updates (gated ones included: the gate is part of the consistency).
    pub nis: ChiSquareStats,
    /// Mean innovation per element (the kind's unit): a bias shows here.
    pub mean: Vec<f64>,
    /// RMS innovation per element.
    pub rms: Vec<f64>,
    /// Mean of y_i / sqrt(S_ii) per element (0 when unbiased).
    pub normalized_mean: Vec<f64>,
    /// Standard deviation of y_i / sqrt(S_ii) per element (1 when S is right).
    pub normalized_std: Vec<f64>,
}

/// One model over the whole fleet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetModelMetrics {
    /// Model id.
    pub model: String,
    /// Vehicles with estimates of this model.
    pub vehicles: u64,
    /// Error samples over all vehicles.
    pub samples: u64,
    /// Horizontal RMSE pooled over all samples of all vehicles (m), `null` without truth.
    pub rmse_horizontal_m: Option<f64>,
    /// Pooled RMSE inside DVL outages (m).
    pub outage_rmse_m: Option<f64>,
    /// Largest error of any vehicle (m).
    pub max_error_m: Option<f64>,
    /// Updates rejected by the gates, over all vehicles and kinds.
    pub gated: u64,
}
