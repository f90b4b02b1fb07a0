//! What a filter keeps about its position fixes to survive bad ones, in one place: the
//! gated-fix streak (the divergence guard), the confirmation of a filter initialised from
//! a fix (`anchor.rs`), the vehicle's outlier figures (`outliers.rs`) and the two
//! hypotheses about the last ambiguous fix (`hypotheses.rs`).

use super::anchor::Unconfirmed;
use super::hypotheses::{Alternative, FixVerdict};
use super::outliers::FixOutliers;
use crate::ProcessModel;

/// A filter's fix-robustness state.
pub(super) struct FixState<M: ProcessModel<N>, const N: usize> {
    /// Position fixes gated in a row; at the guard's limit the filter is reset.
    pub(super) gated_streak: u32,
    /// Set while a filter initialised from a fix has not been confirmed by a later one.
    pub(super) unconfirmed: Option<Unconfirmed>,
    /// A re-anchoring happened in this event: the history before it is dropped.
    pub(super) reanchored: bool,
    /// The vehicle's fix outlier figures ([`Ekf::set_fix_outliers`](crate::Ekf::set_fix_outliers)).
    pub(super) outliers: Option<FixOutliers>,
    /// The filter without the last ambiguous fix and with it in full, until the next fix
    /// decides.
    pub(super) alternative: Option<Box<Alternative<M, N>>>,
    /// The first verdict of the position fix being processed.
    pub(super) last_verdict: Option<FixVerdict>,
    /// This filter is one of those copies: it keeps none of its own and logs nothing.
    pub(super) is_alternative: bool,
}

impl<M: ProcessModel<N>, const N: usize> FixState<M, N> {
    /// The state of a new filter: nothing seen, no outlier figures.
    pub(super) fn new() -> Self {
        Self {
            gated_streak: 0,
            unconfirmed: None,
            reanchored: false,
            outliers: None,
            alternative: None,
            last_verdict: None,
            is_alternative: false,
        }
    }

    /// The state of a hypothesis copy of a filter whose state is `self`: the same streak,
    /// confirmation and figures, no hypotheses of its own.
    pub(super) fn for_alternative(&self) -> Self {
        Self {
            gated_streak: self.gated_streak,
            unconfirmed: self.unconfirmed,
            reanchored: false,
            outliers: self.outliers,
            alternative: None,
            last_verdict: None,
            is_alternative: true,
        }
    }
}
