//! A replay worker: owns its vehicles' pipelines as the live worker does, and turns each
//! telemetry message into the items the live service would have logged for it.

use super::*;

/// One vehicle in a worker.
pub(super) enum Slot {
    Running(Box<Vehicle>),
    /// The pipeline could not be built: telemetry copied, no estimates.
    Unusable {
        topics: [Arc<str>; 6],
    },
}

pub(super) struct Vehicle {
    pipeline: VehiclePipeline,
    fleet: Arc<str>,
    telemetry_topics: [Arc<str>; 6],
    estimate_topics: Vec<Arc<str>>,
    innovation_topics: Vec<Arc<str>>,
    coefficients_topic: Arc<str>,
    stats_topic: Arc<str>,
    latency: LatencyHistogram,
    last_log_ns: u64,
    next_stats_ns: u64,
    stats_seq: u32,
    /// `vehicle{id=...}`, entered around the pipeline, as in the live worker.
    span: tracing::Span,
}

pub(super) struct Worker<'a> {
    pub(super) config: &'a ServiceConfig,
    /// The worker's own copy (its neural model's networks are shared, read-only).
    pub(super) pipeline: PipelineConfig,
    pub(super) descriptions: DescriptionCache,
    pub(super) vehicles: HashMap<(Id, Id), Slot>,
    pub(super) period_ns: u64,
    pub(super) idle_ns: u64,
    pub(super) unusable: Vec<String>,
    pub(super) busy: Duration,
    pub(super) scratch: Vec<u8>,
    pub(super) outputs: Vec<PipelineOutput>,
    /// With a neural model: the buffers of batched prediction across vehicles.
    pub(super) neural_batch: Option<NeuralBatch>,
}

/// What a worker reports when it is done.
pub(super) struct WorkerReport {
    pub(super) busy: Duration,
    pub(super) cpu: Duration,
    pub(super) vehicles: u64,
    pub(super) unusable: Vec<String>,
}

fn kind_index(kind: TelemetryKind) -> usize {
    TelemetryKind::ALL
        .iter()
        .position(|k| *k == kind)
        .expect("ALL lists every kind")
}

fn telemetry_topics(fleet: &Id, vehicle: &Id) -> [Arc<str>; 6] {
    TelemetryKind::ALL.map(|k| keys::telemetry(fleet, vehicle, k).into())
}

impl Worker<'_> {
    pub(super) fn run(mut self, rx: &Receiver<Vec<Job>>, tx: &SyncSender<Block>) -> WorkerReport {
        let cpu = thread_cpu();
        let mut vehicles = 0u64;
        while let Ok(jobs) = rx.recv() {
            let t = Instant::now();
            let mut block = Block {
                items: Vec::with_capacity(jobs.len() * 2),
                payloads: Vec::with_capacity(jobs.len() * 256),
            };
            if self.neural_batch.is_some() {
                let mut jobs = jobs.into_iter();
                let mut chunk = Vec::with_capacity(NEURAL_BATCH_MAX);
                loop {
                    chunk.extend(jobs.by_ref().take(NEURAL_BATCH_MAX));
                    if chunk.is_empty() {
                        break;
                    }
                    self.predict_ahead(&chunk);
                    for job in chunk.drain(..) {
                        vehicles += u64::from(self.handle(job, &mut block));
                    }
                }
            } else {
                for job in jobs {
                    vehicles += u64::from(self.handle(job, &mut block));
                }
            }
            self.busy += t.elapsed();
            if tx.send(block).is_err() {
                break;
            }
        }
        // Final statistics of every vehicle, as the live worker's last housekeeping.
        let t = Instant::now();
        let mut block = Block::default();
        let mut keys: Vec<(Id, Id)> = self.vehicles.keys().cloned().collect();
        keys.sort();
        for key in keys {
            if let Some(Slot::Running(v)) = self.vehicles.get_mut(&key) {
                let log_ns = v.last_log_ns;
                stats_item(v, END_INDEX, log_ns, &mut self.scratch, &mut block);
            }
        }
        self.busy += t.elapsed();
        let _ = tx.send(block);
        WorkerReport {
            busy: self.busy,
            cpu: thread_cpu().saturating_sub(cpu),
            vehicles,
            unusable: self.unusable,
        }
    }

    fn create(&mut self, fleet: &Id, vehicle: &Id, log_ns: u64) -> Slot {
        let pipeline = self
            .descriptions
            .get(&self.config.vehicles, vehicle.as_str())
            .map_err(|e| e.to_string())
            .and_then(|d| {
                VehiclePipeline::new(vehicle.clone(), d, &self.pipeline).map_err(|e| e.to_string())
            });
        let pipeline = match pipeline {
            Ok(p) => p,
            Err(why) => {
                warn!(vehicle = %vehicle, "vehicle not replayed: {why}");
                self.unusable.push(format!("{fleet}/{vehicle}: {why}"));
                return Slot::Unusable {
                    topics: telemetry_topics(fleet, vehicle),
                };
            }
        };
        let models = 0..pipeline.models().len();
        let estimate_topics = models
            .clone()
            .map(|i| keys::estimate(fleet, vehicle, pipeline.model_id(i)).into())
            .collect();
        let innovation_topics = models
            .map(|i| keys::innovation(fleet, vehicle, pipeline.model_id(i)).into())
            .collect();
        Slot::Running(Box::new(Vehicle {
            fleet: fleet.as_str().into(),
            telemetry_topics: telemetry_topics(fleet, vehicle),
            estimate_topics,
            innovation_topics,
            coefficients_topic: keys::coefficients(fleet, vehicle).into(),
            stats_topic: keys::vehicle_stats(fleet, vehicle).into(),
            latency: LatencyHistogram::default(),
            last_log_ns: log_ns,
            next_stats_ns: (log_ns / self.period_ns + 1) * self.period_ns,
            stats_seq: 0,
            span: tracing::info_span!("vehicle", id = %vehicle),
            pipeline,
        }))
    }

    /// One batched neural prediction for the vehicles `jobs` reach, ahead of their
    /// `handle` (`neural_batch_candidates`, `predict_neural_batch`: the same results as
    /// without it). A vehicle that `handle` will restart after its idle timeout is left
    /// out.
    fn predict_ahead(&mut self, jobs: &[Job]) {
        let (vehicles, idle_ns) = (&mut self.vehicles, self.idle_ns);
        // Each vehicle's stamp screen run ahead on a copy over its messages of the chunk: a
        // vehicle is batched only while every message up to its candidate is accepted as is.
        let mut screens: Vec<((Id, Id), StampScreen)> = Vec::new();
        let picked = neural_batch_candidates(
            jobs.iter()
                .map(|j| ((j.fleet.clone(), j.vehicle.clone()), Some(&j.telemetry))),
            |key, i, msg| match vehicles.get_mut(key) {
                Some(Slot::Running(v)) => {
                    let log_time_ns = jobs[i].log_time_ns;
                    if log_time_ns.saturating_sub(v.last_log_ns) >= idle_ns {
                        return None;
                    }
                    let screen = match screens.iter_mut().find(|(k, _)| k == key) {
                        Some((_, s)) => s,
                        None => {
                            screens.push((key.clone(), v.pipeline.screen_copy()));
                            &mut screens.last_mut().expect("pushed").1
                        }
                    };
                    if screen.check(msg, log_time_ns) != Screened::Accept {
                        return None;
                    }
                    Some(v.pipeline.neural_step(msg))
                }
                _ => None,
            },
        );
        if picked.len() < 2 {
            return;
        }
        let mut taken = Vec::with_capacity(picked.len());
        for (key, i) in picked {
            if let Some((key, Slot::Running(v))) = self.vehicles.remove_entry(&key) {
                taken.push((key, v, &jobs[i].telemetry));
            }
        }
        let mut due: Vec<(&mut VehiclePipeline, &Telemetry)> = taken
            .iter_mut()
            .map(|(_, v, msg)| (&mut v.pipeline, *msg))
            .collect();
        let buffers = self
            .neural_batch
            .as_mut()
            .expect("batching only with a neural model");
        predict_neural_batch(&mut due, buffers);
        drop(due);
        for (key, v, _) in taken {
            self.vehicles.insert(key, Slot::Running(v));
        }
    }

    /// Handles one telemetry message; true when it created the vehicle.
    fn handle(&mut self, job: Job, block: &mut Block) -> bool {
        let Job {
            index,
            log_time_ns,
            fleet,
            vehicle,
            telemetry,
        } = job;
        let key = (fleet, vehicle);
        let idle = match self.vehicles.get(&key) {
            Some(Slot::Running(v)) => log_time_ns.saturating_sub(v.last_log_ns) >= self.idle_ns,
            Some(Slot::Unusable { .. }) => false,
            None => true,
        };
        let mut new_vehicle = false;
        if idle {
            // A vehicle idle for idle_timeout_s is forgotten and starts afresh, as live.
            let slot = self.create(&key.0, &key.1, log_time_ns);
            new_vehicle = !self.vehicles.contains_key(&key);
            self.vehicles.insert(key.clone(), slot);
        }
        let kind = telemetry.kind();
        let stamp_ns = telemetry.stamp_ns();
        let times = (log_time_ns, stamp_ns);
        let slot = self.vehicles.get_mut(&key).expect("inserted above");
        let _ = telemetry.encode_into(&mut self.scratch);
        let v = match slot {
            Slot::Unusable { topics } => {
                let topic = topics[kind_index(kind)].clone();
                block.push(
                    index,
                    topic,
                    Telemetry::msg_path(kind),
                    times,
                    &self.scratch,
                    ItemKind::Telemetry {
                        fleet: key.0.as_str().into(),
                        new_vehicle,
                    },
                );
                return new_vehicle;
            }
            Slot::Running(v) => v,
        };
        block.push(
            index,
            v.telemetry_topics[kind_index(kind)].clone(),
            Telemetry::msg_path(kind),
            times,
            &self.scratch,
            ItemKind::Telemetry {
                fleet: v.fleet.clone(),
                new_vehicle,
            },
        );
        v.last_log_ns = log_time_ns;
        self.outputs.clear();
        v.span.in_scope(|| {
            let verdict = v.pipeline.screen(&telemetry, log_time_ns);
            v.pipeline
                .handle_screened(verdict, &telemetry, &mut self.outputs);
        });
        // Outputs are logged after their trigger: its log time + 1 ns.
        let out_log_ns = log_time_ns.saturating_add(1);
        for out in self.outputs.drain(..) {
            // One arm per output, each written to its documented key (as the live worker).
            match out {
                PipelineOutput::Estimate {
                    model,
                    estimate,
                    trigger_stamp_ns,
                } => {
                    if encode_into(&*estimate, &mut self.scratch).is_err() {
                        continue;
                    }
                    // The live rule, with the log time in place of the wall clock.
                    v.latency.record(estimate_latency_ns(
                        out_log_ns,
                        trigger_stamp_ns,
                        log_time_ns,
                    ));
                    block.push(
                        index,
                        v.estimate_topics[model].clone(),
                        shoal_protocol::Estimate::MSG_PATH,
                        (out_log_ns, estimate.header.stamp.as_ns()),
                        &self.scratch,
                        ItemKind::Estimate,
                    );
                }
                // Live logs innovations at their trigger's receive time.
                PipelineOutput::Innovation { model, innovation } => {
                    if encode_into(&innovation, &mut self.scratch).is_err() {
                        continue;
                    }
                    block.push(
                        index,
                        v.innovation_topics[model].clone(),
                        shoal_protocol::Innovation::MSG_PATH,
                        (log_time_ns, innovation.header.stamp.as_ns()),
                        &self.scratch,
                        ItemKind::Innovation,
                    );
                }
                PipelineOutput::Coefficients { coefficients, .. } => {
                    if encode_into(&coefficients, &mut self.scratch).is_err() {
                        continue;
                    }
                    block.push(
                        index,
                        v.coefficients_topic.clone(),
                        shoal_protocol::Coefficients::MSG_PATH,
                        (out_log_ns, coefficients.header.stamp.as_ns()),
                        &self.scratch,
                        ItemKind::Coefficients,
                    );
                }
            }
        }
        if log_time_ns >= v.next_stats_ns {
            v.next_stats_ns = (log_time_ns / self.period_ns + 1) * self.period_ns;
            stats_item(v, index, out_log_ns, &mut self.scratch, block);
        }
        new_vehicle
    }
}

/// The vehicle's `VehicleStatistics` (as the live worker's housekeeping publishes them).
fn stats_item(v: &mut Vehicle, index: u64, log_ns: u64, scratch: &mut Vec<u8>, block: &mut Block) {
    let c = v.pipeline.counters();
    let msg = v.pipeline.statistics(log_ns, v.stats_seq, &v.latency);
    v.stats_seq = v.stats_seq.wrapping_add(1);
    if encode_into(&msg, scratch).is_ok() {
        block.push(
            index,
            v.stats_topic.clone(),
            VehicleStatistics::MSG_PATH,
            (log_ns, log_ns),
            scratch,
            ItemKind::VehicleStats(c),
        );
    }
}
