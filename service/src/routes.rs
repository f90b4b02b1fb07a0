//! Declared key expressions, so that Zenoh routes the estimator's traffic by cached routes.
//!
//! Zenoh (1.10) caches a message's route on the resource of its key in the session's routing
//! tables, and only keys that something declared are resources. Any other key is matched
//! against the tree on every message, and at the `vehicles/` level that match visits *every*
//! child, so its cost grows with the number of declared vehicles. Two ways to be fast:
//! declare nothing per vehicle (the match then sees only the fleet-wide wildcards: a few
//! microseconds per message), or declare *every* key the estimator sends or receives, so
//! that no message on the hot path is matched at all. The second is about 2 us per received
//! message cheaper (docs/performance.md), on the condition that it is complete: one
//! undeclared key of a fleet of N declared vehicles costs O(N) per message. Hence:
//!
//! - inputs ([`DeclaredInputs`]): the worker that admits a vehicle (its first valid
//!   message, within `max_vehicles`) declares its telemetry keys (every kind); truth and
//!   reference keys are declared on their own first message, so that a fleet outside a
//!   simulation never declares them. A malformed message or a refused vehicle declares
//!   nothing. Declaring takes Zenoh's session and routing locks and scans the session's
//!   resources (O(N)), so it stays off the subscriber callback: there, a burst of new ids
//!   stalls reception for every vehicle until the senders' transport gives up (measured
//!   with 4 000 new ids at once). The price is paid when a whole fleet arrives at once:
//!   the messages queued before their worker admits their vehicle are routed undeclared
//!   (docs/operations.md);
//! - outputs: the worker that creates a vehicle's filters declares its estimate and
//!   statistics keys ([`Declarations::declare`]), and its coefficients key when it first
//!   publishes coefficients (identification on);
//! - both are undeclared when the vehicle has been idle for the idle timeout.
//!
//! What stays undeclared is off the hot path: instance statistics, replies to state
//! queries, and messages with keys the estimator rejects (counted as `rejected_key`).

use std::collections::HashMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use shoal_protocol::keys;
use shoal_protocol::{Id, TelemetryKind};
use tracing::{debug, warn};
use zenoh::Wait;
use zenoh::key_expr::KeyExpr;

/// Largest `zenoh.max_key_declarations`: Zenoh (1.10) numbers a session's key expression
/// declarations with a u16 that it never reuses, and once it wraps no message on a newly
/// declared key is delivered again; the rest of the id space is left to the session's
/// other users (in the demo, the simulated vehicles' publishers).
pub const MAX_KEY_DECLARATIONS: u64 = 60_000;

/// The session's key declarations, within a lifetime budget.
///
/// Every declaration spends one of Zenoh's never-reused expression ids, so the estimator
/// declares at most `budget` keys over its life; beyond that, keys are used undeclared:
/// still delivered, routed by matching instead of a cached route (slower by about the
/// cost measured in docs/performance.md), counted in [`Declarations::undeclared`] and
/// warned about once.
pub(crate) struct Declarations {
    session: zenoh::Session,
    budget: u64,
    declared: AtomicU64,
    undeclared: AtomicU64,
    warned: AtomicBool,
}

impl Declarations {
    pub(crate) fn new(session: zenoh::Session, budget: u64) -> Self {
        Self {
            session,
            budget: budget.min(MAX_KEY_DECLARATIONS),
            declared: AtomicU64::new(0),
            undeclared: AtomicU64::new(0),
            warned: AtomicBool::new(false),
        }
    }

    /// Declares `key` while the budget lasts, else (or if the declaration fails, which it
    /// does only when the session closes) returns it undeclared: correct, only slower to
    /// route.
    pub(crate) fn declare(&self, key: String) -> KeyExpr<'static> {
        let spent = self
            .declared
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| {
                (n < self.budget).then_some(n + 1)
            })
            .is_ok();
        if spent {
            match self.session.declare_keyexpr(key.clone()).wait() {
                Ok(declared) => return declared,
                Err(e) => debug!(key, "key expression not declared: {e}"),
            }
        } else {
            self.undeclared.fetch_add(1, Ordering::Relaxed);
            if !self.warned.swap(true, Ordering::Relaxed) {
                warn!(
                    budget = self.budget,
                    "key declaration budget spent (zenoh.max_key_declarations): new vehicles' keys are routed undeclared from now on (correct, slower)"
                );
            }
        }
        KeyExpr::try_from(key).expect("protocol::keys builds valid key expressions")
    }

    /// Undeclares keys from [`Declarations::declare`] (errors only mean the session is
    /// closing; an undeclared key is skipped by Zenoh's own check).
    pub(crate) fn undeclare(&self, keys: impl IntoIterator<Item = KeyExpr<'static>>) {
        for key in keys {
            let _ = self.session.undeclare(key).wait();
        }
    }

    /// Keys declared so far (each spent an expression id).
    #[cfg(test)]
    pub(crate) fn declared(&self) -> u64 {
        self.declared.load(Ordering::Relaxed)
    }

    /// Keys used undeclared because the budget was spent.
    pub(crate) fn undeclared(&self) -> u64 {
        self.undeclared.load(Ordering::Relaxed)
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

/// Per [`Input::slot`], declared once the vehicle was admitted (telemetry) or its first
/// message on the key was seen (truth, reference).
type VehicleInputs = [Option<KeyExpr<'static>>; INPUT_SLOTS];

/// The input keys of the vehicles the workers hold.
///
/// Declared when a worker admits a vehicle (its first valid message, within
/// `max_vehicles`), undeclared when it evicts it: a message on a garbage id or of a
/// refused vehicle declares nothing. Truth and reference keys are declared on their own
/// first message of an admitted vehicle. Called from Zenoh's callback threads for truth
/// and reference only: one uncontended lock and one hash lookup per message.
pub(crate) struct DeclaredInputs {
    declarations: std::sync::Arc<Declarations>,
    fleet: Id,
    /// foldhash, seeded per process (the ids come from the network), in place of SipHash.
    vehicles: Mutex<HashMap<Box<str>, VehicleInputs, foldhash::fast::RandomState>>,
}

impl DeclaredInputs {
    pub(crate) fn new(declarations: std::sync::Arc<Declarations>, fleet: Id) -> Self {
        Self {
            declarations,
            fleet,
            vehicles: Mutex::new(HashMap::default()),
        }
    }

    /// Declares the telemetry keys of an admitted vehicle.
    pub(crate) fn admit(&self, vehicle: &Id) {
        let mut vehicles = self
            .vehicles
            .lock()
            .expect("never poisoned: no panics while held");
        vehicles.entry(vehicle.as_str().into()).or_insert_with(|| {
            let mut keys: VehicleInputs = std::array::from_fn(|_| None);
            for kind in TelemetryKind::ALL {
                let input = Input::Telemetry(kind);
                keys[input.slot()] =
                    Some(self.declarations.declare(input.key(&self.fleet, vehicle)));
            }
            keys
        });
    }

    /// Records a message of `vehicle` on `input`: declares its key on its first message
    /// if the vehicle is admitted.
    pub(crate) fn seen(&self, vehicle: &str, input: Input) {
        let mut vehicles = self
            .vehicles
            .lock()
            .expect("never poisoned: no panics while held");
        let Some(keys) = vehicles.get_mut(vehicle) else {
            return;
        };
        let slot = input.slot();
        if keys[slot].is_none()
            && let Ok(id) = Id::new(vehicle)
        {
            keys[slot] = Some(self.declarations.declare(input.key(&self.fleet, &id)));
        }
    }

    /// Undeclares an evicted vehicle's input keys.
    pub(crate) fn forget(&self, vehicle: &str) {
        let removed = self
            .vehicles
            .lock()
            .expect("never poisoned: no panics while held")
            .remove(vehicle);
        // Undeclared outside the lock: the callbacks keep running meanwhile.
        if let Some(keys) = removed {
            self.declarations.undeclare(keys.into_iter().flatten());
        }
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
    async fn inputs_are_declared_on_admission_and_forgotten_on_eviction() {
        let session = session().await;
        let declarations = std::sync::Arc::new(Declarations::new(session.clone(), 1000));
        let fleet = Id::new("f").unwrap();
        let inputs = DeclaredInputs::new(declarations.clone(), fleet.clone());
        let (a, b) = (Id::new("a").unwrap(), Id::new("b").unwrap());
        // Truth of a vehicle not admitted (a garbage id, a refused vehicle): nothing.
        inputs.seen("a", Input::Truth);
        assert_eq!(inputs.len(), 0);
        assert_eq!(declarations.declared(), 0);
        inputs.admit(&a);
        inputs.admit(&a);
        inputs.seen("a", Input::Truth);
        inputs.seen("a", Input::Truth);
        inputs.admit(&b);
        let declared = |v: &str| -> Vec<String> {
            inputs.vehicles.lock().unwrap()[v]
                .iter()
                .flatten()
                .map(|k| k.as_str().to_owned())
                .collect()
        };
        let telemetry = |id: &Id| -> Vec<String> {
            TelemetryKind::ALL
                .iter()
                .map(|k| keys::telemetry(&fleet, id, *k))
                .collect()
        };
        let mut expected_a = telemetry(&a);
        expected_a.push(keys::truth(&fleet, &a));
        assert_eq!(declared("a"), expected_a);
        assert_eq!(declared("b"), telemetry(&b));
        let n = TelemetryKind::ALL.len() as u64;
        assert_eq!(declarations.declared(), 2 * n + 1, "each key once");
        inputs.forget("b");
        assert_eq!(inputs.len(), 1);
        inputs.forget("a");
        assert_eq!(inputs.len(), 0);
        inputs.admit(&a);
        assert_eq!(inputs.len(), 1, "a returning vehicle is declared again");
        session.close().await.unwrap();
    }

    /// A session with a wildcard subscriber, and a channel of the keys it receives.
    async fn subscribed() -> (
        zenoh::Session,
        std::sync::mpsc::Receiver<String>,
        zenoh::pubsub::Subscriber<()>,
    ) {
        let session = session().await;
        let (tx, rx) = std::sync::mpsc::channel();
        let sub = session
            .declare_subscriber(keys::select::fleet_telemetry(&Id::new("f").unwrap()))
            .callback(move |s| {
                let _ = tx.send(s.key_expr().as_str().to_owned());
            })
            .await
            .unwrap();
        (session, rx, sub)
    }

    fn depth_key(vehicle: &str) -> String {
        keys::telemetry(
            &Id::new("f").unwrap(),
            &Id::new(vehicle).unwrap(),
            TelemetryKind::Depth,
        )
    }

    /// Why the budget: Zenoh's expression ids are a u16 it never reuses, so after 65 535
    /// declarations in one session it hands out ids still in use, and a key declared
    /// before then (a vehicle that stayed) is no longer delivered. Should Zenoh manage the
    /// rollover one day, this test fails and the budget can go.
    #[tokio::test(flavor = "multi_thread")]
    async fn zenoh_loses_a_held_key_once_its_expression_ids_wrap() {
        let (session, rx, _sub) = subscribed().await;
        let held = session.declare_keyexpr(depth_key("held")).await.unwrap();
        for i in 0..70_000u32 {
            let key = session
                .declare_keyexpr(depth_key(&format!("v{i}")))
                .await
                .unwrap();
            session.undeclare(key).await.unwrap();
        }
        session.put(&held, vec![1u8]).await.unwrap();
        let got = rx.recv_timeout(std::time::Duration::from_secs(3));
        assert!(got.is_err(), "delivered after the wrap: {got:?}");
        session.close().await.unwrap();
    }

    /// The same churn through the budget: the held key and a new one are delivered, the
    /// keys beyond the budget go undeclared.
    #[tokio::test(flavor = "multi_thread")]
    async fn keys_beyond_the_budget_are_undeclared_and_still_delivered() {
        let (session, rx, _sub) = subscribed().await;
        let declarations = Declarations::new(session.clone(), MAX_KEY_DECLARATIONS);
        let held = declarations.declare(depth_key("held"));
        for i in 0..70_000u32 {
            let key = declarations.declare(depth_key(&format!("v{i}")));
            declarations.undeclare([key]);
        }
        assert_eq!(declarations.declared(), MAX_KEY_DECLARATIONS);
        assert_eq!(declarations.undeclared(), 70_001 - MAX_KEY_DECLARATIONS);
        let fresh = declarations.declare(depth_key("new"));
        for key in [&held, &fresh] {
            session.put(key, vec![1u8]).await.unwrap();
            let got = rx.recv_timeout(std::time::Duration::from_secs(5)).unwrap();
            assert_eq!(got, key.as_str());
        }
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
        let declarations = Declarations::new(session.clone(), 10);
        let dvl = keys::telemetry(
            &Id::new("f").unwrap(),
            &Id::new("a").unwrap(),
            TelemetryKind::Dvl,
        );
        let key = declarations.declare(dvl.clone());
        session.put(&key, vec![1u8]).await.unwrap();
        let got = rx.recv_timeout(std::time::Duration::from_secs(5)).unwrap();
        assert_eq!(got, dvl);
        session.close().await.unwrap();
    }
}
