//! Admission control: at most `max_vehicles` vehicles held by all the workers together.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use tracing::warn;

/// `max_vehicles`: how many vehicles the workers hold at most, shared by all of them.
pub(crate) struct Admission {
    max: u64,
    held: AtomicU64,
    refused: AtomicU64,
    warned: AtomicBool,
}

impl Admission {
    pub(crate) fn new(max: u64) -> Self {
        Self {
            max,
            held: AtomicU64::new(0),
            refused: AtomicU64::new(0),
            warned: AtomicBool::new(false),
        }
    }

    /// Takes a place for a new vehicle; false (counted, warned once) when all are held.
    pub(crate) fn take(&self) -> bool {
        let taken = self
            .held
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| {
                (n < self.max).then_some(n + 1)
            })
            .is_ok();
        if !taken {
            self.refused.fetch_add(1, Ordering::Relaxed);
            if !self.warned.swap(true, Ordering::Relaxed) {
                warn!(
                    max_vehicles = self.max,
                    "max_vehicles held: messages of new vehicles are dropped (counted in dropped_refused) until vehicles leave"
                );
            }
        }
        taken
    }

    /// Gives back the place of a vehicle that left.
    pub(crate) fn release(&self) {
        let _ = self
            .held
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
    }

    /// Messages dropped because their vehicle found no place.
    pub(crate) fn refused(&self) -> u64 {
        self.refused.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn places_are_taken_refused_counted_and_given_back() {
        let a = Admission::new(2);
        assert!(a.take() && a.take());
        assert!(!a.take());
        assert!(!a.take());
        assert_eq!(a.refused(), 2);
        a.release();
        assert!(a.take());
        // Releasing more than was taken never wraps.
        for _ in 0..5 {
            a.release();
        }
        assert!(a.take() && a.take() && !a.take());
    }
}
