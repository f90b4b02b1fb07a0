//! A linear test model (x_dot = F x, constant Qc), so the filter can be compared with a
//! standard Kalman filter.

use nalgebra::{SMatrix, SVector};

use crate::model::{Inputs, ProcessModel};

/// x_dot = F x with constant noise density Qc; ignores the inputs. With it the filter's
/// prediction per sub-step is exactly x <- Phi x, P <- Phi P Phi^T + Qd with
/// [`discretise`](crate::discretise)'s Phi and Qd.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearModel<const N: usize> {
    /// The constant system matrix F.
    pub f: SMatrix<f64, N, N>,
    /// The continuous noise density Qc.
    pub qc: SMatrix<f64, N, N>,
    /// Extra-state initial sigmas (index >= 8).
    pub extra_sigma: SVector<f64, N>,
}

impl<const N: usize> LinearModel<N> {
    /// A linear model with system matrix `f` and noise density `qc`.
    pub fn new(f: SMatrix<f64, N, N>, qc: SMatrix<f64, N, N>) -> Self {
        Self {
            f,
            qc,
            extra_sigma: SVector::zeros(),
        }
    }
}

impl<const N: usize> ProcessModel<N> for LinearModel<N> {
    fn name(&self) -> &str {
        "linear"
    }

    fn derivative(
        &self,
        x: &SVector<f64, N>,
        _inputs: &Inputs,
    ) -> (SVector<f64, N>, SMatrix<f64, N, N>) {
        (self.f * x, self.f)
    }

    fn process_noise(&self) -> SMatrix<f64, N, N> {
        self.qc
    }

    fn initial_extra_sigma(&self) -> SVector<f64, N> {
        self.extra_sigma
    }
}
