//! A log split by vehicle into the time series the metrics need, each sorted by
//! measurement stamp.

use std::collections::BTreeMap;

use shoal_protocol::{
    Coefficients, Estimate, GroundTruth, Innovation, LogEntry, ReferencePath, RunLog, Telemetry,
    VehicleStatistics,
};

/// One ground-truth position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthPoint {
    /// Measurement stamp (ns).
    pub stamp_ns: u64,
    /// North (m).
    pub north_m: f64,
    /// East (m).
    pub east_m: f64,
    /// Down (m).
    pub down_m: f64,
}

/// One published estimate of one model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatePoint {
    /// The time the state refers to (ns).
    pub stamp_ns: u64,
    /// When it was logged, on the measurement clock (ns): tells a-priori estimates from
    /// later ones.
    pub log_time_ns: u64,
    /// North (m).
    pub north_m: f64,
    /// East (m).
    pub east_m: f64,
    /// Down (m).
    pub down_m: f64,
    /// Horizontal position covariance, row-major (north, east) (m^2).
    pub cov_ne_m2: [f64; 4],
}

/// One position fix as received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixPoint {
    /// Time of the fix (ns).
    pub stamp_ns: u64,
    /// Arrival on the measurement clock (ns): the earliest the fix can correct an estimate.
    pub arrival_ns: u64,
    /// North (m).
    pub north_m: f64,
    /// East (m).
    pub east_m: f64,
    /// Horizontal covariance of the fix, row-major (north, east) (m^2).
    pub cov_ne_m2: [f64; 4],
}

/// One DVL message's lock state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DvlPoint {
    /// Measurement stamp (ns).
    pub stamp_ns: u64,
    /// Bottom lock.
    pub bottom_lock: bool,
}

/// Everything the log holds about one vehicle, sorted by stamp (stable: equal stamps keep
/// log order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VehicleLog {
    /// Fleet id.
    pub fleet: String,
    /// Vehicle id.
    pub vehicle: String,
    /// Ground truth (simulator logs only).
    pub truth: Vec<TruthPoint>,
    /// The last reference path logged.
    pub reference: Option<ReferencePath>,
    /// Estimates by model id, one per distinct stamp (the last one logged for it).
    pub estimates: BTreeMap<String, Vec<EstimatePoint>>,
    /// Innovations by model id.
    pub innovations: BTreeMap<String, Vec<Innovation>>,
    /// Position fixes.
    pub fixes: Vec<FixPoint>,
    /// DVL lock states.
    pub dvl: Vec<DvlPoint>,
    /// Coefficient sets in log order.
    pub coefficients: Vec<Coefficients>,
    /// The last per-vehicle estimator statistics logged (cumulative counters).
    pub stats: Option<VehicleStatistics>,
    /// Telemetry messages of this vehicle.
    pub telemetry_messages: u64,
}

impl VehicleLog {
    /// Stamp range (ns) of everything time-stamped in this vehicle's data (truth,
    /// estimates, telemetry), used as the plots' time origin.
    pub fn time_origin_ns(&self) -> u64 {
        let mut t0 = u64::MAX;
        if let Some(t) = self.truth.first() {
            t0 = t0.min(t.stamp_ns);
        }
        for e in self.estimates.values() {
            if let Some(e) = e.first() {
                t0 = t0.min(e.stamp_ns);
            }
        }
        if let Some(d) = self.dvl.first() {
            t0 = t0.min(d.stamp_ns);
        }
        if let Some(f) = self.fixes.first() {
            t0 = t0.min(f.stamp_ns);
        }
        if t0 == u64::MAX { 0 } else { t0 }
    }
}

fn estimate_point(log_time_ns: u64, e: &Estimate) -> EstimatePoint {
    let p = &e.odometry.pose.pose.position;
    let c = &e.odometry.pose.covariance.0;
    EstimatePoint {
        stamp_ns: e.header.stamp_ns(),
        log_time_ns,
        north_m: p.x,
        east_m: p.y,
        down_m: p.z,
        // Pose covariance order is (x, y, z, roll, pitch, yaw), 6 per row.
        cov_ne_m2: [c[0], c[1], c[6], c[7]],
    }
}

fn truth_point(t: &GroundTruth) -> TruthPoint {
    TruthPoint {
        stamp_ns: t.header.stamp_ns(),
        north_m: t.position_ned_m.x,
        east_m: t.position_ned_m.y,
        down_m: t.position_ned_m.z,
    }
}

/// Log times within this distance of a record's stamp are on the measurement clock (a
/// simulation's arrival times, or a live vehicle stamping on the wall clock); farther ones
/// (a simulated clock from zero, received on the wall clock) are not.
const SAME_CLOCK_WINDOW_NS: u64 = 86_400_000_000_000;

/// When a record reached the estimator, on the vehicle's measurement clock: its log time
/// when that is on the measurement clock, else the newest telemetry stamp of the vehicle
/// logged before it (what the vehicle's clock read when the record arrived).
fn arrival_on_stamp_clock(log_time_ns: u64, stamp_ns: u64, vehicle_clock_ns: u64) -> u64 {
    if log_time_ns.abs_diff(stamp_ns) < SAME_CLOCK_WINDOW_NS {
        log_time_ns
    } else {
        vehicle_clock_ns.max(stamp_ns)
    }
}

/// Splits a log by (fleet, vehicle), sorted by fleet then vehicle id. Arrival times
/// (fixes, estimates) are on the measurement clock ([`arrival_on_stamp_clock`]), the clock
/// of every stamp, so that a live log whose log times are the wall clock compares them
/// with stamps correctly.
pub fn split_by_vehicle(log: &RunLog) -> Vec<VehicleLog> {
    let mut by: BTreeMap<(String, String), VehicleLog> = BTreeMap::new();
    // Newest telemetry stamp per vehicle so far, in log order.
    let mut clocks: BTreeMap<(String, String), u64> = BTreeMap::new();
    for r in &log.records {
        let Some(vehicle) = r.entry.vehicle() else {
            continue;
        };
        let clock = clocks
            .entry((r.fleet.to_string(), vehicle.to_string()))
            .or_default();
        if let LogEntry::Telemetry { telemetry, .. } = &r.entry
            && !matches!(telemetry, Telemetry::Fix(_))
        {
            *clock = (*clock).max(telemetry.stamp_ns());
        }
        let clock = *clock;
        let v = by
            .entry((r.fleet.to_string(), vehicle.to_string()))
            .or_insert_with(|| VehicleLog {
                fleet: r.fleet.to_string(),
                vehicle: vehicle.to_string(),
                ..Default::default()
            });
        match &r.entry {
            LogEntry::Telemetry { telemetry, .. } => {
                v.telemetry_messages += 1;
                match telemetry {
                    Telemetry::Dvl(d) => v.dvl.push(DvlPoint {
                        stamp_ns: d.header.stamp_ns(),
                        bottom_lock: d.bottom_lock,
                    }),
                    Telemetry::Fix(f) => {
                        let c = &f.covariance_ned_m2;
                        v.fixes.push(FixPoint {
                            stamp_ns: f.header.stamp_ns(),
                            arrival_ns: arrival_on_stamp_clock(
                                r.log_time_ns,
                                f.header.stamp_ns(),
                                clock,
                            ),
                            north_m: f.position_ned_m.x,
                            east_m: f.position_ned_m.y,
                            cov_ne_m2: [c[0], c[1], c[3], c[4]],
                        });
                    }
                    _ => {}
                }
            }
            LogEntry::Truth { truth, .. } => v.truth.push(truth_point(truth)),
            LogEntry::Reference { path, .. } => v.reference = Some(path.clone()),
            LogEntry::Estimate {
                model, estimate, ..
            } => v
                .estimates
                .entry(model.to_string())
                .or_default()
                .push(estimate_point(
                    arrival_on_stamp_clock(r.log_time_ns, estimate.header.stamp.as_ns(), clock),
                    estimate,
                )),
            LogEntry::Innovation {
                model, innovation, ..
            } => v
                .innovations
                .entry(model.to_string())
                .or_default()
                .push(innovation.clone()),
            LogEntry::Coefficients { coefficients, .. } => {
                v.coefficients.push(coefficients.clone());
            }
            LogEntry::VehicleStats { stats, .. } => v.stats = Some(*stats),
            LogEntry::EstimatorStats { .. } => {}
        }
    }
    let mut out: Vec<VehicleLog> = by.into_values().collect();
    for v in &mut out {
        v.truth.sort_by_key(|t| t.stamp_ns);
        dedup_keep_last(&mut v.truth, |t| t.stamp_ns);
        for e in v.estimates.values_mut() {
            e.sort_by_key(|e| e.stamp_ns);
            // A model may publish several estimates for one stamp (one per message applied
            // at that stamp): the last one is the state after everything at that time.
            dedup_keep_last(e, |e| e.stamp_ns);
        }
        for i in v.innovations.values_mut() {
            i.sort_by_key(|i| i.header.stamp_ns());
        }
        v.fixes.sort_by_key(|f| f.stamp_ns);
        v.dvl.sort_by_key(|d| d.stamp_ns);
        v.coefficients.sort_by_key(|c| c.header.stamp_ns());
    }
    out
}

/// Removes consecutive elements with equal keys, keeping the last of each run.
fn dedup_keep_last<T: Copy>(v: &mut Vec<T>, key: impl Fn(&T) -> u64) {
    let mut out: Vec<T> = Vec::with_capacity(v.len());
    for x in v.iter() {
        match out.last_mut() {
            Some(last) if key(last) == key(x) => *last = *x,
            _ => out.push(*x),
        }
    }
    *v = out;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dedup_keeps_the_last_of_equal_stamps() {
        let mut v = vec![
            (1u64, 'a'),
            (1, 'b'),
            (2, 'c'),
            (3, 'd'),
            (3, 'e'),
            (3, 'f'),
        ];
        dedup_keep_last(&mut v, |x| x.0);
        assert_eq!(v, vec![(1, 'b'), (2, 'c'), (3, 'f')]);
    }

    /// A live or demo log: stamps on a simulated clock from zero, log times on the wall
    /// clock. Arrivals come out on the stamp clock: a fix 1 s late arrives when the
    /// vehicle's clock read its stamp + 1 s.
    #[test]
    fn arrivals_of_a_wall_clock_log_are_on_the_stamp_clock() {
        use shoal_protocol::{Id, Imu, LogRecord, MsgHeader, PositionFix};
        const S: u64 = 1_000_000_000;
        let wall = 1_800_000_000 * S;
        let (fleet, vehicle) = (Id::new("f").unwrap(), Id::new("a").unwrap());
        let record = |log_time_ns: u64, telemetry: Telemetry| LogRecord {
            log_time_ns,
            publish_time_ns: telemetry.stamp_ns(),
            fleet: fleet.clone(),
            entry: LogEntry::Telemetry {
                vehicle: vehicle.clone(),
                telemetry,
            },
        };
        let imu = |t: u64| {
            Telemetry::Imu(Imu {
                header: MsgHeader::new(t, 0),
                ..Imu::default()
            })
        };
        let fix = Telemetry::Fix(PositionFix {
            header: MsgHeader::new(10 * S, 0),
            ..PositionFix::default()
        });
        let mut log = RunLog::default();
        log.records.push(record(wall + 3 * S, imu(11 * S)));
        log.records.push(record(wall + 3 * S + 1, fix.clone()));
        // A sim log: log times are the arrival on the stamp clock already.
        log.records.push(record(11 * S + 5, fix));
        let v = split_by_vehicle(&log);
        assert_eq!(v[0].fixes[0].arrival_ns, 11 * S);
        assert_eq!(v[0].fixes[1].arrival_ns, 11 * S + 5);
    }
}
