//! `shoal analyze`: metrics against hand-computed values on a tiny synthetic log, the
//! golden list of `metrics.json` field names, the CLI on a simulated run with two filters
//! (report files, determinism, truncated, non-MCAP and foreign files), and an independent
//! recomputation of the RMSE in Python (`mcap` + `mcap-ros2-support`).

use crate::support;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use nalgebra::{SMatrix, SVector};
use shoal_agents::{CourseSpec, FleetConfig, FleetSim, SensorPreset, SimEvent, layout_fleet};
use shoal_analysis::{Metrics, analyze_file};
use shoal_estimator::layout::{IX_DOWN, IX_EAST, IX_NORTH, IX_U, IX_YAW};
use shoal_estimator::{
    DynamicConfig, DynamicModel, Ekf, EkfConfig, KinematicBiasModel, KinematicConfig, ProcessModel,
    UpdateOutcome, generalized_thrust, wrap_angle,
};
use shoal_protocol::{
    Coefficients, Covariance6, Dvl, Estimate, GroundTruth, Header, Id, Innovation, InnovationKind,
    LogOptions, McapLog, MsgHeader, Odometry, Point, Pose, PoseWithCovariance, PositionFix,
    Quaternion, ReferencePath, Telemetry, TelemetryKind, Time, VehicleDescription,
    VehicleStatistics, keys,
};

const S: u64 = 1_000_000_000;

fn ns(t_s: f64) -> u64 {
    (t_s * 1e9).round() as u64
}

fn id(s: &str) -> Id {
    Id::new(s).unwrap()
}

fn estimate(model: &str, stamp_ns: u64, ned: [f64; 3], var_m2: f64) -> Estimate {
    let mut cov = [0.0; 36];
    cov[0] = var_m2;
    cov[7] = var_m2;
    cov[14] = var_m2;
    cov[35] = 0.01;
    cov[21] = -1.0; // roll and pitch: not estimated
    cov[28] = -1.0;
    Estimate {
        header: MsgHeader::new(stamp_ns, 0),
        model: model.into(),
        odometry: Odometry {
            header: Header {
                stamp: Time::from_ns(stamp_ns),
                frame_id: "ned".into(),
            },
            child_frame_id: "v/base_link".into(),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point {
                        x: ned[0],
                        y: ned[1],
                        z: ned[2],
                    },
                    orientation: Quaternion::IDENTITY,
                },
                covariance: Covariance6(cov),
            },
            ..Default::default()
        },
        ..Default::default()
    }
}

fn truth(stamp_ns: u64, ned: [f64; 3]) -> GroundTruth {
    GroundTruth {
        header: MsgHeader::new(stamp_ns, 0),
        position_ned_m: Point {
            x: ned[0],
            y: ned[1],
            z: ned[2],
        },
        ..Default::default()
    }
}

fn fix(stamp_ns: u64, n: f64, e: f64, var_m2: f64) -> PositionFix {
    PositionFix {
        header: MsgHeader::new(stamp_ns, 0),
        source: 0,
        position_ned_m: Point { x: n, y: e, z: 5.0 },
        covariance_ned_m2: [var_m2, 0.0, 0.0, 0.0, var_m2, 0.0, 0.0, 0.0, var_m2],
    }
}

fn innovation(stamp_ns: u64, kind: InnovationKind, y: &[f64], var: f64, gated: bool) -> Innovation {
    let n = y.len();
    let mut s = vec![0.0; n * n];
    for i in 0..n {
        s[i * n + i] = var;
    }
    Innovation {
        header: MsgHeader::new(stamp_ns, 0),
        model: "a".into(),
        kind: kind.to_wire(),
        innovation: y.to_vec(),
        innovation_covariance: s,
        nis: y.iter().map(|v| v * v / var).sum(),
        gated,
    }
}

/// A message of the tiny log (a few dozen of them: size does not matter).
#[allow(clippy::large_enum_variant)]
enum Msg {
    Truth(GroundTruth),
    Dvl(Dvl),
    Fix(PositionFix),
    Estimate(Estimate),
    Innovation(Innovation),
}

/// The tiny log of the hand-computed test (values worked out in its comments).
///
/// Vehicle `v` (fleet `t`): reference path north along east = 0; truth at 1 Hz for
/// t = 0..10 s at (t, 1, 5), i.e. 1 m off the path; DVL every 0.5 s, bottom lock lost from
/// 4.0 s until 7.0 s; fixes stamped 1.5 s and 5.5 s arriving at 2.0 s and 6.0 s. Model `a`:
/// estimates with a known error, horizontal variance 0.25 m^2; innovations of two depth
/// and two position updates (one gated). Model `b`: innovations only. Vehicle `nv`: no truth.
fn write_tiny_log(path: &Path) {
    let (f, v, nv) = (id("t"), id("v"), id("nv"));
    let mut log = McapLog::create(path, LogOptions::default()).unwrap();
    log.write_metadata("shoal.test", BTreeMap::from([("k".into(), "v".into())]))
        .unwrap();
    let reference = ReferencePath {
        header: MsgHeader::new(0, 0),
        course: "line".into(),
        north_m: vec![0.0, 100.0],
        east_m: vec![0.0, 0.0],
        down_m: vec![5.0, 5.0],
    };
    log.write(&keys::reference(&f, &v), 0, 0, &reference)
        .unwrap();
    // (stamp s, north error m, east error m) of model a's estimates.
    let errors: [(f64, f64, f64); 11] = [
        (0.5, 0.4, 0.0),
        (1.0, 0.0, 0.5),
        (2.0, 0.0, 0.1),
        (3.0, 0.0, 0.2),
        (4.0, 0.0, 0.3),
        (5.0, 0.0, 0.6),
        (6.0, 0.0, 0.2),
        (7.0, 0.0, 0.4),
        (8.0, 0.0, 0.6),
        (9.0, 0.0, 0.8),
        (10.0, 0.0, 1.0),
    ];
    // (log time, topic, stamp, message), written in log-time order below.
    let mut events: Vec<(u64, String, u64, Msg)> = Vec::new();
    for k in 0..=10u64 {
        let t = k * S;
        let m = Msg::Truth(truth(t, [k as f64, 1.0, 5.0]));
        events.push((t, keys::truth(&f, &v), t, m));
    }
    let dvl_key = keys::telemetry(&f, &v, TelemetryKind::Dvl);
    for k in 0..=20u64 {
        let t = k * S / 2;
        let dvl = Dvl {
            header: MsgHeader::new(t, k as u32),
            bottom_lock: !(8..14).contains(&k), // lost at 4.0 s, back at 7.0 s
            velocity_sigma_mps: 0.01,
            ..Default::default()
        };
        events.push((t, dvl_key.clone(), t, Msg::Dvl(dvl)));
    }
    let fix_key = keys::telemetry(&f, &v, TelemetryKind::Fix);
    for (stamp, arrival, n, e) in [(1.5, 2.0, 1.3, 1.9), (5.5, 6.0, 5.6, 0.8)] {
        let m = Msg::Fix(fix(ns(stamp), n, e, 0.25));
        events.push((ns(arrival), fix_key.clone(), ns(stamp), m));
    }
    let est_key = keys::estimate(&f, &v, &id("a"));
    for (t_s, dn, de) in errors {
        // Logged 0.1 s after their stamp, as a live estimator would.
        let log_t = ns(t_s + 0.1);
        if t_s == 3.0 {
            // A first estimate for the same stamp, superseded by the next one.
            let stale = estimate("a", ns(t_s), [50.0, 50.0, 5.0], 0.25);
            events.push((log_t, est_key.clone(), ns(t_s), Msg::Estimate(stale)));
        }
        let e = estimate("a", ns(t_s), [t_s + dn, 1.0 + de, 5.0], 0.25);
        events.push((log_t, est_key.clone(), ns(t_s), Msg::Estimate(e)));
    }
    // After the truth ends: no error sample.
    let late = estimate("a", ns(10.5), [0.0; 3], 0.25);
    events.push((ns(10.6), est_key.clone(), ns(10.5), Msg::Estimate(late)));
    for (t_s, kind, y, var, gated) in [
        (1.0, InnovationKind::Depth, vec![0.1], 0.04, false),
        (2.0, InnovationKind::Depth, vec![-0.2], 0.04, false),
        (1.5, InnovationKind::Position, vec![0.3, 0.4], 0.5, false),
        (5.5, InnovationKind::Position, vec![3.0, 4.0], 0.5, true),
    ] {
        let m = innovation(ns(t_s), kind, &y, var, gated);
        let mut b = m.clone();
        b.model = "b".into();
        let (ka, kb) = (
            keys::innovation(&f, &v, &id("a")),
            keys::innovation(&f, &v, &id("b")),
        );
        events.push((ns(t_s + 0.6), ka, ns(t_s), Msg::Innovation(m)));
        events.push((ns(t_s + 0.6), kb, ns(t_s), Msg::Innovation(b)));
    }
    // Stable: equal log times keep the order above.
    events.sort_by_key(|e| e.0);
    for (log_t, topic, stamp, m) in &events {
        match m {
            Msg::Truth(m) => log.write(topic, *log_t, *stamp, m),
            Msg::Dvl(m) => log.write(topic, *log_t, *stamp, m),
            Msg::Fix(m) => log.write(topic, *log_t, *stamp, m),
            Msg::Estimate(m) => log.write(topic, *log_t, *stamp, m),
            Msg::Innovation(m) => log.write(topic, *log_t, *stamp, m),
        }
        .unwrap();
    }
    let coefficients = |t: u64, x_u: f64, adopted: bool| Coefficients {
        header: MsgHeader::new(t, 0),
        names: vec!["X_u".into(), "N_r".into()],
        values: vec![x_u, -200.0],
        std_devs: vec![10.0, 5.0],
        status: vec![0, 1],
        window_rows: 100,
        adopted,
    };
    log.write(
        &keys::coefficients(&f, &v),
        5 * S,
        5 * S,
        &coefficients(5 * S, -50.0, false),
    )
    .unwrap();
    log.write(
        &keys::coefficients(&f, &v),
        10 * S,
        10 * S,
        &coefficients(10 * S, -70.0, true),
    )
    .unwrap();
    let stats = VehicleStatistics {
        header: MsgHeader::new(10 * S, 0),
        messages: 40,
        accepted: 30,
        gated: 1,
        invalid: 0,
        late_dropped: 0,
        late_applied: 2,
        latency_p50_ms: 1.5,
        latency_p99_ms: 4.0,
        ..Default::default()
    };
    log.write(&keys::vehicle_stats(&f, &v), 10 * S, 10 * S, &stats)
        .unwrap();
    // Vehicle nv: one estimate and one fix, no truth.
    log.write(
        &keys::estimate(&f, &nv, &id("a")),
        S,
        S,
        &estimate("a", S, [10.0, 10.0, 5.0], 1.0),
    )
    .unwrap();
    let key = keys::telemetry(&f, &nv, TelemetryKind::Fix);
    log.write(&key, 2 * S, ns(1.5), &fix(ns(1.5), 11.0, 10.0, 1.0))
        .unwrap();
    log.finish().unwrap();
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * b.abs().max(1.0)
}

macro_rules! assert_close {
    ($a:expr, $b:expr) => {
        assert!(close($a, $b), "{} = {} != {}", stringify!($a), $a, $b)
    };
}

#[test]
fn metrics_match_hand_computed_values_on_a_tiny_log() {
    let dir = support::temp_dir("analyze-tiny");
    let path = dir.join("tiny.mcap");
    write_tiny_log(&path);
    let m = analyze_file(&path).unwrap().metrics;
    assert_eq!(m.input.file, "tiny.mcap");
    assert_eq!(m.input.truncated, None);
    assert_eq!(m.input.metadata, vec!["shoal.test"]);
    let names: Vec<(&str, &str)> = m
        .vehicles
        .iter()
        .map(|v| (v.fleet.as_str(), v.vehicle.as_str()))
        .collect();
    assert_eq!(names, vec![("t", "nv"), ("t", "v")]);
    let v = &m.vehicles[1];
    assert!(v.has_truth);
    assert_eq!(v.truth_samples, 11);
    assert_eq!(v.course.as_deref(), Some("line"));
    assert_eq!(v.fixes, 2);

    // Truth is 1 m east of the path all along: cross-track 1 m.
    let xt = v.cross_track.unwrap();
    assert_eq!(xt.samples, 11);
    assert_close!(xt.mean_m, 1.0);
    assert_close!(xt.max_m, 1.0);

    // DVL lost at 4.0 s, regained at 7.0 s.
    assert_eq!(v.dvl_outages.len(), 1);
    assert_close!(v.dvl_outages[0].start_stamp_s, 4.0);
    assert_close!(v.dvl_outages[0].end_stamp_s, 7.0);
    assert_close!(v.dvl_outages[0].duration_s, 3.0);

    let a = &v.models[0];
    assert_eq!(a.model, "a");
    // 12 distinct stamps (the duplicate at 3 s counts once); 10.5 s is past the truth.
    assert_eq!(a.estimates, 12);
    let acc = a.accuracy.as_ref().unwrap();
    // Errors: 0.4 (at 0.5 s, truth interpolated), 0.5, 0.1, 0.2, 0.3, 0.6, 0.2, 0.4, 0.6,
    // 0.8, 1.0: sum of squares 3.11, sum 5.1, north part 0.16.
    assert_eq!(acc.samples, 11);
    assert_close!(acc.rmse_horizontal_m, (3.11f64 / 11.0).sqrt());
    assert_close!(acc.mean_error_m, 5.1 / 11.0);
    assert_close!(acc.median_error_m, 0.4);
    assert_close!(acc.max_error_m, 1.0);
    assert_close!(acc.max_error_stamp_s, 10.0);
    assert_close!(acc.final_error_m, 1.0);
    assert_close!(acc.mse_north_m2, 0.16 / 11.0);
    assert_close!(acc.mse_east_m2, 2.95 / 11.0);
    assert_close!(acc.rmse_down_m, 0.0);
    // Outage [4, 7): samples at 4, 5, 6 s: 0.3, 0.6, 0.2.
    assert_close!(acc.outage_rmse_m.unwrap(), (0.49f64 / 3.0).sqrt());
    let o = &acc.outages[0];
    assert_eq!(o.samples, 3);
    assert_close!(o.growth_rate_mps.unwrap(), -0.05);
    assert_close!(o.start_error_m.unwrap(), 0.3);
    assert_close!(o.final_error_m.unwrap(), 0.2);
    // Fix intervals by arrival: [2, 6) with 0.1, 0.2, 0.3, 0.6 (slope 0.16 m/s) and
    // [6, 10] with 0.2 .. 1.0 (slope 0.2 m/s); the second starts inside the outage.
    assert_eq!(acc.fix_intervals.len(), 2);
    let (i1, i2) = (&acc.fix_intervals[0], &acc.fix_intervals[1]);
    assert_eq!((i1.samples, i2.samples), (4, 5));
    assert_close!(i1.rmse_m.unwrap(), 0.125f64.sqrt());
    assert_close!(i1.growth_rate_mps.unwrap(), 0.16);
    assert_close!(i2.rmse_m.unwrap(), 0.44f64.sqrt());
    assert_close!(i2.growth_rate_mps.unwrap(), 0.2);
    assert_close!(i2.end_stamp_s, 10.0);
    assert_close!(acc.dead_reckoning_growth_rate_mps.unwrap(), 0.18);
    assert_close!(acc.outage_dead_reckoning_growth_rate_mps.unwrap(), 0.2);

    // NEES = e^2 / 0.25 per sample: mean 4 * 3.11 / 11.
    let nees = a.nees.unwrap();
    assert_eq!((nees.dof, nees.samples), (2, 11));
    assert_close!(nees.mean, 4.0 * 3.11 / 11.0);
    let (lo, hi) = shoal_analysis::chi2_mean_bounds_95(22.0, 11);
    assert_close!(nees.mean_bound_low, lo);
    assert_close!(nees.mean_bound_high, hi);
    assert!(nees.mean_inside_bounds);
    // Per-sample bounds [0.0506, 7.378]: 4 e^2 below 0.0506 only for e = 0.1 (0.04).
    assert_close!(nees.fraction_inside_95, 10.0 / 11.0);
    assert_close!(nees.fraction_above_95, 0.0);

    // Fix residuals against the estimates at 1 s and 5 s (logged before the fixes
    // arrived): (0.3, 0.4) and (0.6, -0.8).
    let fr = a.fix_residuals.unwrap();
    assert_eq!(fr.count, 2);
    assert_close!(fr.rms_horizontal_m, 0.625f64.sqrt());
    assert_close!(fr.mean_horizontal_m, 0.75);
    assert_close!(fr.max_horizontal_m, 1.0);
    assert_close!(fr.mean_north_m, 0.45);
    assert_close!(fr.mean_east_m, -0.2);
    // Normalised by 0.25 + 0.25 m^2 per axis: 0.5 and 2.0.
    assert_close!(fr.normalized.unwrap().mean, 1.25);

    // Innovations: depth first (kind order), then position.
    let kinds: Vec<&str> = a.innovations.iter().map(|i| i.kind.as_str()).collect();
    assert_eq!(kinds, vec!["depth", "position"]);
    let depth = &a.innovations[0];
    assert_eq!((depth.count, depth.accepted, depth.gated), (2, 2, 0));
    assert_eq!(depth.unit, "m");
    assert_close!(depth.nis.mean, 0.625);
    assert_eq!(depth.nis.dof, 1);
    assert_close!(depth.mean[0], -0.05);
    assert_close!(depth.normalized_mean[0], -0.25);
    // Sample standard deviation of (0.5, -1.0).
    assert_close!(depth.normalized_std[0], (1.125f64).sqrt());
    let pos = &a.innovations[1];
    assert_eq!((pos.count, pos.gated), (2, 1));
    assert_close!(pos.gated_fraction, 0.5);
    assert_close!(pos.nis.mean, 25.25);
    assert_close!(pos.nis.fraction_above_95, 0.5);
    assert_eq!(pos.mean.len(), 2);

    // Model b: innovations only.
    let b = &v.models[1];
    assert_eq!(b.model, "b");
    assert_eq!(b.estimates, 0);
    assert!(b.accuracy.is_none() && b.nees.is_none() && b.fix_residuals.is_none());
    assert_eq!(b.innovations.len(), 2);

    let stats = v.estimator_stats.unwrap();
    assert_eq!((stats.gated, stats.late_applied), (1, 2));
    let c = v.coefficients.as_ref().unwrap();
    assert_eq!((c.updates, c.adopted), (2, 1));
    assert_eq!(c.last[0].name, "X_u");
    assert_close!(c.last[0].value, -70.0);
    assert_eq!(c.last[1].status, "not_excited");

    // Vehicle nv has no truth: no accuracy, but fix residuals (11 - 10, 10 - 10).
    let nv = &m.vehicles[0];
    assert!(!nv.has_truth);
    assert!(nv.cross_track.is_none());
    let na = &nv.models[0];
    assert!(na.accuracy.is_none() && na.nees.is_none());
    assert_close!(na.fix_residuals.unwrap().rms_horizontal_m, 1.0);
    assert!(
        m.notes.iter().any(|n| n.contains("no ground truth for nv")),
        "{:?}",
        m.notes
    );

    // Fleet summary pools vehicles: only v has truth.
    let fa = m.fleet.iter().find(|f| f.model == "a").unwrap();
    assert_eq!((fa.vehicles, fa.samples), (2, 11));
    assert_close!(fa.rmse_horizontal_m.unwrap(), (3.11f64 / 11.0).sqrt());
    assert_eq!(fa.gated, 1);
}

/// Every key path of a JSON document; array elements collapse to `[]`.
fn key_paths(v: &serde_json::Value, prefix: &str, out: &mut BTreeSet<String>) {
    match v {
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                out.insert(p.clone());
                key_paths(v, &p, out);
            }
        }
        serde_json::Value::Array(items) => {
            for item in items {
                key_paths(item, &format!("{prefix}[]"), out);
            }
        }
        _ => {}
    }
}

/// The documented field names of metrics.json (docs/analysis.md). A change here is a
/// change of a stable interface: add fields, never rename or remove them.
const GOLDEN_FIELDS: &str = "
fleet fleet[].gated fleet[].max_error_m fleet[].model fleet[].outage_rmse_m
fleet[].rmse_horizontal_m fleet[].samples fleet[].vehicles
input input.file input.foreign_messages input.metadata input.profile input.records
input.truncated input.undecodable_messages
notes schema vehicles
vehicles[].coefficients vehicles[].coefficients.adopted vehicles[].coefficients.first_stamp_s
vehicles[].coefficients.last vehicles[].coefficients.last[].name
vehicles[].coefficients.last[].status vehicles[].coefficients.last[].std_dev
vehicles[].coefficients.last[].value vehicles[].coefficients.last_stamp_s
vehicles[].coefficients.updates
vehicles[].course
vehicles[].cross_track vehicles[].cross_track.max_m vehicles[].cross_track.mean_m
vehicles[].cross_track.rms_m vehicles[].cross_track.samples
vehicles[].dvl_outages vehicles[].dvl_outages[].duration_s vehicles[].dvl_outages[].end_stamp_s
vehicles[].dvl_outages[].start_stamp_s
vehicles[].estimator_stats vehicles[].estimator_stats.accepted vehicles[].estimator_stats.gated
vehicles[].estimator_stats.invalid vehicles[].estimator_stats.late_applied
vehicles[].estimator_stats.late_dropped vehicles[].estimator_stats.latency_p50_ms
vehicles[].estimator_stats.latency_p99_ms vehicles[].estimator_stats.messages
vehicles[].estimator_stats.stamp_s
vehicles[].fixes vehicles[].fleet vehicles[].has_truth
vehicles[].models
vehicles[].models[].accuracy
vehicles[].models[].accuracy.dead_reckoning_growth_rate_mps
vehicles[].models[].accuracy.final_error_m
vehicles[].models[].accuracy.fix_intervals
vehicles[].models[].accuracy.fix_intervals[].end_stamp_s
vehicles[].models[].accuracy.fix_intervals[].final_error_m
vehicles[].models[].accuracy.fix_intervals[].growth_rate_mps
vehicles[].models[].accuracy.fix_intervals[].max_error_m
vehicles[].models[].accuracy.fix_intervals[].rmse_m
vehicles[].models[].accuracy.fix_intervals[].samples
vehicles[].models[].accuracy.fix_intervals[].start_error_m
vehicles[].models[].accuracy.fix_intervals[].start_stamp_s
vehicles[].models[].accuracy.max_error_m vehicles[].models[].accuracy.max_error_stamp_s
vehicles[].models[].accuracy.mean_error_m vehicles[].models[].accuracy.median_error_m
vehicles[].models[].accuracy.mse_east_m2 vehicles[].models[].accuracy.mse_north_m2
vehicles[].models[].accuracy.outage_dead_reckoning_growth_rate_mps
vehicles[].models[].accuracy.outage_rmse_m
vehicles[].models[].accuracy.outages
vehicles[].models[].accuracy.outages[].end_stamp_s
vehicles[].models[].accuracy.outages[].final_error_m
vehicles[].models[].accuracy.outages[].growth_rate_mps
vehicles[].models[].accuracy.outages[].max_error_m
vehicles[].models[].accuracy.outages[].rmse_m
vehicles[].models[].accuracy.outages[].samples
vehicles[].models[].accuracy.outages[].start_error_m
vehicles[].models[].accuracy.outages[].start_stamp_s
vehicles[].models[].accuracy.p95_error_m vehicles[].models[].accuracy.rmse_down_m
vehicles[].models[].accuracy.rmse_horizontal_m vehicles[].models[].accuracy.samples
vehicles[].models[].estimates vehicles[].models[].first_estimate_stamp_s
vehicles[].models[].fix_residuals vehicles[].models[].fix_residuals.count
vehicles[].models[].fix_residuals.max_horizontal_m
vehicles[].models[].fix_residuals.mean_east_m
vehicles[].models[].fix_residuals.mean_horizontal_m
vehicles[].models[].fix_residuals.mean_north_m
vehicles[].models[].fix_residuals.normalized
vehicles[].models[].fix_residuals.normalized.dof
vehicles[].models[].fix_residuals.normalized.fraction_above_95
vehicles[].models[].fix_residuals.normalized.fraction_inside_95
vehicles[].models[].fix_residuals.normalized.mean
vehicles[].models[].fix_residuals.normalized.mean_bound_high
vehicles[].models[].fix_residuals.normalized.mean_bound_low
vehicles[].models[].fix_residuals.normalized.mean_inside_bounds
vehicles[].models[].fix_residuals.normalized.median
vehicles[].models[].fix_residuals.normalized.sample_bound_high
vehicles[].models[].fix_residuals.normalized.sample_bound_low
vehicles[].models[].fix_residuals.normalized.samples
vehicles[].models[].fix_residuals.rms_horizontal_m
vehicles[].models[].innovations
vehicles[].models[].innovations[].accepted vehicles[].models[].innovations[].count
vehicles[].models[].innovations[].gated vehicles[].models[].innovations[].gated_fraction
vehicles[].models[].innovations[].kind vehicles[].models[].innovations[].mean
vehicles[].models[].innovations[].nis
vehicles[].models[].innovations[].nis.dof
vehicles[].models[].innovations[].nis.fraction_above_95
vehicles[].models[].innovations[].nis.fraction_inside_95
vehicles[].models[].innovations[].nis.mean
vehicles[].models[].innovations[].nis.mean_bound_high
vehicles[].models[].innovations[].nis.mean_bound_low
vehicles[].models[].innovations[].nis.mean_inside_bounds
vehicles[].models[].innovations[].nis.median
vehicles[].models[].innovations[].nis.sample_bound_high
vehicles[].models[].innovations[].nis.sample_bound_low
vehicles[].models[].innovations[].nis.samples
vehicles[].models[].innovations[].normalized_mean
vehicles[].models[].innovations[].normalized_std
vehicles[].models[].innovations[].rms vehicles[].models[].innovations[].unit
vehicles[].models[].model
vehicles[].models[].nees vehicles[].models[].nees.dof vehicles[].models[].nees.fraction_above_95
vehicles[].models[].nees.fraction_inside_95 vehicles[].models[].nees.mean
vehicles[].models[].nees.mean_bound_high vehicles[].models[].nees.mean_bound_low
vehicles[].models[].nees.mean_inside_bounds vehicles[].models[].nees.median
vehicles[].models[].nees.sample_bound_high vehicles[].models[].nees.sample_bound_low
vehicles[].models[].nees.samples
vehicles[].start_stamp_s vehicles[].telemetry_messages vehicles[].truth_samples
vehicles[].vehicle
";

#[test]
fn metrics_json_field_names_are_the_documented_ones() {
    let dir = support::temp_dir("analyze-golden");
    let path = dir.join("tiny.mcap");
    write_tiny_log(&path);
    let analysis = analyze_file(&path).unwrap();
    let text = shoal_analysis::metrics_json(&analysis.metrics);
    let value: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(value["schema"], "shoal-analysis/metrics/v1");
    let mut found = BTreeSet::new();
    key_paths(&value, "", &mut found);
    let golden: BTreeSet<String> = GOLDEN_FIELDS.split_whitespace().map(String::from).collect();
    let missing: Vec<&String> = golden.difference(&found).collect();
    let extra: Vec<&String> = found.difference(&golden).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "metrics.json fields changed (update docs/analysis.md and this list together)\n\
         missing: {missing:?}\nnew: {extra:?}"
    );
    // Every documented field is named in docs/analysis.md.
    let doc = std::fs::read_to_string(support::repo_root().join("docs/analysis.md")).unwrap();
    for path in &golden {
        let leaf = path.rsplit(['.', ']']).next().unwrap();
        assert!(
            doc.contains(&format!("`{leaf}`")),
            "docs/analysis.md does not document `{leaf}`"
        );
    }
    // And it parses back into the typed document (floats may differ in the last bit:
    // serde_json's default float parsing is not exact, its printing is).
    let back: Metrics = serde_json::from_str(&text).unwrap();
    assert_eq!(back.vehicles.len(), analysis.metrics.vehicles.len());
    assert_eq!(back.input, analysis.metrics.input);
}

// ---------------------------------------------------------------------------------------
// A simulated run with two filters (the CLI tests and the Python cross-check)
// ---------------------------------------------------------------------------------------

/// What the test needs from a filter, whatever its state size.
trait Filter {
    fn predict_to(&mut self, stamp_ns: u64);
    fn apply(&mut self, msg: &Telemetry) -> UpdateOutcome;
    fn initialised(&self) -> bool;
    fn x(&self, i: usize) -> f64;
    fn p(&self, i: usize, j: usize) -> f64;
}

impl<M: ProcessModel<N>, const N: usize> Filter for Ekf<M, N> {
    fn predict_to(&mut self, stamp_ns: u64) {
        Ekf::predict_to(self, stamp_ns);
    }
    fn apply(&mut self, msg: &Telemetry) -> UpdateOutcome {
        self.apply_telemetry(msg)
    }
    fn initialised(&self) -> bool {
        self.is_initialised()
    }
    fn x(&self, i: usize) -> f64 {
        let x: &SVector<f64, N> = self.state();
        x[i]
    }
    fn p(&self, i: usize, j: usize) -> f64 {
        let p: &SMatrix<f64, N, N> = self.covariance();
        p[(i, j)]
    }
}

/// The innovation of a DVL, heading or depth message against the filter's prior (the
/// test's stand-in for the service's own Innovation messages): y = z - h(x),
/// S = H P H' + R with H selecting states.
fn prior_innovation(
    f: &dyn Filter,
    msg: &Telemetry,
) -> Option<(InnovationKind, Vec<f64>, Vec<f64>)> {
    let (kind, idx, z, sigma): (_, Vec<usize>, Vec<f64>, f64) = match msg {
        Telemetry::Dvl(d) if d.bottom_lock => {
            let v = &d.velocity_body_mps;
            (
                InnovationKind::Dvl,
                vec![IX_U, IX_U + 1, IX_U + 2],
                vec![v.x, v.y, v.z],
                d.velocity_sigma_mps,
            )
        }
        Telemetry::Heading(h) => (
            InnovationKind::Heading,
            vec![IX_YAW],
            vec![h.yaw_rad],
            h.yaw_sigma_rad,
        ),
        Telemetry::Depth(d) => (
            InnovationKind::Depth,
            vec![IX_DOWN],
            vec![d.depth_m],
            d.depth_sigma_m,
        ),
        _ => return None,
    };
    let n = idx.len();
    let mut y: Vec<f64> = idx.iter().zip(&z).map(|(&i, z)| z - f.x(i)).collect();
    if kind == InnovationKind::Heading {
        y[0] = wrap_angle(y[0]);
    }
    let mut s = vec![0.0; n * n];
    for (a, &i) in idx.iter().enumerate() {
        for (b, &j) in idx.iter().enumerate() {
            s[a * n + b] = f.p(i, j) + if a == b { sigma * sigma } else { 0.0 };
        }
    }
    Some((kind, y, s))
}

fn nis(y: &[f64], s: &[f64]) -> f64 {
    let n = y.len();
    let s = nalgebra::DMatrix::from_row_slice(n, n, s);
    let y = nalgebra::DVector::from_column_slice(y);
    s.cholesky().map(|c| y.dot(&c.solve(&y))).unwrap_or(0.0)
}

/// Simulates two vehicles on BE1 in the dvl-outage scenario for `seconds` and logs their
/// telemetry, truth and reference with the estimates (10 Hz, at each truth stamp) and
/// innovations of a kinematic (bias-estimating) and a dynamic EKF, synthetic coefficient
/// sets converging over the run (vehicle 1 only: the plot needs data, identification is not
/// what is tested) and final per-vehicle statistics.
fn write_sim_log(path: &Path, seconds: u64) {
    let scenario = SensorPreset::DvlOutage;
    let desc = VehicleDescription::builtin_or_file("rexrov").unwrap();
    let vehicles = layout_fleet("rov", 2, &[CourseSpec::Be1], scenario).unwrap();
    let mut sim = FleetSim::new(&FleetConfig::new(vehicles, scenario, 11, desc.clone())).unwrap();
    let fleet = id("sim");
    let ids = sim.ids().to_vec();
    let models = [id("dynamic"), id("kinematic")];
    let mut filters: Vec<Vec<Box<dyn Filter>>> = ids
        .iter()
        .map(|_| {
            let kin = Ekf::new(
                KinematicBiasModel::new(&desc.sensors.imu, &KinematicConfig::default()).unwrap(),
                EkfConfig::default(),
            )
            .unwrap();
            let mut dynamic = Ekf::new(
                DynamicModel::new(&desc, &DynamicConfig::default()).unwrap(),
                EkfConfig::default(),
            )
            .unwrap();
            let d = desc.clone();
            dynamic.set_thrust_fn(Box::new(move |cmds| generalized_thrust(&d, cmds)));
            vec![Box::new(dynamic) as Box<dyn Filter>, Box::new(kin)]
        })
        .collect();
    let mut log = McapLog::create(path, LogOptions::default()).unwrap();
    log.write_metadata("shoal.test", BTreeMap::from([("seed".into(), "11".into())]))
        .unwrap();
    for (i, p) in sim.reference_paths() {
        log.write(&keys::reference(&fleet, &ids[i]), 0, 0, p)
            .unwrap();
    }
    let mut seq = vec![[0u32; 2]; ids.len()];
    let mut accepted = vec![0u64; ids.len()];
    let mut gated = vec![0u64; ids.len()];
    let mut out = Vec::new();
    while sim.now_ns() < seconds * S {
        out.clear();
        sim.step(&mut out);
        for e in &out {
            let v = e.vehicle;
            match &e.event {
                SimEvent::Telemetry(msg) => {
                    let key = keys::telemetry(&fleet, &ids[v], msg.kind());
                    let stamp = msg.stamp_ns();
                    match msg {
                        Telemetry::Imu(m) => log.write(&key, e.arrival_ns, stamp, m),
                        Telemetry::Dvl(m) => log.write(&key, e.arrival_ns, stamp, m),
                        Telemetry::Depth(m) => log.write(&key, e.arrival_ns, stamp, m),
                        Telemetry::Heading(m) => log.write(&key, e.arrival_ns, stamp, m),
                        Telemetry::Fix(m) => log.write(&key, e.arrival_ns, stamp, m),
                        Telemetry::Thrusters(m) => log.write(&key, e.arrival_ns, stamp, m),
                    }
                    .unwrap();
                    for (k, f) in filters[v].iter_mut().enumerate() {
                        let prior = if f.initialised() {
                            f.predict_to(stamp);
                            prior_innovation(f.as_ref(), msg)
                        } else {
                            None
                        };
                        let outcome = f.apply(msg);
                        if k == 0 {
                            match outcome {
                                UpdateOutcome::Accepted => accepted[v] += 1,
                                UpdateOutcome::Gated => gated[v] += 1,
                                _ => {}
                            }
                        }
                        let Some((kind, y, s)) = prior else {
                            continue;
                        };
                        if !matches!(outcome, UpdateOutcome::Accepted | UpdateOutcome::Gated) {
                            continue;
                        }
                        let m = Innovation {
                            header: MsgHeader::new(stamp, seq[v][k]),
                            model: models[k].to_string(),
                            kind: kind.to_wire(),
                            nis: nis(&y, &s),
                            innovation: y,
                            innovation_covariance: s,
                            gated: outcome == UpdateOutcome::Gated,
                        };
                        seq[v][k] += 1;
                        let key = keys::innovation(&fleet, &ids[v], &models[k]);
                        log.write(&key, e.arrival_ns, stamp, &m).unwrap();
                    }
                }
                SimEvent::Truth(t) => {
                    let stamp = t.header.stamp_ns();
                    log.write(&keys::truth(&fleet, &ids[v]), e.arrival_ns, stamp, t)
                        .unwrap();
                    for (k, f) in filters[v].iter_mut().enumerate() {
                        if !f.initialised() {
                            continue;
                        }
                        f.predict_to(stamp);
                        let mut est = estimate(
                            models[k].as_str(),
                            stamp,
                            [f.x(IX_NORTH), f.x(IX_EAST), f.x(IX_DOWN)],
                            0.0,
                        );
                        let c = &mut est.odometry.pose.covariance.0;
                        c[0] = f.p(IX_NORTH, IX_NORTH);
                        c[1] = f.p(IX_NORTH, IX_EAST);
                        c[6] = f.p(IX_EAST, IX_NORTH);
                        c[7] = f.p(IX_EAST, IX_EAST);
                        c[14] = f.p(IX_DOWN, IX_DOWN);
                        est.odometry.pose.pose.orientation = Quaternion::from_yaw(f.x(IX_YAW));
                        let key = keys::estimate(&fleet, &ids[v], &models[k]);
                        log.write(&key, e.arrival_ns, stamp, &est).unwrap();
                    }
                }
            }
        }
        let now = sim.now_ns();
        if now.is_multiple_of(5 * S) && now > 0 {
            let t = now as f64 * 1e-9;
            let names = ["X_u", "Y_v", "N_r", "X_uu"];
            let truth_values = [-74.82, -69.48, -105.0, -748.22];
            let c = Coefficients {
                header: MsgHeader::new(now, (now / (5 * S)) as u32),
                names: names.iter().map(|n| n.to_string()).collect(),
                values: truth_values
                    .iter()
                    .enumerate()
                    .map(|(i, v)| v * (1.0 + 0.5 * (-t / 40.0).exp() * (t / 7.0 + i as f64).cos()))
                    .collect(),
                std_devs: truth_values
                    .iter()
                    .map(|v| v.abs() * 0.3 * (-t / 60.0).exp())
                    .collect(),
                status: vec![0, 0, 1, 0],
                window_rows: 500,
                adopted: now.is_multiple_of(30 * S),
            };
            log.write(&keys::coefficients(&fleet, &ids[0]), now, now, &c)
                .unwrap();
        }
    }
    for (v, vid) in ids.iter().enumerate() {
        let stats = VehicleStatistics {
            header: MsgHeader::new(sim.now_ns(), 0),
            messages: accepted[v] + gated[v],
            accepted: accepted[v],
            gated: gated[v],
            ..Default::default()
        };
        log.write(
            &keys::vehicle_stats(&fleet, vid),
            sim.now_ns(),
            sim.now_ns(),
            &stats,
        )
        .unwrap();
    }
    log.finish().unwrap();
}

/// The simulated log, written once per test binary.
fn sim_log() -> &'static Path {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        let dir = support::temp_dir("analyze-sim");
        let path = dir.join("run.mcap");
        write_sim_log(&path, 240);
        path
    })
}

fn shoal(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args(args)
        .output()
        .expect("run shoal")
}

fn analyze_cli(log: &Path, out: &Path) -> (String, String, bool) {
    let o = shoal(&[
        "analyze",
        log.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
        o.status.success(),
    )
}

fn read_metrics(dir: &Path) -> Metrics {
    serde_json::from_slice(&std::fs::read(dir.join("metrics.json")).unwrap()).unwrap()
}

/// All files under `dir`, relative, sorted, with their bytes.
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn analyze_cli_reports_a_simulated_run_deterministically() {
    let log = sim_log();
    let dir = log.parent().unwrap();
    let (a, b) = (dir.join("report-a"), dir.join("report-b"));
    let (stdout, stderr, ok) = analyze_cli(log, &a);
    assert!(ok, "analyze failed:\n{stdout}\n{stderr}");
    println!("{stdout}");
    for col in ["rmse_m", "outage_m", "mse_n_m2", "nees", "gated", "xtrk_m"] {
        assert!(stdout.contains(col), "table has no {col}:\n{stdout}");
    }
    assert!(stdout.contains("dynamic") && stdout.contains("kinematic"));

    let m = read_metrics(&a);
    assert_eq!(m.vehicles.len(), 2);
    for v in &m.vehicles {
        assert_eq!(v.course.as_deref(), Some("be1"));
        // The scenario's outage: DVL lost from 120 s to 210 s.
        assert_eq!(v.dvl_outages.len(), 1, "{:?}", v.dvl_outages);
        let o = v.dvl_outages[0];
        assert!((o.start_stamp_s - 120.0).abs() < 0.2 && (o.end_stamp_s - 210.0).abs() < 0.2);
        assert!(v.cross_track.unwrap().mean_m < 2.0);
        let model = |name: &str| v.models.iter().find(|m| m.model == name).unwrap();
        let (dynamic, kinematic) = (model("dynamic"), model("kinematic"));
        let (da, ka) = (
            dynamic.accuracy.as_ref().unwrap(),
            kinematic.accuracy.as_ref().unwrap(),
        );
        assert!(da.samples > 2000, "{}", da.samples);
        assert!(
            da.rmse_horizontal_m < 1.5,
            "dynamic RMSE {}",
            da.rmse_horizontal_m
        );
        // docs/accuracy.md: in the outage the dynamic model drifts far less.
        assert!(da.outage_rmse_m.unwrap() < ka.outage_rmse_m.unwrap());
        assert!(da.fix_intervals.len() >= 20);
        let dvl = dynamic
            .innovations
            .iter()
            .find(|i| i.kind == "dvl")
            .unwrap();
        assert!(dvl.count > 1000 && dvl.nis.dof == 3);
        assert!(dynamic.fix_residuals.unwrap().count >= 20);
        assert!(dynamic.nees.unwrap().samples > 2000);
    }
    assert!(m.vehicles[0].coefficients.is_some());

    // The report files.
    let files = tree(&a);
    for name in [
        "metrics.json",
        "metrics.csv",
        "errors.csv",
        "innovations.csv",
    ] {
        assert!(files.contains_key(Path::new(name)), "no {name}");
    }
    for plot in ["trajectory", "error", "coefficients", "innovations"] {
        let png = PathBuf::from(format!("plots/sim/rov1_{plot}.png"));
        let svg = PathBuf::from(format!("plots/sim/rov1_{plot}.svg"));
        assert!(files[&png].starts_with(b"\x89PNG\r\n\x1a\n"), "{png:?}");
        assert!(files[&svg].starts_with(b"<svg"), "{svg:?}");
        assert!(files[&png].len() > 20_000, "{png:?} is nearly empty");
    }
    assert!(!files.contains_key(Path::new("plots/sim/rov2_coefficients.png")));
    let csv = String::from_utf8(files[Path::new("metrics.csv")].clone()).unwrap();
    assert_eq!(csv.lines().count(), 1 + 4, "{csv}");
    assert!(csv.starts_with(&shoal_analysis::METRICS_CSV_COLUMNS.join(",")));

    // Determinism: a second run gives the same bytes, plots included.
    let (_, stderr, ok) = analyze_cli(log, &b);
    assert!(ok, "{stderr}");
    let other = tree(&b);
    assert_eq!(
        files.keys().collect::<Vec<_>>(),
        other.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &files {
        assert!(bytes == &other[name], "{name:?} differs between runs");
    }
}

#[test]
fn truncated_log_is_analysed_up_to_the_last_chunk_and_says_so() {
    let log = sim_log();
    let bytes = std::fs::read(log).unwrap();
    let dir = support::temp_dir("analyze-truncated");
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let out = dir.join("report");
    let (stdout, stderr, ok) = analyze_cli(&cut, &out);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stdout.contains("truncated"), "{stdout}");
    assert!(stderr.contains("truncated"), "{stderr}");
    let m = read_metrics(&out);
    assert!(m.input.truncated.is_some());
    let full = analyze_file(log).unwrap().metrics;
    assert!(m.input.records > 0 && m.input.records < full.input.records);
    let samples = |m: &Metrics| m.vehicles[0].models[0].accuracy.as_ref().unwrap().samples;
    assert!(samples(&m) > 0 && samples(&m) < samples(&full));
}

#[test]
fn non_mcap_and_foreign_mcap_files_get_a_clear_error() {
    let dir = support::temp_dir("analyze-bad");
    let text = dir.join("notes.txt");
    std::fs::write(&text, "not a log at all\n").unwrap();
    let (_, stderr, ok) = analyze_cli(&text, &dir.join("r1"));
    assert!(!ok);
    assert!(stderr.contains("not an MCAP file"), "{stderr}");

    // A valid MCAP file from another tool: no Shoal topic at all.
    let foreign = dir.join("foreign.mcap");
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&foreign).unwrap());
        let mut w = mcap::Writer::new(file).unwrap();
        let schema = w
            .add_schema("std_msgs/msg/String", "ros2msg", b"string data")
            .unwrap();
        let ch = w
            .add_channel(schema, "/rosout", "cdr", &BTreeMap::new())
            .unwrap();
        for i in 0..3u32 {
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i,
                log_time: u64::from(i),
                publish_time: u64::from(i),
            };
            w.write_to_known_channel(&header, b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00")
                .unwrap();
        }
        w.finish().unwrap();
    }
    let (_, stderr, ok) = analyze_cli(&foreign, &dir.join("r2"));
    assert!(!ok);
    assert!(stderr.contains("holds no Shoal data"), "{stderr}");
    assert!(
        stderr.contains("shoal/<fleet>/vehicles/<vehicle>"),
        "{stderr}"
    );
    assert!(stderr.contains("3 messages on other topics"), "{stderr}");
}

#[test]
fn a_plain_sim_log_without_estimates_is_analysed() {
    let dir = support::temp_dir("analyze-simonly");
    let log = dir.join("sim.mcap");
    let o = shoal(&[
        "sim",
        "--duration",
        "20",
        "--vehicles",
        "2",
        "--course",
        "be2",
        "--quiet",
        "--out",
        log.to_str().unwrap(),
    ]);
    support::assert_success(&o, "shoal sim");
    let out = dir.join("report");
    let (stdout, stderr, ok) = analyze_cli(&log, &out);
    assert!(ok, "{stdout}\n{stderr}");
    assert!(stdout.contains("no estimates"), "{stdout}");
    let m = read_metrics(&out);
    assert_eq!(m.vehicles.len(), 2);
    assert!(
        m.vehicles
            .iter()
            .all(|v| v.models.is_empty() && v.cross_track.is_some())
    );
    assert!(out.join("plots/demo/rov1_trajectory.png").exists());
}

#[test]
fn python_recomputes_the_rmse_from_the_mcap() {
    let log = sim_log();
    let out = support::temp_dir("analyze-python");
    let analysis = analyze_file(log).unwrap();
    shoal_analysis::write_report(
        &analysis,
        &out,
        shoal_analysis::ReportOptions { plots: false },
    )
    .unwrap();
    let script = support::repo_root().join("tests/python/analyze_check.py");
    let said = support::run_python(
        &script,
        &[
            log.to_str().unwrap(),
            out.join("metrics.json").to_str().unwrap(),
        ],
    );
    assert!(
        said.contains("matched 4 models of 2 vehicles"),
        "python said: {said}"
    );
}

/// A live log whose senders stamp on another clock than the estimator's receive clock:
/// fix arrivals (log times) lie far outside the plotted stamps. The plots used to
/// overflow in plotters mapping such a tick to pixels; now off-axis ticks are left out.
#[test]
fn plots_survive_receive_times_on_another_clock() {
    let dir = support::temp_dir("analyze-clocks");
    let path = dir.join("clocks.mcap");
    let (f, v) = (id("t"), id("v"));
    let mut log = McapLog::create(&path, LogOptions::default()).unwrap();
    // Wall-clock receive times (2026) against stamps that start at zero.
    let wall_ns = 1_796_000_000 * S;
    for i in 0..=20u64 {
        let t = i * S / 2;
        log.write(
            &keys::truth(&f, &v),
            wall_ns + t,
            t,
            &truth(t, [i as f64, 0.0, 5.0]),
        )
        .unwrap();
        log.write(
            &keys::estimate(&f, &v, &id("a")),
            wall_ns + t,
            t,
            &estimate("a", t, [i as f64 + 0.5, 0.0, 5.0], 0.25),
        )
        .unwrap();
    }
    let key = keys::telemetry(&f, &v, TelemetryKind::Fix);
    log.write(&key, wall_ns + 3 * S, 2 * S, &fix(2 * S, 4.0, 0.0, 1.0))
        .unwrap();
    log.finish().unwrap();
    let out = dir.join("report");
    let (stdout, stderr, ok) = analyze_cli(&path, &out);
    assert!(ok, "{stdout}\n{stderr}");
    let png = out.join("plots/t/v_error.png");
    assert!(png.exists(), "{png:?} missing:\n{stdout}");
    let m = read_metrics(&out);
    assert_eq!(m.vehicles[0].fixes, 1);
}
