//! The ingest: the telemetry subscriber's callback (on Zenoh's threads: it only parses the
//! key, checks ownership and queues the payload on the vehicle's shard), the truth and
//! reference pass-through to the log, and the routing of state queries to the workers.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::TrySendError;

use shoal_protocol::keys::{self, ParsedKey, VehicleStream};
use shoal_protocol::{Id, Message, shard_of};
use zenoh::query::Query;
use zenoh::sample::Sample;

use super::worker::Arrival;
use super::{Shard, WorkItem, wall_clock_ns, zerr};
use crate::ServiceError;
use crate::config::{OverflowPolicy, ServiceConfig};
use crate::logger::{LogItem, LogSender};
use crate::ownership::OwnershipPolicy;
use crate::routes::{DeclaredInputs, Input};
use crate::stats::IngestCounters;

/// What the ingest declares on the session, undeclared at shutdown.
pub(super) struct Ingest {
    pub(super) subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    pub(super) queryable: zenoh::query::Queryable<()>,
}

/// Declares the fleet's telemetry subscriber, the truth and reference subscribers (when
/// they are logged) and the state queryable.
#[allow(clippy::too_many_arguments)] // the service's parts, named at the one call
pub(super) async fn declare_ingest(
    session: &zenoh::Session,
    config: &ServiceConfig,
    fleet: &Id,
    shards: &Arc<Vec<Shard>>,
    ingest: &Arc<IngestCounters>,
    ownership: &Arc<dyn OwnershipPolicy>,
    log: Option<&LogSender>,
    inputs: &Arc<DeclaredInputs>,
) -> Result<Ingest, ServiceError> {
    let mut subscribers = Vec::new();
    {
        let shards = shards.clone();
        let ingest = ingest.clone();
        let fleet = fleet.clone();
        let overflow = config.overflow;
        let ownership = ownership.clone();
        let sub = session
            .declare_subscriber(keys::select::fleet_telemetry(&fleet))
            .callback(move |sample: Sample| {
                let ctx = IngestContext {
                    fleet: &fleet,
                    shards: &shards,
                    ingest: &ingest,
                    overflow,
                    ownership: &*ownership,
                };
                on_telemetry(&sample, &ctx);
            })
            .await
            .map_err(zerr("telemetry subscriber"))?;
        subscribers.push(sub);
    }
    if let (true, Some(log)) = (config.log.truth, log) {
        for (selector, msg_path) in [
            (
                keys::select::fleet_truth(fleet),
                shoal_protocol::GroundTruth::MSG_PATH,
            ),
            (
                keys::select::fleet_reference(fleet),
                shoal_protocol::ReferencePath::MSG_PATH,
            ),
        ] {
            let log = log.clone();
            let inputs = inputs.clone();
            let fleet = fleet.clone();
            let sub = session
                .declare_subscriber(selector)
                .callback(move |sample: Sample| {
                    log_passthrough(&sample, msg_path, &log, &fleet, &inputs);
                })
                .await
                .map_err(zerr("truth subscriber"))?;
            subscribers.push(sub);
        }
    }
    let queryable = {
        let shards = shards.clone();
        let fleet = fleet.clone();
        session
            .declare_queryable(keys::select::fleet_state(&fleet))
            .callback(move |query: Query| route_query(query, &fleet, &shards))
            .await
            .map_err(zerr("state queryable"))?
    };
    Ok(Ingest {
        subscribers,
        queryable,
    })
}

/// What the telemetry callback needs.
struct IngestContext<'a> {
    fleet: &'a Id,
    shards: &'a [Shard],
    ingest: &'a IngestCounters,
    overflow: OverflowPolicy,
    ownership: &'a dyn OwnershipPolicy,
}

/// The telemetry subscriber callback: runs on Zenoh's threads, so it only routes (and
/// declares a new vehicle's input keys, once).
fn on_telemetry(sample: &Sample, ctx: &IngestContext<'_>) {
    let IngestContext {
        fleet,
        shards,
        ingest,
        overflow,
        ownership,
    } = *ctx;
    ingest.received.fetch_add(1, Ordering::Relaxed);
    let key = sample.key_expr().as_str();
    let (vehicle, kind) = match keys::parse(key) {
        Ok(ParsedKey::Vehicle {
            fleet: f,
            vehicle,
            stream: VehicleStream::Telemetry(kind),
        }) if f == fleet.as_str() => (vehicle, kind),
        _ => {
            ingest.rejected_key.fetch_add(1, Ordering::Relaxed);
            return;
        }
    };
    if !ownership.owns(fleet.as_str(), vehicle) {
        ingest.not_owned.fetch_add(1, Ordering::Relaxed);
        return;
    }
    let shard = &shards[shard_of(vehicle, shards.len())];
    let item = WorkItem::Telemetry(Arrival {
        vehicle: vehicle.into(),
        kind,
        payload: sample.payload().to_bytes().into_owned(),
        receive_ns: wall_clock_ns(),
    });
    shard.counters.queue_depth.fetch_add(1, Ordering::Relaxed);
    match shard.tx.try_send(item) {
        Ok(()) => {}
        Err(TrySendError::Full(item)) => match overflow {
            OverflowPolicy::Block => {
                ingest.queue_full_waits.fetch_add(1, Ordering::Relaxed);
                if shard.tx.send(item).is_err() {
                    shard.counters.queue_depth.fetch_sub(1, Ordering::Relaxed);
                }
            }
            OverflowPolicy::Drop => {
                shard.counters.queue_depth.fetch_sub(1, Ordering::Relaxed);
                ingest.dropped_overflow.fetch_add(1, Ordering::Relaxed);
            }
        },
        Err(TrySendError::Disconnected(_)) => {
            // Only during shutdown, after the worker stopped.
            shard.counters.queue_depth.fetch_sub(1, Ordering::Relaxed);
        }
    }
}

/// Truth and reference paths are only logged (when they decode: a foreign payload would
/// make the channel unreadable for ros2 decoders).
fn log_passthrough(
    sample: &Sample,
    msg_path: &'static str,
    log: &LogSender,
    fleet: &Id,
    inputs: &DeclaredInputs,
) {
    if let Ok(ParsedKey::Vehicle {
        fleet: f,
        vehicle,
        stream,
    }) = keys::parse(sample.key_expr().as_str())
        && f == fleet.as_str()
    {
        match stream {
            VehicleStream::Truth => inputs.seen(vehicle, Input::Truth),
            VehicleStream::Reference => inputs.seen(vehicle, Input::Reference),
            _ => {}
        }
    }
    let payload = sample.payload().to_bytes().into_owned();
    let stamp_ns = match msg_path {
        p if p == shoal_protocol::GroundTruth::MSG_PATH => {
            shoal_protocol::decode::<shoal_protocol::GroundTruth>(&payload)
                .map(|m| m.header.stamp.as_ns())
        }
        _ => shoal_protocol::decode::<shoal_protocol::ReferencePath>(&payload)
            .map(|m| m.header.stamp.as_ns()),
    };
    let Ok(stamp_ns) = stamp_ns else { return };
    log.send(LogItem {
        topic: log.register(sample.key_expr().as_str(), msg_path),
        log_time_ns: wall_clock_ns(),
        publish_time_ns: stamp_ns,
        payload,
    });
}

/// A state query for one vehicle goes to its worker; a wildcard query to every worker
/// (the query completes when the last worker drops its copy).
fn route_query(query: Query, fleet: &Id, shards: &[Shard]) {
    match keys::parse(query.key_expr().as_str()) {
        Ok(ParsedKey::Vehicle {
            fleet: f, vehicle, ..
        }) if f == fleet.as_str() => {
            let shard = &shards[shard_of(vehicle, shards.len())];
            let _ = shard.tx.try_send(WorkItem::Query(query));
        }
        _ => {
            for shard in shards {
                let _ = shard.tx.try_send(WorkItem::Query(query.clone()));
            }
        }
    }
}
