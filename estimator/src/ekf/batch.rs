//! Prediction of several filters in lockstep, their process model evaluated for all of them
//! at once: the service's batching across vehicles (a worker's queue holds messages of many
//! vehicles, whose filters share one neural network).
//!
//! [`Ekf::predict_batch`] does, for every filter, exactly what [`Ekf::predict_to`]'s
//! integration does (same sub-step plan, same propagation, same health check), with the
//! derivatives of each round of sub-steps from one [`BatchProcessModel::derivative_batch`]
//! call, so the results are bit for bit those of predicting one filter at a time. A filter
//! whose prediction would diverge is left untouched: its own next event then integrates (and
//! resets, logging it in the caller's span) on the one-at-a-time path.

use nalgebra::{SMatrix, SVector};
use shoal_protocol::Telemetry;

use super::Ekf;
use super::fast::{propagate_covariance, propagate_mean};
use super::health;
use super::update::{substep_plan, wrap_angle};
use crate::model::{IX_YAW, Inputs, ProcessModel};

/// A process model that can evaluate its derivative for several filters in one call.
pub trait BatchProcessModel<const N: usize>: ProcessModel<N> {
    /// Whether `other` computes the same derivative (so that one batch serves both): for a
    /// neural model, whether they share the networks.
    fn same_derivative(&self, other: &Self) -> bool;

    /// `out[i] = self.derivative(&x[i], &inputs[i])`, bit for bit.
    fn derivative_batch(
        &self,
        x: &[SVector<f64, N>],
        inputs: &[Inputs],
        out: &mut [(SVector<f64, N>, SMatrix<f64, N, N>)],
    );
}

/// Work buffers of [`Ekf::predict_batch`], kept by the caller between calls so that a
/// batch allocates nothing once they have grown.
#[derive(Debug, Default)]
pub struct BatchScratch<const N: usize> {
    entries: Vec<Entry<N>>,
    x: Vec<SVector<f64, N>>,
    inputs: Vec<Inputs>,
    out: Vec<(SVector<f64, N>, SMatrix<f64, N, N>)>,
    group: Vec<usize>,
    active: Vec<usize>,
}

#[derive(Debug)]
struct Entry<const N: usize> {
    x: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
    qc: SMatrix<f64, N, N>,
    h: f64,
    /// Sub-steps still to do; 0 when done (or nothing to do).
    left: u32,
    /// In a batch already evaluated, or not taking part.
    grouped: bool,
    diverged: bool,
}

impl<M: ProcessModel<N>, const N: usize> Ekf<M, N> {
    /// Whether [`Ekf::apply_telemetry`] leaves the filter's state, covariance, clock and
    /// history untouched for `msg` whatever it holds (at most a counter moves): an IMU
    /// sample the filter does not read, a DVL ping without bottom lock. A caller batching
    /// predictions may look past such a message to the vehicle's next one.
    pub fn ignores(&self, msg: &Telemetry) -> bool {
        match msg {
            Telemetry::Imu(_) => !(self.model.uses_imu() || self.config.gyro_updates),
            Telemetry::Dvl(m) => !m.bottom_lock,
            _ => false,
        }
    }

    /// The stamp [`Ekf::apply_telemetry`] would integrate to before applying `msg` (in
    /// order, on an initialised filter), or `None` when it would not predict: the filter
    /// not initialised, `msg` not newer than the filter, or a message it ignores or refuses
    /// before predicting (an IMU sample the filter does not use, a DVL ping without bottom
    /// lock, non-finite IMU or thrust input, thrusters without a thrust function).
    pub fn prediction_stamp(&self, msg: &Telemetry) -> Option<u64> {
        let stamp_ns = msg.stamp_ns();
        if !self.initialised || stamp_ns <= self.stamp_ns {
            return None;
        }
        let predicts = match msg {
            Telemetry::Imu(m) => {
                let (f, w) = (&m.specific_force_body_mps2, &m.angular_rate_body_radps);
                [f.x, f.y, f.z, w.x, w.y, w.z].iter().all(|v| v.is_finite())
                    && (self.model.uses_imu() || self.config.gyro_updates)
            }
            Telemetry::Dvl(m) => m.bottom_lock,
            Telemetry::Depth(_) | Telemetry::Heading(_) | Telemetry::Fix(_) => true,
            Telemetry::Thrusters(m) => self
                .thrust_fn
                .as_ref()
                .is_some_and(|f| f(&m.rotor_command).iter().all(|v| v.is_finite())),
        };
        predicts.then_some(stamp_ns)
    }
}

impl<M: BatchProcessModel<N>, const N: usize> Ekf<M, N> {
    /// Integrates each filter to its stamp, as [`Ekf::predict_to`] would one at a time
    /// (without trimming the history, as a prediction inside [`Ekf::apply_telemetry`]
    /// does), evaluating the derivatives of filters whose models share them
    /// ([`BatchProcessModel::same_derivative`]) in one call per round of sub-steps. Filters
    /// that are not initialised or already at or past their stamp are left alone, and so
    /// is a filter whose integration would diverge (see the module documentation). Returns
    /// the number of filters advanced.
    pub fn predict_batch(filters: &mut [(&mut Self, u64)], scratch: &mut BatchScratch<N>) -> usize {
        let s = scratch;
        s.entries.clear();
        for (f, stamp_ns) in filters.iter() {
            let left = if f.initialised && *stamp_ns > f.stamp_ns {
                substep_plan(*stamp_ns - f.stamp_ns, f.config.max_substep_s)
            } else {
                (0, 0.0)
            };
            s.entries.push(Entry {
                x: f.x,
                p: f.p,
                qc: if left.0 > 0 {
                    f.model.process_noise()
                } else {
                    SMatrix::zeros()
                },
                h: left.1,
                left: left.0,
                grouped: left.0 == 0,
                diverged: false,
            });
        }
        // One group per distinct derivative; in the service there is one.
        while let Some(lead) = s.entries.iter().position(|e| !e.grouped) {
            s.group.clear();
            for i in lead..filters.len() {
                if !s.entries[i].grouped
                    && filters[lead].0.model.same_derivative(&filters[i].0.model)
                {
                    s.entries[i].grouped = true;
                    s.group.push(i);
                }
            }
            loop {
                s.active.clear();
                s.active.extend(
                    s.group
                        .iter()
                        .copied()
                        .filter(|&i| s.entries[i].left > 0 && !s.entries[i].diverged),
                );
                if s.active.is_empty() {
                    break;
                }
                s.x.clear();
                s.inputs.clear();
                for &i in &s.active {
                    s.x.push(s.entries[i].x);
                    s.inputs.push(filters[i].0.inputs);
                }
                s.out
                    .resize(s.active.len(), (SVector::zeros(), SMatrix::zeros()));
                filters[lead].0.model.derivative_batch(
                    &s.x,
                    &s.inputs,
                    &mut s.out[..s.active.len()],
                );
                for (k, &i) in s.active.iter().enumerate() {
                    let (f, fj) = &s.out[k];
                    let e = &mut s.entries[i];
                    let mut x = propagate_mean(&e.x, f, fj, e.h);
                    x[IX_YAW] = wrap_angle(x[IX_YAW]);
                    let p = propagate_covariance(&e.p, fj, &e.qc, e.h, &mut filters[i].0.pattern);
                    if health(&x, &p, &filters[i].0.var_bound).is_some() {
                        e.diverged = true;
                    } else {
                        e.x = x;
                        e.p = p;
                        e.left -= 1;
                    }
                }
            }
        }
        let mut advanced = 0;
        for ((f, stamp_ns), e) in filters.iter_mut().zip(&s.entries) {
            if e.h > 0.0 && !e.diverged {
                f.x = e.x;
                f.p = e.p;
                f.stamp_ns = *stamp_ns;
                advanced += 1;
            }
        }
        advanced
    }
}
