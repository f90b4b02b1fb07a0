//! Simulator throughput: one RexROV step (thrusters, Gauss-Markov current, RK4 6-DOF), a
//! fleet of 1000 vehicles stepped once (the 1000 vehicles at 100 Hz target is 100k
//! vehicle-steps per second on one core), and the complete simulation step of `shoal sim`
//! and `shoal agents` (physics, guidance and control, every sensor, arrival queue) for a
//! fleet of 100.

// `criterion_group!` defines an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Vector3, Vector6};
use shoal_agents::{
    CourseSpec, CurrentConfig, FleetConfig, FleetSim, SensorPreset, SimulatedVehicle, TruthSample,
    WaterCurrent, layout_fleet,
};
use shoal_protocol::VehicleDescription;

const DT_S: f64 = 0.01;

fn rexrov() -> VehicleDescription {
    VehicleDescription::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/vehicles/rexrov.toml"
    ))
    .expect("shipped vehicle description")
}

fn vehicle(description: &VehicleDescription, index: u32) -> SimulatedVehicle {
    let current = CurrentConfig {
        mean_ned_mps: [0.2, 0.1, 0.0],
        sigma_mps: [0.05, 0.05, 0.0],
        time_constant_s: [60.0; 3],
    };
    let start = TruthSample::at_rest(Vector3::new(f64::from(index), 0.0, 20.0), 0.0);
    let mut v = SimulatedVehicle::new(
        description,
        WaterCurrent::seeded(current, 1, index).expect("valid current"),
        &start,
    )
    .expect("valid vehicle");
    v.command_generalized_force(&Vector6::new(600.0, 50.0, -100.0, 0.0, 20.0, 40.0));
    v
}

fn bench(c: &mut Criterion) {
    let description = rexrov();

    let mut one = vehicle(&description, 0);
    c.bench_function("vehicle_step", |b| {
        b.iter(|| {
            one.step(black_box(DT_S));
        })
    });
    c.bench_function("vehicle_step_with_truth", |b| {
        b.iter(|| {
            one.step(black_box(DT_S));
            black_box(one.truth());
        })
    });

    let mut fleet: Vec<SimulatedVehicle> = (0..1000).map(|i| vehicle(&description, i)).collect();
    let mut group = c.benchmark_group("fleet");
    group.throughput(Throughput::Elements(fleet.len() as u64));
    group.bench_function("1000_vehicles_one_step", |b| {
        b.iter(|| {
            for v in &mut fleet {
                v.step(DT_S);
            }
        })
    });

    let courses = [
        CourseSpec::Be1,
        CourseSpec::Be2,
        CourseSpec::Be3,
        CourseSpec::Random,
    ];
    let specs = layout_fleet("rov", 100, &courses, SensorPreset::DvlOutage).expect("layout");
    let config = FleetConfig::new(specs, SensorPreset::DvlOutage, 1, description.clone());
    let mut sim = FleetSim::new(&config).expect("valid fleet");
    let mut out = Vec::new();
    group.throughput(Throughput::Elements(100));
    group.bench_function("100_vehicles_full_sim_step", |b| {
        b.iter(|| {
            out.clear();
            sim.step(&mut out);
            black_box(out.len());
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
