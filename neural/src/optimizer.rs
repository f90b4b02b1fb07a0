//! The four optimisers, element-wise, with PyTorch's update formulas (`torch.optim`,
//! single-tensor CPU path) and default hyper-parameters. The operation order follows ATen
//! (`addcmul`/`addcdiv` evaluate `value * t1 * t2` and `value * t1 / t2` left to right,
//! `lerp` with weight < 0.5 is `a + w (b - a)`), so the two agree to rounding.

use std::fmt;
use std::str::FromStr;

/// Adam's `betas` (PyTorch default).
const ADAM_BETAS: (f64, f64) = (0.9, 0.999);
/// Adam's `eps` (PyTorch default), added to `sqrt(v_hat)`, outside the square root.
const ADAM_EPS: f64 = 1e-8;
/// RMSprop's `alpha` (PyTorch default; Keras calls it rho and uses 0.9).
const RMSPROP_ALPHA: f64 = 0.99;
/// RMSprop's `eps` (PyTorch default), added to `sqrt(E[g^2])`.
const RMSPROP_EPS: f64 = 1e-8;
/// AdaGrad's `eps` (PyTorch default), added to `sqrt(sum g^2)`.
const ADAGRAD_EPS: f64 = 1e-10;

/// Which update rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum OptimizerKind {
    /// Plain stochastic gradient descent: `p -= lr g` (no momentum, as the thesis).
    Sgd,
    /// Adam: `m = lerp(m, g, 1 - b1)`, `v = b2 v + (1 - b2) g^2`,
    /// `p -= (lr / (1 - b1^t)) m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.
    Adam,
    /// RMSprop (not centred): `s = alpha s + (1 - alpha) g^2`, `p -= lr g / (sqrt(s) + eps)`.
    RmsProp,
    /// AdaGrad (no learning-rate decay, zero initial accumulator):
    /// `s += g^2`, `p -= lr g / (sqrt(s) + eps)`. The thesis' best, the default.
    #[default]
    AdaGrad,
}

impl OptimizerKind {
    /// All four, in the column order of the thesis' Tables 8 and 9.
    pub const ALL: [OptimizerKind; 4] = [Self::Sgd, Self::Adam, Self::RmsProp, Self::AdaGrad];

    /// The command-line name (`sgd`, `adam`, `rmsprop`, `adagrad`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Sgd => "sgd",
            Self::Adam => "adam",
            Self::RmsProp => "rmsprop",
            Self::AdaGrad => "adagrad",
        }
    }

    /// The column label the thesis uses.
    pub fn thesis_label(self) -> &'static str {
        match self {
            Self::Sgd => "Stochastic Gradient Descent",
            Self::Adam => "ADAM",
            Self::RmsProp => "RMS Prop",
            Self::AdaGrad => "AdaGrad",
        }
    }

    /// PyTorch's default learning rate (SGD has none there: 0.01).
    pub fn default_lr(self) -> f64 {
        match self {
            Self::Sgd => 0.01,
            Self::Adam => 1e-3,
            Self::RmsProp => 1e-2,
            Self::AdaGrad => 1e-2,
        }
    }
}

impl fmt::Display for OptimizerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for OptimizerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let key = s.to_ascii_lowercase().replace(['-', '_'], "");
        Self::ALL
            .into_iter()
            .find(|o| o.name() == key)
            .ok_or_else(|| {
                format!("unknown optimizer {s:?} (expected sgd, adam, rmsprop or adagrad)")
            })
    }
}

/// An optimiser and its learning rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OptimizerConfig {
    /// The update rule.
    pub kind: OptimizerKind,
    /// Learning rate.
    pub lr: f64,
}

impl OptimizerConfig {
    /// `kind` with PyTorch's default learning rate.
    pub fn new(kind: OptimizerKind) -> Self {
        Self {
            kind,
            lr: kind.default_lr(),
        }
    }
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        Self::new(OptimizerKind::default())
    }
}

/// Per-parameter state of one optimiser over one flat parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct OptimizerState {
    config: OptimizerConfig,
    step: u64,
    /// Adam's first moment.
    m: Vec<f64>,
    /// Adam's and RMSprop's second moment, AdaGrad's sum of squares.
    v: Vec<f64>,
}

impl OptimizerState {
    pub(crate) fn new(config: OptimizerConfig, params: usize) -> Self {
        Self {
            config,
            step: 0,
            m: vec![0.0; params],
            v: vec![0.0; params],
        }
    }

    /// One update of `params` with `grad`.
    pub(crate) fn step(&mut self, params: &mut [f64], grad: &[f64]) {
        debug_assert_eq!(params.len(), grad.len());
        self.step += 1;
        let lr = self.config.lr;
        match self.config.kind {
            OptimizerKind::Sgd => {
                for (p, &g) in params.iter_mut().zip(grad) {
                    *p += -lr * g;
                }
            }
            OptimizerKind::Adam => {
                let (b1, b2) = ADAM_BETAS;
                let t = self.step as i32;
                let bias1 = 1.0 - b1.powi(t);
                let bias2_sqrt = (1.0 - b2.powi(t)).sqrt();
                let step_size = lr / bias1;
                let w = 1.0 - b1;
                for (((p, &g), m), v) in params
                    .iter_mut()
                    .zip(grad)
                    .zip(&mut self.m)
                    .zip(&mut self.v)
                {
                    *m += w * (g - *m);
                    *v = *v * b2 + (1.0 - b2) * g * g;
                    let denom = v.sqrt() / bias2_sqrt + ADAM_EPS;
                    *p += -step_size * *m / denom;
                }
            }
            OptimizerKind::RmsProp => {
                let a = RMSPROP_ALPHA;
                for ((p, &g), s) in params.iter_mut().zip(grad).zip(&mut self.v) {
                    *s = *s * a + (1.0 - a) * g * g;
                    let avg = s.sqrt() + RMSPROP_EPS;
                    *p += -lr * g / avg;
                }
            }
            OptimizerKind::AdaGrad => {
                for ((p, &g), s) in params.iter_mut().zip(grad).zip(&mut self.v) {
                    *s += g * g;
                    let std = s.sqrt() + ADAGRAD_EPS;
                    *p += -lr * g / std;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adagrad_first_step_is_lr_times_sign() {
        // s = g^2, so the first step is lr g / (|g| + eps): lr in magnitude.
        let mut s = OptimizerState::new(OptimizerConfig::new(OptimizerKind::AdaGrad), 2);
        let mut p = [1.0, 1.0];
        s.step(&mut p, &[3.0, -0.5]);
        // eps sits outside the square root: |step| = lr |g| / (|g| + 1e-10).
        assert!((p[0] - 0.99).abs() < 1e-11 && (p[1] - 1.01).abs() < 1e-11);
    }

    #[test]
    fn adam_first_step_is_lr_times_sign() {
        let mut s = OptimizerState::new(OptimizerConfig::new(OptimizerKind::Adam), 1);
        let mut p = [0.0];
        s.step(&mut p, &[2.0]);
        assert!((p[0] + 1e-3).abs() < 1e-9, "{}", p[0]);
    }

    #[test]
    fn names_parse() {
        for o in OptimizerKind::ALL {
            assert_eq!(o.name().parse::<OptimizerKind>().unwrap(), o);
        }
        assert_eq!(
            "RMSProp".parse::<OptimizerKind>().unwrap(),
            OptimizerKind::RmsProp
        );
    }
}
