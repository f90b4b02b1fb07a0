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
//!   its telemetry keys (every kind) right in the subscriber callback, before its next
//!   message arrives; truth and reference keys are declared on their own first message,
//!   so that a fleet outside a simulation never declares them. Both costs count: every
//!   declaration, and every message on a key not yet declared, walks the routing tree past
//!   every declared vehicle, so a fleet arriving at once costs O(N^2) in them. Declaring
//!   each telemetry kind on its own first message instead was measured worse (one
//!   undeclared first message per kind instead of per vehicle; docs/performance.md);
//! - outputs: the worker that creates a vehicle's filters declares its estimate and
//!   statistics keys ([`declare`]), and its coefficients key when it first publishes
//!   coefficients (identification on);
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

/// An input key of a vehicle: what a subscriber callback saw a message on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Input {
    /// A telemetry stream.
    Telemetry(TelemetryKind),
    /// Simulator ground truth.
    Truth,
    /// Reference path.
    Reference,
}

/// Input keys per vehicle: every telemetry kind, truth, reference.
const INPUT_SLOTS: usize = TelemetryKind::ALL.len() + 2;

impl Input {
    fn slot(self) -> usize {
        match self {
            Self::Telemetry(kind) => kind.index(),
            Self::Truth => TelemetryKind::ALL.len(),
            Self::Reference => TelemetryKind::ALL.len() + 1,
        }
    }

    fn key(self, fleet: &Id, vehicle: &Id) -> String {
        match self {
            Self::Telemetry(kind) => keys::telemetry(fleet, vehicle, kind),
            Self::Truth => keys::truth(fleet, vehicle),
            Self::Reference => keys::reference(fleet, vehicle),
        }
    }
}

struct VehicleInputs {
    /// Per [`Input::slot`], declared once the first message on the key was seen.
    keys: [Option<KeyExpr<'static>>; INPUT_SLOTS],
    /// Epoch of the last message seen from the vehicle.
    seen_epoch: u64,
}

/// The input keys of every vehicle heard from, each declared on its first message.
///
/// Called from Zenoh's callback threads: one uncontended lock, one hash lookup and one
/// array check per message; a declaration (a walk of the routing tree) only on a key's
/// first message.
pub(crate) struct DeclaredInputs {
    session: zenoh::Session,
    fleet: Id,
    /// Advanced by [`DeclaredInputs::evict_idle`]; a coarse clock, so that a message costs
    /// no clock read.
    epoch: AtomicU64,
    /// Looked up on every received message: foldhash, seeded per process (the ids come
    /// from the network), in place of SipHash.
    vehicles: Mutex<HashMap<Box<str>, VehicleInputs, foldhash::fast::RandomState>>,
}

impl DeclaredInputs {
    pub(crate) fn new(session: zenoh::Session, fleet: Id) -> Self {
        Self {
            session,
            fleet,
            epoch: AtomicU64::new(0),
            vehicles: Mutex::new(HashMap::default()),
        }
    }

    /// Records a message of `vehicle` (a valid id) on `input`: declares the vehicle's
    /// telemetry keys on its first message, and a truth or reference key on its own first
    /// message.
    pub(crate) fn seen(&self, vehicle: &str, input: Input) {
        let epoch = self.epoch.load(Ordering::Relaxed);
        let mut vehicles = self
            .vehicles
            .lock()
            .expect("never poisoned: no panics while held");
        let slot = input.slot();
        if let Some(v) = vehicles.get_mut(vehicle) {
            v.seen_epoch = epoch;
            if v.keys[slot].is_some() {
                return;
            }
        }
        let Ok(id) = Id::new(vehicle) else { return };
        let entry = vehicles.entry(vehicle.into()).or_insert_with(|| {
            let mut keys: [Option<KeyExpr<'static>>; INPUT_SLOTS] = std::array::from_fn(|_| None);
            for kind in TelemetryKind::ALL {
                let input = Input::Telemetry(kind);
                keys[input.slot()] = Some(declare(&self.session, input.key(&self.fleet, &id)));
            }
            VehicleInputs {
                keys,
                seen_epoch: epoch,
            }
        });
        if entry.keys[slot].is_none() {
            entry.keys[slot] = Some(declare(&self.session, input.key(&self.fleet, &id)));
        }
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
        undeclare(
            &self.session,
            evicted
                .into_iter()
                .flat_map(|v| v.keys.into_iter().flatten()),
        );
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
        let imu = Input::Telemetry(TelemetryKind::Imu);
        inputs.seen("a", imu);
        inputs.seen("a", imu);
        inputs.seen("a", Input::Truth);
        inputs.seen("b", Input::Reference);
        assert_eq!(inputs.len(), 2);
        let declared = |v: &str| -> Vec<String> {
            inputs.vehicles.lock().unwrap()[v]
                .keys
                .iter()
                .flatten()
                .map(|k| k.as_str().to_owned())
                .collect()
        };
        let fleet = Id::new("f").unwrap();
        let (a, b) = (Id::new("a").unwrap(), Id::new("b").unwrap());
        let telemetry = |id: &Id| -> Vec<String> {
            TelemetryKind::ALL
                .iter()
                .map(|k| keys::telemetry(&fleet, id, *k))
                .collect()
        };
        // Every telemetry key on first sight, truth and reference only once seen, each once.
        let mut expected_a = telemetry(&a);
        expected_a.push(keys::truth(&fleet, &a));
        assert_eq!(declared("a"), expected_a);
        let mut expected_b = telemetry(&b);
        expected_b.push(keys::reference(&fleet, &b));
        assert_eq!(declared("b"), expected_b);
        inputs.seen("b", Input::Truth);
        inputs.seen("b", Input::Telemetry(TelemetryKind::Fix));
        assert_eq!(declared("b").len(), TelemetryKind::ALL.len() + 2);
        // idle_epochs = 1: forgotten once more than one epoch passed without a message.
        assert_eq!(inputs.evict_idle(1), 0, "one epoch of silence is kept");
        inputs.seen("a", imu);
        assert_eq!(inputs.evict_idle(1), 1, "b: two epochs without a message");
        assert_eq!(inputs.len(), 1);
        assert_eq!(
            inputs.evict_idle(1),
            1,
            "a: two epochs since its last message"
        );
        assert_eq!(inputs.len(), 0);
        inputs.seen("a", imu);
        assert_eq!(inputs.len(), 1, "a returning vehicle is declared again");
        // An invalid id (the callers pass parsed ones) is ignored, not declared.
        inputs.seen("no/such", imu);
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
        inputs.seen("a", Input::Telemetry(TelemetryKind::Dvl));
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
