//! Counters and latency histograms of the service.
//!
//! Every counter has one writer (the Zenoh callback or one worker thread) and is read by the
//! statistics publisher, so relaxed atomics suffice and nothing on the hot path takes a lock.

use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};

use shoal_protocol::RejectReason;

/// Stamps within this distance of the clock an estimate is published on are taken as
/// synchronised with it, and latency is measured from the stamp; others (a simulation
/// clock starting at 0) from the receive time.
const SYNCED_CLOCK_WINDOW_NS: u64 = 86_400_000_000_000;

/// Latency of an estimate published at `now_ns` (wall clock live, log time in replay) that
/// the measurement stamped `trigger_stamp_ns`, received at `receive_ns`, made due.
pub(crate) fn estimate_latency_ns(now_ns: u64, trigger_stamp_ns: u64, receive_ns: u64) -> u64 {
    let since = if now_ns.abs_diff(trigger_stamp_ns) < SYNCED_CLOCK_WINDOW_NS {
        trigger_stamp_ns
    } else {
        receive_ns
    };
    now_ns.saturating_sub(since)
}

/// Latency histogram with buckets 2 % wide from 1 us to about 10 min: p50/p99 to 2 %.
#[derive(Debug, Clone, PartialEq)]
pub struct LatencyHistogram {
    counts: Vec<u32>,
    total: u64,
}

const BUCKET_GROWTH: f64 = 1.02;
const BUCKETS: usize = 1400;

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            total: 0,
        }
    }
}

impl LatencyHistogram {
    fn bucket(latency_ns: u64) -> usize {
        let us = latency_ns as f64 / 1e3;
        if us <= 1.0 {
            0
        } else {
            ((us.ln() / BUCKET_GROWTH.ln()) as usize + 1).min(BUCKETS - 1)
        }
    }

    /// Records one latency.
    pub fn record(&mut self, latency_ns: u64) {
        self.counts[Self::bucket(latency_ns)] += 1;
        self.total += 1;
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// Adds another histogram's samples.
    pub fn merge(&mut self, other: &Self) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
        self.total += other.total;
    }

    /// The `q` quantile (0..=1) in milliseconds (upper edge of its bucket); 0 when empty.
    pub fn quantile_ms(&self, q: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, c) in self.counts.iter().enumerate() {
            seen += u64::from(*c);
            if seen >= rank {
                return BUCKET_GROWTH.powi(i as i32) / 1e3;
            }
        }
        BUCKET_GROWTH.powi(BUCKETS as i32 - 1) / 1e3
    }
}

/// Counters of the ingest path (the Zenoh callbacks).
#[derive(Debug, Default)]
pub struct IngestCounters {
    /// Samples received on telemetry keys of the fleet.
    pub received: AtomicU64,
    /// Samples whose key is not a valid Shoal key.
    pub rejected_key: AtomicU64,
    /// Samples dropped because a worker queue was full (overflow policy `drop`).
    pub dropped_overflow: AtomicU64,
    /// Times a callback waited for room in a full worker queue (overflow policy `block`).
    pub queue_full_waits: AtomicU64,
    /// Samples for vehicles another instance owns.
    pub not_owned: AtomicU64,
}

/// Counters of one worker.
#[derive(Debug, Default)]
pub struct WorkerCounters {
    /// Items queued and not yet taken (incremented by producers, decremented by the worker).
    pub queue_depth: AtomicI64,
    /// Payloads decoded.
    pub decoded: AtomicU64,
    /// Rejected payloads by reason.
    pub rejected_truncated: AtomicU64,
    /// See [`RejectReason::Encapsulation`].
    pub rejected_encapsulation: AtomicU64,
    /// See [`RejectReason::Oversize`].
    pub rejected_oversize: AtomicU64,
    /// See [`RejectReason::NonFinite`].
    pub rejected_non_finite: AtomicU64,
    /// See [`RejectReason::Invalid`].
    pub rejected_invalid: AtomicU64,
    /// Late measurements older than the filter history, dropped (all models).
    pub dropped_late: AtomicU64,
    /// Rejected by the stamp screen (set by housekeeping from the pipelines).
    pub rejected_stamp: AtomicU64,
    /// Dropped as duplicates (set by housekeeping).
    pub dropped_duplicate: AtomicU64,
    /// Vehicle clock resets (set by housekeeping).
    pub clock_resets: AtomicU64,
    /// Estimates published.
    pub estimates: AtomicU64,
    /// Vehicles currently held.
    pub vehicles: AtomicU64,
    /// Vehicles whose pipeline could not be built (bad description); their messages are
    /// counted here and dropped.
    pub unusable_vehicle_messages: AtomicU64,
}

impl WorkerCounters {
    /// Counts one rejected payload.
    pub fn reject(&self, reason: RejectReason) {
        let c = match reason {
            // Key errors are counted by the ingest path before a payload reaches a worker.
            RejectReason::Key | RejectReason::Truncated => &self.rejected_truncated,
            RejectReason::Encapsulation => &self.rejected_encapsulation,
            RejectReason::Oversize => &self.rejected_oversize,
            RejectReason::NonFinite => &self.rejected_non_finite,
            RejectReason::Invalid => &self.rejected_invalid,
        };
        c.fetch_add(1, Ordering::Relaxed);
    }
}

/// A point-in-time sum of every counter of a running service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StatsSnapshot {
    /// Vehicles held.
    pub vehicles: u64,
    /// Samples received on telemetry keys.
    pub received: u64,
    /// Payloads decoded.
    pub decoded: u64,
    /// Invalid keys.
    pub rejected_key: u64,
    /// Truncated / malformed CDR.
    pub rejected_truncated: u64,
    /// Wrong encapsulation.
    pub rejected_encapsulation: u64,
    /// Too large.
    pub rejected_oversize: u64,
    /// NaN or infinity.
    pub rejected_non_finite: u64,
    /// Other invalid values.
    pub rejected_invalid: u64,
    /// Dropped on a full queue.
    pub dropped_overflow: u64,
    /// Late beyond the history.
    pub dropped_late: u64,
    /// Rejected by the stamp screen (zero, too far ahead or behind the vehicle's clock).
    pub rejected_stamp: u64,
    /// Dropped as duplicates.
    pub dropped_duplicate: u64,
    /// Vehicle clock resets adopted.
    pub clock_resets: u64,
    /// Messages of new vehicles dropped because `max_vehicles` were held.
    pub dropped_refused: u64,
    /// Keys used undeclared because `zenoh.max_key_declarations` was spent.
    pub undeclared_keys: u64,
    /// Log records lost to write errors.
    pub log_errors: u64,
    /// Waits on a full worker queue.
    pub queue_full_waits: u64,
    /// Items queued now.
    pub queue_depth: u64,
    /// Estimates published.
    pub estimates: u64,
    /// Messages logged to MCAP.
    pub logged: u64,
    /// Messages the logger could not write.
    pub log_lost: u64,
    /// Messages for vehicles whose description could not be loaded.
    pub unusable_vehicle_messages: u64,
}

impl StatsSnapshot {
    /// Every rejected payload, all reasons.
    pub fn rejected(&self) -> u64 {
        self.rejected_key
            + self.rejected_truncated
            + self.rejected_encapsulation
            + self.rejected_oversize
            + self.rejected_non_finite
            + self.rejected_invalid
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_is_from_the_stamp_on_a_synchronised_clock_else_from_receipt() {
        let wall = 1_796_000_000_000_000_000;
        // Stamped 3 ms before publication, received 1 ms before: 3 ms.
        assert_eq!(
            estimate_latency_ns(wall, wall - 3_000_000, wall - 1_000_000),
            3_000_000
        );
        // A simulation clock (stamp 5 s): from receipt.
        assert_eq!(
            estimate_latency_ns(wall, 5_000_000_000, wall - 1_000_000),
            1_000_000
        );
        // A stamp in the future never gives a negative latency.
        assert_eq!(estimate_latency_ns(wall, wall + 10, wall), 0);
    }

    #[test]
    fn quantiles_within_two_percent() {
        let mut h = LatencyHistogram::default();
        for ms in 1..=1000u64 {
            h.record(ms * 1_000_000);
        }
        let p50 = h.quantile_ms(0.5);
        let p99 = h.quantile_ms(0.99);
        assert!((p50 / 500.0 - 1.0).abs() < 0.021, "{p50}");
        assert!((p99 / 990.0 - 1.0).abs() < 0.021, "{p99}");
        let mut other = LatencyHistogram::default();
        other.record(5_000);
        h.merge(&other);
        assert_eq!(h.count(), 1001);
        assert_eq!(LatencyHistogram::default().quantile_ms(0.5), 0.0);
        // Out-of-range values land in the end buckets instead of panicking.
        let mut edge = LatencyHistogram::default();
        edge.record(0);
        edge.record(u64::MAX);
        assert_eq!(edge.count(), 2);
    }
}
