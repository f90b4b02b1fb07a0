//! # shoal-estimator (being built)
//!
//! Will own the estimation side of Shoal: the per-vehicle Extended Kalman Filter and its
//! process models (kinematic, Fossen dynamic, neural), online identification of
//! hydrodynamic coefficients by least squares, the fleet service that subscribes to
//! telemetry over Zenoh, MCAP logging, replay and analysis. It depends on `shoal-protocol`
//! only, never on `shoal-agents`.
