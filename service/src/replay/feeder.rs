//! The reader side of a replay: each decoded record routed as it comes, telemetry to its
//! vehicle's worker, truth and reference paths copied through, old outputs dropped.

use super::*;

/// The reader side: routes each record as it is decoded.
pub(super) struct Feeder {
    pub(super) to_workers: Vec<SyncSender<Vec<Job>>>,
    pub(super) pass_tx: SyncSender<Block>,
    pub(super) jobs: Vec<Vec<Job>>,
    pub(super) pass: Block,
    pub(super) in_block: usize,
    pub(super) index: u64,
    pub(super) scratch: Vec<u8>,
    pub(super) topics: HashMap<String, Arc<str>>,
    pub(super) copied: u64,
    pub(super) replaced: u64,
    pub(super) blocked: Duration,
    pub(super) failed: bool,
}

impl Feeder {
    pub(super) fn push(&mut self, record: LogRecord) {
        let index = self.index;
        self.index += 1;
        let LogRecord {
            log_time_ns,
            publish_time_ns,
            fleet,
            entry,
        } = record;
        match entry {
            LogEntry::Telemetry { vehicle, telemetry } => {
                let w = shard_of(vehicle.as_str(), self.jobs.len());
                self.jobs[w].push(Job {
                    index,
                    log_time_ns,
                    fleet,
                    vehicle,
                    telemetry,
                });
            }
            LogEntry::Truth { vehicle, truth } => {
                let topic = self.topic(keys::truth(&fleet, &vehicle));
                self.copy(index, topic, (log_time_ns, publish_time_ns), &truth);
            }
            LogEntry::Reference { vehicle, path } => {
                let topic = self.topic(keys::reference(&fleet, &vehicle));
                self.copy(index, topic, (log_time_ns, publish_time_ns), &path);
            }
            LogEntry::Estimate { .. }
            | LogEntry::Innovation { .. }
            | LogEntry::Coefficients { .. }
            | LogEntry::VehicleStats { .. }
            | LogEntry::EstimatorStats { .. } => self.replaced += 1,
        }
        self.in_block += 1;
        if self.in_block >= BLOCK_RECORDS {
            self.flush();
        }
    }

    fn topic(&mut self, key: String) -> Arc<str> {
        if let Some(t) = self.topics.get(&key) {
            return t.clone();
        }
        let t: Arc<str> = key.as_str().into();
        self.topics.insert(key, t.clone());
        t
    }

    fn copy<M: Message>(&mut self, index: u64, topic: Arc<str>, times: (u64, u64), msg: &M) {
        // Decoded messages re-encode to their logged bytes (the codec is canonical).
        if encode_into(msg, &mut self.scratch).is_ok() {
            self.pass.push(
                index,
                topic,
                M::MSG_PATH,
                times,
                &self.scratch,
                ItemKind::Copied,
            );
            self.copied += 1;
        }
    }

    /// Hands the current block to the workers and the writer (every worker gets a batch,
    /// possibly empty, so that the writer can pair the blocks up).
    pub(super) fn flush(&mut self) {
        if self.in_block == 0 || self.failed {
            return;
        }
        self.in_block = 0;
        let t = Instant::now();
        for (tx, jobs) in self.to_workers.iter().zip(&mut self.jobs) {
            let batch = std::mem::replace(jobs, Vec::with_capacity(BLOCK_RECORDS));
            self.failed |= tx.send(batch).is_err();
        }
        self.failed |= self.pass_tx.send(std::mem::take(&mut self.pass)).is_err();
        self.blocked += t.elapsed();
    }
}
