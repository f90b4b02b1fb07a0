//! Bounded history of applied events with the filter state after each, for applying
//! late measurements at their own stamp (roll back, apply, re-run forward).

use std::collections::VecDeque;

use nalgebra::{SMatrix, SVector, Vector3, Vector6};

use super::update::Measurement;
use crate::model::Inputs;

/// Something the filter applied at a stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Event {
    /// The state was (re)initialised here; nothing to re-apply.
    Anchor,
    /// New IMU sample: held input, plus the gyro-r update when enabled.
    Imu {
        specific_force: Vector3<f64>,
        angular_rate: Vector3<f64>,
    },
    /// New generalized thrust (held input).
    Thrust(Vector6<f64>),
    /// A measurement update.
    Meas(Measurement),
}

/// One event and the filter state right after it.
#[derive(Debug, Clone)]
pub(crate) struct Entry<const N: usize> {
    pub stamp_ns: u64,
    pub event: Event,
    pub x: SVector<f64, N>,
    pub p: SMatrix<f64, N, N>,
    pub inputs: Inputs,
}

/// Entries in (stamp, arrival) order, trimmed to the window behind the newest stamp.
#[derive(Debug, Clone)]
pub(crate) struct History<const N: usize> {
    entries: VecDeque<Entry<N>>,
    window_ns: u64,
}

impl<const N: usize> History<N> {
    pub fn new(window_s: f64) -> Self {
        Self {
            entries: VecDeque::with_capacity(256),
            window_ns: (window_s * 1e9).round() as u64,
        }
    }

    pub fn window_ns(&self) -> u64 {
        self.window_ns
    }

    pub fn clear(&mut self) {
        self.entries.clear();
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn get(&self, i: usize) -> &Entry<N> {
        &self.entries[i]
    }

    pub fn get_mut(&mut self, i: usize) -> &mut Entry<N> {
        &mut self.entries[i]
    }

    /// Index of the last entry with a stamp at or before `stamp_ns`.
    pub fn last_at_or_before(&self, stamp_ns: u64) -> Option<usize> {
        let after = self.entries.partition_point(|e| e.stamp_ns <= stamp_ns);
        after.checked_sub(1)
    }

    /// Inserts at `index` (entries after it keep their order).
    pub fn insert(&mut self, index: usize, entry: Entry<N>) {
        self.entries.insert(index, entry);
    }

    /// Appends an entry (stamps are non-decreasing) and trims the window behind `now_ns`,
    /// always keeping one entry at or before the cut-off to roll back to.
    pub fn push(&mut self, entry: Entry<N>, now_ns: u64) {
        if self.window_ns == 0 {
            return;
        }
        self.entries.push_back(entry);
        self.trim(now_ns);
    }

    pub fn trim(&mut self, now_ns: u64) {
        let cutoff = now_ns.saturating_sub(self.window_ns);
        while self.entries.len() > 1 && self.entries[1].stamp_ns <= cutoff {
            self.entries.pop_front();
        }
    }
}
