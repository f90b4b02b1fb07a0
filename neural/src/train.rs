//! Training: the loss and its gradient, optimiser steps, seeded mini-batches, early stopping
//! on the validation loss, per-DOF error reports and the activation x optimiser sweep.
//!
//! The loss is the mean squared error in normalised output units. For the joint network it
//! is the mean over the batch and the four outputs; for per-DOF each network minimises its
//! own output's MSE (PyTorch: the sum of the four losses, whose gradient with respect to
//! network k is that of loss k). Both report the mean over the four outputs.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::NeuralError;
use crate::network::{Network, NetworkSpec, Normalisation, OUTPUTS, Scratch};
use crate::optimizer::{OptimizerConfig, OptimizerKind, OptimizerState};

/// Samples: raw inputs (row-major, `inputs` per row) and acceleration targets, plus the
/// true accelerations where a simulator logged ground truth (NaN otherwise).
///
/// A target belongs to `rows_per_target` consecutive input rows: 1 for a target per
/// sample (the acceleration at that instant), more for a window target (the mean
/// acceleration over a window, which the mean of the network's outputs on the window's rows
/// must match; see [`crate::TargetSource::DvlWindow`]). `truth` is per row.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Inputs per sample.
    pub inputs_per_sample: usize,
    /// Input rows per target (1: one target per sample).
    pub rows_per_target: usize,
    /// Row-major inputs, `len() == targets.len() * rows_per_target * inputs_per_sample`.
    pub inputs: Vec<f64>,
    /// Training targets (from the IMU or the DVL), m/s^2 and rad/s^2.
    pub targets: Vec<[f64; OUTPUTS]>,
    /// True accelerations from differentiated ground truth, one per input row; NaN where
    /// there is none.
    pub truth: Vec<[f64; OUTPUTS]>,
}

impl Default for Dataset {
    fn default() -> Self {
        Self {
            inputs_per_sample: 0,
            rows_per_target: 1,
            inputs: Vec::new(),
            targets: Vec::new(),
            truth: Vec::new(),
        }
    }
}

impl Dataset {
    /// An empty dataset of `inputs_per_sample` inputs, one row per target.
    pub fn new(inputs_per_sample: usize) -> Self {
        Self {
            inputs_per_sample,
            ..Self::default()
        }
    }

    /// An empty dataset of `inputs_per_sample` inputs and `rows_per_target` rows per
    /// target (at least 1).
    pub fn windowed(inputs_per_sample: usize, rows_per_target: usize) -> Self {
        Self {
            inputs_per_sample,
            rows_per_target: rows_per_target.max(1),
            ..Self::default()
        }
    }

    /// Number of targets (samples, or windows).
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Number of input rows (`len() * rows_per_target`).
    pub fn rows(&self) -> usize {
        self.truth.len()
    }

    /// Input row `i`.
    pub fn input(&self, i: usize) -> &[f64] {
        &self.inputs[i * self.inputs_per_sample..(i + 1) * self.inputs_per_sample]
    }

    /// The input rows of target `i`.
    pub fn rows_of(&self, i: usize) -> std::ops::Range<usize> {
        i * self.rows_per_target..(i + 1) * self.rows_per_target
    }

    /// Appends one sample (a dataset of one row per target).
    pub fn push(&mut self, input: &[f64], target: [f64; OUTPUTS], truth: [f64; OUTPUTS]) {
        self.push_window(input, target, &[truth]);
    }

    /// Appends one target with its `rows_per_target` rows (`inputs` row-major, `truth` one
    /// per row).
    pub fn push_window(
        &mut self,
        inputs: &[f64],
        target: [f64; OUTPUTS],
        truth: &[[f64; OUTPUTS]],
    ) {
        assert_eq!(truth.len(), self.rows_per_target);
        assert_eq!(inputs.len(), self.inputs_per_sample * self.rows_per_target);
        self.inputs.extend_from_slice(inputs);
        self.targets.push(target);
        self.truth.extend_from_slice(truth);
    }

    /// Appends all of `other` (same input count and rows per target).
    pub fn extend(&mut self, other: &Dataset) {
        assert_eq!(other.inputs_per_sample, self.inputs_per_sample);
        assert_eq!(other.rows_per_target, self.rows_per_target);
        self.inputs.extend_from_slice(&other.inputs);
        self.targets.extend_from_slice(&other.targets);
        self.truth.extend_from_slice(&other.truth);
    }

    /// Targets `range` (with their rows) as a new dataset.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Dataset {
        let n = self.inputs_per_sample;
        let k = self.rows_per_target;
        Dataset {
            inputs_per_sample: n,
            rows_per_target: k,
            inputs: self.inputs[range.start * k * n..range.end * k * n].to_vec(),
            targets: self.targets[range.clone()].to_vec(),
            truth: self.truth[range.start * k..range.end * k].to_vec(),
        }
    }

    /// Inputs and targets mapped through `norm` (what the networks train on).
    fn normalised(&self, norm: &Normalisation) -> (Vec<f64>, Vec<[f64; OUTPUTS]>) {
        let n = self.inputs_per_sample;
        let x = self
            .inputs
            .iter()
            .enumerate()
            .map(|(k, v)| (v - norm.input_mean[k % n]) / norm.input_std[k % n])
            .collect();
        let y = self
            .targets
            .iter()
            .map(|t| std::array::from_fn(|k| (t[k] - norm.output_mean[k]) / norm.output_std[k]))
            .collect();
        (x, y)
    }
}

/// A network with its optimiser state: one [`Trainer::step`] is one forward pass, one
/// backward pass and one update, as `loss.backward(); opt.step()` in PyTorch.
#[derive(Debug, Clone)]
pub struct Trainer {
    network: Network,
    states: Vec<OptimizerState>,
    grads: Vec<Vec<f64>>,
    scratch: Scratch,
    /// One scratch per row of a window target (the forward passes are kept for the
    /// backward ones).
    window: Vec<Scratch>,
}

impl Trainer {
    /// Wraps `network` (initialised or loaded) with a fresh optimiser state.
    pub fn new(network: Network, optimizer: OptimizerConfig) -> Self {
        let states = network
            .nets
            .iter()
            .map(|n| OptimizerState::new(optimizer, n.params.len()))
            .collect();
        let grads = network
            .nets
            .iter()
            .map(|n| vec![0.0; n.params.len()])
            .collect();
        let scratch = Scratch::for_sizes(&network.spec.layer_sizes());
        Self {
            network,
            states,
            grads,
            scratch,
            window: Vec::new(),
        }
    }

    /// The network being trained.
    pub fn network(&self) -> &Network {
        &self.network
    }

    /// Gives the network back.
    pub fn into_network(mut self) -> Network {
        self.network.refresh();
        self.network
    }

    /// Loss on normalised targets `rows` (`x` row-major inputs, `rows_per_target` rows per
    /// target, `y` normalised targets), and the gradient into `self.grads` when `with_grad`.
    /// A target of several rows is compared with the mean of the network's outputs on them.
    fn loss_and_grad(
        &mut self,
        x: &[f64],
        y: &[[f64; OUTPUTS]],
        rows_per_target: usize,
        rows: &[usize],
        with_grad: bool,
    ) -> f64 {
        let n_in = self.network.spec.inputs;
        let (_, outs) = self.network.spec.architecture.layout();
        let k_rows = rows_per_target.max(1);
        let b = rows.len() as f64;
        // Joint: mean over batch and outputs; per-DOF: each net's own mean over the batch.
        // The 1/k of the window mean goes into every row's share of the gradient.
        let grad_scale = 2.0 / (b * outs as f64 * k_rows as f64);
        if with_grad {
            self.grads.iter_mut().for_each(|g| g.fill(0.0));
        }
        if self.window.len() < k_rows {
            self.window.resize(k_rows, self.scratch.clone());
        }
        let mut sum_sq = 0.0;
        let act = self.network.spec.activation;
        let mut mean = [0.0; OUTPUTS];
        for &r in rows {
            let first = r * k_rows;
            for (k, net) in self.network.nets.iter().enumerate() {
                mean[..outs].fill(0.0);
                for (j, scratch) in self.window[..k_rows].iter_mut().enumerate() {
                    let xr = &x[(first + j) * n_in..(first + j + 1) * n_in];
                    net.forward(act, xr, scratch);
                    for (m, o) in mean[..outs].iter_mut().zip(net.output(scratch)) {
                        *m += o;
                    }
                }
                let mut e = [0.0; OUTPUTS];
                for o in 0..outs {
                    e[o] = mean[o] / k_rows as f64 - y[r][k * outs + o];
                    sum_sq += e[o] * e[o];
                }
                if with_grad {
                    for (j, scratch) in self.window[..k_rows].iter_mut().enumerate() {
                        let xr = &x[(first + j) * n_in..(first + j + 1) * n_in];
                        for (d, e) in scratch.delta_a[..outs].iter_mut().zip(&e) {
                            *d = grad_scale * e;
                        }
                        net.backward(xr, scratch, Some(&mut self.grads[k]), None);
                    }
                }
            }
        }
        sum_sq / (b * OUTPUTS as f64)
    }

    /// One optimiser step on the normalised rows `rows` of (`x`, `y`), one row per target;
    /// returns the loss before the step (what PyTorch's `loss.item()` prints in the same
    /// loop).
    pub fn step(&mut self, x: &[f64], y: &[[f64; OUTPUTS]], rows: &[usize]) -> f64 {
        self.step_windows(x, y, 1, rows)
    }

    /// [`Trainer::step`] on window targets: target `i` of `y` belongs to input rows
    /// `i * rows_per_target ..` of `x`, and is compared with the mean output over them.
    pub fn step_windows(
        &mut self,
        x: &[f64],
        y: &[[f64; OUTPUTS]],
        rows_per_target: usize,
        targets: &[usize],
    ) -> f64 {
        let loss = self.loss_and_grad(x, y, rows_per_target, targets, true);
        for ((net, state), grad) in self
            .network
            .nets
            .iter_mut()
            .zip(&mut self.states)
            .zip(&self.grads)
        {
            state.step(&mut net.params, grad);
            net.refresh();
        }
        // The inference layout is rebuilt when the network leaves the trainer; until then
        // `network().predict` takes the reference path (same values, slower).
        self.network.fast = None;
        loss
    }

    /// Loss on normalised rows without updating.
    pub fn loss(&mut self, x: &[f64], y: &[[f64; OUTPUTS]], rows: &[usize]) -> f64 {
        self.loss_and_grad(x, y, 1, rows, false)
    }

    /// Loss on normalised window targets without updating.
    pub fn loss_windows(
        &mut self,
        x: &[f64],
        y: &[[f64; OUTPUTS]],
        rows_per_target: usize,
        targets: &[usize],
    ) -> f64 {
        self.loss_and_grad(x, y, rows_per_target, targets, false)
    }
}

/// Everything a training run needs besides the data.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainConfig {
    /// Network shape.
    pub spec: NetworkSpec,
    /// Optimiser and learning rate.
    pub optimizer: OptimizerConfig,
    /// Most epochs.
    pub epochs: usize,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Stop after this many epochs without a better validation loss (0: never stop early).
    pub patience: usize,
    /// Seed of the initial weights and the mini-batch order.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            spec: NetworkSpec::default(),
            optimizer: OptimizerConfig::new(OptimizerKind::AdaGrad),
            epochs: 200,
            batch_size: 64,
            patience: 20,
            seed: 1,
        }
    }
}

/// One epoch's losses (normalised MSE).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochReport {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean mini-batch loss over the epoch.
    pub train_loss: f64,
    /// Loss on the validation set after the epoch.
    pub val_loss: f64,
}

/// The result of [`train`].
#[derive(Debug, Clone)]
pub struct TrainOutcome {
    /// The network of the best validation loss.
    pub network: Network,
    /// The epoch it comes from.
    pub best_epoch: usize,
    /// Every epoch's losses.
    pub history: Vec<EpochReport>,
    /// Whether early stopping ended the run before `epochs`.
    pub stopped_early: bool,
}

/// Trains a network from scratch: normalisation fitted to `train_set`, PyTorch-default
/// initialisation from `config.seed`, shuffled mini-batches from the same seed (its own
/// stream), the weights of the best validation epoch kept. Single-threaded and free of
/// wall-clock or hash-order effects: the same data and config give bit-identical weights.
pub fn train(
    train_set: &Dataset,
    val_set: &Dataset,
    config: &TrainConfig,
    mut on_epoch: impl FnMut(&EpochReport),
) -> Result<TrainOutcome, NeuralError> {
    let n_in = config.spec.inputs;
    if train_set.inputs_per_sample != n_in || val_set.inputs_per_sample != n_in {
        return Err(NeuralError::Data(format!(
            "the network has {n_in} inputs, the data {}",
            train_set.inputs_per_sample
        )));
    }
    if train_set.is_empty() || val_set.is_empty() {
        return Err(NeuralError::Data(format!(
            "need training and validation samples, got {} and {}",
            train_set.len(),
            val_set.len()
        )));
    }
    if config.batch_size == 0 || config.epochs == 0 {
        return Err(NeuralError::Data(
            "batch size and epochs must be > 0".into(),
        ));
    }
    let norm = Normalisation::fit(&train_set.inputs, &train_set.targets, n_in);
    let network = Network::new(config.spec.clone(), norm.clone(), config.seed)?;
    let (x, y) = train_set.normalised(&norm);
    let (xv, yv) = val_set.normalised(&norm);
    if train_set.rows_per_target != val_set.rows_per_target {
        return Err(NeuralError::Data(format!(
            "training targets span {} rows, validation targets {}",
            train_set.rows_per_target, val_set.rows_per_target
        )));
    }
    let k_rows = train_set.rows_per_target;
    let val_rows: Vec<usize> = (0..val_set.len()).collect();
    let mut order: Vec<usize> = (0..train_set.len()).collect();
    // A separate stream for the batch order, so changing the epochs or batch size does not
    // change the initial weights.
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x5348_4f41_4c5f_4e4e);
    let mut trainer = Trainer::new(network, config.optimizer);
    let mut best = (f64::INFINITY, 0usize, trainer.network.clone());
    let mut history = Vec::new();
    let mut stopped_early = false;
    for epoch in 1..=config.epochs {
        shuffle(&mut order, &mut rng);
        let mut sum = 0.0;
        let mut batches = 0usize;
        for rows in order.chunks(config.batch_size) {
            sum += trainer.step_windows(&x, &y, k_rows, rows);
            batches += 1;
        }
        let val_loss = trainer.loss_windows(&xv, &yv, k_rows, &val_rows);
        let report = EpochReport {
            epoch,
            train_loss: sum / batches as f64,
            val_loss,
        };
        on_epoch(&report);
        history.push(report);
        if !val_loss.is_finite() {
            stopped_early = epoch < config.epochs;
            break;
        }
        if val_loss < best.0 {
            best = (val_loss, epoch, trainer.network.clone());
        } else if config.patience > 0 && epoch - best.1 >= config.patience {
            stopped_early = epoch < config.epochs;
            break;
        }
    }
    let mut network = best.2;
    network.refresh();
    Ok(TrainOutcome {
        network,
        best_epoch: best.1,
        history,
        stopped_early,
    })
}

/// Fisher-Yates with the seeded stream (rand's own shuffle is not promised stable across
/// versions; this is).
fn shuffle(v: &mut [usize], rng: &mut ChaCha8Rng) {
    for i in (1..v.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

/// Mean squared error per DOF in physical units ((m/s^2)^2, (rad/s^2)^2) of `members`
/// (one network, or an ensemble whose outputs are averaged) against the targets (for window targets: of the mean output over each window's rows),
/// and against the true accelerations, row by row (over the rows that have them; NaN when
/// none do).
pub fn mse_per_dof(members: &[Network], data: &Dataset) -> ([f64; OUTPUTS], [f64; OUTPUTS]) {
    let scale = 1.0 / members.len().max(1) as f64;
    let mut target = [0.0; OUTPUTS];
    let mut truth = [0.0; OUTPUTS];
    let mut truth_n = 0usize;
    let k_rows = data.rows_per_target as f64;
    for i in 0..data.len() {
        let mut mean = [0.0; OUTPUTS];
        for row in data.rows_of(i) {
            let mut p = [0.0; OUTPUTS];
            for network in members {
                let m = network.predict(data.input(row));
                p.iter_mut().zip(m).for_each(|(s, v)| *s += v * scale);
            }
            let has_truth = data.truth[row].iter().all(|v| v.is_finite());
            for k in 0..OUTPUTS {
                mean[k] += p[k] / k_rows;
                if has_truth {
                    truth[k] += (p[k] - data.truth[row][k]).powi(2);
                }
            }
            truth_n += usize::from(has_truth);
        }
        for k in 0..OUTPUTS {
            target[k] += (mean[k] - data.targets[i][k]).powi(2);
        }
    }
    let n = data.len().max(1) as f64;
    (
        target.map(|s| s / n),
        truth.map(|s| {
            if truth_n > 0 {
                s / truth_n as f64
            } else {
                f64::NAN
            }
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::Activation;
    use crate::network::Architecture;
    use rand::Rng;

    /// A smooth synthetic "vehicle": damping plus thrust, coupled through r.
    fn synthetic(n: usize, seed: u64) -> Dataset {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut d = Dataset::new(8);
        for _ in 0..n {
            let x: Vec<f64> = (0..8).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect();
            let t = [
                -0.3 * x[0] - 0.2 * x[0].abs() * x[0] + 0.5 * x[4] + 0.1 * x[1] * x[3],
                -0.4 * x[1] + 0.5 * x[5] - 0.1 * x[0] * x[3],
                -0.6 * x[2] + 0.3 * x[6],
                -0.5 * x[3] + 0.4 * x[7],
            ];
            d.push(&x, t, t);
        }
        d
    }

    fn small_config(arch: Architecture, kind: OptimizerKind, seed: u64) -> TrainConfig {
        TrainConfig {
            spec: NetworkSpec {
                architecture: arch,
                activation: Activation::Selu,
                hidden: vec![8],
                ..NetworkSpec::default()
            },
            optimizer: OptimizerConfig::new(kind),
            epochs: 15,
            batch_size: 32,
            patience: 5,
            seed,
        }
    }

    #[test]
    fn training_is_bit_for_bit_reproducible() {
        let (tr, va) = (synthetic(400, 1), synthetic(100, 2));
        for arch in Architecture::ALL {
            let cfg = small_config(arch, OptimizerKind::AdaGrad, 9);
            let a = train(&tr, &va, &cfg, |_| ()).unwrap();
            let b = train(&tr, &va, &cfg, |_| ()).unwrap();
            let bits = |n: &Network| {
                n.parameters()
                    .iter()
                    .map(|p| p.to_bits())
                    .collect::<Vec<_>>()
            };
            assert_eq!(bits(&a.network), bits(&b.network), "{arch}");
            let c = train(
                &tr,
                &va,
                &small_config(arch, OptimizerKind::AdaGrad, 10),
                |_| (),
            )
            .unwrap();
            assert_ne!(
                bits(&a.network),
                bits(&c.network),
                "{arch}: the seed matters"
            );
        }
    }

    #[test]
    fn every_optimizer_reduces_the_loss() {
        let (tr, va) = (synthetic(400, 3), synthetic(100, 4));
        for kind in OptimizerKind::ALL {
            let out = train(
                &tr,
                &va,
                &small_config(Architecture::Joint, kind, 1),
                |_| (),
            )
            .unwrap();
            let first = out.history[0].val_loss;
            let best = out.history[out.best_epoch - 1].val_loss;
            assert!(best < 0.8 * first, "{kind}: {first} -> {best}");
        }
    }

    #[test]
    fn window_loss_gradient_matches_central_differences() {
        // Targets of 3 rows each: the gradient of the window-mean loss, per architecture.
        let data = synthetic(12, 11);
        let y: Vec<[f64; OUTPUTS]> = data.targets.chunks(3).map(|c| c[1]).collect();
        for arch in Architecture::ALL {
            let spec = NetworkSpec {
                architecture: arch,
                activation: Activation::Tanh,
                hidden: vec![5],
                ..NetworkSpec::default()
            };
            let net = Network::new(spec, Normalisation::identity(8), 4).unwrap();
            let mut trainer = Trainer::new(net, OptimizerConfig::new(OptimizerKind::Sgd));
            let targets = [0, 2, 3, 2];
            trainer.loss_and_grad(&data.inputs, &y, 3, &targets, true);
            let grads = trainer.grads.clone();
            for (k, g) in grads.iter().enumerate() {
                for i in (0..g.len()).step_by(7) {
                    let h = 1e-6;
                    let p0 = trainer.network.nets[k].params[i];
                    trainer.network.nets[k].params[i] = p0 + h;
                    trainer.network.nets[k].refresh();
                    let lp = trainer.loss_and_grad(&data.inputs, &y, 3, &targets, false);
                    trainer.network.nets[k].params[i] = p0 - h;
                    trainer.network.nets[k].refresh();
                    let lm = trainer.loss_and_grad(&data.inputs, &y, 3, &targets, false);
                    trainer.network.nets[k].params[i] = p0;
                    trainer.network.nets[k].refresh();
                    // The per-DOF gradient of net k is that of its own loss, a quarter of
                    // the reported mean over the four outputs times 4.
                    let outs = if arch == Architecture::PerDof {
                        4.0
                    } else {
                        1.0
                    };
                    let fd = outs * (lp - lm) / (2.0 * h);
                    assert!(
                        (fd - g[i]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "{arch} net {k} param {i}: {} vs {fd}",
                        g[i]
                    );
                }
            }
        }
    }

    /// `synthetic` rows grouped `k` to a target: the mean of their accelerations.
    fn windows(n: usize, k: usize, seed: u64) -> Dataset {
        let rows = synthetic(n * k, seed);
        let mut d = Dataset::windowed(8, k);
        for t in 0..n {
            let r = t * k..(t + 1) * k;
            let mut mean = [0.0; OUTPUTS];
            for a in &rows.targets[r.clone()] {
                for (m, v) in mean.iter_mut().zip(a) {
                    *m += v / k as f64;
                }
            }
            d.push_window(&rows.inputs[r.start * 8..r.end * 8], mean, &rows.truth[r]);
        }
        d
    }

    #[test]
    fn window_targets_teach_the_per_sample_function() {
        // Only window means are given; the network must still learn each row's value,
        // measured against the per-row truth.
        let (tr, va) = (windows(400, 4, 21), windows(100, 4, 22));
        let mut cfg = small_config(Architecture::Joint, OptimizerKind::Adam, 3);
        cfg.epochs = 60;
        cfg.patience = 0;
        cfg.spec.hidden = vec![16];
        let out = train(&tr, &va, &cfg, |_| ()).unwrap();
        let (vs_target, vs_truth) = mse_per_dof(std::slice::from_ref(&out.network), &va);
        let variance: [f64; OUTPUTS] = std::array::from_fn(|k| {
            let n = va.rows() as f64;
            let mean = va.truth.iter().map(|t| t[k]).sum::<f64>() / n;
            va.truth.iter().map(|t| (t[k] - mean).powi(2)).sum::<f64>() / n
        });
        for k in 0..OUTPUTS {
            assert!(
                vs_truth[k] < 0.1 * variance[k],
                "DOF {k}: per-row MSE {} against variance {}",
                vs_truth[k],
                variance[k]
            );
            assert!(
                vs_target[k] <= vs_truth[k] + 1e-12,
                "window means average errors out"
            );
        }
    }

    #[test]
    fn input_jacobian_matches_central_differences() {
        let tr = synthetic(50, 5);
        for arch in Architecture::ALL {
            for act in Activation::ALL {
                let spec = NetworkSpec {
                    architecture: arch,
                    activation: act,
                    hidden: vec![7, 5],
                    ..NetworkSpec::default()
                };
                let norm = Normalisation::fit(&tr.inputs, &tr.targets, 8);
                let net = Network::new(spec, norm, 3).unwrap();
                let x = [0.3, -0.2, 0.1, 0.05, 0.4, -0.6, 0.2, 0.7];
                let mut jac = [0.0; 32];
                let y = net.predict_with_jacobian(&x, &mut jac);
                assert_eq!(y, net.predict(&x));
                for i in 0..8 {
                    let h = 1e-6;
                    let (mut xp, mut xm) = (x, x);
                    xp[i] += h;
                    xm[i] -= h;
                    let (yp, ym) = (net.predict(&xp), net.predict(&xm));
                    for k in 0..4 {
                        let fd = (yp[k] - ym[k]) / (2.0 * h);
                        let tol = 1e-6 * (1.0 + fd.abs());
                        assert!(
                            (fd - jac[k * 8 + i]).abs() < tol,
                            "{arch} {act} d{k}/d{i}: {} vs {fd}",
                            jac[k * 8 + i]
                        );
                    }
                }
            }
        }
    }
}
