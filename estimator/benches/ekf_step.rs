//! EKF hot path: one predict (20 ms, the IMU period) plus a DVL update with the dynamic
//! model (10 states: the 8 base states, the gyro bias and the trim pitch), the same with
//! the kinematic-bias model (13 states), and one simulated second of a vehicle's telemetry at realistic rates
//! (IMU 50 Hz, DVL 7, depth 10, heading 10, thrusters 10, and a position fix) through
//! `apply_telemetry`. Every step includes the history bookkeeping for late measurements.

// `criterion_group!` defines an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{SVector, Vector3};
use shoal_estimator::{
    DynamicConfig, DynamicGmModel, DynamicModel, Ekf, EkfConfig, InsModel, KinematicBiasModel,
    KinematicConfig, ProcessModel, UpdateOutcome, generalized_thrust,
};
use shoal_protocol::{
    Depth, Dvl, Heading, Imu, MsgHeader, Point, PositionFix, Telemetry, ThrusterState,
    Vector3 as V3, VehicleDescription,
};

const MS: u64 = 1_000_000;

fn initialised<M: ProcessModel<N>, const N: usize>(model: M) -> Ekf<M, N> {
    let mut ekf = Ekf::new(model, EkfConfig::default()).expect("valid config");
    let mut x0 = SVector::<f64, N>::zeros();
    x0[4] = 0.8;
    x0[2] = 20.0;
    let sigma = ekf.initial_sigma();
    ekf.initialise(x0, sigma, 0);
    ekf
}

/// One second of telemetry starting at `t0_ns`, as a vehicle cruising north would send it.
fn one_second(t0_ns: u64, seq: u32) -> Vec<Telemetry> {
    let mut out = Vec::new();
    let header = |t: u64| MsgHeader::new(t, seq);
    for i in 0..50u64 {
        let t = t0_ns + i * 20 * MS;
        out.push(Telemetry::Imu(Imu {
            header: header(t),
            specific_force_body_mps2: V3 {
                x: 0.01,
                y: -0.02,
                z: -9.81,
            },
            angular_rate_body_radps: V3 {
                x: 0.0,
                y: 0.0,
                z: 0.001,
            },
            ..Default::default()
        }));
        if i % 5 == 0 {
            out.push(Telemetry::Depth(Depth {
                header: header(t),
                pressure_pa: 302_000.0,
                depth_m: 20.0,
                depth_sigma_m: 0.3,
            }));
            out.push(Telemetry::Heading(Heading {
                header: header(t),
                yaw_rad: 0.001,
                yaw_sigma_rad: 0.02,
            }));
            out.push(Telemetry::Thrusters(ThrusterState {
                header: header(t),
                rotor_command: vec![0.0, 0.0, 0.0, 0.0, 900.0, 900.0, -900.0, -900.0],
                thrust_n: vec![],
            }));
        }
    }
    for i in 0..7u64 {
        out.push(Telemetry::Dvl(Dvl {
            header: header(t0_ns + i * 142_857_142),
            velocity_body_mps: V3 {
                x: 0.8,
                y: 0.0,
                z: 0.0,
            },
            bottom_lock: true,
            velocity_sigma_mps: 0.015,
        }));
    }
    out.push(Telemetry::Fix(PositionFix {
        header: header(t0_ns + 500 * MS),
        source: 0,
        position_ned_m: Point {
            x: 0.8 * (t0_ns as f64 * 1e-9),
            y: 0.0,
            z: 20.0,
        },
        covariance_ned_m2: [0.36, 0.0, 0.0, 0.0, 0.36, 0.0, 0.0, 0.0, 0.36],
    }));
    out.sort_by_key(Telemetry::stamp_ns);
    out
}

/// Steps per measured batch: 100 x 20 ms = 2 s of filter time from a fresh filter, so the
/// filter never runs for hours without a fix (which would, correctly, reset it).
const STEPS: u64 = 100;

/// [`STEPS`] predicts of 20 ms, each followed by a DVL update; the outcome of each.
fn dvl_steps<M: ProcessModel<N>, const N: usize>(
    ekf: &mut Ekf<M, N>,
) -> [UpdateOutcome; STEPS as usize] {
    std::array::from_fn(|i| {
        ekf.update_dvl((i as u64 + 1) * 20 * MS, Vector3::new(0.8, 0.0, 0.0), 0.015)
    })
}

/// A benchmark routine running [`dvl_steps`] on a fresh filter from `new` (setup untimed).
fn bench_steps<M: ProcessModel<N>, const N: usize>(
    new: &impl Fn() -> Ekf<M, N>,
) -> impl FnMut(&mut criterion::Bencher<'_>) + '_ {
    move |b| {
        b.iter_batched(
            new,
            |mut ekf| black_box(dvl_steps(&mut ekf)),
            BatchSize::SmallInput,
        )
    }
}

fn bench(c: &mut Criterion) {
    let desc = VehicleDescription::builtin_or_file("rexrov").expect("built-in");
    let tau = generalized_thrust(&desc, &[0.0, 0.0, 0.0, 0.0, 900.0, 900.0, -900.0, -900.0]);
    let new_dynamic = || {
        let mut ekf = initialised(DynamicModel::new(&desc, &DynamicConfig::default()).unwrap());
        let thrust_desc = desc.clone();
        ekf.set_thrust_fn(Box::new(move |cmds| generalized_thrust(&thrust_desc, cmds)));
        ekf.set_thrust(0, tau);
        ekf
    };
    let new_dynamic_gm = || {
        let mut ekf = initialised(DynamicGmModel::new(&desc, &DynamicConfig::default()).unwrap());
        let thrust_desc = desc.clone();
        ekf.set_thrust_fn(Box::new(move |cmds| generalized_thrust(&thrust_desc, cmds)));
        ekf.set_thrust(0, tau);
        ekf
    };
    let imu = desc.sensors.imu.clone();
    let new_kinematic =
        || initialised(KinematicBiasModel::new(&imu, &KinematicConfig::default()).unwrap());
    let new_ins = || initialised(InsModel::new(&imu, &KinematicConfig::default()).unwrap());

    let mut group = c.benchmark_group("predict_20ms_plus_dvl_update");
    group.throughput(Throughput::Elements(STEPS));
    group.bench_function("dynamic", bench_steps(&new_dynamic));
    group.bench_function("dynamic_gm", bench_steps(&new_dynamic_gm));
    group.bench_function("kinematic", bench_steps(&new_kinematic));
    group.bench_function("kinematic_ins", bench_steps(&new_ins));
    group.finish();
    // Every measured step really updated the filter.
    assert!(
        dvl_steps(&mut new_dynamic())
            .iter()
            .all(|o| *o == UpdateOutcome::Accepted)
    );
    assert!(
        dvl_steps(&mut new_dynamic_gm())
            .iter()
            .all(|o| *o == UpdateOutcome::Accepted)
    );
    assert!(
        dvl_steps(&mut new_kinematic())
            .iter()
            .all(|o| *o == UpdateOutcome::Accepted)
    );
    assert!(
        dvl_steps(&mut new_ins())
            .iter()
            .all(|o| *o == UpdateOutcome::Accepted)
    );

    // On a shared machine the wall-clock figures above include time the thread waited for a
    // core; the thread's own on-CPU time is the figure that does not depend on the load.
    for (name, per_step) in [
        ("dynamic", cpu_ns_per_step(&new_dynamic)),
        ("dynamic_gm", cpu_ns_per_step(&new_dynamic_gm)),
        ("kinematic", cpu_ns_per_step(&new_kinematic)),
        ("kinematic_ins", cpu_ns_per_step(&new_ins)),
    ] {
        if let Some(ns) = per_step {
            println!("predict_20ms_plus_dvl_update/{name}: {ns:.0} ns on-CPU per step");
        }
    }

    let mut group = c.benchmark_group("one_vehicle_second");
    let mut second = 1u64;
    let mut fresh = new_dynamic();
    let n = one_second(0, 0).len() as u64;
    group.throughput(Throughput::Elements(n));
    group.bench_function("dynamic_apply_telemetry", |b| {
        b.iter_batched(
            || {
                second += 1;
                one_second(second * 1_000_000_000, second as u32)
            },
            |msgs| {
                for m in &msgs {
                    black_box(fresh.apply_telemetry(m));
                }
            },
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

/// The calling thread's on-CPU time (ns), from the scheduler's statistics (Linux only).
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// On-CPU time per step of [`dvl_steps`] over 300 fresh filters (built before the clock
/// starts), or `None` where the scheduler statistics are not available.
fn cpu_ns_per_step<M: ProcessModel<N>, const N: usize>(
    new: &impl Fn() -> Ekf<M, N>,
) -> Option<f64> {
    const FILTERS: usize = 300;
    let mut filters: Vec<_> = (0..FILTERS).map(|_| new()).collect();
    let start = thread_cpu_ns()?;
    for ekf in &mut filters {
        black_box(dvl_steps(ekf));
    }
    let end = thread_cpu_ns()?;
    Some((end - start) as f64 / (FILTERS as f64 * STEPS as f64))
}

criterion_group!(benches, bench);
criterion_main!(benches);
