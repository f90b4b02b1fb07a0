//! # shoal-estimator (being built)
//!
//! The estimation side of Shoal: the per-vehicle Extended Kalman Filter and its process
//! models (kinematic, Fossen dynamic, neural), online identification of hydrodynamic
//! coefficients by least squares, the fleet service that subscribes to telemetry over
//! Zenoh, MCAP logging, replay and analysis. It depends on `shoal-protocol` only, never on
//! `shoal-agents`; it has no networking in its filter code, so the live service, replay and
//! tests all run the same filters.

mod ekf;
mod model;
mod models;

pub use ekf::{
    CHI2_999_1, CHI2_999_2, CHI2_999_3, ConfigError, Counters, DivergenceBounds, Ekf, EkfConfig,
    GateConfig, InitialSigmas, KindCounters, LinearModel, Measurement, MeasurementKind,
    ResetReason, ThrustFn, UpdateOutcome, discretise, substep_plan, wrap_angle,
};
pub use model::{
    BASE_STATES, IX_DOWN, IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW, Inputs, ProcessModel,
};
pub use models::{
    DynamicConfig, DynamicCurrentModel, DynamicModel, IX_BIAS_X, IX_BIAS_Y, IX_BIAS_Z,
    IX_CURRENT_E, IX_CURRENT_N, KinematicBiasModel, KinematicConfig, KinematicModel, ModelError,
    generalized_thrust,
};
