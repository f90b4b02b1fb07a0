//! The replay's writer: merges the workers' blocks in input order into the output log,
//! with the instance statistics on the log-time grid.

use super::*;

#[derive(Debug, Clone, Copy, Default)]
pub(super) struct WriteCounts {
    pub(super) telemetry: u64,
    pub(super) estimates: u64,
    pub(super) innovations: u64,
    pub(super) coefficients: u64,
    pub(super) stats: u64,
    pub(super) written: u64,
}

pub(super) struct Writer<'a> {
    pub(super) log: McapLog<std::io::BufWriter<std::fs::File>>,
    pub(super) instance: Id,
    pub(super) period_ns: u64,
    pub(super) next_instance_stats_ns: Option<u64>,
    pub(super) instance_seq: u32,
    pub(super) telemetry: u64,
    pub(super) vehicles: u64,
    /// The latest counters of each vehicle's statistics topic: the instance statistics
    /// sum them.
    pub(super) vehicle_counters: HashMap<Arc<str>, PipelineCounters>,
    /// Fleets seen, in order of appearance, with their instance-statistics topic.
    pub(super) fleets: Vec<(Arc<str>, Arc<str>)>,
    pub(super) counts: WriteCounts,
    pub(super) busy: Duration,
    pub(super) progress: &'a (dyn Fn(u64) + Sync),
}

pub(super) struct WriterReport {
    pub(super) busy: Duration,
    pub(super) cpu: Duration,
    pub(super) result: Result<WriteCounts, LogError>,
}

impl Writer<'_> {
    pub(super) fn run(
        mut self,
        pass: &Receiver<Block>,
        workers: &[Receiver<Block>],
    ) -> WriterReport {
        let cpu = thread_cpu();
        let result = self.write_all(pass, workers);
        let t = Instant::now();
        let result = result.and_then(|counts| self.log.finish().map(|()| counts));
        WriterReport {
            busy: self.busy + t.elapsed(),
            cpu: thread_cpu().saturating_sub(cpu),
            result,
        }
    }

    fn write_all(
        &mut self,
        pass: &Receiver<Block>,
        workers: &[Receiver<Block>],
    ) -> Result<WriteCounts, LogError> {
        let mut last_log_ns = 0;
        while let Ok(copied) = pass.recv() {
            let mut blocks = vec![copied];
            for rx in workers {
                // Every worker answers every block; a missing one means it panicked.
                let Ok(b) = rx.recv() else {
                    return Ok(self.counts);
                };
                blocks.push(b);
            }
            let t = Instant::now();
            self.merge_write(&blocks, &mut last_log_ns)?;
            (self.progress)(last_log_ns);
            self.busy += t.elapsed();
        }
        // The workers' final statistics, in key order (independent of the partition).
        let finals: Vec<Block> = workers.iter().filter_map(|rx| rx.recv().ok()).collect();
        let t = Instant::now();
        let mut order: Vec<(usize, usize)> = finals
            .iter()
            .enumerate()
            .flat_map(|(b, block)| (0..block.items.len()).map(move |i| (b, i)))
            .collect();
        order.sort_by(|a, b| {
            finals[a.0].items[a.1]
                .topic
                .cmp(&finals[b.0].items[b.1].topic)
        });
        for (b, i) in order {
            self.write_item(&finals[b], i, &mut last_log_ns)?;
        }
        let end_ns = last_log_ns;
        self.instance_stats(end_ns)?;
        self.busy += t.elapsed();
        Ok(self.counts)
    }

    /// Writes the blocks' items merged by input index (each block is in index order, and
    /// one index's items all come from one block).
    fn merge_write(&mut self, blocks: &[Block], last_log_ns: &mut u64) -> Result<(), LogError> {
        let mut heads = vec![0usize; blocks.len()];
        loop {
            let mut best: Option<(usize, u64)> = None;
            for (b, block) in blocks.iter().enumerate() {
                if let Some(item) = block.items.get(heads[b])
                    && best.is_none_or(|(_, ix)| item.index < ix)
                {
                    best = Some((b, item.index));
                }
            }
            let Some((b, index)) = best else {
                return Ok(());
            };
            // All items of this index, in order.
            while blocks[b]
                .items
                .get(heads[b])
                .is_some_and(|i| i.index == index)
            {
                self.write_item(&blocks[b], heads[b], last_log_ns)?;
                heads[b] += 1;
            }
        }
    }

    fn write_item(
        &mut self,
        block: &Block,
        i: usize,
        last_log_ns: &mut u64,
    ) -> Result<(), LogError> {
        let item = &block.items[i];
        self.log.write_payload(
            &item.topic,
            item.msg_path,
            item.log_time_ns,
            item.publish_time_ns,
            &block.payloads[item.start..item.end],
        )?;
        self.counts.written += 1;
        *last_log_ns = (*last_log_ns).max(item.log_time_ns);
        match &item.kind {
            ItemKind::Telemetry { fleet, new_vehicle } => {
                self.counts.telemetry += 1;
                self.telemetry += 1;
                self.vehicles += u64::from(*new_vehicle);
                if !self.fleets.iter().any(|(f, _)| f == fleet) {
                    let id = Id::new(fleet.as_ref()).expect("parsed from a key");
                    let topic = keys::estimator_stats(&id, &self.instance).into();
                    self.fleets.push((fleet.clone(), topic));
                }
                let log_ns = item.log_time_ns;
                let next = *self
                    .next_instance_stats_ns
                    .get_or_insert((log_ns / self.period_ns + 1) * self.period_ns);
                if log_ns >= next {
                    self.next_instance_stats_ns =
                        Some((log_ns / self.period_ns + 1) * self.period_ns);
                    self.instance_stats(log_ns.saturating_add(1))?;
                }
            }
            ItemKind::Estimate => self.counts.estimates += 1,
            ItemKind::Innovation => self.counts.innovations += 1,
            ItemKind::Coefficients => self.counts.coefficients += 1,
            ItemKind::VehicleStats(counters) => {
                self.counts.stats += 1;
                self.vehicle_counters.insert(item.topic.clone(), *counters);
            }
            ItemKind::Copied => {}
        }
        Ok(())
    }

    /// The instance's `EstimatorStatistics` on each fleet's key (as the live statistics
    /// thread publishes them): every message decoded, none rejected or dropped by a queue;
    /// the stamp screen's and the filters' drops summed over the vehicles' statistics.
    fn instance_stats(&mut self, log_ns: u64) -> Result<(), LogError> {
        let mut total = PipelineCounters::default();
        for c in self.vehicle_counters.values() {
            total.add(c);
        }
        let msg = EstimatorStatistics {
            header: MsgHeader::new(log_ns, self.instance_seq),
            instance: self.instance.to_string(),
            vehicles: self.vehicles as u32,
            received: self.telemetry,
            decoded: self.telemetry,
            dropped_late: total.late_dropped,
            rejected_stamp: total.rejected_stamp,
            dropped_duplicate: total.duplicates,
            clock_resets: total.clock_resets,
            ..Default::default()
        };
        self.instance_seq = self.instance_seq.wrapping_add(1);
        for (_, topic) in &self.fleets {
            self.log.write(topic, log_ns, log_ns, &msg)?;
            self.counts.written += 1;
            self.counts.stats += 1;
        }
        Ok(())
    }
}
