//! Declared key expressions, so that Zenoh routes the estimator's traffic by cached routes.
//!
//! Zenoh (1.10) caches a message's route on the resource of its key in the session's routing
//! tables, and only keys that something declared are resources. Any other key is matched
//! against the tree on every message, and at the `vehicles/` level that match visits *every*
//! child, so its cost grows with the number of declared vehicles. Two ways to be fast:
//! declare nothing per vehicle (the match then sees only the fleet-wide wildcards: a few
//! microseconds per message, the estimator's design until 2026-12-14), or declare *every*
//! key the estimator sends or receives, so that no message on the hot path is matched at
//! all. The second is about 2 us per received message cheaper (docs/performance.md), on
//! the condition that it is complete: one undeclared key of a fleet of N declared vehicles
//! costs O(N) per message. Hence:
//!
//! - inputs ([`DeclaredInputs`]): the first message of a vehicle, owned or not, declares
//!   all its input keys (telemetry of every kind, truth, reference) right in the subscriber
//!   callback, before its next message arrives;
//! - outputs: the worker that creates a vehicle's filters declares its estimate,
//!   coefficient and statistics keys ([`declare`]);
//! - both are undeclared when the vehicle has been idle for the idle timeout.
//!
//! What stays undeclared is off the hot path: instance statistics, replies to state
//! queries, and messages with keys the estimator rejects (counted as `rejected_key`).

use std::collections::HashMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use shoal_protocol::keys;
use shoal_protocol::{Id, TelemetryKind};
use tracing::debug;
use zenoh::Wait;
use zenoh::key_expr::KeyExpr;

/// Declares `key` on `session`; falls back to the undeclared key expression (correct, only
/// slower to route) if the declaration fails, which it does only when the session closes.
pub(crate) fn declare(session: &zenoh::Session, key: String) -> KeyExpr<'static> {
    match session.declare_keyexpr(key.clone()).wait() {
        Ok(declared) => declared,
        Err(e) => {
            debug!(key, "key expression not declared: {e}");
            KeyExpr::try_from(key).expect("protocol::keys builds valid key expressions")
        }
    }
}

/// Undeclares keys from [`declare`] (errors only mean the session is closing).
pub(crate) fn undeclare(
    session: &zenoh::Session,
    declared: impl IntoIterator<Item = KeyExpr<'static>>,
) {
    for key in declared {
        let _ = session.undeclare(key).wait();
    }
}

struct VehicleInputs {
    keys: Vec<KeyExpr<'static>>,
    /// Epoch of the last message seen from the vehicle.
    seen_epoch: u64,
}

/// The input keys of every vehicle heard from, declared on first sight.
///
/// Called from Zenoh's callback threads: one uncontended lock and one hash lookup per
/// message; the declarations (a walk of the routing tree each) only on a vehicle's first
/// message.
pub(crate) struct DeclaredInputs {
    session: zenoh::Session,
    fleet: Id,
    /// Advanced by [`DeclaredInputs::evict_idle`]; a coarse clock, so that a message costs
    /// no clock read.
    epoch: AtomicU64,
    vehicles: Mutex<HashMap<Box<str>, VehicleInputs>>,
}

impl DeclaredInputs {
    pub(crate) fn new(session: zenoh::Session, fleet: Id) -> Self {
        Self {
            session,
            fleet,
            epoch: AtomicU64::new(0),
            vehicles: Mutex::new(HashMap::new()),
        }
    }

    /// Records a message of `vehicle` (a valid id), declaring its input keys on first sight.
    pub(crate) fn seen(&self, vehicle: &str) {
        let epoch = self.epoch.load(Ordering::Relaxed);
        let mut vehicles = self
            .vehicles
            .lock()
            .expect("never poisoned: no panics while held");
        if let Some(v) = vehicles.get_mut(vehicle) {
            v.seen_epoch = epoch;
            return;
        }
        let Ok(id) = Id::new(vehicle) else { return };
        let fleet = &self.fleet;
        let keys = TelemetryKind::ALL
            .iter()
            .map(|kind| keys::telemetry(fleet, &id, *kind))
            .chain([keys::truth(fleet, &id), keys::reference(fleet, &id)])
            .map(|key| declare(&self.session, key))
            .collect();
        vehicles.insert(
            vehicle.into(),
            VehicleInputs {
                keys,
                seen_epoch: epoch,
            },
        );
    }

    /// Advances the epoch and undeclares the vehicles not seen for more than `idle_epochs`
    /// epochs; returns how many were forgotten. Called once per statistics period.
    pub(crate) fn evict_idle(&self, idle_epochs: u64) -> usize {
        let epoch = self.epoch.fetch_add(1, Ordering::Relaxed) + 1;
        let evicted: Vec<VehicleInputs> = {
            let mut vehicles = self
                .vehicles
                .lock()
                .expect("never poisoned: no panics while held");
            let idle: Vec<Box<str>> = vehicles
                .iter()
                .filter(|(_, v)| epoch.saturating_sub(v.seen_epoch) > idle_epochs)
                .map(|(k, _)| k.clone())
                .collect();
            idle.iter().filter_map(|k| vehicles.remove(k)).collect()
        };
        // Undeclared outside the lock: the callbacks keep running meanwhile.
        let n = evicted.len();
        undeclare(&self.session, evicted.into_iter().flat_map(|v| v.keys));
        n
    }

    /// Vehicles whose input keys are declared.
    #[cfg(test)]
    fn len(&self) -> usize {
        self.vehicles
            .lock()
            .expect("never poisoned: no panics while held")
            .len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    async fn session() -> zenoh::Session {
        let mut config = zenoh::Config::default();
        config
            .insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        config.insert_json5("listen/endpoints", "[]").unwrap();
        zenoh::open(config).await.unwrap()
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn inputs_are_declared_once_and_forgotten_when_idle() {
        let session = session().await;
        let inputs = DeclaredInputs::new(session.clone(), Id::new("f").unwrap());
        inputs.seen("a");
        inputs.seen("a");
        inputs.seen("b");
        assert_eq!(inputs.len(), 2);
        {
            let vehicles = inputs.vehicles.lock().unwrap();
            let a = &vehicles["a"];
            assert_eq!(a.keys.len(), TelemetryKind::ALL.len() + 2);
            let id = Id::new("a").unwrap();
            let fleet = Id::new("f").unwrap();
            let declared: Vec<&str> = a.keys.iter().map(|k| k.as_str()).collect();
            assert!(declared.contains(&keys::telemetry(&fleet, &id, TelemetryKind::Imu).as_str()));
            assert!(declared.contains(&keys::truth(&fleet, &id).as_str()));
        }
        // idle_epochs = 1: forgotten once more than one epoch passed without a message.
        assert_eq!(inputs.evict_idle(1), 0, "one epoch of silence is kept");
        inputs.seen("a");
        assert_eq!(inputs.evict_idle(1), 1, "b: two epochs without a message");
        assert_eq!(inputs.len(), 1);
        assert_eq!(
            inputs.evict_idle(1),
            1,
            "a: two epochs since its last message"
        );
        assert_eq!(inputs.len(), 0);
        inputs.seen("a");
        assert_eq!(inputs.len(), 1, "a returning vehicle is declared again");
        // An invalid id (the callers pass parsed ones) is ignored, not declared.
        inputs.seen("no/such");
        assert_eq!(inputs.len(), 1);
        session.close().await.unwrap();
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn a_declared_key_still_routes_to_a_wildcard_subscriber() {
        let session = session().await;
        let (tx, rx) = std::sync::mpsc::channel();
        let _sub = session
            .declare_subscriber(keys::select::fleet_telemetry(&Id::new("f").unwrap()))
            .callback(move |s| {
                let _ = tx.send(s.key_expr().as_str().to_owned());
            })
            .await
            .unwrap();
        let inputs = DeclaredInputs::new(session.clone(), Id::new("f").unwrap());
        inputs.seen("a");
        let dvl = keys::telemetry(
            &Id::new("f").unwrap(),
            &Id::new("a").unwrap(),
            TelemetryKind::Dvl,
        );
        let key = declare(&session, dvl.clone());
        session.put(&key, vec![1u8]).await.unwrap();
        let got = rx.recv_timeout(std::time::Duration::from_secs(5)).unwrap();
        assert_eq!(got, dvl);
        session.close().await.unwrap();
    }
}
