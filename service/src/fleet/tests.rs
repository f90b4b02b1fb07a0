//! Unit tests of the fleet engine, through a sink that records what it is given.

use super::*;
use crate::pipeline::tests::at_rest_message;

/// What a sink saw, in order.
#[derive(Debug, Clone, PartialEq)]
enum Seen {
    Open {
        vehicle: String,
        usable: bool,
    },
    Close {
        vehicle: String,
        usable: bool,
    },
    Telemetry {
        vehicle: String,
        new_vehicle: bool,
        usable: bool,
        log_ns: u64,
    },
    Estimate {
        vehicle: String,
        log_ns: u64,
        index: u64,
    },
    Statistics {
        vehicle: String,
        log_ns: u64,
        index: u64,
        messages: u64,
    },
    Other {
        vehicle: String,
    },
}

#[derive(Default)]
struct Recorder {
    seen: Vec<Seen>,
}

impl Sink<Box<str>> for Recorder {
    type Vehicle = String;

    fn open(&mut self, key: &Box<str>, id: &Id, p: Result<&VehiclePipeline, &str>) -> String {
        assert_eq!(&**key, id.as_str());
        self.seen.push(Seen::Open {
            vehicle: key.to_string(),
            usable: p.is_ok(),
        });
        key.to_string()
    }

    fn write(&mut self, v: &mut String, e: &Emitted<'_>) {
        assert!(!e.bytes.is_empty());
        let vehicle = v.clone();
        self.seen.push(match e.record {
            Record::Telemetry {
                new_vehicle,
                usable,
                ..
            } => Seen::Telemetry {
                vehicle,
                new_vehicle,
                usable,
                log_ns: e.log_time_ns,
            },
            Record::Estimate { .. } => Seen::Estimate {
                vehicle,
                log_ns: e.log_time_ns,
                index: e.index,
            },
            Record::VehicleStatistics { counters } => Seen::Statistics {
                vehicle,
                log_ns: e.log_time_ns,
                index: e.index,
                messages: counters.messages,
            },
            _ => Seen::Other { vehicle },
        });
    }

    fn close(&mut self, key: &Box<str>, v: String, usable: bool) {
        assert_eq!(&**key, v);
        self.seen.push(Seen::Close { vehicle: v, usable });
    }
}

const S: u64 = 1_000_000_000;

fn rules(statistics: Statistics) -> FleetRules {
    FleetRules {
        idle_ns: 5 * S,
        statistics,
        output_clock: OutputClock::AfterTrigger,
    }
}

fn fleet<S2: Sink<Box<str>>>(
    rules: FleetRules,
    admission: Option<Arc<Admission>>,
) -> Fleet<Box<str>, S2> {
    let mut vehicles = VehicleSettings::default();
    vehicles
        .by_id
        .insert("broken".into(), "/nonexistent/description.toml".into());
    Fleet::new(rules, vehicles, PipelineConfig::default(), admission)
}

/// A vehicle at rest (a fix every 100 messages, DVL, heading and IMU between): stamps and
/// receive times from `t0_ns`, one message every 20 ms.
fn messages(vehicle: &str, t0_ns: u64, n: u64, index0: u64) -> Vec<Received<Box<str>>> {
    (0..n)
        .map(|k| {
            let t = t0_ns + k * 20_000_000;
            Received {
                key: vehicle.into(),
                telemetry: at_rest_message(k, t, 100, 0.0),
                raw: None,
                receive_ns: t,
                seen_ns: t,
                index: index0 + k,
            }
        })
        .collect()
}

fn count(seen: &[Seen], f: impl Fn(&Seen) -> bool) -> usize {
    seen.iter().filter(|s| f(s)).count()
}

#[test]
fn a_vehicle_is_created_on_its_first_message_and_starts_afresh_after_idleness() {
    let mut sink = Recorder::default();
    let mut f = fleet(rules(Statistics::Sweep), None);
    f.handle_all(messages("a", 10 * S, 500, 0), &mut sink);
    let first = sink.seen.clone();
    assert_eq!(
        first[0],
        Seen::Open {
            vehicle: "a".into(),
            usable: true
        }
    );
    let news = count(&first, |s| {
        matches!(
            s,
            Seen::Telemetry {
                new_vehicle: true,
                ..
            }
        )
    });
    assert_eq!(news, 1, "only the first message creates the vehicle");
    assert_eq!(count(&first, |s| matches!(s, Seen::Telemetry { .. })), 500);
    // Estimates follow their trigger, logged 1 ns after it (AfterTrigger), with its index.
    let estimates: Vec<_> = first
        .iter()
        .filter_map(|s| match s {
            Seen::Estimate { log_ns, index, .. } => Some((*log_ns, *index)),
            _ => None,
        })
        .collect();
    assert!(estimates.len() > 10, "{} estimates", estimates.len());
    for (log_ns, index) in &estimates {
        assert_eq!(*log_ns, 10 * S + index * 20_000_000 + 1);
    }
    assert_eq!(f.counters().messages, 500);

    // 6 s of silence (idle_ns 5 s): the next message closes the vehicle and opens it again.
    sink.seen.clear();
    f.handle_all(messages("a", 26 * S, 10, 500), &mut sink);
    assert_eq!(
        sink.seen[0],
        Seen::Close {
            vehicle: "a".into(),
            usable: true
        }
    );
    assert_eq!(
        sink.seen[1],
        Seen::Open {
            vehicle: "a".into(),
            usable: true
        }
    );
    assert!(matches!(
        sink.seen[2],
        Seen::Telemetry {
            new_vehicle: false,
            ..
        }
    ));
    // The forgotten filters' counters stay in the total.
    assert_eq!(f.counters().messages, 510);
}

#[test]
fn max_vehicles_refuses_new_vehicles_until_a_sweep_forgets_one() {
    let admission = Arc::new(Admission::new(1));
    let mut sink = Recorder::default();
    let mut f = fleet(rules(Statistics::Sweep), Some(admission.clone()));
    f.handle_all(messages("a", 10 * S, 50, 0), &mut sink);
    let before = sink.seen.len();
    for m in messages("b", 11 * S, 5, 50) {
        assert!(!f.handle(m, &mut sink), "b has no place");
    }
    assert_eq!(sink.seen.len(), before, "nothing of b reaches the sink");
    assert_eq!(admission.refused(), 5);

    // A sweep before the idle timeout builds statistics; after it, forgets `a`.
    f.sweep(99, 12 * S, &mut sink);
    assert!(matches!(
        sink.seen.last(),
        Some(Seen::Statistics {
            log_ns: 99,
            messages: 50,
            ..
        })
    ));
    f.sweep(100, 20 * S, &mut sink);
    assert_eq!(
        sink.seen.last(),
        Some(&Seen::Close {
            vehicle: "a".into(),
            usable: true
        })
    );
    assert!(f.running().next().is_none());
    assert!(f.handle(messages("b", 21 * S, 1, 60).remove(0), &mut sink));
    assert!(f.running().any(|(k, ..)| &**k == "b"));
}

#[test]
fn an_unusable_vehicle_passes_its_telemetry_on_and_holds_its_place() {
    let mut sink = Recorder::default();
    let mut f = fleet(rules(Statistics::Sweep), None);
    f.handle_all(messages("broken", 10 * S, 300, 0), &mut sink);
    f.handle_all(messages("broken", 20 * S, 3, 300), &mut sink);
    assert_eq!(
        sink.seen[0],
        Seen::Open {
            vehicle: "broken".into(),
            usable: false
        }
    );
    assert_eq!(
        count(&sink.seen, |s| matches!(s, Seen::Open { .. })),
        1,
        "not re-created"
    );
    assert_eq!(
        count(&sink.seen, |s| matches!(
            s,
            Seen::Telemetry { usable: false, .. }
        )),
        303
    );
    assert_eq!(sink.seen.len(), 304, "no estimates: {:?}", sink.seen.last());
    assert!(f.running().next().is_none());
    f.sweep(0, 30 * S, &mut sink);
    assert_eq!(
        sink.seen.last(),
        Some(&Seen::Close {
            vehicle: "broken".into(),
            usable: false
        })
    );
}

#[test]
fn statistics_follow_the_log_grid_and_close_the_run_in_key_order() {
    let mut sink = Recorder::default();
    let mut f = fleet(rules(Statistics::LogGrid { period_ns: S }), None);
    // Two vehicles interleaved over 3 s from 10.5 s: grid points at 11, 12 and 13 s.
    let mut all: Vec<_> = messages("b", 10 * S + S / 2, 150, 0);
    all.extend(messages("a", 10 * S + S / 2, 150, 1000));
    all.sort_by_key(|m| m.receive_ns);
    f.handle_all(all, &mut sink);
    let stats: Vec<_> = sink
        .seen
        .iter()
        .filter_map(|s| match s {
            Seen::Statistics {
                vehicle, log_ns, ..
            } => Some((vehicle.clone(), *log_ns)),
            _ => None,
        })
        .collect();
    // Each vehicle's first message at or past 11, 12 and 13 s (its last is at 13.48 s).
    assert_eq!(count_for(&stats, "a"), 3);
    assert_eq!(count_for(&stats, "b"), 3);
    for (_, log_ns) in &stats {
        assert!(
            [11 * S + 1, 12 * S + 1, 13 * S + 1].contains(log_ns),
            "{log_ns}"
        );
    }
    sink.seen.clear();
    f.finish(u64::MAX, &mut sink);
    let last = 10 * S + S / 2 + 149 * 20_000_000;
    assert_eq!(
        sink.seen,
        vec![
            Seen::Statistics {
                vehicle: "a".into(),
                log_ns: last,
                index: u64::MAX,
                messages: 150
            },
            Seen::Statistics {
                vehicle: "b".into(),
                log_ns: last,
                index: u64::MAX,
                messages: 150
            },
        ]
    );
}

fn count_for(stats: &[(String, u64)], vehicle: &str) -> usize {
    stats.iter().filter(|(v, _)| v == vehicle).count()
}

#[test]
fn a_tuple_of_sinks_hands_each_record_to_every_member_in_order() {
    let mut one = fleet::<Recorder>(rules(Statistics::Sweep), None);
    let mut alone = Recorder::default();
    one.handle_all(messages("a", 10 * S, 200, 0), &mut alone);

    let mut both =
        fleet::<(Recorder, Option<Recorder>, Option<Recorder>)>(rules(Statistics::Sweep), None);
    let mut sinks = (Recorder::default(), Some(Recorder::default()), None);
    both.handle_all(messages("a", 10 * S, 200, 0), &mut sinks);
    assert_eq!(sinks.0.seen, alone.seen);
    assert_eq!(sinks.1.as_ref().unwrap().seen, alone.seen);
}
