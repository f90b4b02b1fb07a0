//! shoal-neural against PyTorch (float64, CPU; `tests/python/neural_torch.py`):
//!
//! - training: the same initial weights (ours, saved as safetensors and loaded by torch),
//!   the same normalised data and the same mini-batch rows; 100 steps of each optimiser on
//!   both architectures (the seven activations spread over the eight cases) must give the
//!   same loss at every step to 1e-6 relative, and the same final weights;
//! - loading: models initialised and trained by torch, saved with
//!   `safetensors.torch.save_file`, load here and give torch's outputs (float64 to 1e-12,
//!   float32 to float32 rounding).

use crate::support;

use serde_json::{Value, json};
use shoal_neural::{
    Activation, Architecture, Network, NetworkSpec, Normalisation, OptimizerConfig, OptimizerKind,
    Precision, Trainer,
};

const STEPS: usize = 100;
const ROWS: usize = 96;
const BATCH: usize = 32;

/// Deterministic uniform numbers in [-1, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

fn run_python(mode: &str, path: &std::path::Path, case: &Value, dir: &std::path::Path) -> Value {
    let case_path = dir.join(format!("{mode}-case.json"));
    std::fs::write(&case_path, case.to_string()).unwrap();
    let script = support::repo_root().join("tests/python/neural_torch.py");
    let out = std::process::Command::new(support::venv_python("requirements-torch.txt"))
        .arg(&script)
        .arg(mode)
        .arg(path)
        .arg(&case_path)
        .output()
        .expect("start python");
    support::assert_success(&out, &format!("neural_torch.py {mode}"));
    serde_json::from_slice(&out.stdout).expect("json from neural_torch.py")
}

/// Synthetic targets of one input row.
fn synthetic_target(v: &[f64], noise: f64) -> [f64; 4] {
    [
        -0.5 * v[0] - 0.3 * v[0].abs() * v[0] + 0.6 * v[4] + 0.2 * v[1] * v[3],
        -0.4 * v[1] + 0.5 * v[5] - 0.2 * v[0] * v[3],
        (0.7 * v[6] - v[2]).tanh(),
        -0.6 * v[3] + 0.4 * v[7] + 0.05 * noise,
    ]
}

/// `STEPS` mini-batches of `BATCH` target indices below `targets`.
fn batches(rng: &mut Lcg, targets: usize) -> Vec<Vec<usize>> {
    (0..STEPS)
        .map(|_| {
            (0..BATCH)
                .map(|_| ((rng.next() + 1.0) * 0.5 * targets as f64) as usize % targets)
                .collect()
        })
        .collect()
}

/// One training case, ours against torch: the loss before every step to 1e-6 relative, the
/// final weights to 1e-6. Returns our first and last loss and the largest difference.
#[allow(clippy::too_many_arguments)]
fn compare_training(
    dir: &std::path::Path,
    spec: NetworkSpec,
    seed: u64,
    kind: OptimizerKind,
    x: &[f64],
    y: &[[f64; 4]],
    rows_per_target: usize,
    rows: &[Vec<usize>],
) -> (f64, f64, f64) {
    let (arch, activation) = (spec.architecture, spec.activation);
    let net = Network::new(spec, Normalisation::identity(8), seed).unwrap();
    let init = dir.join(format!("init-{arch}-{kind}-{rows_per_target}.safetensors"));
    net.save(&init).unwrap();
    let optimizer = OptimizerConfig::new(kind);
    let x_rows: Vec<Vec<f64>> = x.chunks(8).map(<[f64]>::to_vec).collect();
    let torch = run_python(
        "train",
        &init,
        &json!({"x": x_rows, "y": y, "rows": rows, "rows_per_target": rows_per_target,
                "optimizer": kind.name(), "lr": optimizer.lr}),
        dir,
    );
    let mut trainer = Trainer::new(net, optimizer);
    let ours: Vec<f64> = rows
        .iter()
        .map(|r| trainer.step_windows(x, y, rows_per_target, r))
        .collect();
    let theirs: Vec<f64> = torch["losses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(theirs.len(), STEPS);
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
    let max_rel = ours
        .iter()
        .zip(&theirs)
        .map(|(a, b)| rel(*a, *b))
        .fold(0.0, f64::max);
    for (step, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        assert!(
            rel(*a, *b) < 1e-6,
            "{arch} {kind} {activation} (rows per target {rows_per_target}) step {step}: ours {a}, torch {b}"
        );
    }
    // The runs really train (a comparison of two frozen runs would prove nothing).
    assert!(
        ours[STEPS - 1] < 0.95 * ours[0],
        "{arch} {kind}: {} -> {}",
        ours[0],
        ours[STEPS - 1]
    );
    let params = trainer.network().parameters();
    let torch_params = torch["params"].as_array().unwrap();
    assert_eq!(params.len(), torch_params.len());
    for (i, (a, b)) in params.iter().zip(torch_params).enumerate() {
        let b = b.as_f64().unwrap();
        assert!(
            (a - b).abs() <= 1e-6 * (1.0 + b.abs()),
            "{arch} {kind} param {i}: {a} vs {b}"
        );
    }
    (ours[0], ours[STEPS - 1], max_rel)
}

#[test]
fn training_matches_pytorch_for_every_optimizer() {
    // Before anything time-limited: the torch venv takes minutes the first time.
    support::venv_python("requirements-torch.txt");
    let dir = support::temp_dir("neural-torch-train");
    let mut rng = Lcg(42);
    let x: Vec<f64> = (0..ROWS * 8).map(|_| rng.next() * 1.5).collect();
    let y: Vec<[f64; 4]> = (0..ROWS)
        .map(|r| synthetic_target(&x[r * 8..r * 8 + 8], rng.next()))
        .collect();
    let rows = batches(&mut rng, ROWS);
    let mut case_no = 0;
    println!(
        "{:<8} {:<8} {:<10} {:>12} {:>12} {:>10}",
        "arch", "opt", "activation", "loss0", "loss100", "max_rel"
    );
    for arch in Architecture::ALL {
        for kind in OptimizerKind::ALL {
            let activation = Activation::ALL[case_no % Activation::ALL.len()];
            case_no += 1;
            let spec = NetworkSpec {
                architecture: arch,
                activation,
                hidden: vec![16, 12],
                ..NetworkSpec::default()
            };
            let (first, last, max_rel) =
                compare_training(&dir, spec, 7 + case_no as u64, kind, &x, &y, 1, &rows);
            println!(
                "{:<8} {:<8} {:<10} {first:>12.6e} {last:>12.6e} {max_rel:>10.2e}",
                arch.name(),
                kind.name(),
                activation.name(),
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Window targets (`--target dvl-window`): the loss compares each target with the mean
/// output over its rows; torch computes the same with `view(B, k, 4).mean(1)`.
#[test]
fn window_targets_train_as_in_pytorch() {
    support::venv_python("requirements-torch.txt");
    let dir = support::temp_dir("neural-torch-window");
    const K: usize = 3;
    let mut rng = Lcg(7);
    let x: Vec<f64> = (0..ROWS * K * 8).map(|_| rng.next() * 1.5).collect();
    // Each target is the mean of the synthetic function over its rows, as a window target
    // is the mean acceleration over the window.
    let y: Vec<[f64; 4]> = (0..ROWS)
        .map(|t| {
            let mut mean = [0.0; 4];
            for r in t * K..(t + 1) * K {
                let v = synthetic_target(&x[r * 8..r * 8 + 8], rng.next());
                for (m, v) in mean.iter_mut().zip(v) {
                    *m += v / K as f64;
                }
            }
            mean
        })
        .collect();
    let rows = batches(&mut rng, ROWS);
    for (arch, kind, activation) in [
        (
            Architecture::PerDof,
            OptimizerKind::AdaGrad,
            Activation::Selu,
        ),
        (Architecture::Joint, OptimizerKind::Adam, Activation::Tanh),
    ] {
        let spec = NetworkSpec {
            architecture: arch,
            activation,
            hidden: vec![16, 12],
            ..NetworkSpec::default()
        };
        let (first, last, max_rel) = compare_training(&dir, spec, 3, kind, &x, &y, K, &rows);
        println!(
            "{arch} {kind} {activation}, {K} rows per target: loss {first:.6e} -> {last:.6e}, \
             max relative difference {max_rel:.2e}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Our outputs on `inputs` against torch's (`"outputs"` of `neural_torch.py export`), to
/// `tol` relative (plus `tol` absolute near zero).
fn assert_outputs_match(
    torch: &Value,
    inputs: &[[f64; 8]],
    ours: impl Fn(&[f64]) -> [f64; 4],
    tol: f64,
    label: &str,
) {
    let expected = torch["outputs"].as_array().unwrap();
    assert_eq!(expected.len(), inputs.len());
    for (input, row) in inputs.iter().zip(expected) {
        let ours = ours(input);
        for k in 0..4 {
            let b = row[k].as_f64().unwrap();
            assert!(
                (ours[k] - b).abs() <= tol * (1.0 + b.abs()),
                "{label} output {k} at {input:?}: ours {}, torch {b}",
                ours[k]
            );
        }
    }
}

#[test]
fn models_trained_in_pytorch_load_and_agree() {
    support::venv_python("requirements-torch.txt");
    let dir = support::temp_dir("neural-torch-export");
    let inputs: Vec<[f64; 8]> = vec![
        [0.0; 8],
        [0.8, 0.1, 0.05, 0.02, 600.0, 100.0, -50.0, 80.0],
        [-0.3, -0.4, 0.2, -0.1, -400.0, -250.0, 300.0, -120.0],
        [1.2, 0.0, -0.1, 0.3, 1500.0, 0.0, 0.0, 200.0],
    ];
    for (arch, activation, dtype, tol) in [
        (Architecture::PerDof, Activation::Selu, "f64", 1e-12),
        (Architecture::Joint, Activation::Swish, "f64", 1e-12),
        // float32 weights are widened exactly; torch then computes in float32.
        (Architecture::Joint, Activation::Tanh, "f32", 1e-5),
    ] {
        let path = dir.join(format!("torch-{arch}-{dtype}.safetensors"));
        let torch = run_python(
            "export",
            &path,
            &json!({"architecture": arch.name(), "activation": activation.name(), "hidden": [20, 10],
                    "dtype": dtype, "seed": 3, "inputs": inputs}),
            &dir,
        );
        let net = Network::load(&path).unwrap_or_else(|e| panic!("{arch} {dtype}: {e}"));
        assert_eq!(net.spec().architecture, arch);
        assert_eq!(net.spec().activation, activation);
        assert_eq!(net.spec().hidden, vec![20, 10]);
        assert_outputs_match(
            &torch,
            &inputs,
            |x| net.predict(x),
            tol,
            &format!("{arch} {dtype}"),
        );
        // The same model through the EKF's loader.
        shoal_neural::NeuralModel::load(&path).unwrap();
    }

    // An ensemble saved from PyTorch (a `ModuleList` named `members` of the same module)
    // loads as one process model whose accelerations are the members' mean.
    let path = dir.join("torch-ensemble.safetensors");
    let torch = run_python(
        "export",
        &path,
        &json!({"architecture": "per-dof", "activation": "selu", "hidden": [20, 10],
                "dtype": "f64", "seed": 5, "members": 3, "inputs": inputs}),
        &dir,
    );
    let err = Network::load(&path).unwrap_err().to_string();
    assert!(err.contains("ensemble of 3"), "{err}");
    let members = Network::load_ensemble(&path).unwrap();
    assert_eq!(members.len(), 3);
    // The filter's loader evaluates in single precision by default: within f32 rounding
    // of PyTorch's f64 outputs, and in f64 to the last digits.
    let model = shoal_neural::NeuralModel::load(&path).unwrap();
    assert_eq!(model.members()[0].precision(), Precision::F32);
    assert_outputs_match(&torch, &inputs, |x| model.predict(x), 1e-5, "ensemble, f32");
    let exact = model.with_precision(Precision::F64);
    assert_outputs_match(&torch, &inputs, |x| exact.predict(x), 1e-12, "ensemble");
    // Our writer gives the same tensors back (names, shapes and values).
    let ours = dir.join("ours-ensemble.safetensors");
    Network::save_ensemble(&members, &ours).unwrap();
    assert_eq!(Network::load_ensemble(&ours).unwrap(), members);
    let _ = std::fs::remove_dir_all(&dir);
}
