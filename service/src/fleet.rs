//! The fleet engine: the vehicles one worker holds, from a vehicle's first message to the
//! moment it is forgotten, shared by the live service and the replay.
//!
//! A worker hands its [`Fleet`] decoded telemetry ([`Received`]). The fleet
//!
//! - creates a vehicle's [`VehiclePipeline`] on its first message (within `max_vehicles`
//!   when it has an [`Admission`]), its description chosen by [`VehicleSettings`];
//!   a vehicle whose pipeline cannot be built is held as *unusable* (warned once, no
//!   filters);
//! - screens and handles each message, the neural prediction of several vehicles batched
//!   ([`Fleet::handle_all`]);
//! - records each vehicle's estimate latency and builds its statistics, on the schedule
//!   of [`Statistics`];
//! - forgets a vehicle after `idle_ns` without a message: at its next message (it starts
//!   afresh) or in a [`Fleet::sweep`].
//!
//! Everything it produces goes to a [`Sink`] as [`Emitted`] records, encoded once. A sink
//! keeps what it needs per vehicle (its `Vehicle`: declared keys, log channels), opened
//! with the vehicle and closed when it is forgotten. Sinks compose: a tuple of sinks is a
//! sink that hands every record to each in turn, and `Option<S>` is a sink that may be
//! off, so the live service is `(counters, Zenoh, Option<MCAP logger>)` and a new output
//! (ROS 2 topics, a viewer) is one more member.
//!
//! Two clocks, both given with each message: `receive_ns` is when the message arrived on
//! the log's clock (live: the wall clock; replay: the logged time), `seen_ns` is the
//! clock idleness is measured on (live: a monotonic clock; replay: the logged time).

use std::collections::HashMap;
use std::hash::Hash;
use std::sync::Arc;

use shoal_protocol::{Id, Message, Telemetry, TelemetryKind, encode_into};
use tracing::warn;

use crate::admission::Admission;
use crate::config::{DescriptionCache, VehicleSettings};
use crate::pipeline::{
    ModelKind, NEURAL_BATCH_MAX, NeuralBatch, PipelineConfig, PipelineCounters, PipelineOutput,
    VehiclePipeline, neural_batch_candidates, predict_neural_batch,
};
use crate::screen::{Screened, StampScreen};
use crate::stats::{LatencyHistogram, estimate_latency_ns};

/// How a fleet finds a vehicle: the live service by its id (one fleet per service), the
/// replay by fleet and id (a log may hold several fleets).
pub trait VehicleKey: Clone + Eq + Hash + Ord {
    /// The vehicle's id.
    fn vehicle(&self) -> &str;
}

impl VehicleKey for Box<str> {
    fn vehicle(&self) -> &str {
        self
    }
}

impl VehicleKey for (Id, Id) {
    fn vehicle(&self) -> &str {
        self.1.as_str()
    }
}

/// One decoded telemetry message for a fleet.
pub struct Received<K> {
    pub key: K,
    pub telemetry: Telemetry,
    /// The bytes as received, logged as they came; `None`: the fleet encodes `telemetry`.
    pub raw: Option<Vec<u8>>,
    /// Arrival time on the log's clock (ns).
    pub receive_ns: u64,
    /// Arrival time on the idleness clock (ns).
    pub seen_ns: u64,
    /// The source's index of the message, handed back with every record it causes
    /// (replay merges its workers' outputs by it).
    pub index: u64,
}

/// When a fleet builds its vehicles' statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Statistics {
    /// When the driver calls [`Fleet::sweep`] (live: every `stats_period_s` of wall time).
    Sweep,
    /// On each vehicle's grid of the log clock: after the first message at or past each
    /// multiple of `period_ns` (replay), and once more at [`Fleet::finish`].
    LogGrid { period_ns: u64 },
}

/// What time an output (estimate, coefficients, grid statistics) is logged at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputClock {
    /// The wall clock when it is produced (live).
    Wall,
    /// Its trigger's `receive_ns` plus 1 ns (replay: after its trigger, deterministic).
    AfterTrigger,
}

/// A fleet's rules.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FleetRules {
    /// A vehicle without a message for this long (on the `seen_ns` clock) is forgotten.
    pub idle_ns: u64,
    pub statistics: Statistics,
    pub output_clock: OutputClock,
}

/// What an [`Emitted`] record is.
#[derive(Debug, Clone, Copy)]
pub enum Record {
    /// A telemetry message as received; `new_vehicle` when it created the vehicle,
    /// `usable` false when the vehicle has no filters (nothing else comes of it).
    Telemetry {
        kind: TelemetryKind,
        new_vehicle: bool,
        usable: bool,
    },
    /// One model's estimate (index into [`VehiclePipeline::models`]) and its latency
    /// (`stats::estimate_latency_ns`, on the output clock).
    Estimate { model: usize, latency_ns: u64 },
    /// One measurement update of one model.
    Innovation { model: usize },
    /// A refit of the identifier.
    Coefficients,
    /// The vehicle's statistics and the counters they carry.
    VehicleStatistics { counters: PipelineCounters },
}

/// One record for a sink: what, when, and its CDR bytes (the message's `MSG_PATH` type).
#[derive(Debug, Clone, Copy)]
pub struct Emitted<'a> {
    pub record: Record,
    pub log_time_ns: u64,
    pub publish_time_ns: u64,
    /// [`Received::index`] of the message that caused it ([`Fleet::finish`]: its index).
    pub index: u64,
    pub bytes: &'a [u8],
}

impl Emitted<'_> {
    /// The ROS 2 type of the record's bytes.
    pub fn msg_path(&self) -> &'static str {
        match self.record {
            Record::Telemetry { kind, .. } => Telemetry::msg_path(kind),
            Record::Estimate { .. } => shoal_protocol::Estimate::MSG_PATH,
            Record::Innovation { .. } => shoal_protocol::Innovation::MSG_PATH,
            Record::Coefficients => shoal_protocol::Coefficients::MSG_PATH,
            Record::VehicleStatistics { .. } => shoal_protocol::VehicleStatistics::MSG_PATH,
        }
    }
}

/// Where a fleet's records go.
pub trait Sink<K> {
    /// What the sink keeps per vehicle.
    type Vehicle;

    /// A vehicle is created: `pipeline` is its filters, or why they could not be built
    /// (the fleet has warned; the vehicle's telemetry still comes, `usable` false).
    fn open(
        &mut self,
        key: &K,
        vehicle: &Id,
        pipeline: Result<&VehiclePipeline, &str>,
    ) -> Self::Vehicle;

    /// One record of the vehicle.
    fn write(&mut self, vehicle: &mut Self::Vehicle, record: &Emitted<'_>);

    /// The vehicle is forgotten (idle); `usable` as it was opened.
    fn close(&mut self, key: &K, vehicle: Self::Vehicle, usable: bool);
}

impl<K, S: Sink<K>> Sink<K> for Option<S> {
    type Vehicle = Option<S::Vehicle>;

    fn open(
        &mut self,
        key: &K,
        vehicle: &Id,
        pipeline: Result<&VehiclePipeline, &str>,
    ) -> Self::Vehicle {
        self.as_mut().map(|s| s.open(key, vehicle, pipeline))
    }

    fn write(&mut self, vehicle: &mut Self::Vehicle, record: &Emitted<'_>) {
        if let (Some(s), Some(v)) = (self, vehicle) {
            s.write(v, record);
        }
    }

    fn close(&mut self, key: &K, vehicle: Self::Vehicle, usable: bool) {
        if let (Some(s), Some(v)) = (self, vehicle) {
            s.close(key, v, usable);
        }
    }
}

macro_rules! tuple_sink {
    ($($s:ident $i:tt),+) => {
        impl<K, $($s: Sink<K>),+> Sink<K> for ($($s,)+) {
            type Vehicle = ($($s::Vehicle,)+);

            fn open(
                &mut self,
                key: &K,
                vehicle: &Id,
                pipeline: Result<&VehiclePipeline, &str>,
            ) -> Self::Vehicle {
                ($(self.$i.open(key, vehicle, pipeline),)+)
            }

            fn write(&mut self, vehicle: &mut Self::Vehicle, record: &Emitted<'_>) {
                $(self.$i.write(&mut vehicle.$i, record);)+
            }

            fn close(&mut self, key: &K, vehicle: Self::Vehicle, usable: bool) {
                $(self.$i.close(key, vehicle.$i, usable);)+
            }
        }
    };
}

tuple_sink!(A 0, B 1);
tuple_sink!(A 0, B 1, C 2);

/// One vehicle of a fleet.
struct Slot<V> {
    /// `None`: unusable (its pipeline could not be built).
    pipeline: Option<VehiclePipeline>,
    sink: V,
    latency: LatencyHistogram,
    last_seen_ns: u64,
    last_receive_ns: u64,
    next_stats_ns: u64,
    stats_seq: u32,
    /// `vehicle{id=...}`, entered around the vehicle's filters, so that what they log (a
    /// reset, say) names the vehicle.
    span: tracing::Span,
}

/// The vehicles of one worker (module docs).
pub struct Fleet<K: VehicleKey, S: Sink<K>> {
    rules: FleetRules,
    vehicles_settings: VehicleSettings,
    pipeline_config: PipelineConfig,
    descriptions: DescriptionCache,
    admission: Option<Arc<Admission>>,
    /// Looked up once per message: foldhash, seeded per process (the ids come from the
    /// network), in place of SipHash.
    vehicles: HashMap<K, Box<Slot<S::Vehicle>>, foldhash::fast::RandomState>,
    /// Counters of the vehicles forgotten so far.
    forgotten: PipelineCounters,
    /// With a neural model: the buffers of batched prediction across vehicles.
    neural_batch: Option<NeuralBatch>,
    outputs: Vec<PipelineOutput>,
    scratch: Vec<u8>,
    raw: Vec<u8>,
}

impl<K: VehicleKey, S: Sink<K>> Fleet<K, S> {
    /// An empty fleet; `admission` bounds the vehicles held (shared by the workers).
    pub fn new(
        rules: FleetRules,
        vehicles: VehicleSettings,
        pipeline_config: PipelineConfig,
        admission: Option<Arc<Admission>>,
    ) -> Self {
        let neural_batch = pipeline_config
            .models
            .contains(&ModelKind::Neural)
            .then(NeuralBatch::default);
        Self {
            rules,
            vehicles_settings: vehicles,
            pipeline_config,
            descriptions: DescriptionCache::default(),
            admission,
            vehicles: HashMap::default(),
            forgotten: PipelineCounters::default(),
            neural_batch,
            outputs: Vec::new(),
            scratch: Vec::with_capacity(1024),
            raw: Vec::with_capacity(1024),
        }
    }

    /// The counters of every vehicle held or forgotten.
    pub fn counters(&self) -> PipelineCounters {
        let mut total = self.forgotten;
        for slot in self.vehicles.values() {
            if let Some(p) = &slot.pipeline {
                total.add(&p.counters());
            }
        }
        total
    }

    /// The running vehicles, with what their sink keeps for them.
    pub fn running(&self) -> impl Iterator<Item = (&K, &VehiclePipeline, &S::Vehicle)> {
        self.vehicles
            .iter()
            .filter_map(|(k, s)| Some((k, s.pipeline.as_ref()?, &s.sink)))
    }

    /// Handles messages in their order; with a neural model, in runs of up to
    /// `NEURAL_BATCH_MAX` after one batched prediction of the vehicles each run reaches
    /// (the same results as one by one, with the network's weights loaded once per run).
    pub fn handle_all(&mut self, msgs: impl IntoIterator<Item = Received<K>>, sink: &mut S) {
        if self.neural_batch.is_none() {
            for m in msgs {
                self.handle(m, sink);
            }
            return;
        }
        let mut msgs = msgs.into_iter();
        let mut run = Vec::with_capacity(NEURAL_BATCH_MAX);
        loop {
            run.extend(msgs.by_ref().take(NEURAL_BATCH_MAX));
            if run.is_empty() {
                return;
            }
            self.predict_ahead(&run);
            for m in run.drain(..) {
                self.handle(m, sink);
            }
        }
    }

    /// Handles one message: creates (or restarts, after idleness) its vehicle, hands the
    /// sink the telemetry, runs the pipeline and hands the sink what it outputs. False when
    /// the vehicle found no place (`max_vehicles`): nothing is done, nothing kept.
    pub fn handle(&mut self, msg: Received<K>, sink: &mut S) -> bool {
        let Received {
            key,
            telemetry,
            raw,
            receive_ns,
            seen_ns,
            index,
        } = msg;
        let mut new_vehicle = false;
        let restart = match self.vehicles.get(&key) {
            None => {
                if let Some(admission) = &self.admission
                    && !admission.take()
                {
                    // Not held: its next message tries again.
                    return false;
                }
                new_vehicle = true;
                true
            }
            Some(slot) => {
                slot.pipeline.is_some()
                    && seen_ns.saturating_sub(slot.last_seen_ns) >= self.rules.idle_ns
            }
        };
        if restart {
            // A vehicle idle for the idle timeout is forgotten and starts afresh.
            if let Some(old) = self.vehicles.remove(&key) {
                self.close(&key, *old, sink);
            }
            let slot = self.open(&key, receive_ns, seen_ns, sink);
            self.vehicles.insert(key.clone(), slot);
        }
        let slot = self.vehicles.get_mut(&key).expect("held or inserted above");
        slot.last_seen_ns = seen_ns;
        let bytes = match &raw {
            Some(raw) => raw.as_slice(),
            None => {
                // Encoding a decoded message cannot fail (it validated on decoding).
                let _ = telemetry.encode_into(&mut self.raw);
                &self.raw
            }
        };
        let stamp_ns = telemetry.stamp_ns();
        let usable = slot.pipeline.is_some();
        sink.write(
            &mut slot.sink,
            &Emitted {
                record: Record::Telemetry {
                    kind: telemetry.kind(),
                    new_vehicle,
                    usable,
                },
                log_time_ns: receive_ns,
                publish_time_ns: stamp_ns,
                index,
                bytes,
            },
        );
        let Some(pipeline) = &mut slot.pipeline else {
            return true;
        };
        slot.last_receive_ns = receive_ns;
        self.outputs.clear();
        slot.span.in_scope(|| {
            let verdict = pipeline.screen(&telemetry, receive_ns);
            pipeline.handle_screened(verdict, &telemetry, &mut self.outputs);
        });
        let out_ns = |clock: OutputClock| match clock {
            OutputClock::Wall => crate::service::wall_clock_ns(),
            OutputClock::AfterTrigger => receive_ns.saturating_add(1),
        };
        for out in self.outputs.drain(..) {
            let scratch = &mut self.scratch;
            let (record, log_time_ns, publish_time_ns) = match &out {
                PipelineOutput::Estimate {
                    model,
                    estimate,
                    trigger_stamp_ns,
                } => {
                    if encode_into(&**estimate, scratch).is_err() {
                        continue;
                    }
                    let now = out_ns(self.rules.output_clock);
                    let latency_ns = estimate_latency_ns(now, *trigger_stamp_ns, receive_ns);
                    slot.latency.record(latency_ns);
                    let record = Record::Estimate {
                        model: *model,
                        latency_ns,
                    };
                    (record, now, estimate.header.stamp.as_ns())
                }
                // At its trigger's receive time.
                PipelineOutput::Innovation { model, innovation } => {
                    if encode_into(innovation, scratch).is_err() {
                        continue;
                    }
                    let record = Record::Innovation { model: *model };
                    (record, receive_ns, innovation.header.stamp.as_ns())
                }
                PipelineOutput::Coefficients { coefficients, .. } => {
                    if encode_into(coefficients, scratch).is_err() {
                        continue;
                    }
                    let now = out_ns(self.rules.output_clock);
                    (Record::Coefficients, now, coefficients.header.stamp.as_ns())
                }
            };
            sink.write(
                &mut slot.sink,
                &Emitted {
                    record,
                    log_time_ns,
                    publish_time_ns,
                    index,
                    bytes: scratch,
                },
            );
        }
        if let Statistics::LogGrid { period_ns } = self.rules.statistics
            && receive_ns >= slot.next_stats_ns
        {
            slot.next_stats_ns = next_grid_ns(receive_ns, period_ns);
            let at_ns = out_ns(self.rules.output_clock);
            emit_statistics(slot, at_ns, index, &mut self.scratch, sink);
        }
        true
    }

    /// Forgets the vehicles idle at `seen_ns` and builds the statistics of the others,
    /// stamped `stamp_ns` (live: every `stats_period_s`, and at the end).
    pub fn sweep(&mut self, stamp_ns: u64, seen_ns: u64, sink: &mut S) {
        let idle_ns = self.rules.idle_ns;
        let idle: Vec<K> = self
            .vehicles
            .iter()
            .filter(|(_, s)| seen_ns.saturating_sub(s.last_seen_ns) >= idle_ns)
            .map(|(k, _)| k.clone())
            .collect();
        for key in idle {
            if let Some(slot) = self.vehicles.remove(&key) {
                self.close(&key, *slot, sink);
                if let Some(admission) = &self.admission {
                    admission.release();
                }
                tracing::info!(vehicle = key.vehicle(), "vehicle idle: filters forgotten");
            }
        }
        for slot in self.vehicles.values_mut() {
            if slot.pipeline.is_some() {
                emit_statistics(slot, stamp_ns, 0, &mut self.scratch, sink);
            }
        }
    }

    /// The last statistics of every running vehicle, in key order, each stamped with its
    /// last message's `receive_ns` and handed back with `index` (replay: at its end).
    pub fn finish(&mut self, index: u64, sink: &mut S) {
        let mut keys: Vec<&K> = self.vehicles.keys().collect();
        keys.sort();
        let keys: Vec<K> = keys.into_iter().cloned().collect();
        for key in keys {
            let slot = self.vehicles.get_mut(&key).expect("listed above");
            if slot.pipeline.is_some() {
                let at_ns = slot.last_receive_ns;
                emit_statistics(slot, at_ns, index, &mut self.scratch, sink);
            }
        }
    }

    fn open(
        &mut self,
        key: &K,
        receive_ns: u64,
        seen_ns: u64,
        sink: &mut S,
    ) -> Box<Slot<S::Vehicle>> {
        let span = tracing::info_span!("vehicle", id = %key.vehicle());
        let _enter = span.enter();
        let vehicle = Id::new(key.vehicle()).expect("keys hold valid ids");
        let pipeline = self
            .descriptions
            .get(&self.vehicles_settings, key.vehicle())
            .map_err(|e| e.to_string())
            .and_then(|d| {
                VehiclePipeline::new(vehicle.clone(), d, &self.pipeline_config)
                    .map_err(|e| e.to_string())
            });
        if let Err(why) = &pipeline {
            warn!("vehicle not estimated (its messages are counted and dropped): {why}");
        }
        let sink_vehicle = sink.open(key, &vehicle, pipeline.as_ref().map_err(String::as_str));
        let next_stats_ns = match self.rules.statistics {
            Statistics::LogGrid { period_ns } => next_grid_ns(receive_ns, period_ns),
            Statistics::Sweep => u64::MAX,
        };
        drop(_enter);
        Box::new(Slot {
            pipeline: pipeline.ok(),
            sink: sink_vehicle,
            latency: LatencyHistogram::default(),
            last_seen_ns: seen_ns,
            last_receive_ns: receive_ns,
            next_stats_ns,
            stats_seq: 0,
            span,
        })
    }

    fn close(&mut self, key: &K, slot: Slot<S::Vehicle>, sink: &mut S) {
        let Slot {
            pipeline, sink: v, ..
        } = slot;
        if let Some(p) = &pipeline {
            self.forgotten.add(&p.counters());
        }
        sink.close(key, v, pipeline.is_some());
    }

    /// One batched neural prediction for the vehicles `run` reaches, ahead of their
    /// `handle` (`neural_batch_candidates`, `predict_neural_batch`: the same results as
    /// without it). A vehicle not yet held, or that `handle` will restart after its idle
    /// timeout, is left out.
    fn predict_ahead(&mut self, run: &[Received<K>]) {
        let (vehicles, idle_ns) = (&mut self.vehicles, self.rules.idle_ns);
        // Each vehicle's stamp screen run ahead on a copy over its messages of the run: a
        // vehicle is batched only while every message up to its candidate is accepted as is.
        let mut screens: Vec<(K, StampScreen)> = Vec::new();
        let picked = neural_batch_candidates(
            run.iter().map(|m| (m.key.clone(), Some(&m.telemetry))),
            |key, i, msg| {
                let slot = vehicles.get_mut(key)?;
                let pipeline = slot.pipeline.as_mut()?;
                if run[i].seen_ns.saturating_sub(slot.last_seen_ns) >= idle_ns {
                    return None;
                }
                let screen = match screens.iter_mut().find(|(k, _)| k == key) {
                    Some((_, s)) => s,
                    None => {
                        screens.push((key.clone(), pipeline.screen_copy()));
                        &mut screens.last_mut().expect("pushed").1
                    }
                };
                if screen.check(msg, run[i].receive_ns) != Screened::Accept {
                    return None;
                }
                Some(pipeline.neural_step(msg))
            },
        );
        if picked.len() < 2 {
            return;
        }
        // The picked vehicles' slots are taken out of the map for the batch (disjoint
        // borrows) and put back.
        let mut taken = Vec::with_capacity(picked.len());
        for (key, i) in picked {
            if let Some((key, slot)) = self.vehicles.remove_entry(&key) {
                taken.push((key, slot, &run[i].telemetry));
            }
        }
        let mut due: Vec<(&mut VehiclePipeline, &Telemetry)> = taken
            .iter_mut()
            .filter_map(|(_, slot, msg)| Some((slot.pipeline.as_mut()?, *msg)))
            .collect();
        let buffers = self
            .neural_batch
            .as_mut()
            .expect("batching only with a neural model");
        predict_neural_batch(&mut due, buffers);
        drop(due);
        for (key, slot, _) in taken {
            self.vehicles.insert(key, slot);
        }
    }
}

/// The first multiple of `period_ns` after `t_ns`.
fn next_grid_ns(t_ns: u64, period_ns: u64) -> u64 {
    (t_ns / period_ns + 1) * period_ns
}

/// The vehicle's `VehicleStatistics`, stamped `at_ns`, to the sink.
fn emit_statistics<K, S: Sink<K>>(
    slot: &mut Slot<S::Vehicle>,
    at_ns: u64,
    index: u64,
    scratch: &mut Vec<u8>,
    sink: &mut S,
) {
    let Some(pipeline) = &slot.pipeline else {
        return;
    };
    let counters = pipeline.counters();
    let msg = pipeline.statistics(at_ns, slot.stats_seq, &slot.latency);
    slot.stats_seq = slot.stats_seq.wrapping_add(1);
    if encode_into(&msg, scratch).is_ok() {
        sink.write(
            &mut slot.sink,
            &Emitted {
                record: Record::VehicleStatistics { counters },
                log_time_ns: at_ns,
                publish_time_ns: at_ns,
                index,
                bytes: scratch,
            },
        );
    }
}

#[cfg(test)]
mod tests;
