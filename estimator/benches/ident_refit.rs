//! Cost of identification: one refit of a full window (180 s fitted + 20 s held out at the
//! default 2 rows/s), and 1000 vehicles each refitting once, i.e. one second of a fleet's
//! refit load (target: under 10 % of one core, i.e. under 100 ms).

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

/// An identifier with a full window of plausible rows (RexROV-like forces plus noise).
fn filled(seed: u64) -> (Identifier, u64) {
    let desc = VehicleDescription::builtin_or_file("rexrov-nominal").unwrap();
    let mut ident = Identifier::new(&desc, IdentConfig::default()).unwrap();
    let mut s = seed | 1;
    let mut stamp_ns = 0;
    for k in 0..400u64 {
        stamp_ns = k * 500_000_000;
        let nu = [
            0.5 + 0.5 * lcg(&mut s),
            0.3 * lcg(&mut s),
            0.2 * lcg(&mut s),
            0.2 * lcg(&mut s),
        ];
        let acc = [
            0.1 * lcg(&mut s),
            0.1 * lcg(&mut s),
            0.05 * lcg(&mut s),
            0.05 * lcg(&mut s),
        ];
        let tau = [
            2600.0 * acc[0] + 750.0 * nu[0] * nu[0].abs() + 20.0 * lcg(&mut s),
            3100.0 * acc[1] + 990.0 * nu[1] * nu[1].abs() + 20.0 * lcg(&mut s),
            5500.0 * acc[2] + 1800.0 * nu[2] * nu[2].abs() - 263.0 + 20.0 * lcg(&mut s),
            915.0 * acc[3] + 520.0 * nu[3] * nu[3].abs() + 5.0 * lcg(&mut s),
        ];
        ident.observe_sample(stamp_ns, &Sample { nu, acc, tau });
    }
    // Warm the workspace (the first refit allocates the QR buffers).
    ident.refit(stamp_ns);
    (ident, stamp_ns)
}

fn bench(c: &mut Criterion) {
    let (mut one, now) = filled(1);
    c.bench_function("ident_refit_one_vehicle_400_rows", |b| {
        b.iter(|| black_box(one.refit(black_box(now))))
    });

    let mut fleet: Vec<(Identifier, u64)> = (0..1000).map(filled).collect();
    let mut group = c.benchmark_group("ident_fleet");
    group.sample_size(10);
    group.bench_function("refit_1000_vehicles", |b| {
        b.iter(|| {
            for (ident, now) in &mut fleet {
                black_box(ident.refit(*now));
            }
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
