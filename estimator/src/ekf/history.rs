//! Bounded history for applying late measurements at their own stamp (roll back, apply,
//! re-run forward): every applied event, plus a checkpoint of the filter state (x, P,
//! inputs) after every [`CHECKPOINT_EVERY`]-th event. A late event rolls back to the last
//! checkpoint at or before its stamp and re-runs the events after it. Storing x and P only
//! at checkpoints keeps the per-event cost to copying the small event (the covariance is
//! most of an entry), at the price of re-running up to `CHECKPOINT_EVERY - 1` extra events
//! for each late one.

use std::collections::VecDeque;

use nalgebra::{SMatrix, SVector, Vector3, Vector6};

use super::update::Measurement;
use crate::model::Inputs;

/// Events between two checkpoints. At about 80 events per second a late fix re-runs its
/// ~80 events of lag plus at most 7 more; each checkpoint saves ~7 copies of x and P.
pub(crate) const CHECKPOINT_EVERY: usize = 8;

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

/// The filter state right after one event.
#[derive(Debug, Clone)]
pub(crate) struct Checkpoint<const N: usize> {
    /// Absolute index (see [`History`]) of the event this state follows.
    pub after: u64,
    pub stamp_ns: u64,
    pub x: SVector<f64, N>,
    pub p: SMatrix<f64, N, N>,
    pub inputs: Inputs,
}

/// Events in (stamp, arrival) order and checkpoints, trimmed to the window behind the
/// newest stamp. Events are addressed by an absolute index that grows as events are
/// appended (`first_abs` is the index of the oldest kept event), so checkpoints stay valid
/// when old events are dropped. Inserting a late event shifts the indices after it; the
/// checkpoints after it are dropped first and re-made by the re-run.
#[derive(Debug, Clone)]
pub(crate) struct History<const N: usize> {
    events: VecDeque<(u64, Event)>,
    first_abs: u64,
    checkpoints: VecDeque<Checkpoint<N>>,
    since_checkpoint: usize,
    window_ns: u64,
}

impl<const N: usize> History<N> {
    pub fn new(window_s: f64) -> Self {
        Self {
            events: VecDeque::with_capacity(256),
            first_abs: 0,
            checkpoints: VecDeque::with_capacity(64),
            since_checkpoint: 0,
            window_ns: (window_s * 1e9).round() as u64,
        }
    }

    pub fn window_ns(&self) -> u64 {
        self.window_ns
    }

    pub fn clear(&mut self) {
        self.first_abs += self.events.len() as u64;
        self.events.clear();
        self.checkpoints.clear();
        self.since_checkpoint = 0;
    }

    /// Absolute index one past the newest event.
    pub fn end_abs(&self) -> u64 {
        self.first_abs + self.events.len() as u64
    }

    /// The event at absolute index `abs`.
    pub fn event(&self, abs: u64) -> (u64, Event) {
        self.events[(abs - self.first_abs) as usize]
    }

    /// Appends an event (stamps are non-decreasing) applied with the filter now in `state`;
    /// takes a checkpoint when due (always for an anchor), and trims the window behind
    /// `now_ns`. The state is only read when a checkpoint is taken.
    pub fn push(&mut self, stamp_ns: u64, event: Event, state: impl FnOnce() -> State<N>) {
        if self.window_ns == 0 {
            return;
        }
        let abs = self.end_abs();
        self.events.push_back((stamp_ns, event));
        self.after_event(abs, matches!(event, Event::Anchor), state);
        self.trim(stamp_ns);
    }

    /// Counts one (re-)applied event at `abs` and takes a checkpoint when due.
    pub fn after_event(&mut self, abs: u64, force: bool, state: impl FnOnce() -> State<N>) {
        self.since_checkpoint += 1;
        if force || self.checkpoints.is_empty() || self.since_checkpoint >= CHECKPOINT_EVERY {
            let (stamp_ns, x, p, inputs) = state();
            self.checkpoints.push_back(Checkpoint {
                after: abs,
                stamp_ns,
                x,
                p,
                inputs,
            });
            self.since_checkpoint = 0;
        }
    }

    /// Prepares the re-run for a late event at `stamp_ns`: inserts it after every event
    /// stamped at or before it, drops the checkpoints after the last one at or before it
    /// and returns that checkpoint (to restore) and the late event's absolute index; `None`
    /// (nothing changed) when no checkpoint is that old.
    pub fn insert_late(&mut self, stamp_ns: u64, event: Event) -> Option<(Checkpoint<N>, u64)> {
        let ci = self
            .checkpoints
            .partition_point(|c| c.stamp_ns <= stamp_ns)
            .checked_sub(1)?;
        self.checkpoints.truncate(ci + 1);
        let pos = self.events.partition_point(|(s, _)| *s <= stamp_ns);
        self.events.insert(pos, (stamp_ns, event));
        self.since_checkpoint = 0;
        Some((self.checkpoints[ci].clone(), self.first_abs + pos as u64))
    }

    /// Drops what no late event within the window behind `now_ns` can need: checkpoints
    /// older than the newest one at or before the cut-off, and the events up to it.
    pub fn trim(&mut self, now_ns: u64) {
        let cutoff = now_ns.saturating_sub(self.window_ns);
        while self.checkpoints.len() > 1 && self.checkpoints[1].stamp_ns <= cutoff {
            self.checkpoints.pop_front();
        }
        if let Some(first) = self.checkpoints.front() {
            while self.first_abs <= first.after && !self.events.is_empty() {
                self.events.pop_front();
                self.first_abs += 1;
            }
        }
    }
}

/// What a checkpoint stores: stamp, x, P, inputs.
pub(crate) type State<const N: usize> = (u64, SVector<f64, N>, SMatrix<f64, N, N>, Inputs);
