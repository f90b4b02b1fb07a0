//! Shoal's integration tests, one binary with a module per area (one link for the whole
//! suite). Tests that start processes talk over Zenoh on loopback with multicast scouting
//! off and ports from [`support::free_port`]; the interop tests run independent Python
//! implementations from a cached virtual environment ([`support::python`]).
//!
//! Run one area with a filter, e.g. `cargo test --release --test it -- replay::`.

mod agents_zenoh;
mod analyze;
mod bench_cli;
mod cli_words;
mod demo;
mod ekf_accuracy;
mod ekf_filterpy;
mod estimator_idle;
mod estimator_robust;
mod estimator_zenoh;
mod identification;
mod neural_eval;
mod neural_torch;
mod python_client;
mod replay;
mod ros2_decode;
mod sim_cli;
mod support;
