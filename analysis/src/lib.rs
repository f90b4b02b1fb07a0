//! # shoal-analysis: how good was each model, and where did it go wrong
//!
//! Offline analysis of a Shoal MCAP log (a `shoal sim` run, an estimator log, a replay, or
//! a log from real vehicles), behind `shoal analyze`. The log is read with
//! [`shoal_protocol::RunLog`] (truncated files up to the last complete chunk), split by
//! vehicle, and every model's estimates are scored:
//!
//! - **Accuracy** (needs ground truth): the error of each estimate is its horizontal
//!   distance from the truth at the estimate's stamp, the truth interpolated linearly
//!   between its samples. From these: horizontal RMSE, mean, median, 95th percentile,
//!   final and max error, per-axis MSE (the thesis' X-Kalman / Y-Kalman as north / east),
//!   and **windows**: each DVL outage (bottom lock lost, or DVL silent, for 1 s or more),
//!   and each **fix interval** (from a position fix's arrival to the next), whose
//!   least-squares error slope is the dead-reckoning error growth rate.
//! - **Cross-track** (needs truth and a reference path): distance of the true track from
//!   the reference polyline, whose mean is the thesis' "Total" (a property of guidance, not
//!   of a filter).
//! - **Consistency**: the NEES d' P^-1 d of the horizontal error with the estimate's own
//!   covariance, against chi-square(2) bounds; without truth, the filters' **innovations**
//!   (`shoal_msgs/Innovation`: y, S, NIS, gate verdict per measurement update) give NIS
//!   against chi-square(dim) bounds, normalised-innovation bias and spread, and gating
//!   counts per measurement kind, and position fixes give **fix residuals** against the
//!   a-priori estimate.
//!
//! Results are a [`Metrics`] document (`metrics.json`, stable field names, see
//! `docs/analysis.md`), CSV tables, a console table ([`summary_table`]) and plots
//! ([`write_report`]): trajectory map with reference, truth and every model at equal
//! aspect; error over time with outages shaded; coefficient convergence; innovation
//! histograms. Everything is deterministic: the same log gives the same bytes.
//!
//! ```no_run
//! let analysis = shoal_analysis::analyze_file("run.mcap")?;
//! print!("{}", shoal_analysis::summary_table(&analysis.metrics));
//! shoal_analysis::write_report(&analysis, "report".as_ref(), Default::default())?;
//! # Ok::<(), shoal_analysis::AnalysisError>(())
//! ```

mod analyze;
mod chi2;
mod compute;
mod data;
mod metrics;
mod plots;
mod report;

pub use analyze::{Analysis, AnalysisError, VehicleAnalysis, analyze_file, analyze_log};
pub use chi2::{chi2_bounds_95, chi2_mean_bounds_95, chi2_quantile};
pub use compute::{
    DVL_OUTAGE_MIN_NS, ErrorSample, FIX_RESIDUAL_MAX_AGE_NS, MAX_TRUTH_GAP_NS, Span, truth_at,
};
pub use data::{DvlPoint, EstimatePoint, FixPoint, TruthPoint, VehicleLog};
pub use metrics::{
    Accuracy, ChiSquareStats, CoefficientSummary, CoefficientValue, CrossTrack, EstimatorStats,
    FixResiduals, FleetModelMetrics, InnovationStats, InputSummary, METRICS_SCHEMA, Metrics,
    ModelMetrics, VehicleMetrics, Window, WindowErrors,
};
pub use report::{
    METRICS_CSV_COLUMNS, ReportFiles, ReportOptions, metrics_json, summary_table, write_report,
};
