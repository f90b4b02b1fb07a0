//! # shoal-service: the fleet estimator
//!
//! One process estimates a whole fleet live:
//!
//! - **Ingest**: one Zenoh subscriber on `shoal/<fleet>/vehicles/*/telemetry/*`. The callback
//!   only parses the key, asks the [`OwnershipPolicy`] whether this instance owns the vehicle,
//!   and queues the raw payload on the vehicle's **shard** (a worker thread chosen by a stable
//!   hash of the vehicle id). Queues are bounded; a full queue either blocks (back-pressure,
//!   the default: nothing is lost) or drops and counts ([`OverflowPolicy`]).
//! - **Workers** own their vehicles outright (no lock shared between workers): they decode
//!   (rejections counted by [`shoal_protocol::RejectReason`]), log the original bytes, and run
//!   the vehicle's [`VehiclePipeline`]: every configured model's EKF fed the same messages,
//!   estimates published on `.../estimate/<model>` at a fixed rate of the measurement clock.
//!   A vehicle's pipeline is created on its first message, its description chosen by
//!   [`VehicleSettings`], and forgotten after an idle timeout.
//! - **Logging**: one logger thread writes MCAP (one channel per key, ros2msg schemas,
//!   zstd chunks), flushing at least every 2 s for crash safety, rotating by size or time.
//! - **Statistics**: instance counters on `.../estimators/<instance>/stats`, per-vehicle
//!   counters and latency on `.../vehicles/<v>/stats`; state queries on
//!   `.../vehicles/<v>/state` are answered by the owning worker; a liveliness token
//!   `.../estimators/<instance>/alive` announces the instance.
//!
//! The vehicles of each worker live in a fleet engine (module `fleet`), the same code
//! for the live service and the replay: vehicle slots, creation and idleness, the neural
//! batch and per-vehicle statistics, writing what it produces to sinks (live: Zenoh, the
//! instance counters and the logger; replay: the output log). [`VehiclePipeline`] has no
//! networking: replay and the demo's summary drive the same code.
//! Configuration is [`ServiceConfig`] (TOML, `deploy/estimator.toml`).

mod admission;
mod config;
mod fleet;
mod logger;
mod ownership;
mod pipeline;
mod replay;
mod routes;
mod screen;
#[cfg(test)]
mod sequence_tests;
mod service;
mod stats;

pub use config::{
    ConfigError, EstimateSettings, LogSettings, MAX_CHUNK_SIZE_KIB, NeuralSettings, OverflowPolicy,
    ServiceConfig, VehiclePattern, VehicleSettings, ZenohMode, ZenohSettings, readable_zenoh_error,
};
pub use logger::{LogReport, LoggerError};
pub use ownership::{OwnAll, OwnMatching, OwnershipPolicy};
pub use pipeline::{
    ModelKind, PipelineConfig, PipelineCounters, PipelineError, PipelineOutput, VehiclePipeline,
};
pub use replay::{ReplayError, ReplayReport, ReplaySettings, ReplaySource, ReplayTimings, replay};
pub use screen::{Screened, StampReject, StampSettings};
pub use service::{EstimatorService, ServiceError, ServiceReport, pipeline_config, wall_clock_ns};
pub use stats::{LatencyHistogram, StatsSnapshot};
