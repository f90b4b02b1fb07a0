//! The instance statistics: a thread that publishes the service's counters every
//! `stats_period_s` on `.../estimators/<instance>/stats` (wall-clock stamps) and logs them.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use shoal_protocol::keys;
use shoal_protocol::{EstimatorStatistics, Id, Message, MsgHeader, encode};
use tracing::warn;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use super::{Shard, snapshot, wall_clock_ns, zerr};
use crate::ServiceError;
use crate::admission::Admission;
use crate::config::ServiceConfig;
use crate::logger::{LogItem, LogSender};
use crate::routes::Declarations;
use crate::stats::IngestCounters;

/// What the statistics are read from.
pub(super) struct StatsSources {
    pub(super) ingest: Arc<IngestCounters>,
    pub(super) shards: Arc<Vec<Shard>>,
    pub(super) log: Option<LogSender>,
    pub(super) admission: Arc<Admission>,
    pub(super) declarations: Arc<Declarations>,
}

/// Declares the statistics publisher and starts the thread; it stops when `stop` is set.
pub(super) async fn spawn_statistics(
    session: &zenoh::Session,
    config: &ServiceConfig,
    fleet: &Id,
    instance: &Id,
    sources: StatsSources,
    stop: Arc<AtomicBool>,
) -> Result<JoinHandle<()>, ServiceError> {
    // A `Publisher` (not a declared key): declared once, at start, before any route is
    // cached, so the reply to its interest drops none (module `routes`).
    let publisher = session
        .declare_publisher(keys::estimator_stats(fleet, instance))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(zerr("statistics publisher"))?;
    let topic = sources.log.as_ref().map(|log| {
        log.register(
            &keys::estimator_stats(fleet, instance),
            EstimatorStatistics::MSG_PATH,
        )
    });
    let period = Duration::from_secs_f64(config.stats_period_s);
    let instance = config.instance.clone();
    std::thread::Builder::new()
        .name("shoal-stats".into())
        .spawn(move || {
            let StatsSources {
                ingest,
                shards,
                log,
                admission,
                declarations,
            } = sources;
            let mut seq = 0u32;
            let mut next = Instant::now() + period;
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(50).min(period));
                if Instant::now() < next {
                    continue;
                }
                next += period;
                let s = snapshot(&ingest, &shards, log.as_ref(), &admission, &declarations);
                let now = wall_clock_ns();
                let msg = EstimatorStatistics {
                    header: MsgHeader::new(now, seq),
                    instance: instance.clone(),
                    vehicles: s.vehicles as u32,
                    received: s.received,
                    decoded: s.decoded,
                    rejected_key: s.rejected_key,
                    rejected_truncated: s.rejected_truncated,
                    rejected_encapsulation: s.rejected_encapsulation,
                    rejected_oversize: s.rejected_oversize,
                    rejected_non_finite: s.rejected_non_finite,
                    rejected_invalid: s.rejected_invalid,
                    dropped_overflow: s.dropped_overflow,
                    dropped_late: s.dropped_late,
                    queue_depth: s.queue_depth as u32,
                    rejected_stamp: s.rejected_stamp,
                    dropped_duplicate: s.dropped_duplicate,
                    clock_resets: s.clock_resets,
                    dropped_refused: s.dropped_refused,
                    log_errors: s.log_errors,
                };
                seq = seq.wrapping_add(1);
                let Ok(bytes) = encode(&msg) else { continue };
                if let Err(e) = publisher.put(bytes.clone()).wait() {
                    warn!("publishing statistics: {e}");
                }
                if let (Some(log), Some(topic)) = (&log, topic) {
                    log.send(LogItem {
                        topic,
                        log_time_ns: now,
                        publish_time_ns: now,
                        payload: bytes,
                    });
                }
            }
        })
        .map_err(|e| ServiceError::Worker(e.to_string()))
}
