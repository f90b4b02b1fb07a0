//! [`NeuralModel`]: a trained network as the EKF's process model, `ProcessModel<8>`.

use std::path::Path;

use nalgebra::{SMatrix, SVector};
use shoal_estimator::{
    IX_DOWN, IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW, Inputs, ProcessModel,
    pose_kinematics,
};

use crate::error::NeuralError;
use crate::network::{InputKind, Network, OUTPUTS};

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
}

impl Default for NeuralConfig {
    fn default() -> Self {
        Self {
            accel_psd: [5e-3, 5e-3, 5e-3, 1e-3],
            position_psd: 1e-4,
            yaw_psd: 1e-6,
        }
    }
}

/// The neural process model (8 states: north, east, down, yaw, u, v, w, r). Pose rows are
/// the shared level kinematics; the velocity rows are the network's accelerations at
/// `(u, v, w, r, X, Y, Z, N)` with the held generalized thrust (zero before the first
/// thruster state), and their Jacobian is the network's exact input Jacobian (reverse mode,
/// no allocation per call).
#[derive(Debug, Clone)]
pub struct NeuralModel {
    network: Network,
    q: SMatrix<f64, 8, 8>,
}

impl NeuralModel {
    /// State dimension.
    pub const N: usize = 8;

    /// Wraps a network. Fails for networks fed rotor commands (the filter's `Inputs` carry
    /// the generalized thrust) and for negative or non-finite noise settings.
    pub fn new(network: Network, config: &NeuralConfig) -> Result<Self, NeuralError> {
        if network.spec().input_kind != InputKind::Thrust {
            return Err(NeuralError::Unsupported(format!(
                "the network takes {} inputs; the filter provides generalized thrust \
                 (train with --inputs thrust)",
                network.spec().input_kind
            )));
        }
        let psds = config
            .accel_psd
            .iter()
            .chain([&config.position_psd, &config.yaw_psd]);
        if psds.clone().any(|q| !q.is_finite() || *q < 0.0) {
            return Err(NeuralError::Unsupported(format!(
                "noise densities must be finite and >= 0: {config:?}"
            )));
        }
        let mut q = SMatrix::<f64, 8, 8>::zeros();
        q[(IX_NORTH, IX_NORTH)] = config.position_psd;
        q[(IX_EAST, IX_EAST)] = config.position_psd;
        q[(IX_DOWN, IX_DOWN)] = config.position_psd;
        q[(IX_YAW, IX_YAW)] = config.yaw_psd;
        for (k, i) in [IX_U, IX_V, IX_W, IX_R].into_iter().enumerate() {
            q[(i, i)] = config.accel_psd[k];
        }
        Ok(Self { network, q })
    }

    /// Loads a safetensors model (see [`Network::load`]) with the default noise settings.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, NeuralError> {
        Self::load_with_config(path, &NeuralConfig::default())
    }

    /// Loads a safetensors model with the given noise settings.
    pub fn load_with_config(
        path: impl AsRef<Path>,
        config: &NeuralConfig,
    ) -> Result<Self, NeuralError> {
        Self::new(Network::load(path)?, config)
    }

    /// The network.
    pub fn network(&self) -> &Network {
        &self.network
    }
}

impl ProcessModel<8> for NeuralModel {
    fn name(&self) -> &str {
        "neural"
    }

    fn derivative(
        &self,
        x: &SVector<f64, 8>,
        inputs: &Inputs,
    ) -> (SVector<f64, 8>, SMatrix<f64, 8, 8>) {
        let mut f = SVector::<f64, 8>::zeros();
        let mut j = SMatrix::<f64, 8, 8>::zeros();
        // The estimator models' pose kinematics, level (no pitch state).
        pose_kinematics(x, &mut f, &mut j, None);

        let t = &inputs.tau_body;
        let tau = if inputs.thrust_valid {
            [t[0], t[1], t[2], t[5]]
        } else {
            [0.0; 4]
        };
        let input = [
            x[IX_U], x[IX_V], x[IX_W], x[IX_R], tau[0], tau[1], tau[2], tau[3],
        ];
        let mut jac = [0.0; OUTPUTS * 8];
        let acc = self.network.predict_with_jacobian(&input, &mut jac);
        const VEL: [usize; 4] = [IX_U, IX_V, IX_W, IX_R];
        for k in 0..OUTPUTS {
            f[VEL[k]] = acc[k];
            for (i, &col) in VEL.iter().enumerate() {
                j[(VEL[k], col)] = jac[k * 8 + i];
            }
        }
        (f, j)
    }

    fn process_noise(&self) -> SMatrix<f64, 8, 8> {
        self.q
    }

    fn uses_imu(&self) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::{Architecture, NetworkSpec, Normalisation};
    use nalgebra::Vector6;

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
            let x = SVector::<f64, 8>::from_column_slice(&[
                3.0, -2.0, 20.0, 0.7, 0.8, -0.1, 0.05, 0.02,
            ]);
            let inputs = Inputs {
                tau_body: Vector6::new(300.0, -50.0, 20.0, 0.0, 0.0, 40.0),
                thrust_valid: true,
                ..Inputs::default()
            };
            let (f0, j) = model.derivative(&x, &inputs);
            for col in 0..8 {
                let h = 1e-6;
                let (mut xp, mut xm) = (x, x);
                xp[col] += h;
                xm[col] -= h;
                let fd = (model.derivative(&xp, &inputs).0 - model.derivative(&xm, &inputs).0)
                    / (2.0 * h);
                for row in 0..8 {
                    assert!(
                        (fd[row] - j[(row, col)]).abs() < 1e-6 * (1.0 + fd[row].abs()),
                        "{arch} J[{row},{col}] {} vs {}",
                        j[(row, col)],
                        fd[row]
                    );
                }
            }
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
