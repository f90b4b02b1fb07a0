//! From a read log to [`Metrics`] plus the series the plots draw.

use std::collections::BTreeMap;
use std::path::Path;

use shoal_protocol::{CoefficientStatus, ReadError, RunLog};

use crate::compute::{self, ErrorSample, Span, secs};
use crate::data::{VehicleLog, split_by_vehicle};
use crate::metrics::{
    CoefficientSummary, CoefficientValue, EstimatorStats, FleetModelMetrics, InputSummary,
    METRICS_SCHEMA, Metrics, ModelMetrics, VehicleMetrics, Window,
};

/// Why a log could not be analysed.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    /// The file could not be read, or is not MCAP.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// An MCAP file without a single decodable Shoal message.
    #[error("{0}")]
    NoShoalData(String),
    /// Writing the report failed.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file.
        path: String,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error("plot {path}: {message}")]
    Plot {
        /// The file.
        path: String,
        /// What the plotting library said.
        message: String,
    },
}

/// One vehicle's data and the series derived from it.
#[derive(Debug, Clone)]
pub struct VehicleAnalysis {
    /// The vehicle's data from the log.
    pub log: VehicleLog,
    /// Error series against truth by model (empty without truth).
    pub errors: BTreeMap<String, Vec<ErrorSample>>,
    /// DVL outages.
    pub outages: Vec<Span>,
}

/// The result of analysing one log.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// What goes into `metrics.json`.
    pub metrics: Metrics,
    /// Per vehicle, in the order of `metrics.vehicles`.
    pub vehicles: Vec<VehicleAnalysis>,
}

/// Reads and analyses the MCAP file at `path`.
pub fn analyze_file(path: impl AsRef<Path>) -> Result<Analysis, AnalysisError> {
    let path = path.as_ref();
    let log = RunLog::read(path)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string());
    analyze_log(&log, &name)
}

/// Analyses a log already in memory; `file` names it in messages and `metrics.json`.
pub fn analyze_log(log: &RunLog, file: &str) -> Result<Analysis, AnalysisError> {
    let s = &log.summary;
    let undecodable: u64 = s.undecodable.values().sum();
    if log.records.is_empty() {
        let mut msg = format!(
            "{file} holds no Shoal data: no message on a Shoal topic decoded. Shoal logs have \
             one channel per key, topics shoal/<fleet>/vehicles/<vehicle>/telemetry/<kind>, \
             .../truth, .../estimate/<model>, .../innovation/<model> (ros2msg schemas, CDR)"
        );
        if s.foreign_messages > 0 {
            msg.push_str(&format!(
                "; this file has {} messages on other topics",
                s.foreign_messages
            ));
        }
        if let Some((topic, n)) = s.undecodable.iter().next() {
            msg.push_str(&format!(
                "; {undecodable} messages on Shoal topics did not decode ({n} on {topic})"
            ));
        }
        if s.profile != "ros2" {
            msg.push_str(&format!(
                "; its MCAP profile is {:?}, not \"ros2\"",
                s.profile
            ));
        }
        if let Some(why) = &s.truncated {
            msg.push_str(&format!("; the file is truncated: {why}"));
        }
        return Err(AnalysisError::NoShoalData(msg));
    }

    let mut vehicles = Vec::new();
    let mut vehicle_metrics = Vec::new();
    for v in split_by_vehicle(log) {
        let (m, a) = analyze_vehicle(v);
        vehicle_metrics.push(m);
        vehicles.push(a);
    }
    let fleet = fleet_summary(&vehicle_metrics, &vehicles);
    let notes = notes(&vehicle_metrics, s.truncated.as_deref());
    Ok(Analysis {
        metrics: Metrics {
            schema: METRICS_SCHEMA.to_owned(),
            input: InputSummary {
                file: file.to_owned(),
                profile: s.profile.clone(),
                records: s.records,
                foreign_messages: s.foreign_messages,
                undecodable_messages: undecodable,
                truncated: s.truncated.clone(),
                metadata: s.metadata.keys().cloned().collect(),
            },
            notes,
            vehicles: vehicle_metrics,
            fleet,
        },
        vehicles,
    })
}

fn analyze_vehicle(v: VehicleLog) -> (VehicleMetrics, VehicleAnalysis) {
    let outages = compute::dvl_outages(&v.dvl);
    let mut errors = BTreeMap::new();
    let mut models = Vec::new();
    let mut names: Vec<&String> = v.estimates.keys().chain(v.innovations.keys()).collect();
    names.sort();
    names.dedup();
    for model in names {
        let est = v.estimates.get(model).map(Vec::as_slice).unwrap_or(&[]);
        let err = compute::error_series(&v.truth, est);
        let innovations = v.innovations.get(model).map(Vec::as_slice).unwrap_or(&[]);
        models.push(ModelMetrics {
            model: model.clone(),
            estimates: est.len() as u64,
            first_estimate_stamp_s: est.first().map(|e| secs(e.stamp_ns)),
            accuracy: compute::accuracy(&err, &outages, &v.fixes),
            nees: compute::nees_stats(&err),
            fix_residuals: compute::fix_residuals(&v.fixes, est),
            innovations: compute::innovation_stats(innovations),
        });
        if !err.is_empty() {
            errors.insert(model.clone(), err);
        }
    }
    let metrics = VehicleMetrics {
        fleet: v.fleet.clone(),
        vehicle: v.vehicle.clone(),
        course: v.reference.as_ref().map(|r| r.course.clone()),
        has_truth: !v.truth.is_empty(),
        truth_samples: v.truth.len() as u64,
        telemetry_messages: v.telemetry_messages,
        fixes: v.fixes.len() as u64,
        start_stamp_s: secs(v.time_origin_ns()),
        cross_track: v
            .reference
            .as_ref()
            .and_then(|r| compute::cross_track(&v.truth, r)),
        dvl_outages: outages
            .iter()
            .map(|s| Window {
                start_stamp_s: secs(s.start_ns),
                end_stamp_s: secs(s.end_ns),
                duration_s: secs(s.end_ns - s.start_ns),
            })
            .collect(),
        estimator_stats: v.stats.map(|s| EstimatorStats {
            stamp_s: secs(s.header.stamp_ns()),
            messages: s.messages,
            accepted: s.accepted,
            gated: s.gated,
            invalid: s.invalid,
            late_dropped: s.late_dropped,
            late_applied: s.late_applied,
            latency_p50_ms: s.latency_p50_ms,
            latency_p99_ms: s.latency_p99_ms,
        }),
        coefficients: coefficient_summary(&v),
        models,
    };
    (
        metrics,
        VehicleAnalysis {
            log: v,
            errors,
            outages,
        },
    )
}

fn status_name(status: u8) -> String {
    match CoefficientStatus::from_wire(status) {
        Ok(CoefficientStatus::Identified) => "identified",
        Ok(CoefficientStatus::NotExcited) => "not_excited",
        Ok(CoefficientStatus::Constrained) => "constrained",
        Err(_) => "unknown",
    }
    .to_owned()
}

fn coefficient_summary(v: &VehicleLog) -> Option<CoefficientSummary> {
    let (first, last) = (v.coefficients.first()?, v.coefficients.last()?);
    Some(CoefficientSummary {
        updates: v.coefficients.len() as u64,
        adopted: v.coefficients.iter().filter(|c| c.adopted).count() as u64,
        first_stamp_s: secs(first.header.stamp_ns()),
        last_stamp_s: secs(last.header.stamp_ns()),
        last: (0..last.names.len())
            .map(|i| CoefficientValue {
                name: last.names[i].clone(),
                value: last.values[i],
                std_dev: last.std_devs[i],
                status: status_name(last.status[i]),
            })
            .collect(),
    })
}

fn fleet_summary(
    metrics: &[VehicleMetrics],
    vehicles: &[VehicleAnalysis],
) -> Vec<FleetModelMetrics> {
    let mut by: BTreeMap<String, FleetModelMetrics> = BTreeMap::new();
    // Pooled sums of squares: (all, all count, outage, outage count).
    let mut sums: BTreeMap<String, (f64, u64, f64, u64)> = BTreeMap::new();
    for (vm, va) in metrics.iter().zip(vehicles) {
        for m in &vm.models {
            let f = by
                .entry(m.model.clone())
                .or_insert_with(|| FleetModelMetrics {
                    model: m.model.clone(),
                    vehicles: 0,
                    samples: 0,
                    rmse_horizontal_m: None,
                    outage_rmse_m: None,
                    max_error_m: None,
                    gated: 0,
                });
            f.vehicles += 1;
            f.gated += m.innovations.iter().map(|i| i.gated).sum::<u64>();
            let s = sums.entry(m.model.clone()).or_default();
            if let Some(errs) = va.errors.get(&m.model) {
                for e in errs {
                    s.0 += e.error_m * e.error_m;
                    s.1 += 1;
                    if va.outages.iter().any(|o| o.contains(e.stamp_ns)) {
                        s.2 += e.error_m * e.error_m;
                        s.3 += 1;
                    }
                }
            }
            if let Some(a) = &m.accuracy {
                f.max_error_m = Some(
                    f.max_error_m
                        .map_or(a.max_error_m, |x| x.max(a.max_error_m)),
                );
            }
        }
    }
    by.into_iter()
        .map(|(model, mut f)| {
            let s = sums[&model];
            f.samples = s.1;
            f.rmse_horizontal_m = (s.1 > 0).then(|| (s.0 / s.1 as f64).sqrt());
            f.outage_rmse_m = (s.3 > 0).then(|| (s.2 / s.3 as f64).sqrt());
            f
        })
        .collect()
}

fn notes(vehicles: &[VehicleMetrics], truncated: Option<&str>) -> Vec<String> {
    let mut notes = Vec::new();
    if let Some(why) = truncated {
        notes.push(format!(
            "the log is truncated ({why}): analysed up to the last complete chunk"
        ));
    }
    if vehicles.iter().all(|v| v.models.is_empty()) {
        notes.push(
            "no estimates or innovations in the log: only the truth and reference are \
             analysed (run the estimator, or `shoal replay`, to produce estimates)"
                .to_owned(),
        );
    }
    let without_truth: Vec<&str> = vehicles
        .iter()
        .filter(|v| !v.has_truth && !v.models.is_empty())
        .map(|v| v.vehicle.as_str())
        .collect();
    if !without_truth.is_empty() {
        notes.push(format!(
            "no ground truth for {}: accuracy and NEES are not computed; innovation \
             statistics, NIS and fix residuals are",
            without_truth.join(", ")
        ));
    }
    notes
}
