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

/// Events between two checkpoints. At about 90 events per second (the kinematic filters,
/// which take every IMU sample) a fix 1 s late re-runs its ~90 events of lag plus at most
/// 15 more. A checkpoint is most of the history's memory (x, P and the inputs: 1 576
/// bytes at 13 states, against 112 per event), so this spacing sets the history's size:
/// 16 holds half the memory of 8, for about 4 more re-run events per late fix on average.
pub(crate) const CHECKPOINT_EVERY: usize = 16;

/// Initial capacity of the event buffer (see [`History::new`]).
const INITIAL_EVENTS: usize = 128;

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
    /// An empty history of `window_s`. Its buffers start small (3 s of about 35 events per
    /// second, a dynamic filter's with 10 Hz thruster reports) and grow by doubling to
    /// what the filter's event rate needs (a kinematic filter takes every IMU sample too),
    /// instead of starting at a size that fits every filter.
    pub fn new(window_s: f64) -> Self {
        Self {
            events: VecDeque::with_capacity(INITIAL_EVENTS),
            first_abs: 0,
            checkpoints: VecDeque::with_capacity(INITIAL_EVENTS / CHECKPOINT_EVERY),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Pushes `seconds` of events at `rate_hz` and returns the buffers' capacities.
    fn capacities_at(rate_hz: u64, seconds: u64) -> (usize, usize) {
        let mut h = History::<10>::new(3.0);
        let period_ns = 1_000_000_000 / rate_hz;
        for i in 0..rate_hz * seconds {
            let state = || {
                (
                    i * period_ns,
                    SVector::zeros(),
                    SMatrix::zeros(),
                    Inputs::default(),
                )
            };
            h.push(i * period_ns, Event::Thrust(Vector6::zeros()), state);
        }
        (h.events.capacity(), h.checkpoints.capacity())
    }

    #[test]
    fn the_buffers_follow_the_event_rate() {
        // 3 s of events at 30 per second, plus the ones back to the checkpoint before the
        // cut-off, fit the initial buffers; at 90 per second they grow to what that rate
        // needs, and no further.
        let (events, checkpoints) = capacities_at(30, 60);
        assert_eq!(
            (events, checkpoints),
            (INITIAL_EVENTS, INITIAL_EVENTS / CHECKPOINT_EVERY)
        );
        let (events, checkpoints) = capacities_at(90, 60);
        assert!((270..=512).contains(&events), "{events} events");
        assert!(
            (17..=32).contains(&checkpoints),
            "{checkpoints} checkpoints"
        );
    }
}
