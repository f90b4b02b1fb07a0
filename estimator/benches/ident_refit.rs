//! Cost of identification: one refit of a full window (180 s fitted + 20 s held out at the
//! default 2 rows/s), and 1000 vehicles each refitting once, i.e. one second of a fleet's
//! refit load (target: under 10 % of one core, i.e. under 100 ms).
//!
//! Each iteration is one second of a vehicle's life: two new rows enter the window (two old
//! ones leave) and the vehicle refits, so the block cache does the work it does in service
//! (the new rows' block, the rows crossing the Huber threshold, the combine), not less.
//! `..._full_window_reference` is the same on the full-window reference path (every row
//! regressed, weighted and QR-factored at every refit: the cost before the block cache).

// `criterion_group!` defines an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use shoal_estimator::{IdentConfig, Identifier, Sample};
use shoal_protocol::VehicleDescription;

/// Deterministic pseudo-random numbers in [-1, 1].
fn lcg(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6_364_136_223_846_793_005)
        .wrapping_add(1_442_695_040_888_963_407);
    (*state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

/// A plausible row (RexROV-like forces plus noise).
fn sample(s: &mut u64) -> Sample {
    let nu = [0.5 + 0.5 * lcg(s), 0.3 * lcg(s), 0.2 * lcg(s), 0.2 * lcg(s)];
    let acc = [0.1 * lcg(s), 0.1 * lcg(s), 0.05 * lcg(s), 0.05 * lcg(s)];
    let tau = [
        2600.0 * acc[0] + 750.0 * nu[0] * nu[0].abs() + 20.0 * lcg(s),
        3100.0 * acc[1] + 990.0 * nu[1] * nu[1].abs() + 20.0 * lcg(s),
        5500.0 * acc[2] + 1800.0 * nu[2] * nu[2].abs() - 263.0 + 20.0 * lcg(s),
        915.0 * acc[3] + 520.0 * nu[3] * nu[3].abs() + 5.0 * lcg(s),
    ];
    // Level (p = q = 0): the rate terms cost the same whatever their values. The trend
    // evaluation of live rows (1 s derivative window: kernel std 0.22 s) doubles the cost
    // of regressing a row.
    Sample {
        nu,
        acc,
        tau,
        trend_s: 0.22,
        ..Sample::default()
    }
}

/// A vehicle with a full window of rows, refitted once (workspaces warm, cache built).
struct Vehicle {
    ident: Identifier,
    rng: u64,
    k: u64,
}

impl Vehicle {
    fn new(seed: u64, full_window: bool) -> Self {
        let desc = VehicleDescription::builtin_or_file("rexrov-nominal").unwrap();
        let mut ident = Identifier::new(&desc, IdentConfig::default()).unwrap();
        ident.set_full_window_reference(full_window);
        let mut v = Self {
            ident,
            rng: seed | 1,
            k: 0,
        };
        for _ in 0..400 {
            v.row();
        }
        v.ident.refit(v.now());
        v
    }

    fn now(&self) -> u64 {
        (self.k - 1) * 500_000_000
    }

    fn row(&mut self) {
        let s = sample(&mut self.rng);
        self.ident.observe_sample(self.k * 500_000_000, &s);
        self.k += 1;
    }

    /// One second: two rows, one refit.
    fn second(&mut self) -> shoal_estimator::IdentUpdate {
        self.row();
        self.row();
        self.ident.refit(self.now())
    }
}

fn bench(c: &mut Criterion) {
    let mut one = Vehicle::new(1, false);
    c.bench_function("ident_refit_one_vehicle_400_rows", |b| {
        b.iter(|| black_box(one.second()))
    });
    let mut one_full = Vehicle::new(1, true);
    c.bench_function(
        "ident_refit_one_vehicle_400_rows_full_window_reference",
        |b| b.iter(|| black_box(one_full.second())),
    );

    let mut fleet: Vec<Vehicle> = (0..1000).map(|s| Vehicle::new(s, false)).collect();
    let mut group = c.benchmark_group("ident_fleet");
    group.sample_size(10);
    group.bench_function("refit_1000_vehicles", |b| {
        b.iter(|| {
            for v in &mut fleet {
                black_box(v.second());
            }
        })
    });
    group.finish();

    // Wall time counts the time the thread waits for a core on a shared machine; the
    // fraction of a core the fleet needs is its CPU time (Linux: the thread's run time).
    if let Some(c0) = thread_cpu_ns() {
        let seconds = 10;
        for _ in 0..seconds {
            for v in &mut fleet {
                black_box(v.second());
            }
        }
        if let Some(c1) = thread_cpu_ns() {
            let ms = (c1 - c0) as f64 * 1e-6 / f64::from(seconds);
            println!(
                "ident_fleet/refit_1000_vehicles: CPU time {ms:.1} ms per fleet-second \
                 ({:.1} % of one core)",
                ms / 10.0
            );
        }
    }
}

/// CPU time of this thread, ns (`/proc/thread-self/schedstat`; `None` elsewhere).
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

criterion_group!(benches, bench);
criterion_main!(benches);
