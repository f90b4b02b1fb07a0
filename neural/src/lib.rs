//! # shoal-neural: a trained network as the EKF's process model
//!
//! When a vehicle's hydrodynamic coefficients are unknown, a network learned from logged
//! runs can stand in for the Fossen model (the second half of the thesis). This crate has
//! everything for that, from MCAP logs to `Ekf<NeuralModel, 14>`.
//!
//! ## Concepts
//!
//! - **What is learned.** Body accelerations `(u_dot, v_dot, w_dot, r_dot)` as a function
//!   of the body velocities `(u, v, w, r)` and the generalized thrust `(X, Y, Z, N)` from the
//!   rotor commands ([`InputKind::Thrust`], what the filter can feed), or of the raw rotor
//!   commands ([`InputKind::Rotor`], for comparison offline only).
//! - **Two architectures** ([`Architecture`]): four 1-output networks, one per DOF (the
//!   thesis' better "1-D models"), or one 4-output network. Fully connected, hidden widths
//!   configurable ([`NetworkSpec`]), linear output layer, one of seven activations
//!   ([`Activation`]). Inputs and outputs are normalised (z-score fitted on the training set,
//!   [`Normalisation`]) and the normalisation is stored with the weights.
//! - **Training** ([`train`], [`Trainer`]): mean squared error in normalised units, one of
//!   four optimisers ([`OptimizerKind`]: SGD, Adam, RMSprop, AdaGrad, with PyTorch's update
//!   formulas, epsilon placement and defaults), seeded mini-batches, early stopping on a
//!   validation set split by time ([`split_by_time`]). Default: SELU with AdaGrad, the
//!   thesis' best. Single-threaded and seeded (ChaCha8): the same data, config and seed
//!   give bit-identical weights.
//! - **Data** ([`read_series`], [`SeriesBuilder`]): telemetry resampled on a 10 Hz grid;
//!   velocities from the DVL and gyro, targets from the IMU's specific force with gravity
//!   removed, from the smoothed DVL derivative, or from the DVL velocity change over a
//!   window, which the mean of the network's outputs on the window's samples must match
//!   (a [`Dataset`] with several rows per target) ([`TargetSource`]).
//! - **Weights** ([`Network::save`], [`Network::load`]): safetensors with the names and
//!   layout of a PyTorch `state_dict()` (`nets.{k}.layers.{l}.weight` as `[out, in]`, ...),
//!   so a model trained in PyTorch loads here; wrong names, shapes or dtypes are refused
//!   naming the tensor.
//! - **Ensembles** ([`NeuralModel::ensemble`], [`Network::save_ensemble`]): several
//!   networks trained alike with consecutive seeds, in one file, whose mean output (and
//!   mean Jacobian) is the process model. Seeds land on different small errors; their
//!   mean is closer to the vehicle, and in the filter less dependent on the seed. `shoal
//!   train` writes an ensemble of five by default, at five evaluations per filter step.
//! - **The process model** ([`NeuralModel`]): `ProcessModel<14>`, the state layout of the
//!   dynamic model (gyro z bias and trim pitch included) with the shared pose kinematics
//!   and the network's accelerations, plus four acceleration-bias states that learn the
//!   network's offset from the DVL; its Jacobian is the network's exact input Jacobian
//!   (reverse mode: one backward pass per output), evaluated without allocating.
//!   Cloning a model shares its networks, and vehicles that share them are batched
//!   ([`shoal_estimator::BatchProcessModel`]): one call evaluates every member for a group
//!   of vehicles, loading each weight block once for up to four of them, with the same
//!   values bit for bit as one vehicle at a time.
//! - **Inference precision** ([`Precision`]): training and stored weights are f64;
//!   inference runs in f64 (a [`Network`]'s default, within 1e-12 of the training passes)
//!   or in f32 (the filter's default through [`NeuralConfig::precision`]: about half the
//!   time, outputs within about 1e-6 of f64 in normalised units, filter figures unchanged
//!   to 0.1 mm).
//!
//! ## Why hand-written on plain slices, not a Rust ML framework
//!
//! The networks are tiny (8 inputs, two hidden layers of 32, about 1,400 parameters per
//! network) and sit in the EKF's hot path, evaluated with their Jacobian at every sub-step
//! of every filter. A framework (burn, candle, tch) would cost a large dependency tree and
//! build time on a two-core CI, give batched-tensor kernels whose per-call overhead is
//! larger than the whole evaluation here, and still need a hand-written input Jacobian or
//! its forward-mode AD. Forward pass, back-propagation and four element-wise optimisers are
//! about 400 lines; their correctness is not taken on trust: `tests/it/neural_torch.rs` trains
//! the same initial weights on the same data with PyTorch (float64, CPU) and with this crate
//! for 100 steps per optimiser and architecture, and requires the losses to agree to 1e-6
//! relative; it also loads a PyTorch-saved model and compares outputs.
//!
//! ## Use
//!
//! ```no_run
//! use shoal_estimator::{Ekf, EkfConfig};
//! use shoal_neural::NeuralModel;
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let model = NeuralModel::load("model.safetensors")?;
//! let ekf: Ekf<NeuralModel, 14> = Ekf::new(model, EkfConfig::default())?;
//! // ekf.set_thrust_fn(...) as for the dynamic model, then apply_telemetry(...).
//! # let _ = ekf; Ok(()) }
//! ```

mod activation;
mod data;
mod error;
mod infer;
mod io;
mod model;
mod network;
mod optimizer;
mod train;

pub use activation::Activation;
pub use data::{
    FeatureConfig, SeriesBuilder, TargetSource, VehicleSeries, read_series, split_by_time,
};
pub use error::NeuralError;
pub use io::FORMAT;
pub use model::{IX_ACC_BIAS_NEURAL, IX_PITCH_NEURAL, NeuralConfig, NeuralModel};
pub use network::{
    Architecture, DOF_NAMES, InputKind, MAX_INPUTS, MAX_WIDTH, Network, NetworkSpec, Normalisation,
    OUTPUTS, Precision,
};
pub use optimizer::{OptimizerConfig, OptimizerKind};
pub use train::{Dataset, EpochReport, TrainConfig, TrainOutcome, Trainer, mse_per_dof, train};
