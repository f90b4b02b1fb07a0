//! Stamp sanity and duplicate screening of one vehicle's telemetry, before any filter sees it.
//!
//! A filter trusts stamps: one message stamped in 2038 would move its clock there and make
//! every later message "late". So each vehicle's messages are screened against the vehicle's
//! own recent clock (the newest stamp accepted, and the receive time it came at):
//!
//! - **zero stamps** (an unset header, or a time before the epoch): rejected, except the first
//!   message of each kind (a clock that starts at zero samples every sensor at t = 0 once,
//!   and a late sensor's t = 0 sample, such as an acoustic fix, arrives after others);
//! - **future**: more than `max_future_s` ahead of the newest stamp, plus what the receive
//!   clock advanced since then times `max_clock_rate` (an accelerated simulation runs its
//!   stamps faster than the receive clock);
//! - **past**: more than `max_past_s` behind the newest stamp (the filters' history holds
//!   `filter.history_s`, less than this; what falls between is dropped as late by the filter);
//! - **duplicates**: a header (sequence number and stamp) equal to one of the last
//!   [`DUPLICATE_WINDOW`] of the same kind: a message delivered twice.
//!
//! A rejected message never (re-)initialises anything. **Clock reset rule**: when
//! `clock_reset_after` messages in a row are rejected as future or past and agree with each
//! other (each within the window of the one before), the vehicle's clock has changed (a
//! restarted agent, a corrected clock): the screen adopts the new clock and the caller
//! re-initialises the vehicle's filters ([`Screened::ClockReset`]).

use serde::{Deserialize, Serialize};
use shoal_protocol::{Telemetry, TelemetryKind};

/// Headers remembered per kind for duplicate detection.
pub const DUPLICATE_WINDOW: usize = 16;

/// Stamp screening settings (`[stamps]` of the service configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StampSettings {
    /// Largest jump ahead of the vehicle's newest stamp (s), beyond what the receive clock
    /// allows. Default 10, range 0.1..=86400.
    pub max_future_s: f64,
    /// Largest step behind the vehicle's newest stamp (s). Default 10, range 0.1..=86400.
    pub max_past_s: f64,
    /// How much faster than the receive clock a vehicle's stamps may run (an accelerated
    /// simulation or replay). Default 1000, range 1..=1e6.
    pub max_clock_rate: f64,
    /// Consecutive, mutually consistent out-of-window messages after which the vehicle's
    /// clock counts as reset and its filters re-initialise. Default 20 (0.4 s of a 50 Hz
    /// IMU), range 2..=10000.
    pub clock_reset_after: u32,
}

impl Default for StampSettings {
    fn default() -> Self {
        Self {
            max_future_s: 10.0,
            max_past_s: 10.0,
            max_clock_rate: 1000.0,
            clock_reset_after: 20,
        }
    }
}

/// Why a message was refused by the screen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampReject {
    /// Stamped zero (or before the epoch).
    Zero,
    /// Too far ahead of the vehicle's clock.
    Future,
    /// Too far behind the vehicle's clock.
    Past,
    /// The same header as a recent message of its kind.
    Duplicate,
}

/// The screen's verdict on one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Screened {
    /// Use it.
    Accept,
    /// Use it on a fresh set of filters: the vehicle's clock was reset.
    ClockReset,
    /// Drop it, counted.
    Reject(StampReject),
}

/// Counters of one vehicle's screen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ScreenCounters {
    /// Rejected for their stamp (zero, future, past).
    pub rejected_stamp: u64,
    /// Dropped as duplicates.
    pub duplicates: u64,
    /// Clock resets adopted.
    pub clock_resets: u64,
}

/// A run of rejected messages that may be a new clock.
#[derive(Debug, Clone, Copy)]
struct Run {
    newest_ns: u64,
    receive_ns: u64,
    count: u32,
}

/// One vehicle's screen.
#[derive(Debug, Clone)]
pub struct StampScreen {
    max_future_ns: f64,
    max_past_ns: u64,
    max_clock_rate: f64,
    clock_reset_after: u32,
    /// Newest accepted stamp and the receive time it came at; `None` before the first.
    newest: Option<(u64, u64)>,
    /// Per kind: whether a message was seen (for the zero-stamp rule), and the last headers.
    seen: [bool; TelemetryKind::ALL.len()],
    recent: [[(u32, u64); DUPLICATE_WINDOW]; TelemetryKind::ALL.len()],
    recent_len: [u8; TelemetryKind::ALL.len()],
    recent_next: [u8; TelemetryKind::ALL.len()],
    run: Option<Run>,
    counters: ScreenCounters,
}

impl StampScreen {
    /// A screen with `settings` (validated by the service configuration).
    pub fn new(settings: &StampSettings) -> Self {
        Self {
            max_future_ns: settings.max_future_s * 1e9,
            max_past_ns: (settings.max_past_s * 1e9) as u64,
            max_clock_rate: settings.max_clock_rate,
            clock_reset_after: settings.clock_reset_after,
            newest: None,
            seen: [false; TelemetryKind::ALL.len()],
            recent: [[(0, 0); DUPLICATE_WINDOW]; TelemetryKind::ALL.len()],
            recent_len: [0; TelemetryKind::ALL.len()],
            recent_next: [0; TelemetryKind::ALL.len()],
            run: None,
            counters: ScreenCounters::default(),
        }
    }

    /// Counters so far.
    pub fn counters(&self) -> ScreenCounters {
        self.counters
    }

    /// Screens `msg`, received at `receive_ns` (wall clock live, log time in replay).
    pub fn check(&mut self, msg: &Telemetry, receive_ns: u64) -> Screened {
        let header = msg.header();
        let stamp_ns = header.stamp_ns();
        let kind = msg.kind().index();
        if stamp_ns == 0 && self.seen[kind] {
            self.counters.rejected_stamp += 1;
            return Screened::Reject(StampReject::Zero);
        }
        let recent = &self.recent[kind][..usize::from(self.recent_len[kind])];
        if recent.contains(&(header.seq, stamp_ns)) {
            self.counters.duplicates += 1;
            return Screened::Reject(StampReject::Duplicate);
        }
        let verdict = match self.newest {
            None => Screened::Accept,
            Some((newest_ns, newest_receive_ns)) => {
                match self.window(stamp_ns, newest_ns, receive_ns, newest_receive_ns) {
                    None => Screened::Accept,
                    Some(reject) => self.out_of_window(reject, stamp_ns, receive_ns),
                }
            }
        };
        match verdict {
            Screened::Accept | Screened::ClockReset => {
                if verdict == Screened::ClockReset {
                    self.counters.clock_resets += 1;
                    self.newest = None;
                    self.seen = [false; TelemetryKind::ALL.len()];
                    self.recent_len = [0; TelemetryKind::ALL.len()];
                }
                self.run = None;
                self.seen[kind] = true;
                if self.newest.is_none_or(|(n, _)| stamp_ns >= n) {
                    self.newest = Some((stamp_ns, receive_ns));
                }
                self.remember(kind, header.seq, stamp_ns);
            }
            Screened::Reject(_) => self.counters.rejected_stamp += 1,
        }
        verdict
    }

    /// `Some(reason)` when `stamp_ns` lies outside the window around `newest_ns`.
    fn window(
        &self,
        stamp_ns: u64,
        newest_ns: u64,
        receive_ns: u64,
        newest_receive_ns: u64,
    ) -> Option<StampReject> {
        if stamp_ns >= newest_ns {
            let elapsed_ns = receive_ns.saturating_sub(newest_receive_ns) as f64;
            let allowed_ns = self.max_future_ns + elapsed_ns * self.max_clock_rate;
            ((stamp_ns - newest_ns) as f64 > allowed_ns).then_some(StampReject::Future)
        } else {
            (newest_ns - stamp_ns > self.max_past_ns).then_some(StampReject::Past)
        }
    }

    /// Extends (or starts) the run of out-of-window messages; a long enough consistent run
    /// is a new clock.
    fn out_of_window(&mut self, reject: StampReject, stamp_ns: u64, receive_ns: u64) -> Screened {
        let continues = self.run.is_some_and(|run| {
            self.window(stamp_ns, run.newest_ns, receive_ns, run.receive_ns)
                .is_none()
        });
        let run = match (continues, self.run) {
            (true, Some(mut run)) => {
                run.count += 1;
                if stamp_ns > run.newest_ns {
                    run.newest_ns = stamp_ns;
                    run.receive_ns = receive_ns;
                }
                run
            }
            _ => Run {
                newest_ns: stamp_ns,
                receive_ns,
                count: 1,
            },
        };
        if run.count >= self.clock_reset_after {
            return Screened::ClockReset;
        }
        self.run = Some(run);
        Screened::Reject(reject)
    }

    fn remember(&mut self, kind: usize, seq: u32, stamp_ns: u64) {
        let next = usize::from(self.recent_next[kind]);
        self.recent[kind][next] = (seq, stamp_ns);
        self.recent_next[kind] = ((next + 1) % DUPLICATE_WINDOW) as u8;
        self.recent_len[kind] =
            (usize::from(self.recent_len[kind]) + 1).min(DUPLICATE_WINDOW) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shoal_protocol::{Depth, Imu, MsgHeader};

    const S: u64 = 1_000_000_000;

    fn imu(stamp_ns: u64, seq: u32) -> Telemetry {
        Telemetry::Imu(Imu {
            header: MsgHeader::new(stamp_ns, seq),
            ..Imu::default()
        })
    }

    fn depth(stamp_ns: u64, seq: u32) -> Telemetry {
        Telemetry::Depth(Depth {
            header: MsgHeader::new(stamp_ns, seq),
            ..Depth::default()
        })
    }

    fn screen() -> StampScreen {
        StampScreen::new(&StampSettings::default())
    }

    #[test]
    fn a_steady_clock_passes_and_a_far_future_stamp_is_rejected() {
        let mut s = screen();
        let wall = 1_800_000_000 * S;
        for i in 0..100u32 {
            let t = wall + u64::from(i) * 20_000_000;
            assert_eq!(s.check(&imu(t, i), t), Screened::Accept, "{i}");
        }
        // A fix stamped in 2038, one message: rejected, and the clock is untouched.
        let far = i32::MAX as u64 * S;
        assert_eq!(
            s.check(&depth(far, 0), wall + 2 * S),
            Screened::Reject(StampReject::Future)
        );
        let t = wall + 2 * S;
        assert_eq!(s.check(&imu(t, 100), t), Screened::Accept);
        assert_eq!(s.counters().rejected_stamp, 1);
        assert_eq!(s.counters().clock_resets, 0);
    }

    #[test]
    fn a_long_silence_is_no_future_jump() {
        let mut s = screen();
        assert_eq!(s.check(&imu(5 * S, 0), 100 * S), Screened::Accept);
        // 300 s later on both clocks.
        assert_eq!(s.check(&imu(305 * S, 1), 400 * S), Screened::Accept);
        // An accelerated simulation: 100 s of stamps in 1 s of receive time.
        assert_eq!(s.check(&imu(405 * S, 2), 401 * S), Screened::Accept);
    }

    #[test]
    fn zero_stamps_are_rejected_after_the_first_of_each_kind() {
        let mut s = screen();
        // A simulated clock starting at zero: the first sample of each kind is at t = 0.
        assert_eq!(s.check(&imu(0, 0), 10), Screened::Accept);
        assert_eq!(s.check(&depth(0, 0), 10), Screened::Accept);
        assert_eq!(s.check(&imu(0, 1), 20), Screened::Reject(StampReject::Zero));
        assert_eq!(s.check(&imu(20_000_000, 2), 30), Screened::Accept);
        // A late sensor's first sample at t = 0 (an acoustic fix a second late) arrives
        // after the clock moved: still the first of its kind. Its second is rejected.
        let fix = |seq: u32| {
            Telemetry::Fix(shoal_protocol::PositionFix {
                header: MsgHeader::new(0, seq),
                ..Default::default()
            })
        };
        assert_eq!(s.check(&fix(0), 40), Screened::Accept);
        assert_eq!(s.check(&fix(1), 50), Screened::Reject(StampReject::Zero));
        assert_eq!(s.counters().rejected_stamp, 2);
    }

    #[test]
    fn duplicates_are_dropped_and_distinct_kinds_are_not_duplicates() {
        let mut s = screen();
        assert_eq!(s.check(&imu(S, 7), S), Screened::Accept);
        assert_eq!(
            s.check(&imu(S, 7), S),
            Screened::Reject(StampReject::Duplicate)
        );
        assert_eq!(s.check(&depth(S, 7), S), Screened::Accept);
        // Same seq, other stamp: a restarted publisher, not a duplicate.
        assert_eq!(s.check(&imu(S + 1, 7), S), Screened::Accept);
        // Out of the window of remembered headers: no longer detected.
        for i in 0..DUPLICATE_WINDOW as u32 {
            let t = 2 * S + u64::from(i);
            assert_eq!(s.check(&imu(t, 100 + i), t), Screened::Accept);
        }
        assert_eq!(s.check(&imu(S, 7), 3 * S), Screened::Accept);
        assert_eq!(s.counters().duplicates, 1);
    }

    #[test]
    fn a_consistent_new_clock_is_adopted_after_the_stated_run() {
        let mut s = screen();
        let wall = 1_800_000_000 * S;
        for i in 0..50u32 {
            let t = wall + u64::from(i) * 20_000_000;
            assert_eq!(s.check(&imu(t, i), t), Screened::Accept);
        }
        // The agent restarts on a simulated clock from zero: its first message of each kind
        // is at 0 (past by 57 years), then 20 ms apart.
        let receive = wall + S;
        let after = StampSettings::default().clock_reset_after;
        let mut verdicts = Vec::new();
        for i in 0..after {
            let t = u64::from(i + 1) * 20_000_000;
            verdicts.push(s.check(&imu(t, i), receive + u64::from(i) * 20_000_000));
        }
        assert!(
            verdicts[..after as usize - 1]
                .iter()
                .all(|v| *v == Screened::Reject(StampReject::Past)),
            "{verdicts:?}"
        );
        assert_eq!(verdicts[after as usize - 1], Screened::ClockReset);
        assert_eq!(s.counters().clock_resets, 1);
        // The new clock is the vehicle's clock now.
        let t = u64::from(after + 1) * 20_000_000;
        assert_eq!(s.check(&imu(t, after), receive + S), Screened::Accept);
        assert_eq!(
            s.check(&imu(wall + 2 * S, 999), receive + S),
            Screened::Reject(StampReject::Future)
        );
    }

    #[test]
    fn scattered_bad_stamps_never_reset_the_clock() {
        let mut s = screen();
        let wall = 1_800_000_000 * S;
        let mut rejected = 0;
        for i in 0..2000u32 {
            let t = wall + u64::from(i) * 20_000_000;
            // Every other message is garbage, each far from the previous garbage one.
            let msg = if i % 2 == 0 {
                imu(t, i)
            } else {
                depth(u64::from(i) * 3600 * S, i)
            };
            match s.check(&msg, t) {
                Screened::ClockReset => panic!("reset at {i}"),
                Screened::Reject(_) => rejected += 1,
                Screened::Accept => {}
            }
        }
        assert_eq!(rejected, 1000);
    }
}
