//! Which vehicles this instance estimates. A replaceable policy: a later version splits a
//! fleet between instances found through their liveliness tokens; today one instance owns
//! every vehicle ([`OwnAll`]) or a fixed subset ([`OwnMatching`]).

use crate::config::glob_match;

/// Decides, per message, whether this instance estimates a vehicle. Called on Zenoh's
/// callback threads: must be cheap and must not block.
pub trait OwnershipPolicy: Send + Sync {
    /// Whether this instance owns `vehicle` of `fleet`.
    fn owns(&self, fleet: &str, vehicle: &str) -> bool;
}

/// Owns every vehicle (a single estimator per fleet).
#[derive(Debug, Clone, Copy, Default)]
pub struct OwnAll;

impl OwnershipPolicy for OwnAll {
    fn owns(&self, _fleet: &str, _vehicle: &str) -> bool {
        true
    }
}

/// Owns the vehicles whose id matches one of the `*` patterns.
#[derive(Debug, Clone, Default)]
pub struct OwnMatching {
    /// Glob patterns over vehicle ids.
    pub patterns: Vec<String>,
}

impl OwnershipPolicy for OwnMatching {
    fn owns(&self, _fleet: &str, vehicle: &str) -> bool {
        self.patterns.iter().any(|p| glob_match(p, vehicle))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn policies() {
        assert!(OwnAll.owns("f", "x"));
        let p = OwnMatching {
            patterns: vec!["be1-*".into(), "auv".into()],
        };
        assert!(p.owns("f", "be1-0"));
        assert!(p.owns("f", "auv"));
        assert!(!p.owns("f", "be2-0"));
    }
}
