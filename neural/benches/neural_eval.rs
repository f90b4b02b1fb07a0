//! EKF hot path of the neural model: one network evaluation plus its exact input Jacobian
//! (the target: under 2 us for the default size, per-DOF 4 x [8, 32, 32, 1]), for both
//! architectures, and the full `ProcessModel::derivative` (pose rows + network) that the
//! filter calls per sub-step, for one network and for the default ensemble of five; and the
//! same derivative batched across 16 vehicles (`BatchProcessModel::derivative_batch`, as the
//! service's workers call it), reported per vehicle as a throughput. Each in both inference
//! precisions: `f32`, the filter's default, and `f64`.

// `criterion_group!` defines an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{SVector, Vector6};
use shoal_estimator::{BatchProcessModel, Inputs, ProcessModel};
use shoal_neural::{
    Architecture, Network, NetworkSpec, NeuralConfig, NeuralModel, Normalisation, Precision,
};

fn network(arch: Architecture, precision: Precision) -> Network {
    network_seeded(arch, 1, precision)
}

fn network_seeded(arch: Architecture, seed: u64, precision: Precision) -> Network {
    let spec = NetworkSpec {
        architecture: arch,
        ..NetworkSpec::default()
    };
    let mut norm = Normalisation::identity(8);
    norm.input_std[4..].iter_mut().for_each(|s| *s = 500.0);
    Network::new(spec, norm, seed)
        .expect("valid spec")
        .with_precision(precision)
}

fn bench(c: &mut Criterion) {
    let input = [0.8, 0.1, 0.05, 0.02, 600.0, 100.0, -50.0, 80.0];
    for (arch, p) in Architecture::ALL
        .into_iter()
        .flat_map(|a| [(a, Precision::F32), (a, Precision::F64)])
    {
        let config = NeuralConfig {
            precision: p,
            ..NeuralConfig::default()
        };
        let net = network(arch, p);
        let mut jac = [0.0; 32];
        c.bench_function(&format!("{arch} 2x32 {p} predict"), |b| {
            b.iter(|| black_box(net.predict(black_box(&input))))
        });
        c.bench_function(&format!("{arch} 2x32 {p} predict+jacobian"), |b| {
            b.iter(|| black_box(net.predict_with_jacobian(black_box(&input), &mut jac)))
        });
        let model = NeuralModel::new(net.clone(), &config).expect("thrust model");
        let x = SVector::<f64, 14>::from_column_slice(&[
            3.0, -2.0, 20.0, 0.7, 0.8, -0.1, 0.05, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, -0.017,
        ]);
        let inputs = Inputs {
            tau_body: Vector6::new(600.0, 100.0, -50.0, 0.0, 0.0, 80.0),
            thrust_valid: true,
            ..Inputs::default()
        };
        c.bench_function(&format!("{arch} 2x32 {p} ProcessModel::derivative"), |b| {
            b.iter(|| black_box(model.derivative(black_box(&x), &inputs)))
        });
        // `shoal train`'s default model: five members, one evaluation each per call.
        let members = (1..=5).map(|seed| network_seeded(arch, seed, p)).collect();
        let ensemble = NeuralModel::ensemble(members, &config).expect("thrust models");
        c.bench_function(
            &format!("{arch} 2x32 {p} ensemble of 5 ProcessModel::derivative"),
            |b| b.iter(|| black_box(ensemble.derivative(black_box(&x), &inputs))),
        );
        // 16 vehicles' states (slightly different speeds) through one batch call.
        const VEHICLES: usize = 16;
        let xs: Vec<SVector<f64, 14>> = (0..VEHICLES)
            .map(|i| {
                let mut xi = x;
                xi[4] += 0.01 * i as f64;
                xi[7] -= 0.001 * i as f64;
                xi
            })
            .collect();
        let batch_inputs = vec![inputs; VEHICLES];
        let mut out = vec![(SVector::zeros(), nalgebra::SMatrix::zeros()); VEHICLES];
        let mut group = c.benchmark_group(format!("{arch} 2x32 {p} batch of {VEHICLES}"));
        group.throughput(Throughput::Elements(VEHICLES as u64));
        for (name, m) in [
            ("derivative_batch", &model),
            ("ensemble of 5 derivative_batch", &ensemble),
        ] {
            group.bench_function(name, |b| {
                b.iter(|| m.derivative_batch(black_box(&xs), &batch_inputs, &mut out))
            });
        }
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
