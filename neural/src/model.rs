//! [`NeuralModel`]: a trained network as the EKF's process model, `ProcessModel<14>`.

use std::path::Path;
use std::sync::Arc;

use nalgebra::{SMatrix, SVector};
use shoal_estimator::layout::{
    IX_DOWN, IX_EAST, IX_GYRO_BIAS_Z, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW,
};
use shoal_estimator::{
    BatchProcessModel, GyroBias, Inputs, ModelError, ProcessModel, pose_kinematics,
};
use shoal_protocol::ImuConfig;

use crate::error::NeuralError;
use crate::network::{InputKind, Network, OUTPUTS, Precision};

/// Index of the first of [`NeuralModel`]'s four acceleration-bias states (u, v, w in m/s^2,
/// then r in rad/s^2): the network's error, added to its accelerations.
pub const IX_ACC_BIAS_NEURAL: usize = 9;
/// Index of the trim pitch (rad, nose up positive) in [`NeuralModel`]'s state, the last one
/// as in `shoal_estimator::DynamicModel`.
pub const IX_PITCH_NEURAL: usize = 13;

/// Noise settings of the neural model. The defaults are the dynamic model's
/// (`shoal_estimator::DynamicConfig::default()`), so that a comparison of the two filters
/// differs in the acceleration model only.
#[derive(Debug, Clone, PartialEq)]
pub struct NeuralConfig {
    /// Model-error acceleration PSD on u, v, w ((m/s^2)^2/Hz) and r ((rad/s^2)^2/Hz).
    /// Default `[5e-3, 5e-3, 5e-3, 1e-3]`.
    pub accel_psd: [f64; OUTPUTS],
    /// White velocity noise on each position axis, m^2/s. Default 1e-4.
    pub position_psd: f64,
    /// White rate noise on yaw, rad^2/s. Default 1e-6.
    pub yaw_psd: f64,
    /// Random-walk PSD of the trim pitch, rad^2/s. Default 1e-6.
    pub pitch_psd: f64,
    /// Initial sigma of the trim pitch, rad. Default 0.035 (2 deg).
    pub initial_pitch_sigma_rad: f64,
    /// Random-walk PSD of the acceleration biases on u, v, w ((m/s^2)^2/s) and r
    /// ((rad/s^2)^2/s). Default `[1e-7, 1e-7, 1e-7, 4e-9]`: about 0.003 m/s^2 of drift over
    /// 100 s. Zero, with a zero initial sigma, leaves a bias at zero (no bias state).
    pub accel_bias_psd: [f64; OUTPUTS],
    /// Initial sigma of the acceleration biases, m/s^2 and rad/s^2. Default
    /// `[0.02, 0.02, 0.02, 0.004]`, the order of the networks' test error (docs/neural.md).
    pub initial_accel_bias_sigma: [f64; OUTPUTS],
    /// The arithmetic of the networks' evaluations at each step. Default
    /// [`Precision::F32`]: about twice as fast as f64 for the default size, and within
    /// about 1e-6 of it in normalised units (see [`Precision`] and docs/neural.md "Speed";
    /// the filter's figures do not change at the precision they are reported).
    pub precision: Precision,
}

impl Default for NeuralConfig {
    fn default() -> Self {
        Self {
            accel_psd: [5e-3, 5e-3, 5e-3, 1e-3],
            position_psd: 1e-4,
            yaw_psd: 1e-6,
            pitch_psd: 1e-6,
            initial_pitch_sigma_rad: 0.035,
            accel_bias_psd: [1e-7, 1e-7, 1e-7, 4e-9],
            initial_accel_bias_sigma: [0.02, 0.02, 0.02, 0.004],
            precision: Precision::F32,
        }
    }
}

/// The neural process model: the state layout of `shoal_estimator::DynamicModel` (north,
/// east, down, yaw, u, v, w, r, the gyro z bias `b_gz`, ..., the trim pitch last) plus four
/// acceleration-bias states, 14 in all. Pose rows are the shared kinematics (body velocity
/// rotated through yaw and the trim pitch); the velocity rows are the network's
/// accelerations at `(u, v, w, r, X, Y, Z, N)` with the held generalized thrust (zero
/// before the first thruster state) plus the bias states, and their Jacobian is the
/// network's exact input Jacobian (reverse mode, no allocation per call). `b_gz`, the
/// biases and the pitch are random walks; the gyro bias figures come from an IMU
/// description ([`NeuralModel::set_imu`]; the default sensor suite's until then).
///
/// Why the bias states: a network's error is not white. On the BE courses it is mostly an
/// offset at the cruise equilibrium (-0.010 m/s^2 in surge for the default recipe), which
/// dead reckoning integrates into the track. The filter learns it from the DVL before an
/// outage, as an INS learns its accelerometer biases (docs/neural.md, "In the EKF", has
/// the outage errors with them against the dynamic filter's). The Fossen model
/// with the true coefficients does not need them (with them it is 5-23 % worse).
#[derive(Debug, Clone)]
pub struct NeuralModel {
    /// One network, or the members of an ensemble (their outputs and Jacobians averaged).
    /// Shared: the service clones the model into every vehicle's filter, which then share
    /// one copy of the weights (and their cache lines), and can be batched together.
    members: Arc<[Network]>,
    config: NeuralConfig,
    gyro_bias: GyroBias,
    q: SMatrix<f64, 14, 14>,
}

impl NeuralModel {
    /// State dimension.
    pub const N: usize = 14;

    /// Wraps a network. Fails for networks fed rotor commands (the filter's `Inputs` carry
    /// the generalized thrust) and for negative or non-finite noise settings.
    pub fn new(network: Network, config: &NeuralConfig) -> Result<Self, NeuralError> {
        Self::ensemble(vec![network], config)
    }

    /// Wraps an ensemble: the process model's accelerations (and their Jacobian) are the
    /// mean of the members'. Members are networks trained alike with different seeds; their
    /// errors are partly independent, and the mean's offset at a cruise equilibrium is
    /// smaller than a single member's (docs/neural.md, "Ensembles"). Each member costs one
    /// evaluation per step. Fails for an empty list and, as [`NeuralModel::new`], for
    /// members fed rotor commands.
    pub fn ensemble(members: Vec<Network>, config: &NeuralConfig) -> Result<Self, NeuralError> {
        if members.is_empty() {
            return Err(NeuralError::Unsupported(
                "an ensemble needs at least one network".into(),
            ));
        }
        for (m, network) in members.iter().enumerate() {
            if network.spec().input_kind != InputKind::Thrust {
                return Err(NeuralError::Unsupported(format!(
                    "network {m} takes {} inputs; the filter provides generalized thrust \
                     (train with --inputs thrust)",
                    network.spec().input_kind
                )));
            }
        }
        let psds = config
            .accel_psd
            .iter()
            .chain([
                &config.position_psd,
                &config.yaw_psd,
                &config.pitch_psd,
                &config.initial_pitch_sigma_rad,
            ])
            .chain(&config.accel_bias_psd)
            .chain(&config.initial_accel_bias_sigma);
        if psds.clone().any(|q| !q.is_finite() || *q < 0.0) {
            return Err(NeuralError::Unsupported(format!(
                "noise densities and sigmas must be finite and >= 0: {config:?}"
            )));
        }
        let gyro_bias = GyroBias::new(&ImuConfig::default())
            .map_err(|e| NeuralError::Unsupported(e.to_string()))?;
        let members: Vec<Network> = members
            .into_iter()
            .map(|n| n.with_precision(config.precision))
            .collect();
        let mut model = Self {
            members: members.into(),
            config: config.clone(),
            gyro_bias,
            q: SMatrix::zeros(),
        };
        model.q = model.noise();
        Ok(model)
    }

    /// Takes the gyro bias figures (random walk, turn-on sigma) of a vehicle's IMU, as
    /// `DynamicModel::new` does from the vehicle description. On error (a negative or
    /// non-finite figure) the model is unchanged.
    pub fn set_imu(&mut self, imu: &ImuConfig) -> Result<(), ModelError> {
        self.gyro_bias = GyroBias::new(imu)?;
        self.q = self.noise();
        Ok(())
    }

    fn noise(&self) -> SMatrix<f64, 14, 14> {
        let c = &self.config;
        let mut q = SMatrix::<f64, 14, 14>::zeros();
        q[(IX_NORTH, IX_NORTH)] = c.position_psd;
        q[(IX_EAST, IX_EAST)] = c.position_psd;
        q[(IX_DOWN, IX_DOWN)] = c.position_psd;
        q[(IX_YAW, IX_YAW)] = c.yaw_psd;
        for (k, i) in [IX_U, IX_V, IX_W, IX_R].into_iter().enumerate() {
            q[(i, i)] = c.accel_psd[k];
        }
        q[(IX_GYRO_BIAS_Z, IX_GYRO_BIAS_Z)] = self.gyro_bias.psd;
        q[(IX_PITCH_NEURAL, IX_PITCH_NEURAL)] = c.pitch_psd;
        for k in 0..OUTPUTS {
            q[(IX_ACC_BIAS_NEURAL + k, IX_ACC_BIAS_NEURAL + k)] = c.accel_bias_psd[k];
        }
        q
    }

    /// Loads a safetensors model, one network or an ensemble (see [`Network::load`] and
    /// [`Network::load_ensemble`]), with the default noise settings.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, NeuralError> {
        Self::load_with_config(path, &NeuralConfig::default())
    }

    /// Loads a safetensors model with the given noise settings.
    pub fn load_with_config(
        path: impl AsRef<Path>,
        config: &NeuralConfig,
    ) -> Result<Self, NeuralError> {
        Self::ensemble(Network::load_ensemble(path)?, config)
    }

    /// The same model evaluating its networks in `precision` (the weights are shared
    /// with `self` only when the precision is unchanged).
    #[must_use]
    pub fn with_precision(&self, precision: Precision) -> Self {
        let mut model = self.clone();
        if precision != self.config.precision {
            model.config.precision = precision;
            model.members = self
                .members
                .iter()
                .map(|n| n.clone().with_precision(precision))
                .collect();
        }
        model
    }

    /// The first (for a single network, the only) member.
    pub fn network(&self) -> &Network {
        &self.members[0]
    }

    /// The ensemble's members (one for a single network).
    pub fn members(&self) -> &[Network] {
        &self.members
    }

    /// Sums over the members to their mean.
    fn mean(&self, acc: &mut [f64; OUTPUTS], jac: &mut [f64; OUTPUTS * 8]) {
        let scale = 1.0 / self.members.len() as f64;
        acc.iter_mut().for_each(|v| *v *= scale);
        jac.iter_mut().for_each(|v| *v *= scale);
    }

    /// The accelerations `[u_dot, v_dot, w_dot, r_dot]` the model uses, before its bias
    /// states: the network's, or the mean of the ensemble's, at raw inputs `(u, v, w, r,
    /// X, Y, Z, N)`.
    pub fn predict(&self, input: &[f64]) -> [f64; OUTPUTS] {
        let mut acc = [0.0; OUTPUTS];
        for network in self.members.iter() {
            acc.iter_mut()
                .zip(network.predict(input))
                .for_each(|(s, v)| *s += v);
        }
        acc.map(|v| v / self.members.len() as f64)
    }
}

// `pose_kinematics` is given the pitch as the last state.
const _: () = assert!(IX_PITCH_NEURAL == NeuralModel::N - 1);

impl ProcessModel<14> for NeuralModel {
    fn name(&self) -> &str {
        "neural"
    }

    fn derivative(
        &self,
        x: &SVector<f64, 14>,
        inputs: &Inputs,
    ) -> (SVector<f64, 14>, SMatrix<f64, 14, 14>) {
        let input = network_input(x, inputs);
        let mut jac = [0.0; OUTPUTS * 8];
        let acc = if let [network] = &*self.members {
            network.predict_with_jacobian(&input, &mut jac)
        } else {
            let mut acc = [0.0; OUTPUTS];
            let mut member_jac = [0.0; OUTPUTS * 8];
            for network in self.members.iter() {
                let a = network.predict_with_jacobian(&input, &mut member_jac);
                acc.iter_mut().zip(a).for_each(|(s, v)| *s += v);
                jac.iter_mut().zip(member_jac).for_each(|(s, v)| *s += v);
            }
            self.mean(&mut acc, &mut jac);
            acc
        };
        assemble(x, &acc, &jac)
    }

    fn process_noise(&self) -> SMatrix<f64, 14, 14> {
        self.q
    }

    fn initial_extra_sigma(&self) -> SVector<f64, 14> {
        let mut s = SVector::<f64, 14>::zeros();
        s[IX_GYRO_BIAS_Z] = self.gyro_bias.sigma0_radps;
        for k in 0..OUTPUTS {
            s[IX_ACC_BIAS_NEURAL + k] = self.config.initial_accel_bias_sigma[k];
        }
        s[IX_PITCH_NEURAL] = self.config.initial_pitch_sigma_rad;
        s
    }

    fn gyro_bias_index(&self) -> Option<usize> {
        Some(IX_GYRO_BIAS_Z)
    }

    fn pitch_index(&self) -> Option<usize> {
        Some(IX_PITCH_NEURAL)
    }

    fn uses_imu(&self) -> bool {
        false
    }
}

/// The networks' raw input `(u, v, w, r, X, Y, Z, N)` at state `x` (zero thrust before
/// the first thruster report).
fn network_input(x: &SVector<f64, 14>, inputs: &Inputs) -> [f64; 8] {
    let t = &inputs.tau_body;
    let tau = if inputs.thrust_valid {
        [t[0], t[1], t[2], t[5]]
    } else {
        [0.0; 4]
    };
    [
        x[IX_U], x[IX_V], x[IX_W], x[IX_R], tau[0], tau[1], tau[2], tau[3],
    ]
}

/// The state derivative and its Jacobian from the accelerations `acc` and their Jacobian
/// `jac` (row-major 4 x 8, with respect to the network input).
fn assemble(
    x: &SVector<f64, 14>,
    acc: &[f64; OUTPUTS],
    jac: &[f64; OUTPUTS * 8],
) -> (SVector<f64, 14>, SMatrix<f64, 14, 14>) {
    let mut f = SVector::<f64, 14>::zeros();
    let mut j = SMatrix::<f64, 14, 14>::zeros();
    // The estimator models' pose kinematics, through the trim pitch.
    pose_kinematics(x, &mut f, &mut j, Some(IX_PITCH_NEURAL));
    const VEL: [usize; 4] = [IX_U, IX_V, IX_W, IX_R];
    for k in 0..OUTPUTS {
        f[VEL[k]] = acc[k] + x[IX_ACC_BIAS_NEURAL + k];
        for (i, &col) in VEL.iter().enumerate() {
            j[(VEL[k], col)] = jac[k * 8 + i];
        }
        j[(VEL[k], IX_ACC_BIAS_NEURAL + k)] = 1.0;
    }
    (f, j)
}

/// Batches of the filter's prediction across vehicles (the service's workers): every
/// vehicle's filter holds the same networks (cloning a model shares them), so one call
/// evaluates each member for the whole batch, each weight block loaded once per group of
/// inputs instead of once per vehicle (`infer::Fast::eval_batch`).
impl BatchProcessModel<14> for NeuralModel {
    fn same_derivative(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.members, &other.members)
    }

    fn derivative_batch(
        &self,
        x: &[SVector<f64, 14>],
        inputs: &[Inputs],
        out: &mut [(SVector<f64, 14>, SMatrix<f64, 14, 14>)],
    ) {
        assert!(x.len() == inputs.len() && x.len() == out.len());
        // Fixed-size chunks on the stack: no allocation.
        const CHUNK: usize = 16;
        let mut input = [[0.0; 8]; CHUNK];
        let mut acc = [[0.0; OUTPUTS]; CHUNK];
        let mut jac = [[0.0; OUTPUTS * 8]; CHUNK];
        let mut member_acc = [[0.0; OUTPUTS]; CHUNK];
        let mut member_jac = [[0.0; OUTPUTS * 8]; CHUNK];
        for ((x, inputs), out) in x
            .chunks(CHUNK)
            .zip(inputs.chunks(CHUNK))
            .zip(out.chunks_mut(CHUNK))
        {
            let n = x.len();
            for ((v, x), inputs) in input.iter_mut().zip(x).zip(inputs) {
                *v = network_input(x, inputs);
            }
            // The same sums, in the same order, as `derivative`.
            if let [network] = &*self.members {
                network.predict_with_jacobian_batch(&input[..n], &mut acc[..n], &mut jac[..n]);
            } else {
                acc[..n].iter_mut().for_each(|a| *a = [0.0; OUTPUTS]);
                jac[..n].iter_mut().for_each(|j| *j = [0.0; OUTPUTS * 8]);
                for network in self.members.iter() {
                    network.predict_with_jacobian_batch(
                        &input[..n],
                        &mut member_acc[..n],
                        &mut member_jac[..n],
                    );
                    for i in 0..n {
                        acc[i]
                            .iter_mut()
                            .zip(member_acc[i])
                            .for_each(|(s, v)| *s += v);
                        jac[i]
                            .iter_mut()
                            .zip(member_jac[i])
                            .for_each(|(s, v)| *s += v);
                    }
                }
                for i in 0..n {
                    self.mean(&mut acc[i], &mut jac[i]);
                }
            }
            for i in 0..n {
                out[i] = assemble(&x[i], &acc[i], &jac[i]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::{Architecture, NetworkSpec, Normalisation};
    use nalgebra::Vector6;

    /// The model's Jacobian at `x` against central differences of its derivative. The
    /// differences are taken in f64 (an f32 output's rounding, 1e-7, over `h` = 1e-6 would
    /// swamp them); the model's own precision is then held to the f64 Jacobian.
    fn assert_jacobian_matches_central_differences(
        given: &NeuralModel,
        x: &SVector<f64, 14>,
        inputs: &Inputs,
        label: &str,
    ) {
        let model = &given.with_precision(Precision::F64);
        let (_, j) = model.derivative(x, inputs);
        let (_, jg) = given.derivative(x, inputs);
        for (a, b) in jg.iter().zip(j.iter()) {
            assert!(
                (a - b).abs() < 1e-5 * (1.0 + b.abs()),
                "{label}: {a} vs {b}"
            );
        }
        for col in 0..14 {
            let h = 1e-6;
            let (mut xp, mut xm) = (*x, *x);
            xp[col] += h;
            xm[col] -= h;
            let fd =
                (model.derivative(&xp, inputs).0 - model.derivative(&xm, inputs).0) / (2.0 * h);
            for row in 0..14 {
                assert!(
                    (fd[row] - j[(row, col)]).abs() < 1e-6 * (1.0 + fd[row].abs()),
                    "{label} J[{row},{col}] {} vs {}",
                    j[(row, col)],
                    fd[row]
                );
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        for arch in Architecture::ALL {
            let spec = NetworkSpec {
                architecture: arch,
                hidden: vec![9, 9],
                ..NetworkSpec::default()
            };
            let mut norm = Normalisation::identity(8);
            norm.input_std[4..].iter_mut().for_each(|s| *s = 500.0);
            let model = NeuralModel::new(
                Network::new(spec, norm, 2).unwrap(),
                &NeuralConfig::default(),
            )
            .unwrap();
            let x = SVector::<f64, 14>::from_column_slice(&[
                3.0, -2.0, 20.0, 0.7, 0.8, -0.1, 0.05, 0.02, 0.003, 0.01, -0.004, 0.002, -0.001,
                0.04,
            ]);
            let inputs = Inputs {
                tau_body: Vector6::new(300.0, -50.0, 20.0, 0.0, 0.0, 40.0),
                thrust_valid: true,
                ..Inputs::default()
            };
            let (f0, j) = model.derivative(&x, &inputs);
            assert_jacobian_matches_central_differences(&model, &x, &inputs, arch.name());
            assert!(f0.iter().all(|v| v.is_finite()));
            // `uses_imu` is false: the filter skips IMU samples, which is only right if
            // they cannot change the derivative.
            assert!(!model.uses_imu());
            let with_imu = Inputs {
                specific_force_body_mps2: nalgebra::Vector3::new(0.4, -0.2, -9.6),
                angular_rate_body_radps: nalgebra::Vector3::new(0.01, -0.02, 0.1),
                imu_valid: true,
                ..inputs
            };
            assert_eq!(model.derivative(&x, &with_imu), (f0, j));
        }
    }

    #[test]
    fn an_ensemble_is_the_mean_of_its_members_with_their_mean_jacobian() {
        let spec = NetworkSpec {
            hidden: vec![7, 5],
            ..NetworkSpec::default()
        };
        let mut norm = Normalisation::identity(8);
        norm.input_std[4..].iter_mut().for_each(|s| *s = 500.0);
        let nets: Vec<Network> = (1..=3)
            .map(|seed| Network::new(spec.clone(), norm.clone(), seed).unwrap())
            .collect();
        let config = NeuralConfig::default();
        let ensemble = NeuralModel::ensemble(nets.clone(), &config).unwrap();
        assert_eq!(ensemble.members().len(), 3);
        let x = SVector::<f64, 14>::from_column_slice(&[
            3.0, -2.0, 20.0, 0.7, 0.8, -0.1, 0.05, 0.02, 0.003, 0.01, -0.004, 0.002, -0.001, 0.04,
        ]);
        let inputs = Inputs {
            tau_body: Vector6::new(300.0, -50.0, 20.0, 0.0, 0.0, 40.0),
            thrust_valid: true,
            ..Inputs::default()
        };
        let (f, j) = ensemble.derivative(&x, &inputs);
        let singles: Vec<_> = nets
            .iter()
            .map(|n| {
                NeuralModel::new(n.clone(), &config)
                    .unwrap()
                    .derivative(&x, &inputs)
            })
            .collect();
        let mean_f = singles.iter().map(|(f, _)| f).sum::<SVector<f64, 14>>() / 3.0;
        let mean_j = singles.iter().map(|(_, j)| j).sum::<SMatrix<f64, 14, 14>>() / 3.0;
        assert!((f - mean_f).amax() < 1e-12, "{f} vs {mean_f}");
        assert!((j - mean_j).amax() < 1e-12);
        // And its Jacobian is exact.
        assert_jacobian_matches_central_differences(&ensemble, &x, &inputs, "ensemble");
        let input = [0.8, -0.1, 0.05, 0.02, 300.0, -50.0, 20.0, 40.0];
        let p = ensemble.predict(&input);
        for k in 0..OUTPUTS {
            let members = ensemble.members().iter();
            let mean = members.map(|n| n.predict(&input)[k]).sum::<f64>() / 3.0;
            assert!((p[k] - mean).abs() < 1e-12);
            assert!((p[k] - f[IX_U + k] + x[IX_ACC_BIAS_NEURAL + k]).abs() < 1e-12);
        }
        assert!(NeuralModel::ensemble(Vec::new(), &config).is_err());
    }

    /// The batched derivative is the one-at-a-time derivative, bit for bit, for a single
    /// network and an ensemble (default size), over batch sizes that split into groups of
    /// 4, 2 and 1 and chunks of 16; clones share a derivative, separately built models not.
    #[test]
    fn derivative_batch_equals_derivative() {
        let mut norm = Normalisation::identity(8);
        norm.input_std[4..].iter_mut().for_each(|s| *s = 500.0);
        let nets: Vec<Network> = (1..=3)
            .map(|seed| Network::new(NetworkSpec::default(), norm.clone(), seed).unwrap())
            .collect();
        let config = NeuralConfig::default();
        let single = NeuralModel::new(nets[0].clone(), &config).unwrap();
        let ensemble = NeuralModel::ensemble(nets, &config).unwrap();
        let mut seed = 0.37_f64;
        let mut next = || {
            seed = (seed * 3.7 + 0.11).fract();
            seed - 0.5
        };
        for model in [&single, &ensemble] {
            assert!(model.same_derivative(&model.clone()));
            assert!(!single.same_derivative(&ensemble));
            for n in [1, 3, 7, 21] {
                let x: Vec<SVector<f64, 14>> =
                    (0..n).map(|_| SVector::from_fn(|_, _| next())).collect();
                let inputs: Vec<Inputs> = (0..n)
                    .map(|i| Inputs {
                        tau_body: Vector6::from_fn(|_, _| 600.0 * next()),
                        thrust_valid: i % 5 != 0,
                        ..Inputs::default()
                    })
                    .collect();
                let mut out = vec![(SVector::zeros(), SMatrix::zeros()); n];
                model.derivative_batch(&x, &inputs, &mut out);
                for i in 0..n {
                    assert_eq!(
                        out[i],
                        model.derivative(&x[i], &inputs[i]),
                        "batch {n}, {i}"
                    );
                }
            }
        }
        let other = NeuralModel::new(single.network().clone(), &config).unwrap();
        assert!(
            !single.same_derivative(&other),
            "equal weights, but not shared"
        );
    }

    #[test]
    fn gyro_bias_figures_follow_the_vehicle_imu() {
        let spec = NetworkSpec {
            hidden: vec![4],
            ..NetworkSpec::default()
        };
        let net = Network::new(spec, Normalisation::identity(8), 1).unwrap();
        let mut model = NeuralModel::new(net, &NeuralConfig::default()).unwrap();
        let default = GyroBias::new(&ImuConfig::default()).unwrap();
        assert_eq!(model.process_noise()[(8, 8)], default.psd);
        assert_eq!(model.initial_extra_sigma()[8], default.sigma0_radps);
        assert_eq!(model.initial_extra_sigma()[IX_PITCH_NEURAL], 0.035);
        assert_eq!(model.initial_extra_sigma()[IX_ACC_BIAS_NEURAL], 0.02);
        assert_eq!(
            model.process_noise()[(IX_ACC_BIAS_NEURAL + 3, IX_ACC_BIAS_NEURAL + 3)],
            4e-9
        );
        let imu = ImuConfig {
            gyro_bias_random_walk_radps2_per_sqrt_hz: 1e-3,
            ..ImuConfig::default()
        };
        model.set_imu(&imu).unwrap();
        assert_eq!(model.process_noise()[(8, 8)], 1e-6);
        let bad = ImuConfig {
            gyro_turn_on_bias_sigma_radps: -1.0,
            ..ImuConfig::default()
        };
        let err = model.set_imu(&bad).unwrap_err();
        assert!(
            err.to_string().contains("gyro_turn_on_bias_sigma_radps"),
            "{err}"
        );
        // Unchanged by the refused figures.
        assert_eq!(model.process_noise()[(8, 8)], 1e-6);
        assert_eq!(model.gyro_bias_index(), Some(IX_GYRO_BIAS_Z));
        assert_eq!(model.pitch_index(), Some(IX_PITCH_NEURAL));
    }

    #[test]
    fn rotor_input_models_are_refused() {
        let spec = NetworkSpec {
            input_kind: InputKind::Rotor,
            inputs: 12,
            hidden: vec![4],
            ..NetworkSpec::default()
        };
        let net = Network::new(spec, Normalisation::identity(12), 1).unwrap();
        let err = NeuralModel::new(net, &NeuralConfig::default()).unwrap_err();
        assert!(err.to_string().contains("rotor"), "{err}");
    }
}
