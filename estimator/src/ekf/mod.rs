//! The Extended Kalman Filter that drives any [`ProcessModel`]: sub-stepped prediction,
//! Joseph-form measurement updates with Mahalanobis gating and per-kind counters, late
//! measurements applied at their own stamp from a bounded history, and a divergence guard
//! that resets the filter instead of letting it output NaN.

mod anchor;
mod batch;
mod config;
mod fast;
mod fixes;
mod history;
mod hypotheses;
mod linear;
mod outliers;
mod update;

#[cfg(test)]
mod tests;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector6};
use shoal_protocol::Telemetry;

pub use batch::{BatchProcessModel, BatchScratch};
pub use config::{ConfigError, DivergenceBounds, EkfConfig, GateConfig, InitialSigmas};
pub use hypotheses::MIN_FORK_PROBABILITY;
pub use linear::LinearModel;
pub use outliers::FixOutliers;
pub use update::{Measurement, MeasurementKind, discretise, substep_plan, wrap_angle};

use anchor::{Decision, FixVote, Unconfirmed};
use fast::{Pattern, all_finite, propagate_covariance, propagate_mean};
use fixes::FixState;
use history::{Event, History};
use hypotheses::FixVerdict;
pub use update::Innovation;
use update::{RawOutcome, apply_measurement};

use crate::model::{
    BASE_STATES, IX_DOWN, IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW, Inputs, ProcessModel,
};

/// Maps the rotor commands of a `ThrusterState` to the generalized thrust
/// [X, Y, Z, K, M, N] (thruster model plus allocation geometry), provided by the caller.
pub type ThrustFn = Box<dyn Fn(&[f64]) -> Vector6<f64> + Send>;

/// What happened to one event handed to the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpdateOutcome {
    /// The measurement updated the state.
    Accepted,
    /// The measurement failed the Mahalanobis gate and was not applied.
    Gated,
    /// Non-finite or non-positive values, or a non-positive-definite S: not applied.
    Invalid,
    /// Older than the history window: dropped.
    LateDropped,
    /// The filter is not initialised and this event cannot initialise it: dropped
    /// (heading and depth are remembered to seed the next initialisation).
    NotInitialised,
    /// The filter was (re)initialised from this position fix.
    Initialised,
    /// A held input (IMU without gyro update, thrust) was stored.
    InputSet,
    /// Nothing to do (DVL without bottom lock, thrusters without a thrust function, IMU
    /// for a model that does not read it).
    Ignored,
}

/// Why the divergence guard reset the filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetReason {
    /// A state entry became non-finite.
    NonFiniteState,
    /// A covariance entry became non-finite.
    NonFiniteCovariance,
    /// A covariance diagonal entry (the state index) became negative.
    NegativeVariance(usize),
    /// A covariance diagonal entry (the state index) exceeded its configured bound.
    VarianceBound(usize),
    /// This many position fixes in a row were gated: the filter no longer accepts the
    /// measurements that should correct it.
    GatedFixes(u32),
}

/// Accepted, gated and invalid counts of one measurement kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct KindCounters {
    /// Applied to the state.
    pub accepted: u64,
    /// Rejected by the Mahalanobis gate.
    pub gated: u64,
    /// Rejected as non-finite / non-positive-definite.
    pub invalid: u64,
}

/// Filter counters. Events re-applied during a late-measurement re-run are not counted
/// again (their first verdict stands).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// DVL velocity updates.
    pub dvl: KindCounters,
    /// Gyro yaw-rate updates.
    pub yaw_rate: KindCounters,
    /// Heading updates.
    pub heading: KindCounters,
    /// Depth updates.
    pub depth: KindCounters,
    /// Position fix updates (the fix that initialises the filter is not counted here).
    pub position: KindCounters,
    /// Events older than the filter time applied at their own stamp.
    pub late_applied: u64,
    /// Events older than the history window, dropped.
    pub late_dropped: u64,
    /// Measurements dropped because the filter was not initialised.
    pub not_initialised: u64,
    /// Inputs with non-finite values (IMU, thrust), not stored.
    pub invalid_inputs: u64,
    /// (Re)initialisations (explicit or from a fix).
    pub initialisations: u64,
    /// Horizontal re-anchorings of an unconfirmed filter on two fixes that agreed with
    /// each other and not with the fix it was initialised from
    /// ([`EkfConfig::confirm_initial_fix`]).
    pub reanchors: u64,
    /// Divergence resets.
    pub resets: u64,
    /// Ambiguous fixes after which the two hypotheses about them (fix never applied /
    /// applied in full) were kept ([`EkfConfig::fix_hypotheses`]).
    pub fix_forks: u64,
    /// Fixes at which the never-applied hypothesis explained the new fix better and
    /// replaced the filter.
    pub fix_switches: u64,
}

impl Counters {
    /// The counters of one measurement kind.
    pub fn kind(&self, kind: MeasurementKind) -> &KindCounters {
        match kind {
            MeasurementKind::Dvl => &self.dvl,
            MeasurementKind::YawRate => &self.yaw_rate,
            MeasurementKind::Heading => &self.heading,
            MeasurementKind::Depth => &self.depth,
            MeasurementKind::Position => &self.position,
        }
    }

    fn kind_mut(&mut self, kind: MeasurementKind) -> &mut KindCounters {
        match kind {
            MeasurementKind::Dvl => &mut self.dvl,
            MeasurementKind::YawRate => &mut self.yaw_rate,
            MeasurementKind::Heading => &mut self.heading,
            MeasurementKind::Depth => &mut self.depth,
            MeasurementKind::Position => &mut self.position,
        }
    }
}

/// An Extended Kalman Filter over the `N`-state model `M` (N >= 8; the first eight states
/// follow the layout of the `IX_*` indices, [`IX_NORTH`](crate::layout::IX_NORTH) first). Fixed-size matrices throughout; the history is
/// a ring buffer that stops allocating once it reaches its working size.
pub struct Ekf<M: ProcessModel<N>, const N: usize> {
    model: M,
    config: EkfConfig,
    x: SVector<f64, N>,
    p: SMatrix<f64, N, N>,
    stamp_ns: u64,
    inputs: Inputs,
    initialised: bool,
    counters: Counters,
    history: History<N>,
    last_reset: Option<ResetReason>,
    /// Position fixes: gated streak, confirmation, outlier figures, hypotheses.
    fixes: FixState<M, N>,
    seed_yaw: Option<(f64, f64)>,
    seed_depth: Option<(f64, f64)>,
    thrust_fn: Option<ThrustFn>,
    rotor_commands: Vec<f64>,
    /// Divergence bound of each covariance diagonal entry (from `config.divergence`).
    var_bound: SVector<f64, N>,
    /// The model's gyro z-bias state, if it has one.
    gyro_bias_ix: Option<usize>,
    /// Structural sparsity of the model's Jacobian, learnt as it predicts.
    pattern: Pattern<N>,
    /// Whether first-verdict updates are recorded in `innovations`.
    record_innovations: bool,
    innovations: Vec<InnovationEvent>,
}

/// One measurement update as it happened (first verdict only; late re-runs do not repeat
/// it): what the service logs as `shoal_msgs/Innovation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InnovationEvent {
    /// The measurement's stamp.
    pub stamp_ns: u64,
    /// Which measurement model.
    pub kind: MeasurementKind,
    /// y, S and the NIS.
    pub innovation: Innovation,
    /// The gate rejected it (the state was not updated).
    pub gated: bool,
}

impl<M: ProcessModel<N>, const N: usize> Ekf<M, N> {
    /// A new, uninitialised filter.
    ///
    /// # Panics
    /// If `N < 8` (the measurement models read the eight base states) or `N > 64` (the
    /// sparsity pattern of the prediction holds one bit per state).
    pub fn new(model: M, config: EkfConfig) -> Result<Self, ConfigError> {
        assert!(N >= BASE_STATES, "an EKF needs at least the 8 base states");
        config.validate()?;
        // A model whose attitude comes from the gyro always takes its z sample, at the
        // IMU's own noise (the INS model); `config()` reports what is in effect.
        let mut config = config;
        if let Some(sigma_radps) = model.gyro_measurement_sigma() {
            config.gyro_updates = true;
            config.gyro_sigma_radps = sigma_radps;
        }
        let b = &config.divergence;
        let var_bound = SVector::from_fn(|i, _| match i {
            IX_NORTH | IX_EAST | IX_DOWN => b.max_position_var_m2,
            IX_U | IX_V | IX_W => b.max_velocity_var_m2ps2,
            IX_YAW | IX_R => b.max_angle_var_rad2,
            _ => b.max_other_var,
        });
        let gyro_bias_ix = model
            .gyro_bias_index()
            .filter(|&i| i >= BASE_STATES && i < N);
        Ok(Self {
            pattern: Pattern::default(),
            var_bound,
            gyro_bias_ix,
            model,
            history: History::new(config.history_s),
            config,
            x: SVector::zeros(),
            p: SMatrix::identity(),
            stamp_ns: 0,
            inputs: Inputs::default(),
            initialised: false,
            counters: Counters::default(),
            last_reset: None,
            fixes: FixState::new(),
            seed_yaw: None,
            seed_depth: None,
            record_innovations: false,
            innovations: Vec::new(),
            thrust_fn: None,
            rotor_commands: Vec::new(),
        })
    }

    /// The outlier figures of the vehicle's position fixes (from its description:
    /// [`FixOutliers::from_acoustic`]). With them, and [`EkfConfig::robust_fixes`] on,
    /// each fix that passes the gate is weighed by the probability that it is an outlier
    /// (see [`FixOutliers`]). `None` (the default): every fix that passes the gate is a
    /// good one.
    pub fn set_fix_outliers(&mut self, outliers: Option<FixOutliers>) {
        self.fixes.outliers = outliers;
        self.fixes.alternative = None;
    }

    /// Installs the rotor-command-to-thrust map used for `ThrusterState` telemetry.
    pub fn set_thrust_fn(&mut self, f: ThrustFn) {
        self.thrust_fn = Some(f);
    }

    /// The process model, mutably: e.g. to hand identified coefficients to a dynamic model
    /// (`ProcessModel::set_hydrodynamics`). History re-runs after the change use the new
    /// model. Drops the copies kept for an ambiguous fix (`hypotheses.rs`), which would
    /// keep the old model.
    pub fn model_mut(&mut self) -> &mut M {
        self.fixes.alternative = None;
        &mut self.model
    }

    /// Records every first-verdict measurement update (accepted or gated) for
    /// [`Ekf::drain_innovations`]. Off by default (no cost).
    pub fn set_record_innovations(&mut self, on: bool) {
        self.record_innovations = on;
        if !on {
            self.innovations.clear();
        }
    }

    /// The updates recorded since the last call, oldest first.
    pub fn drain_innovations(&mut self) -> std::vec::Drain<'_, InnovationEvent> {
        self.innovations.drain(..)
    }

    /// The process model.
    pub fn model(&self) -> &M {
        &self.model
    }

    /// The configuration.
    pub fn config(&self) -> &EkfConfig {
        &self.config
    }

    /// Whether the filter holds an estimate (false at start and after a divergence reset,
    /// until the next position fix or [`Ekf::initialise`]).
    pub fn is_initialised(&self) -> bool {
        self.initialised
    }

    /// The state estimate (always finite; meaningless while not initialised).
    pub fn state(&self) -> &SVector<f64, N> {
        &self.x
    }

    /// The state covariance (always finite, symmetric).
    pub fn covariance(&self) -> &SMatrix<f64, N, N> {
        &self.p
    }

    /// The time the state refers to (ns).
    pub fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }

    /// The held inputs.
    pub fn inputs(&self) -> &Inputs {
        &self.inputs
    }

    /// The counters.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Why the divergence guard last reset the filter, if it ever did.
    pub fn last_reset(&self) -> Option<ResetReason> {
        self.last_reset
    }

    /// The latest rotor commands from `ThrusterState` telemetry.
    pub fn rotor_commands(&self) -> &[f64] {
        &self.rotor_commands
    }

    /// Initialises the state to `x0` with independent standard deviations `sigma0` at
    /// `stamp_ns`, clearing the history.
    pub fn initialise(&mut self, x0: SVector<f64, N>, sigma0: SVector<f64, N>, stamp_ns: u64) {
        let mut x = x0;
        x[IX_YAW] = wrap_angle(x[IX_YAW]);
        let p = SMatrix::from_diagonal(&sigma0.component_mul(&sigma0));
        if !(x.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite())) {
            self.counters.invalid_inputs += 1;
            return;
        }
        self.x = x;
        self.p = p;
        self.stamp_ns = stamp_ns;
        self.initialised = true;
        self.fixes.unconfirmed = None;
        self.fixes.alternative = None;
        self.counters.initialisations += 1;
        self.history.clear();
        self.record(stamp_ns, Event::Anchor);
    }

    /// The initial standard deviations from the configuration (base states) and the model
    /// (extra states).
    pub fn initial_sigma(&self) -> SVector<f64, N> {
        let s = &self.config.initial_sigma;
        let mut sigma = self.model.initial_extra_sigma();
        sigma[IX_NORTH] = s.horizontal_m;
        sigma[IX_EAST] = s.horizontal_m;
        sigma[IX_DOWN] = s.down_m;
        sigma[IX_YAW] = s.yaw_rad;
        sigma[IX_U] = s.velocity_mps;
        sigma[IX_V] = s.velocity_mps;
        sigma[IX_W] = s.heave_mps;
        sigma[IX_R] = s.yaw_rate_radps;
        sigma
    }

    /// Predicts the state to `stamp_ns` (no-op for a stamp at or before the filter time),
    /// in equal sub-steps of at most `max_substep_s`. Does nothing while not initialised
    /// (the time is set at initialisation). Not recorded in the history: a late
    /// measurement's re-run integrates between recorded events only.
    pub fn predict_to(&mut self, stamp_ns: u64) {
        if let Some(alt) = self.fixes.alternative.as_mut() {
            alt.outlier.predict_to(stamp_ns);
            alt.good.predict_to(stamp_ns);
        }
        if self.initialised {
            self.predict_internal(stamp_ns);
            self.history.trim(self.stamp_ns);
        }
    }

    /// Applies a new IMU sample at `stamp_ns`: predicts with the old held input, stores the
    /// new one, and (if enabled) applies gyro z as a measurement of r. Returns `Ignored`
    /// (after the finiteness check) when neither the model nor the filter reads the IMU.
    pub fn set_imu(
        &mut self,
        stamp_ns: u64,
        specific_force_body_mps2: Vector3<f64>,
        angular_rate_body_radps: Vector3<f64>,
    ) -> UpdateOutcome {
        if !(specific_force_body_mps2.iter().all(|v| v.is_finite())
            && angular_rate_body_radps.iter().all(|v| v.is_finite()))
        {
            self.counters.invalid_inputs += 1;
            return UpdateOutcome::Invalid;
        }
        // IMU samples matter only if they drive the model or update the filter.
        if !(self.model.uses_imu() || self.config.gyro_updates) {
            return UpdateOutcome::Ignored;
        }
        self.route_event(
            stamp_ns,
            Event::Imu {
                specific_force: specific_force_body_mps2,
                angular_rate: angular_rate_body_radps,
            },
        )
    }

    /// Stores a new generalized thrust [X, Y, Z, K, M, N] from `stamp_ns` on.
    pub fn set_thrust(&mut self, stamp_ns: u64, tau_body: Vector6<f64>) -> UpdateOutcome {
        if !tau_body.iter().all(|v| v.is_finite()) {
            self.counters.invalid_inputs += 1;
            return UpdateOutcome::Invalid;
        }
        self.route_event(stamp_ns, Event::Thrust(tau_body))
    }

    /// Applies a measurement taken at `stamp_ns` (predicting to it first, or through the
    /// late path if it is older than the filter time).
    pub fn apply(&mut self, stamp_ns: u64, measurement: Measurement) -> UpdateOutcome {
        self.route_event(stamp_ns, Event::Meas(measurement))
    }

    /// DVL body velocity (u, v, w) with one-sigma noise per axis.
    pub fn update_dvl(
        &mut self,
        stamp_ns: u64,
        velocity_body_mps: Vector3<f64>,
        sigma_mps: f64,
    ) -> UpdateOutcome {
        self.apply(
            stamp_ns,
            Measurement::Dvl {
                velocity_body_mps,
                sigma_mps,
            },
        )
    }

    /// Yaw rate r (rad/s).
    pub fn update_yaw_rate(
        &mut self,
        stamp_ns: u64,
        r_radps: f64,
        sigma_radps: f64,
    ) -> UpdateOutcome {
        self.apply(
            stamp_ns,
            Measurement::YawRate {
                r_radps,
                sigma_radps,
            },
        )
    }

    /// Heading (rad); the innovation is wrapped to (-pi, pi].
    pub fn update_heading(&mut self, stamp_ns: u64, yaw_rad: f64, sigma_rad: f64) -> UpdateOutcome {
        self.apply(stamp_ns, Measurement::Heading { yaw_rad, sigma_rad })
    }

    /// Depth (m, positive down).
    pub fn update_depth(&mut self, stamp_ns: u64, depth_m: f64, sigma_m: f64) -> UpdateOutcome {
        self.apply(stamp_ns, Measurement::Depth { depth_m, sigma_m })
    }

    /// Position fix (NED, m) with its covariance (m^2). Initialises the filter when it is
    /// not initialised.
    pub fn update_position(
        &mut self,
        stamp_ns: u64,
        ned_m: Vector3<f64>,
        covariance_m2: Matrix3<f64>,
    ) -> UpdateOutcome {
        self.apply(
            stamp_ns,
            Measurement::Position {
                ned_m,
                covariance_m2,
            },
        )
    }

    /// Routes one telemetry message: IMU -> held input and gyro-r update; DVL (with bottom
    /// lock only) -> velocity update; depth, heading, position fix (acoustic or GPS) ->
    /// updates; thruster state -> stored rotor commands and, with a thrust function, the
    /// held generalized thrust.
    pub fn apply_telemetry(&mut self, msg: &Telemetry) -> UpdateOutcome {
        let stamp = msg.stamp_ns();
        match msg {
            Telemetry::Imu(m) => {
                let f = &m.specific_force_body_mps2;
                let w = &m.angular_rate_body_radps;
                self.set_imu(
                    stamp,
                    Vector3::new(f.x, f.y, f.z),
                    Vector3::new(w.x, w.y, w.z),
                )
            }
            Telemetry::Dvl(m) => {
                if !m.bottom_lock {
                    return UpdateOutcome::Ignored;
                }
                let v = &m.velocity_body_mps;
                self.update_dvl(stamp, Vector3::new(v.x, v.y, v.z), m.velocity_sigma_mps)
            }
            Telemetry::Depth(m) => self.update_depth(stamp, m.depth_m, m.depth_sigma_m),
            Telemetry::Heading(m) => self.update_heading(stamp, m.yaw_rad, m.yaw_sigma_rad),
            Telemetry::Fix(m) => {
                let p = &m.position_ned_m;
                let c = Matrix3::from_row_slice(&m.covariance_ned_m2);
                self.update_position(stamp, Vector3::new(p.x, p.y, p.z), c)
            }
            Telemetry::Thrusters(m) => {
                self.rotor_commands.clear();
                self.rotor_commands.extend_from_slice(&m.rotor_command);
                match &self.thrust_fn {
                    Some(f) => {
                        let tau = f(&self.rotor_commands);
                        self.set_thrust(stamp, tau)
                    }
                    None => UpdateOutcome::Ignored,
                }
            }
        }
    }

    // -----------------------------------------------------------------------------------
    // internals
    // -----------------------------------------------------------------------------------

    /// One event, for the filter and the copies it keeps for an ambiguous fix
    /// (`hypotheses.rs`).
    fn route_event(&mut self, stamp_ns: u64, event: Event) -> UpdateOutcome {
        if matches!(event, Event::Meas(Measurement::Position { .. })) {
            self.decide_fix_hypotheses(stamp_ns, event)
        } else {
            self.feed_with_hypotheses(stamp_ns, event)
        }
    }

    /// One event, then the history dropped if the event re-anchored the filter: a later
    /// roll-back to before the re-anchoring would re-run the fix that caused it without
    /// its vote (first verdicts only) and undo it.
    fn apply_and_reanchor(&mut self, stamp_ns: u64, event: Event) -> UpdateOutcome {
        let out = self.apply_in_order_or_late(stamp_ns, event);
        if std::mem::take(&mut self.fixes.reanchored) && self.initialised {
            self.history.clear();
            self.record(self.stamp_ns, Event::Anchor);
        }
        out
    }

    /// In-order or late processing of one event.
    fn apply_in_order_or_late(&mut self, stamp_ns: u64, event: Event) -> UpdateOutcome {
        if !self.initialised || stamp_ns >= self.stamp_ns {
            if self.initialised {
                self.predict_internal(stamp_ns);
            }
            let out = self.apply_event(stamp_ns, &event, true);
            if self.initialised
                && !matches!(event, Event::Anchor)
                && out != UpdateOutcome::Initialised
            {
                self.record(stamp_ns, event);
            }
            return out;
        }
        // Late: older than the filter time. Roll back to the last checkpoint at or before
        // its stamp and re-run every event after it, the late one in its place.
        let now = self.stamp_ns;
        let cutoff = now.saturating_sub(self.history.window_ns());
        let rollback = if stamp_ns >= cutoff && self.history.window_ns() > 0 {
            self.history.insert_late(stamp_ns, event)
        } else {
            None
        };
        let Some((checkpoint, late_abs)) = rollback else {
            self.counters.late_dropped += 1;
            return UpdateOutcome::LateDropped;
        };
        self.counters.late_applied += 1;
        let resets = self.counters.resets;
        self.x = checkpoint.x;
        self.p = checkpoint.p;
        self.inputs = checkpoint.inputs;
        self.stamp_ns = checkpoint.stamp_ns;
        let mut out = UpdateOutcome::Invalid;
        for abs in checkpoint.after + 1..self.history.end_abs() {
            let (s, ev) = self.history.event(abs);
            self.predict_internal(s);
            // Only the late event is counted: the others were counted when they arrived.
            let o = self.apply_event(s, &ev, abs == late_abs);
            if abs == late_abs {
                out = o;
            }
            if self.counters.resets != resets {
                // Diverged during the re-run: the history is gone.
                return out;
            }
            self.history
                .after_event(abs, false, || (self.stamp_ns, self.x, self.p, self.inputs));
        }
        self.predict_internal(now);
        out
    }

    fn record(&mut self, stamp_ns: u64, event: Event) {
        self.history.push(stamp_ns, event, || {
            (self.stamp_ns, self.x, self.p, self.inputs)
        });
    }

    /// Applies one event at the current filter time (`stamp_ns`, already predicted to).
    fn apply_event(&mut self, stamp_ns: u64, event: &Event, count: bool) -> UpdateOutcome {
        match *event {
            Event::Anchor => UpdateOutcome::InputSet,
            Event::Thrust(tau) => {
                self.inputs.tau_body = tau;
                self.inputs.thrust_valid = true;
                UpdateOutcome::InputSet
            }
            Event::Imu {
                specific_force,
                angular_rate,
            } => {
                self.inputs.specific_force_body_mps2 = specific_force;
                self.inputs.angular_rate_body_radps = angular_rate;
                self.inputs.imu_valid = true;
                if self.config.gyro_updates && self.initialised {
                    let m = Measurement::YawRate {
                        r_radps: angular_rate.z,
                        sigma_radps: self.config.gyro_sigma_radps,
                    };
                    self.measure(stamp_ns, &m, count)
                } else {
                    UpdateOutcome::InputSet
                }
            }
            Event::Meas(m) => {
                if self.initialised {
                    return self.measure(stamp_ns, &m, count);
                }
                match m {
                    Measurement::Position {
                        ned_m,
                        covariance_m2,
                    } => self.initialise_from_fix(stamp_ns, ned_m, covariance_m2),
                    Measurement::Heading { yaw_rad, sigma_rad } => {
                        if yaw_rad.is_finite() && sigma_rad.is_finite() && sigma_rad > 0.0 {
                            self.seed_yaw = Some((wrap_angle(yaw_rad), sigma_rad));
                        }
                        self.counters.not_initialised += 1;
                        UpdateOutcome::NotInitialised
                    }
                    Measurement::Depth { depth_m, sigma_m } => {
                        if depth_m.is_finite() && sigma_m.is_finite() && sigma_m > 0.0 {
                            self.seed_depth = Some((depth_m, sigma_m));
                        }
                        self.counters.not_initialised += 1;
                        UpdateOutcome::NotInitialised
                    }
                    _ => {
                        self.counters.not_initialised += 1;
                        UpdateOutcome::NotInitialised
                    }
                }
            }
        }
    }

    /// (Re)initialisation from a position fix: position from the fix (down from the latest
    /// depth if one was seen), yaw from the latest heading if one was seen, velocities
    /// zero, covariance from the initial sigmas (heading/depth sigmas when seeded).
    fn initialise_from_fix(
        &mut self,
        stamp_ns: u64,
        ned_m: Vector3<f64>,
        covariance_m2: Matrix3<f64>,
    ) -> UpdateOutcome {
        let diag_ok =
            (0..3).all(|i| covariance_m2[(i, i)].is_finite() && covariance_m2[(i, i)] > 0.0);
        if !ned_m.iter().all(|v| v.is_finite()) || !diag_ok {
            self.counters.position.invalid += 1;
            return UpdateOutcome::Invalid;
        }
        let mut x = SVector::<f64, N>::zeros();
        let mut sigma = self.initial_sigma();
        x[IX_NORTH] = ned_m.x;
        x[IX_EAST] = ned_m.y;
        x[IX_DOWN] = ned_m.z;
        if self.config.initial_sigma.position_from_fix {
            sigma[IX_NORTH] = covariance_m2[(0, 0)].sqrt();
            sigma[IX_EAST] = covariance_m2[(1, 1)].sqrt();
            sigma[IX_DOWN] = covariance_m2[(2, 2)].sqrt();
        }
        if let Some((d, s)) = self.seed_depth.take() {
            x[IX_DOWN] = d;
            sigma[IX_DOWN] = s;
        }
        if let Some((y, s)) = self.seed_yaw.take() {
            x[IX_YAW] = y;
            sigma[IX_YAW] = s;
        }
        self.initialise(x, sigma, stamp_ns);
        if self.initialised {
            self.fixes.unconfirmed = self.config.confirm_initial_fix.then(Unconfirmed::default);
            UpdateOutcome::Initialised
        } else {
            UpdateOutcome::Invalid
        }
    }

    fn measure(&mut self, stamp_ns: u64, m: &Measurement, count: bool) -> UpdateOutcome {
        let outliers = self
            .fixes
            .outliers
            .as_ref()
            .filter(|_| self.config.robust_fixes);
        // The vote of a fix on an unconfirmed filter (`anchor.rs`; first verdicts only):
        // the fix and the filter's prior here, completed once the verdict is known.
        let mut vote = match *m {
            Measurement::Position {
                ned_m,
                covariance_m2,
            } if count && self.fixes.unconfirmed.is_some() => {
                let prior_ne_m = self.x.fixed_rows::<2>(IX_NORTH).into_owned();
                Some(FixVote {
                    agrees: false,
                    fix_ne_m: ned_m.xy(),
                    fix_cov_m2: covariance_m2.fixed_view::<2, 2>(0, 0).into_owned(),
                    prior_ne_m,
                    prior_cov_m2: self.p.fixed_view::<2, 2>(IX_NORTH, IX_NORTH).into_owned(),
                    posterior_ne_m: prior_ne_m,
                })
            }
            _ => None,
        };
        let raw = apply_measurement(
            &self.x,
            &self.p,
            m,
            &self.config,
            self.gyro_bias_ix,
            outliers,
        );
        // A fix agrees with an unconfirmed filter when it is accepted and not taken for an
        // outlier (the weighing of `outliers.rs` gives it less than half the weight).
        if let Some(v) = vote.as_mut() {
            v.agrees = matches!(&raw, RawOutcome::Accepted(_, _, innovation)
                if outliers.is_none_or(|o| o.outlier_probability_of(innovation) < 0.5));
        }
        let (out, verdict) = match raw {
            RawOutcome::Accepted(..) => (UpdateOutcome::Accepted, Verdict::Accepted),
            RawOutcome::Gated(_) => (UpdateOutcome::Gated, Verdict::Gated),
            RawOutcome::Invalid => (UpdateOutcome::Invalid, Verdict::Invalid),
        };
        if count
            && let RawOutcome::Accepted(_, _, innovation) | RawOutcome::Gated(innovation) = &raw
        {
            let gated = matches!(raw, RawOutcome::Gated(_));
            if m.kind() == MeasurementKind::Position {
                self.fixes.last_verdict = Some(FixVerdict {
                    innovation: *innovation,
                    accepted: !gated,
                });
            }
            if self.record_innovations {
                self.innovations.push(InnovationEvent {
                    stamp_ns,
                    kind: m.kind(),
                    innovation: *innovation,
                    gated,
                });
            }
        }
        if count {
            let c = self.counters.kind_mut(m.kind());
            match verdict {
                Verdict::Accepted => c.accepted += 1,
                Verdict::Gated => c.gated += 1,
                Verdict::Invalid => c.invalid += 1,
            }
        }
        if let RawOutcome::Accepted(mut x, p, _) = raw {
            x[IX_YAW] = wrap_angle(x[IX_YAW]);
            // The candidate is checked before it replaces the state, so a reset keeps the
            // last healthy state without a copy of it on every update. An accepted P is
            // finite (`RawOutcome::Accepted`): only its diagonal's bounds are left.
            if let Some(reason) = health_given(&x, true, &p, &self.var_bound) {
                self.reset(reason);
                return out;
            }
            self.x = x;
            self.p = p;
        }
        if let Some(mut vote) = vote
            && verdict != Verdict::Invalid
            && let Some(unconfirmed) = self.fixes.unconfirmed.as_mut()
        {
            vote.posterior_ne_m = self.x.fixed_rows::<2>(IX_NORTH).into_owned();
            match unconfirmed.vote(&vote, self.config.gating.position_2d) {
                Decision::Confirmed => self.fixes.unconfirmed = None,
                Decision::Pending => {}
                Decision::Reanchor => {
                    self.reanchor(stamp_ns, &vote);
                    return out;
                }
            }
        }
        // Only first verdicts count (`count`): a late re-run re-applies old fixes.
        if count && m.kind() == MeasurementKind::Position {
            self.fixes.gated_streak = match verdict {
                Verdict::Gated => self.fixes.gated_streak + 1,
                Verdict::Accepted => 0,
                Verdict::Invalid => self.fixes.gated_streak,
            };
            let limit = self.config.divergence.max_consecutive_gated_fixes;
            if limit > 0 && self.fixes.gated_streak >= limit {
                let streak = self.fixes.gated_streak;
                self.reset(ResetReason::GatedFixes(streak));
            }
        }
        out
    }

    /// Integrates to `stamp_ns` in sub-steps, checking health after each. On divergence the
    /// filter is reset and keeps the state of the last healthy sub-step.
    fn predict_internal(&mut self, stamp_ns: u64) {
        if stamp_ns <= self.stamp_ns {
            return;
        }
        let (n, h) = substep_plan(stamp_ns - self.stamp_ns, self.config.max_substep_s);
        let qc = self.model.process_noise();
        for _ in 0..n {
            let (f, fj) = self.model.derivative(&self.x, &self.inputs);
            let mut x = propagate_mean(&self.x, &f, &fj, h);
            x[IX_YAW] = wrap_angle(x[IX_YAW]);
            let p = propagate_covariance(&self.p, &fj, &qc, h, &mut self.pattern);
            if let Some(reason) = health(&x, &p, &self.var_bound) {
                self.reset(reason);
                return;
            }
            self.x = x;
            self.p = p;
        }
        self.stamp_ns = stamp_ns;
    }

    /// Moves the horizontal position to the fix of `vote` with the fix's covariance and no
    /// correlation with the other states, which keep their estimates.
    fn reanchor(&mut self, stamp_ns: u64, vote: &FixVote) {
        if !self.fixes.is_alternative {
            tracing::warn!(
                model = self.model.name(),
                stamp_ns,
                offset_m = (vote.fix_ne_m - self.x.fixed_rows::<2>(IX_NORTH)).norm(),
                "EKF re-anchored on two fixes that agree: the fix it was initialised from was an outlier"
            );
        }
        for ix in [IX_NORTH, IX_EAST] {
            self.p.row_mut(ix).fill(0.0);
            self.p.column_mut(ix).fill(0.0);
        }
        self.p
            .fixed_view_mut::<2, 2>(IX_NORTH, IX_NORTH)
            .copy_from(&((vote.fix_cov_m2 + vote.fix_cov_m2.transpose()) * 0.5));
        self.x[IX_NORTH] = vote.fix_ne_m.x;
        self.x[IX_EAST] = vote.fix_ne_m.y;
        self.fixes.unconfirmed = None;
        self.fixes.gated_streak = 0;
        self.fixes.reanchored = true;
        self.counters.reanchors += 1;
    }

    /// Forgets the state, its clock and its history, as a new filter would (the model with
    /// any identified coefficients, the settings and the counters stay): for a vehicle whose
    /// clock was reset, so that nothing stamped on the old clock survives.
    pub fn restart(&mut self) {
        self.x = SVector::zeros();
        self.p = SMatrix::identity();
        self.stamp_ns = 0;
        self.inputs = Inputs::default();
        self.initialised = false;
        self.history.clear();
        self.last_reset = None;
        self.fixes.gated_streak = 0;
        self.fixes.unconfirmed = None;
        self.fixes.reanchored = false;
        self.seed_yaw = None;
        self.seed_depth = None;
        self.innovations.clear();
        self.fixes.alternative = None;
        self.fixes.last_verdict = None;
    }

    /// Marks the filter uninitialised (until the next fix), keeping a finite state.
    fn reset(&mut self, reason: ResetReason) {
        // A copy kept for an ambiguous fix is a hypothesis, not the published filter: its
        // reset only drops it (`hypotheses.rs`).
        if !self.fixes.is_alternative {
            tracing::warn!(
                model = self.model.name(),
                ?reason,
                stamp_ns = self.stamp_ns,
                "EKF diverged: reset, waiting for the next position fix"
            );
        }
        if !(all_finite(self.x.as_slice()) && all_finite(self.p.as_slice())) {
            self.x = SVector::zeros();
            self.p = SMatrix::identity();
        }
        self.initialised = false;
        self.fixes.gated_streak = 0;
        self.fixes.unconfirmed = None;
        self.last_reset = Some(reason);
        self.counters.resets += 1;
        self.history.clear();
        self.fixes.alternative = None;
    }
}

/// First verdict of a measurement, for the counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    Accepted,
    Gated,
    Invalid,
}

/// The divergence check: `None` when x and P are healthy. Finiteness in one vectorised pass
/// each, then the diagonal against its bounds: the off-diagonal entries of a finite P with a
/// bounded diagonal are bounded too as long as P stays positive semi-definite, which the
/// Joseph form and the symmetric propagation preserve.
fn health<const N: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    var_bound: &SVector<f64, N>,
) -> Option<ResetReason> {
    health_given(x, all_finite(p.as_slice()), p, var_bound)
}

/// [`health`] with P's finiteness already known (`p_finite`).
fn health_given<const N: usize>(
    x: &SVector<f64, N>,
    p_finite: bool,
    p: &SMatrix<f64, N, N>,
    var_bound: &SVector<f64, N>,
) -> Option<ResetReason> {
    if !all_finite(x.as_slice()) {
        return Some(ResetReason::NonFiniteState);
    }
    if !p_finite {
        return Some(ResetReason::NonFiniteCovariance);
    }
    for i in 0..N {
        let d = p[(i, i)];
        if d < 0.0 {
            return Some(ResetReason::NegativeVariance(i));
        }
        if d > var_bound[i] {
            return Some(ResetReason::VarianceBound(i));
        }
    }
    None
}
