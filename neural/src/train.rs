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
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dataset {
    /// Inputs per sample.
    pub inputs_per_sample: usize,
    /// Row-major inputs, `len() == targets.len() * inputs_per_sample`.
    pub inputs: Vec<f64>,
    /// Training targets (from the IMU or the DVL), m/s^2 and rad/s^2.
    pub targets: Vec<[f64; OUTPUTS]>,
    /// True accelerations from differentiated ground truth; NaN where there is none.
    pub truth: Vec<[f64; OUTPUTS]>,
}

impl Dataset {
    /// An empty dataset of `inputs_per_sample` inputs.
    pub fn new(inputs_per_sample: usize) -> Self {
        Self {
            inputs_per_sample,
            ..Self::default()
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Input row `i`.
    pub fn input(&self, i: usize) -> &[f64] {
        &self.inputs[i * self.inputs_per_sample..(i + 1) * self.inputs_per_sample]
    }

    /// Appends one sample.
    pub fn push(&mut self, input: &[f64], target: [f64; OUTPUTS], truth: [f64; OUTPUTS]) {
        assert_eq!(input.len(), self.inputs_per_sample);
        self.inputs.extend_from_slice(input);
        self.targets.push(target);
        self.truth.push(truth);
    }

    /// Appends all of `other` (same input count).
    pub fn extend(&mut self, other: &Dataset) {
        assert_eq!(other.inputs_per_sample, self.inputs_per_sample);
        self.inputs.extend_from_slice(&other.inputs);
        self.targets.extend_from_slice(&other.targets);
        self.truth.extend_from_slice(&other.truth);
    }

    /// Samples `range` as a new dataset.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Dataset {
        let n = self.inputs_per_sample;
        Dataset {
            inputs_per_sample: n,
            inputs: self.inputs[range.start * n..range.end * n].to_vec(),
            targets: self.targets[range.clone()].to_vec(),
            truth: self.truth[range].to_vec(),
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

    /// Loss on normalised rows (`x` row-major, `y` normalised targets), and the gradient
    /// into `self.grads` when `with_grad`.
    fn loss_and_grad(
        &mut self,
        x: &[f64],
        y: &[[f64; OUTPUTS]],
        rows: &[usize],
        with_grad: bool,
    ) -> f64 {
        let n_in = self.network.spec.inputs;
        let (_, outs) = self.network.spec.architecture.layout();
        let b = rows.len() as f64;
        // Joint: mean over batch and outputs; per-DOF: each net's own mean over the batch.
        let grad_scale = 2.0 / (b * outs as f64);
        if with_grad {
            self.grads.iter_mut().for_each(|g| g.fill(0.0));
        }
        let mut sum_sq = 0.0;
        let act = self.network.spec.activation;
        for &r in rows {
            let xr = &x[r * n_in..(r + 1) * n_in];
            for (k, net) in self.network.nets.iter().enumerate() {
                net.forward(act, xr, &mut self.scratch);
                for o in 0..outs {
                    let e = net.output(&self.scratch)[o] - y[r][k * outs + o];
                    sum_sq += e * e;
                    self.scratch.delta_a[o] = grad_scale * e;
                }
                if with_grad {
                    net.backward(xr, &mut self.scratch, Some(&mut self.grads[k]), None);
                }
            }
        }
        sum_sq / (b * OUTPUTS as f64)
    }

    /// One optimiser step on the normalised rows `rows` of (`x`, `y`); returns the loss
    /// before the step (what PyTorch's `loss.item()` prints in the same loop).
    pub fn step(&mut self, x: &[f64], y: &[[f64; OUTPUTS]], rows: &[usize]) -> f64 {
        let loss = self.loss_and_grad(x, y, rows, true);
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
        self.loss_and_grad(x, y, rows, false)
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
            sum += trainer.step(&x, &y, rows);
            batches += 1;
        }
        let val_loss = trainer.loss(&xv, &yv, &val_rows);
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

/// Mean squared error per DOF in physical units ((m/s^2)^2, (rad/s^2)^2) of `network`
/// against the targets, and against the true accelerations (over the samples that have
/// them; NaN when none do).
pub fn mse_per_dof(network: &Network, data: &Dataset) -> ([f64; OUTPUTS], [f64; OUTPUTS]) {
    let mut target = [0.0; OUTPUTS];
    let mut truth = [0.0; OUTPUTS];
    let mut truth_n = 0usize;
    for i in 0..data.len() {
        let p = network.predict(data.input(i));
        let has_truth = data.truth[i].iter().all(|v| v.is_finite());
        for k in 0..OUTPUTS {
            target[k] += (p[k] - data.targets[i][k]).powi(2);
            if has_truth {
                truth[k] += (p[k] - data.truth[i][k]).powi(2);
            }
        }
        truth_n += usize::from(has_truth);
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
