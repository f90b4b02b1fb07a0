//! The seven activation functions of the thesis, with PyTorch's definitions and constants.

use std::fmt;
use std::str::FromStr;

/// `torch.nn.LeakyReLU`'s default negative slope.
pub(crate) const LEAKY_SLOPE: f64 = 0.01;
/// `torch.nn.SELU`'s alpha (Klambauer et al. 2017), as in ATen.
pub(crate) const SELU_ALPHA: f64 = 1.673_263_242_354_377_3;
/// `torch.nn.SELU`'s scale.
pub(crate) const SELU_SCALE: f64 = 1.050_700_987_355_480_5;

/// A hidden-layer non-linearity. The output layer is always linear.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Activation {
    /// `1 / (1 + exp(-x))`.
    Sigmoid,
    /// `tanh(x)`.
    Tanh,
    /// `max(0, x)`.
    Relu,
    /// `x` for `x > 0`, else `0.01 x` (PyTorch's default slope).
    LeakyRelu,
    /// `x` for `x > 0`, else `exp(x) - 1` (alpha 1).
    Elu,
    /// Scaled ELU: `scale * (x > 0 ? x : alpha (exp(x) - 1))`; the thesis' best (default).
    #[default]
    Selu,
    /// Swish / SiLU: `x sigmoid(x)`.
    Swish,
}

impl Activation {
    /// All seven, in the row order of the thesis' Tables 8 and 9.
    pub const ALL: [Activation; 7] = [
        Self::Sigmoid,
        Self::Tanh,
        Self::Relu,
        Self::LeakyRelu,
        Self::Elu,
        Self::Selu,
        Self::Swish,
    ];

    /// The command-line and file name (`selu`, `leaky-relu`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::Sigmoid => "sigmoid",
            Self::Tanh => "tanh",
            Self::Relu => "relu",
            Self::LeakyRelu => "leaky-relu",
            Self::Elu => "elu",
            Self::Selu => "selu",
            Self::Swish => "swish",
        }
    }

    /// The row label the thesis uses.
    pub fn thesis_label(self) -> &'static str {
        match self {
            Self::Sigmoid => "Sigmoid",
            Self::Tanh => "Tanh",
            Self::Relu => "ReLU",
            Self::LeakyRelu => "Leaky ReLU",
            Self::Elu => "ELU",
            Self::Selu => "Scaled ELU",
            Self::Swish => "Swish",
        }
    }

    /// `(sigma(x), sigma'(x))`. At the kinks (x = 0) the derivative is the left one, as in
    /// PyTorch's backward (`x > 0` selects the positive branch).
    #[inline(always)]
    pub fn eval(self, x: f64) -> (f64, f64) {
        match self {
            Self::Sigmoid => {
                let s = sigmoid(x);
                (s, s * (1.0 - s))
            }
            Self::Tanh => {
                let t = x.tanh();
                (t, 1.0 - t * t)
            }
            Self::Relu => {
                if x > 0.0 {
                    (x, 1.0)
                } else {
                    (0.0, 0.0)
                }
            }
            Self::LeakyRelu => {
                if x > 0.0 {
                    (x, 1.0)
                } else {
                    (LEAKY_SLOPE * x, LEAKY_SLOPE)
                }
            }
            Self::Elu => {
                if x > 0.0 {
                    (x, 1.0)
                } else {
                    let e = x.exp();
                    (e - 1.0, e)
                }
            }
            Self::Selu => {
                if x > 0.0 {
                    (SELU_SCALE * x, SELU_SCALE)
                } else {
                    let e = SELU_SCALE * SELU_ALPHA * x.exp();
                    (e - SELU_SCALE * SELU_ALPHA, e)
                }
            }
            Self::Swish => {
                let s = sigmoid(x);
                (x * s, s * (1.0 + x * (1.0 - s)))
            }
        }
    }
}

/// Logistic function, written so that neither branch overflows.
#[inline(always)]
fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

impl fmt::Display for Activation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Activation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let key = s.to_ascii_lowercase().replace('_', "-");
        Self::ALL
            .into_iter()
            .find(|a| a.name() == key || (key == "silu" && *a == Self::Swish))
            .ok_or_else(|| {
                format!(
                    "unknown activation {s:?} (expected one of {})",
                    Self::ALL.map(Self::name).join(", ")
                )
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_match_central_differences() {
        for a in Activation::ALL {
            for &x in &[-3.0, -0.7, -1e-3, 0.4, 2.5] {
                let h = 1e-6;
                let fd = (a.eval(x + h).0 - a.eval(x - h).0) / (2.0 * h);
                let (_, d) = a.eval(x);
                assert!((fd - d).abs() < 1e-6, "{a} at {x}: {d} vs {fd}");
            }
        }
    }

    #[test]
    fn names_round_trip() {
        for a in Activation::ALL {
            assert_eq!(a.name().parse::<Activation>().unwrap(), a);
        }
        assert!("gelu".parse::<Activation>().unwrap_err().contains("selu"));
    }
}
