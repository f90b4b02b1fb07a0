//! Confirming the fix a filter was initialised from.
//!
//! A filter initialised from a position fix takes the fix's position with the fix's own
//! covariance. If that fix was an outlier (2 % of acoustic fixes are, 5-20 m off), the good
//! fixes after it are gated. Without this check the filter then held the outlier's position
//! until the gated-fix guard reset it at the third gated fix and re-initialised it at the
//! fourth: at a 10-s fix interval, 30 s about 10 m off and 10 s without an estimate
//! (docs/accuracy.md, "An outlier as the first fix").
//!
//! Until a fix agrees with it, the filter is *unconfirmed*. A fix agrees when it is
//! accepted and, with outlier figures ([`FixOutliers`](super::FixOutliers)), more likely
//! good than an outlier. Each fix that disagrees is kept as a candidate. When the next fix
//! that disagrees agrees with the candidate instead, two fixes outvote the one the filter
//! started from: the horizontal position is re-anchored on the newer fix, and the rest of
//! the state (velocities, yaw, biases) is kept. It is the two-of-three confirmation of a new
//! track in radar tracking, applied to the initial fix. The candidate is compared after the
//! filter's own displacement between the two stamps: the DVL and the model know that
//! displacement well, whatever the offset of the position.
//!
//! Only first verdicts count, as for the gated-fix guard: a late re-run repeats no vote.

use nalgebra::{Matrix2, Vector2};

/// The votes an unconfirmed filter has seen since its initialisation from a fix.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Unconfirmed {
    candidate: Option<Candidate>,
}

/// The last fix that disagreed with the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Candidate {
    fix_ne_m: Vector2<f64>,
    fix_cov_m2: Matrix2<f64>,
    /// The filter's horizontal position at the candidate's stamp, after its update (a fix
    /// taken for an outlier still moves the filter a little).
    filter_ne_m: Vector2<f64>,
}

/// One fix as the confirmation sees it: the fix and the filter's prior at its stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct FixVote {
    /// The fix agreed with the filter (accepted, and not taken for an outlier).
    pub agrees: bool,
    /// North, east of the fix (m) and their covariance (m^2).
    pub fix_ne_m: Vector2<f64>,
    pub fix_cov_m2: Matrix2<f64>,
    /// The filter's north, east (m) and their covariance (m^2) before the update.
    pub prior_ne_m: Vector2<f64>,
    pub prior_cov_m2: Matrix2<f64>,
    /// The filter's north, east (m) after the update (the prior if the fix was gated).
    pub posterior_ne_m: Vector2<f64>,
}

/// What a vote decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Decision {
    /// The fix agreed with the filter: the filter is confirmed.
    Confirmed,
    /// Still unconfirmed (the fix is the new candidate).
    Pending,
    /// The fix agreed with the previous candidate, not with the filter: re-anchor on it.
    Reanchor,
}

impl Unconfirmed {
    /// Counts one fix. `gate` is the chi-square threshold (2 dof) for the agreement of the
    /// fix with the candidate.
    pub fn vote(&mut self, v: &FixVote, gate: f64) -> Decision {
        if v.agrees {
            return Decision::Confirmed;
        }
        if let Some(c) = &self.candidate {
            // Where the candidate is now: moved by the filter's own displacement since it
            // (from its update there to the prediction here). The
            // covariance adds both fixes' and the filter's position covariance (which bounds
            // that of the displacement since the candidate).
            let e = (v.fix_ne_m - c.fix_ne_m) - (v.prior_ne_m - c.filter_ne_m);
            let s = v.fix_cov_m2 + c.fix_cov_m2 + v.prior_cov_m2;
            if let Some(chol) = s.cholesky()
                && e.dot(&chol.solve(&e)) <= gate
            {
                self.candidate = None;
                return Decision::Reanchor;
            }
        }
        self.candidate = Some(Candidate {
            fix_ne_m: v.fix_ne_m,
            fix_cov_m2: v.fix_cov_m2,
            filter_ne_m: v.posterior_ne_m,
        });
        Decision::Pending
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GATE: f64 = crate::ekf::config::CHI2_999_2;

    fn vote(agrees: bool, fix: (f64, f64), prior: (f64, f64)) -> FixVote {
        FixVote {
            agrees,
            fix_ne_m: Vector2::new(fix.0, fix.1),
            fix_cov_m2: Matrix2::identity(),
            prior_ne_m: Vector2::new(prior.0, prior.1),
            prior_cov_m2: Matrix2::identity(),
            posterior_ne_m: Vector2::new(prior.0, prior.1),
        }
    }

    #[test]
    fn an_agreeing_fix_confirms() {
        let mut u = Unconfirmed::default();
        assert_eq!(
            u.vote(&vote(true, (0.0, 0.0), (0.0, 0.0)), GATE),
            Decision::Confirmed
        );
    }

    #[test]
    fn two_disagreeing_fixes_that_agree_with_each_other_re_anchor() {
        // The filter started 10 m north of the truth and moves 8 m east between the fixes;
        // both fixes see the truth.
        let mut u = Unconfirmed::default();
        assert_eq!(
            u.vote(&vote(false, (0.0, 0.0), (10.0, 0.0)), GATE),
            Decision::Pending
        );
        assert_eq!(
            u.vote(&vote(false, (0.3, 8.2), (10.0, 8.0)), GATE),
            Decision::Reanchor
        );
    }

    #[test]
    fn the_displacement_is_taken_into_account() {
        // The same two fixes, but the filter did not move: the second fix is 8 m from where
        // the candidate would be (sigma sqrt(3) m).
        let mut u = Unconfirmed::default();
        u.vote(&vote(false, (0.0, 0.0), (10.0, 0.0)), GATE);
        assert_eq!(
            u.vote(&vote(false, (0.3, 8.2), (10.0, 0.0)), GATE),
            Decision::Pending
        );
    }

    #[test]
    fn disagreeing_fixes_that_disagree_with_each_other_keep_the_newest_as_candidate() {
        let mut u = Unconfirmed::default();
        u.vote(&vote(false, (0.0, 0.0), (10.0, 0.0)), GATE);
        // 12 m from the candidate: two outliers, or one of them is. No majority.
        assert_eq!(
            u.vote(&vote(false, (-12.0, 0.0), (10.0, 0.0)), GATE),
            Decision::Pending
        );
        // The third agrees with the second (the newest candidate).
        assert_eq!(
            u.vote(&vote(false, (-12.5, 0.5), (10.0, 0.0)), GATE),
            Decision::Reanchor
        );
    }

    #[test]
    fn the_displacement_starts_after_the_candidates_update() {
        // The candidate was taken for an outlier but still moved the filter from 10 m to
        // 4 m north; the filter does not move after that. The next fix agrees with it.
        let small = Matrix2::identity() * 0.25;
        let mut u = Unconfirmed::default();
        let candidate = FixVote {
            agrees: false,
            fix_ne_m: Vector2::zeros(),
            fix_cov_m2: small,
            prior_ne_m: Vector2::new(10.0, 0.0),
            prior_cov_m2: small,
            posterior_ne_m: Vector2::new(4.0, 0.0),
        };
        assert_eq!(u.vote(&candidate, GATE), Decision::Pending);
        let next = FixVote {
            prior_ne_m: Vector2::new(4.0, 0.0),
            posterior_ne_m: Vector2::new(4.0, 0.0),
            ..candidate
        };
        assert_eq!(u.vote(&next, GATE), Decision::Reanchor);
    }

    #[test]
    fn an_agreeing_fix_after_a_disagreeing_one_confirms() {
        // The initial fix was good and the second an outlier: the third confirms.
        let mut u = Unconfirmed::default();
        u.vote(&vote(false, (15.0, 0.0), (0.0, 0.0)), GATE);
        assert_eq!(
            u.vote(&vote(true, (0.1, 0.0), (0.0, 0.0)), GATE),
            Decision::Confirmed
        );
    }
}
