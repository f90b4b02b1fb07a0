//! A replay worker: owns its vehicles in a [`Fleet`] as the live worker does, and turns
//! each telemetry message into the items the live service would have logged for it (the
//! [`ReplaySink`] writes them into the blocks the writer merges).

use super::*;
use crate::fleet::{Emitted, Fleet, Received, Record, Sink};

/// The replay's key: fleet and vehicle (a log may hold several fleets).
type Key = (Id, Id);

/// Writes a worker's records into its current block, with their input index.
#[derive(Default)]
pub(super) struct ReplaySink {
    pub(super) block: Block,
    /// Vehicles created (not counting restarts after idleness).
    pub(super) vehicles: u64,
    /// `fleet/vehicle: why` of each vehicle whose pipeline could not be built.
    pub(super) unusable: Vec<String>,
}

/// A vehicle's topics.
pub(super) struct ReplayVehicle {
    fleet: Arc<str>,
    telemetry: [Arc<str>; 6],
    estimate: Vec<Arc<str>>,
    innovation: Vec<Arc<str>>,
    coefficients: Arc<str>,
    stats: Arc<str>,
}

impl Sink<Key> for ReplaySink {
    type Vehicle = ReplayVehicle;

    fn open(
        &mut self,
        (fleet, _): &Key,
        vehicle: &Id,
        pipeline: Result<&VehiclePipeline, &str>,
    ) -> ReplayVehicle {
        let (estimate, innovation) = match pipeline {
            Ok(p) => {
                let models = 0..p.models().len();
                (
                    models
                        .clone()
                        .map(|i| keys::estimate(fleet, vehicle, p.model_id(i)).into())
                        .collect(),
                    models
                        .map(|i| keys::innovation(fleet, vehicle, p.model_id(i)).into())
                        .collect(),
                )
            }
            Err(why) => {
                // Its telemetry is copied, without estimates.
                self.unusable.push(format!("{fleet}/{vehicle}: {why}"));
                (Vec::new(), Vec::new())
            }
        };
        ReplayVehicle {
            fleet: fleet.as_str().into(),
            telemetry: TelemetryKind::ALL.map(|k| keys::telemetry(fleet, vehicle, k).into()),
            estimate,
            innovation,
            coefficients: keys::coefficients(fleet, vehicle).into(),
            stats: keys::vehicle_stats(fleet, vehicle).into(),
        }
    }

    fn write(&mut self, v: &mut ReplayVehicle, e: &Emitted<'_>) {
        let (topic, kind) = match e.record {
            Record::Telemetry {
                kind, new_vehicle, ..
            } => {
                self.vehicles += u64::from(new_vehicle);
                let fleet = v.fleet.clone();
                (
                    &v.telemetry[kind.index()],
                    ItemKind::Telemetry { fleet, new_vehicle },
                )
            }
            Record::Estimate { model, .. } => (&v.estimate[model], ItemKind::Estimate),
            Record::Innovation { model } => (&v.innovation[model], ItemKind::Innovation),
            Record::Coefficients => (&v.coefficients, ItemKind::Coefficients),
            Record::VehicleStatistics { counters } => (&v.stats, ItemKind::VehicleStats(counters)),
        };
        self.block.push(
            e.index,
            topic.clone(),
            e.msg_path(),
            (e.log_time_ns, e.publish_time_ns),
            e.bytes,
            kind,
        );
    }

    fn close(&mut self, _: &Key, _: ReplayVehicle, _: bool) {}
}

pub(super) struct Worker {
    pub(super) fleet: Fleet<Key, ReplaySink>,
    pub(super) sink: ReplaySink,
    pub(super) busy: Duration,
}

/// What a worker reports when it is done.
pub(super) struct WorkerReport {
    pub(super) busy: Duration,
    pub(super) cpu: Duration,
    pub(super) vehicles: u64,
    pub(super) unusable: Vec<String>,
}

impl Worker {
    pub(super) fn run(mut self, rx: &Receiver<Vec<Job>>, tx: &SyncSender<Block>) -> WorkerReport {
        let cpu = thread_cpu();
        while let Ok(jobs) = rx.recv() {
            let t = Instant::now();
            self.sink.block = Block {
                items: Vec::with_capacity(jobs.len() * 2),
                payloads: Vec::with_capacity(jobs.len() * 256),
            };
            let received = jobs.into_iter().map(|job| Received {
                key: (job.fleet, job.vehicle),
                telemetry: job.telemetry,
                raw: None,
                receive_ns: job.log_time_ns,
                seen_ns: job.log_time_ns,
                index: job.index,
            });
            self.fleet.handle_all(received, &mut self.sink);
            self.busy += t.elapsed();
            if tx.send(std::mem::take(&mut self.sink.block)).is_err() {
                break;
            }
        }
        // Final statistics of every vehicle, as the live worker's last sweep.
        let t = Instant::now();
        self.fleet.finish(END_INDEX, &mut self.sink);
        self.busy += t.elapsed();
        let _ = tx.send(std::mem::take(&mut self.sink.block));
        WorkerReport {
            busy: self.busy,
            cpu: thread_cpu().saturating_sub(cpu),
            vehicles: self.sink.vehicles,
            unusable: self.sink.unusable,
        }
    }
}
