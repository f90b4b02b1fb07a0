//! Two hypotheses about an ambiguous position fix, decided by the next fix.
//!
//! The weighing of `outliers.rs` decides on one fix alone. A filter that is uncertain (a
//! minute into a DVL outage its position sigma is several metres) cannot tell a 7-m outlier
//! from its own drift, takes most of it, and moves its velocity and, in the INS, its tilt
//! and gyro biases with it; the next good fixes then look like outliers and are gated, and
//! the error grows for a minute (docs/accuracy.md, "An outlier in the outage, decided by the next fix").
//!
//! The next fix can tell. So when a fix's outlier probability `beta` is not negligible
//! (at least [`MIN_FORK_PROBABILITY`]), the filter, which applies the fix as weighed, also
//! keeps two silent copies of itself from before it: one that never applies the fix (the
//! hypothesis that it was an outlier, prior probability `beta`) and one that applies it in
//! full (a good fix, `1 - beta`). Both take every later event as the filter does. At the
//! next fix each gives that fix a likelihood, the mixture `(1 - p) N(nu; 0, S) + p L1(nu)`
//! of a good fix and an outlier under its own innovation. When the outlier hypothesis has
//! the larger posterior (`beta L_outlier > (1 - beta) L_good`), it replaces the filter;
//! otherwise the filter goes on unchanged, as it would without the copies. Either way the
//! copies are dropped, and the new fix may start two new ones. This is multiple-hypothesis
//! tracking pruned at each fix (an N-scan of one). The weighed filter itself is not one of
//! the hypotheses: its covariance is the mixture's, widened along the fix's step, so it
//! would explain a next fix from either hypothesis almost equally well.
//!
//! Cost: up to three filters while copies are held, only after ambiguous fixes; confident
//! filters (beta about 1e-6 for a good fix) never fork.
//!
//! The copies are silent: they count nothing, record no innovations and log no resets. The
//! filter's counters, recorded innovations and settings stay the filter's when the outlier
//! hypothesis wins ([`Counters::fix_switches`](super::Counters::fix_switches) counts that).
//! A reset, re-initialisation, coefficient change ([`Ekf::model_mut`]) or new outlier
//! figures drop the copies.

use super::update::Innovation;
use super::{Counters, Ekf, Event, ProcessModel, UpdateOutcome};

/// The smallest outlier probability of an accepted fix for which the filter keeps the
/// hypothesis that it was one. Below it the copy would win only against odds of 99 to 1:
/// confident filters (beta about 1e-6 for a good fix) never fork.
pub const MIN_FORK_PROBABILITY: f64 = 0.01;

/// The two pure hypotheses about the last ambiguous fix, next to the filter (which took
/// it as weighed).
pub(super) struct Alternative<M: ProcessModel<N>, const N: usize> {
    /// The filter as if the fix had been an outlier (never applied).
    pub(super) outlier: Ekf<M, N>,
    /// The filter as if the fix had been good (applied in full, not weighed).
    pub(super) good: Ekf<M, N>,
    /// `ln(P(outlier) / P(good))` given that fix: `ln(beta / (1 - beta))`.
    pub(super) log_odds: f64,
}

/// The first verdict of a position fix: its innovation, and whether it updated the state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct FixVerdict {
    pub(super) innovation: Innovation,
    pub(super) accepted: bool,
}

impl<M: ProcessModel<N>, const N: usize> Ekf<M, N> {
    /// Whether a fix handed to this filter now may leave the two hypotheses behind.
    fn keeps_hypotheses(&self) -> bool {
        self.config.fix_hypotheses
            && self.config.robust_fixes
            && self.fixes.outliers.is_some()
            && self.initialised
            && !self.fixes.is_alternative
    }

    /// One non-fix event, given to the hypotheses as well.
    pub(super) fn feed_with_hypotheses(&mut self, stamp_ns: u64, event: Event) -> UpdateOutcome {
        if let Some(alt) = self.fixes.alternative.as_mut() {
            alt.outlier.apply_and_reanchor(stamp_ns, event);
            alt.good.apply_and_reanchor(stamp_ns, event);
            if !(alt.outlier.initialised && alt.good.initialised) {
                self.fixes.alternative = None;
            }
        }
        let out = self.apply_and_reanchor(stamp_ns, event);
        if !self.initialised {
            self.fixes.alternative = None;
        }
        out
    }

    /// A position fix: decides the last ambiguous fix if there is one (the outlier
    /// hypothesis replaces the filter when it explains this fix better), applies this fix,
    /// and keeps the two hypotheses about it if it is ambiguous.
    pub(super) fn decide_fix_hypotheses(&mut self, stamp_ns: u64, event: Event) -> UpdateOutcome {
        let mut before = self.keeps_hypotheses().then(|| self.fork());
        self.fixes.last_verdict = None;
        let out = self.apply_and_reanchor(stamp_ns, event);
        let mut verdict = self.fixes.last_verdict.take();
        if let Some(alt) = self.fixes.alternative.take() {
            let Alternative {
                mut outlier,
                mut good,
                log_odds,
            } = *alt;
            let outlier_before = before.is_some().then(|| outlier.fork());
            let verdict_of = |ekf: &mut Self| {
                ekf.fixes.last_verdict = None;
                ekf.apply_and_reanchor(stamp_ns, event);
                ekf.fixes.last_verdict.take()
            };
            let (outlier_verdict, good_verdict) = (verdict_of(&mut outlier), verdict_of(&mut good));
            let outliers = self.fixes.outliers;
            let log_likelihood =
                |v: Option<FixVerdict>| outliers?.log_likelihood_of(&v?.innovation);
            if let (Some(l_outlier), Some(l_good)) = (
                log_likelihood(outlier_verdict),
                log_likelihood(good_verdict),
            ) && outlier.initialised
                && log_odds + l_outlier - l_good > 0.0
            {
                self.adopt(outlier);
                self.counters.fix_switches += 1;
                verdict = outlier_verdict;
                before = outlier_before;
            }
        }
        if let (Some(before), Some(v), Some(outliers)) = (before, verdict, self.fixes.outliers)
            && v.accepted
            && self.initialised
        {
            let beta = outliers.outlier_probability_of(&v.innovation);
            if (MIN_FORK_PROBABILITY..1.0).contains(&beta) {
                // The good hypothesis: the fix in full, as the plain update takes it.
                let mut good = before.fork();
                good.config.robust_fixes = false;
                good.apply_and_reanchor(stamp_ns, event);
                if good.initialised {
                    self.fixes.alternative = Some(Box::new(Alternative {
                        outlier: before,
                        good,
                        log_odds: (beta / (1.0 - beta)).ln(),
                    }));
                    self.counters.fix_forks += 1;
                }
            }
        }
        out
    }

    /// A silent copy of the estimation state (no thrust function: the copy receives the
    /// thrust as events; no counters, no recorded innovations, no copy of its own).
    pub(super) fn fork(&self) -> Self {
        Self {
            model: self.model.clone(),
            config: self.config.clone(),
            x: self.x,
            p: self.p,
            stamp_ns: self.stamp_ns,
            inputs: self.inputs,
            initialised: self.initialised,
            counters: Counters::default(),
            history: self.history.clone(),
            last_reset: self.last_reset,
            fixes: self.fixes.for_alternative(),
            seed_yaw: self.seed_yaw,
            seed_depth: self.seed_depth,
            thrust_fn: None,
            rotor_commands: Vec::new(),
            var_bound: self.var_bound,
            gyro_bias_ix: self.gyro_bias_ix,
            pattern: self.pattern.clone(),
            record_innovations: false,
            innovations: Vec::new(),
        }
    }

    /// Takes the estimation state of `other` (the winning copy); counters, recorded
    /// innovations, settings and the thrust function stay this filter's.
    fn adopt(&mut self, other: Self) {
        self.model = other.model;
        self.x = other.x;
        self.p = other.p;
        self.stamp_ns = other.stamp_ns;
        self.inputs = other.inputs;
        self.initialised = other.initialised;
        self.history = other.history;
        self.last_reset = other.last_reset;
        self.fixes.gated_streak = other.fixes.gated_streak;
        self.fixes.unconfirmed = other.fixes.unconfirmed;
        self.seed_yaw = other.seed_yaw;
        self.seed_depth = other.seed_depth;
        self.pattern = other.pattern;
    }

    /// Whether a copy (the hypothesis that the last ambiguous fix was an outlier) is held.
    pub fn holds_alternative(&self) -> bool {
        self.fixes.alternative.is_some()
    }
}
