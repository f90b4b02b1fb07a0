//! # shoal-estimator: the estimation side of Shoal
//!
//! Per vehicle, Extended Kalman Filters ([`Ekf`]) whose process model is one of:
//!
//! - [`KinematicModel`] / [`KinematicBiasModel`]: IMU specific force drives the velocity
//!   (with accelerometer-bias states in the second, the fair baseline);
//! - [`InsModel`]: a strapdown INS, roll and pitch integrated from the gyro and gravity
//!   removed through them, every noise density an IMU figure ([`InsConfig`]): the kinematic
//!   filter whose covariance is consistent (docs/accuracy.md);
//! - [`DynamicModel`] / [`DynamicCurrentModel`]: Fossen 4-DOF driven by the thrust computed
//!   from reported rotor commands ([`generalized_thrust`]), coefficients replaceable at run
//!   time for online identification;
//! - [`DynamicGmModel`]: the same with coloured model error, first-order Gauss-Markov
//!   acceleration-error states per DOF ([`GaussMarkovConfig`]) beside a white floor: what
//!   the DVL shows of the coefficients' error is carried into a DVL outage.
//!
//! Every model implements [`ProcessModel`]: the state derivative and its exact Jacobian
//! (checked against finite differences), plus continuous process noise from the sensor
//! figures. The filter sub-steps long gaps, applies measurements through a Cholesky solve in
//! Joseph form with chi-square gating and counters, weighs position fixes by their
//! probability of being outliers ([`FixOutliers`]), applies late measurements at their own
//! stamp from a bounded history, and resets instead of producing NaN. There is no
//! networking here: the live service, replay and tests all drive the same filters with
//! [`Ekf::apply_telemetry`].
//!
//! Batched prediction ([`Ekf::predict_batch`], [`BatchProcessModel`]): several filters
//! whose models share one derivative (vehicles running the same neural network) integrate
//! in lockstep, their derivatives evaluated in one call per round of sub-steps. The results
//! are bit for bit those of predicting one filter at a time, so a caller may batch
//! whatever happens to be queued; [`Ekf::prediction_stamp`] says where a message will make
//! a filter predict to.
//!
//! Online identification ([`Identifier`]): per vehicle, a sliding window of regression
//! rows of the 4-DOF model (linear in added mass, linear and quadratic damping and the heave
//! bias), refitted about once a second with faer (QR, SVD for the excitation verdicts),
//! with a ridge prior toward the nominal coefficients, sign constraints, Huber weights,
//! standard deviations, and a rate-limited hand-over validated on held-out recent rows.
//! Message by message like the filters; see `docs/identification.md`.
//!
//! A vehicle runs several models side by side behind [`VehicleFilter`] (object-safe: filters
//! of different state sizes in one list), which also turns a filter's state into the
//! `Estimate` message. Where each state sits is in [`layout`] (`IX_*` indices).
//!
//! The neural process model lives in `shoal-neural` (it implements [`ProcessModel`] with
//! [`pose_kinematics`] and [`GyroBias`] from here), the fleet service, MCAP logging and
//! replay in `shoal-service`. This crate depends on `shoal-protocol` only, never on
//! `shoal-agents`.

mod ekf;
mod filter;
mod ident;
pub mod layout;
mod model;
mod models;

pub use ekf::{
    BatchProcessModel, BatchScratch, ConfigError, Counters, DivergenceBounds, Ekf, EkfConfig,
    FixOutliers, GateConfig, InitialSigmas, Innovation, InnovationEvent, KindCounters, LinearModel,
    MIN_FORK_PROBABILITY, Measurement, MeasurementKind, ResetReason, ThrustFn, UpdateOutcome,
    discretise, substep_plan, wrap_angle,
};
pub use filter::VehicleFilter;
pub use ident::{
    AccelerationSource, CoefficientEstimate, Decision, IX_ADDED_MASS_UV, IX_ADDED_MASS_VR,
    IX_HEAVE_BIAS, IdentConfig, IdentError, IdentStats, IdentUpdate, Identifier, N_PARAMS,
    NoiseCorrection, PARAM_NAMES, PARAM_UNITS, Sample, VelocitySource, status_name,
};
pub use model::{Inputs, ProcessModel};
pub use models::{
    DynamicConfig, DynamicCurrentModel, DynamicGmModel, DynamicModel, GaussMarkovConfig, GyroBias,
    InsConfig, InsModel, KinematicBiasModel, KinematicConfig, KinematicModel, ModelError,
    generalized_thrust, pose_kinematics,
};
