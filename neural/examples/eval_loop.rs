//! Instruction-count harness for the EKF hot path (load-independent, unlike criterion):
//!
//! ```sh
//! cargo build --release -p shoal-neural --example eval_loop
//! for n in 0 1000; do valgrind --tool=callgrind --callgrind-out-file=/dev/null \
//!     target/release/examples/eval_loop per-dof jacobian $n 2>&1 | grep refs; done
//! ```
//!
//! The difference of the two `I refs` divided by 1000 is the instructions per call.
//! Arguments: `per-dof|joint`, `predict|jacobian|derivative`, iterations. With a fourth
//! argument `time`, the iterations run in batches of 100 and the fastest and the median
//! batch are printed in ns per call: on a shared machine the fastest batch is the one
//! that ran without being preempted.
//!
//! `eval_loop per-dof|joint compare [members]` times the derivative of 16 vehicles one at a
//! time against one `derivative_batch` of the 16, alternating the two in bursts of 100 so
//! that both see the same machine, and prints the fastest and median burst of each in ns
//! per vehicle (`members`: an ensemble of that many networks, default 1).

use std::hint::black_box;

use nalgebra::{SVector, Vector6};
use shoal_estimator::{BatchProcessModel, Inputs, ProcessModel};
use shoal_neural::{Architecture, Network, NetworkSpec, NeuralConfig, NeuralModel, Normalisation};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arch: Architecture = args
        .get(1)
        .map_or("per-dof", String::as_str)
        .parse()
        .unwrap();
    let what = args.get(2).map_or("jacobian", String::as_str).to_string();
    let n: usize = args.get(3).map_or(1000, |s| s.parse().unwrap());
    let n = if what == "compare" && args.get(3).is_none() {
        1
    } else {
        n
    };
    let spec = NetworkSpec {
        architecture: arch,
        activation: std::env::var("ACT").map_or(Default::default(), |a| a.parse().unwrap()),
        ..NetworkSpec::default()
    };
    // The arithmetic of every evaluation below (`PRECISION=f64|f32`, default the filter's).
    let config = NeuralConfig {
        precision: std::env::var("PRECISION")
            .map_or(NeuralConfig::default().precision, |p| p.parse().unwrap()),
        ..NeuralConfig::default()
    };
    let mut norm = Normalisation::identity(8);
    norm.input_std[4..].iter_mut().for_each(|s| *s = 500.0);
    if what == "compare" {
        let members = n.max(1) as u64;
        let nets = (1..=members)
            .map(|seed| Network::new(spec.clone(), norm.clone(), seed).unwrap())
            .collect();
        compare(&NeuralModel::ensemble(nets, &config).unwrap(), arch);
        return;
    }
    let net = Network::new(spec, norm, 1)
        .unwrap()
        .with_precision(config.precision);
    let model = NeuralModel::new(net.clone(), &config).unwrap();
    let mut jac = [0.0; 32];
    let timed = args.get(4).is_some_and(|a| a == "time");
    let mut acc = 0.0;
    let mut batches = Vec::new();
    let mut start = std::time::Instant::now();
    // Inputs vary per call (as in a filter), so that branch patterns are not memorised.
    for i in 0..n {
        if timed && i % 100 == 0 {
            batches.push(start.elapsed().as_nanos() as f64 / 100.0);
            start = std::time::Instant::now();
        }
        let t = i as f64 * 0.01;
        let input = [
            0.8 + 0.3 * t.sin(),
            0.1 * t.cos(),
            0.05,
            0.02 * (2.0 * t).sin(),
            600.0 * (0.5 * t).cos(),
            100.0,
            -50.0 + 30.0 * t.sin(),
            80.0,
        ];
        match what.as_str() {
            "predict" => acc += black_box(net.predict(black_box(&input)))[0],
            "jacobian" => {
                acc += black_box(net.predict_with_jacobian(black_box(&input), &mut jac))[0];
                acc += jac[5];
            }
            _ => {
                let x = SVector::<f64, 14>::from_column_slice(&[
                    3.0, -2.0, 20.0, 0.7, input[0], input[1], input[2], input[3], 0.0, 0.0, 0.0,
                    0.0, 0.0, -0.017,
                ]);
                let inputs = Inputs {
                    tau_body: Vector6::new(input[4], input[5], input[6], 0.0, 0.0, input[7]),
                    thrust_valid: true,
                    ..Inputs::default()
                };
                let (f, j) = model.derivative(black_box(&x), &inputs);
                acc += f[4] + j[(4, 4)];
            }
        }
    }
    if timed {
        let mut b = batches[1..].to_vec();
        b.sort_by(f64::total_cmp);
        println!(
            "{arch} {what} {}: fastest batch {:.0} ns/call, median {:.0} ns/call ({} batches)",
            config.precision,
            b[0],
            b[b.len() / 2],
            b.len()
        );
    } else {
        println!("{acc}");
    }
}

/// One-at-a-time against batched derivatives of 16 vehicles, alternating bursts.
fn compare(model: &NeuralModel, arch: Architecture) {
    const VEHICLES: usize = 16;
    let xs: Vec<SVector<f64, 14>> = (0..VEHICLES)
        .map(|i| {
            let t = i as f64;
            SVector::from_column_slice(&[
                3.0,
                -2.0,
                20.0,
                0.7,
                0.8 + 0.02 * t,
                0.1 - 0.01 * t,
                0.05,
                0.02,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                -0.017,
            ])
        })
        .collect();
    let inputs: Vec<Inputs> = (0..VEHICLES)
        .map(|i| Inputs {
            tau_body: Vector6::new(600.0 - 20.0 * i as f64, 100.0, -50.0, 0.0, 0.0, 80.0),
            thrust_valid: true,
            ..Inputs::default()
        })
        .collect();
    let mut out = vec![(SVector::zeros(), nalgebra::SMatrix::zeros()); VEHICLES];
    let (mut single, mut batched) = (Vec::new(), Vec::new());
    let mut acc = 0.0;
    for _ in 0..2000 {
        let start = std::time::Instant::now();
        for _ in 0..100 {
            for (x, u) in xs.iter().zip(&inputs) {
                acc += black_box(model.derivative(black_box(x), u)).0[4];
            }
        }
        single.push(start.elapsed().as_nanos() as f64 / (100 * VEHICLES) as f64);
        let start = std::time::Instant::now();
        for _ in 0..100 {
            model.derivative_batch(black_box(&xs), &inputs, &mut out);
            acc += black_box(&out)[0].0[4];
        }
        batched.push(start.elapsed().as_nanos() as f64 / (100 * VEHICLES) as f64);
    }
    let stats = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (v[0], v[v.len() / 2])
    };
    let ((s0, s50), (b0, b50)) = (stats(&mut single), stats(&mut batched));
    println!(
        "{arch} {}, {} member(s), ns per vehicle: one at a time fastest {s0:.0} median {s50:.0}; \
         batch of {VEHICLES} fastest {b0:.0} median {b50:.0}; ratio {:.2} / {:.2} ({acc:.1})",
        model.members()[0].precision(),
        model.members().len(),
        b0 / s0,
        b50 / s50
    );
}
