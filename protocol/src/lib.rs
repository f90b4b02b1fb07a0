//! # shoal-protocol: what every part of Shoal speaks
//!
//! Vehicles, the estimator, the logger and third-party clients exchange **messages** over
//! Zenoh **key expressions**. This crate owns both, plus the vehicle description format that
//! the simulator (truth) and the estimator (belief) share. It depends on no other Shoal crate.
//!
//! - **Messages** ([`Imu`], [`Dvl`], [`Depth`], [`Heading`], [`PositionFix`],
//!   [`ThrusterState`] as telemetry; [`Estimate`], [`Innovation`], [`Coefficients`],
//!   [`GroundTruth`], [`ReferencePath`], [`VehicleStatistics`], [`EstimatorStatistics`] as
//!   outputs) mirror the
//!   ROS 2 `.msg` files in `protocol/msg/`. Every Shoal message starts with a [`MsgHeader`]:
//!   the measurement stamp (sensor clock, not arrival) and a per-publisher sequence number.
//!   Frames: NED world (x north, y east, z down), SNAME body (x forward, y starboard, z down);
//!   SI units and radians, with the unit in each field name.
//! - **Codec** ([`encode`], [`decode`]): a 4-byte encapsulation header `00 01 00 00` and
//!   little-endian CDR, the encoding of ROS 2, so Foxglove and `mcap-ros2-support` decode our
//!   data from the `.msg` text alone ([`schema_text`] gives the MCAP `ros2msg` schema).
//!   Decoding is total: bad bytes give a [`DecodeError`], never a panic, and every decoded
//!   message has passed [`Message::validate`] (finite numbers, known enumerations, bounded
//!   sequences).
//! - **Keys** ([`keys`]): builders, [`keys::parse`] and wildcard selectors ([`keys::select`]);
//!   ids are validated [`Id`]s, `[a-z0-9_-]{1,32}`.
//!
//! The wire format is documented for other languages in `docs/protocol.md`.

mod codec;
pub mod keys;
#[cfg(feature = "mcap")]
mod mcap_log;
#[cfg(feature = "mcap")]
mod mcap_read;
#[cfg(feature = "mcap")]
mod mcap_recover;
#[cfg(feature = "mcap")]
mod mcap_scan;
#[cfg(feature = "mcap")]
mod mcap_spool;
mod messages;
mod schema;
mod stable_hash;
mod telemetry;
mod vehicle;

pub use codec::{
    DecodeError, ENCAPSULATION_CDR_LE, EncodeError, MAX_PAYLOAD_BYTES, Message, RejectReason,
    ValidationError, decode, encode, encode_into,
};
pub use keys::{Id, KeyError, TelemetryKind};
#[cfg(feature = "mcap")]
pub use mcap_log::{LogError, LogOptions, McapLog};
#[cfg(feature = "mcap")]
pub use mcap_read::{
    LogEntry, LogRecord, LogSummary, ReadError, RunLog, decode_entry, read_log, read_log_bytes,
};
#[cfg(feature = "mcap")]
pub use mcap_recover::{RecoverError, RecoverReport, recover};
#[cfg(feature = "mcap")]
pub use mcap_scan::{LogScan, MCAP_MAGIC, scan_log};
pub use messages::{
    CoefficientStatus, Coefficients, Covariance6, Depth, Dvl, Estimate, EstimatorStatistics,
    FixSource, GroundTruth, Header, Heading, Imu, Innovation, InnovationKind, MAX_COEFFICIENTS,
    MAX_INNOVATION_DIM, MAX_PATH_POINTS, MAX_STRING_BYTES, MAX_THRUSTERS, MsgHeader, Odometry,
    Point, Pose, PoseWithCovariance, PositionFix, Quaternion, ReferencePath, ThrusterState, Time,
    Twist, TwistWithCovariance, Vector3, VehicleStatistics,
};
pub use schema::{
    MSG_DEFINITIONS, msg_definition, referenced_types, ros2_type_name, schema_text, schema_text_for,
};
pub use stable_hash::{fnv1a, shard_of};
pub use telemetry::Telemetry;

// --- vehicle description re-exports (owned by the vehicle module) ---
pub use vehicle::{
    AcousticFixConfig, BUILTIN_VEHICLES, DvlConfig, GpsConfig, HeadingConfig, HydroCoefficients,
    ImuConfig, MAX_SENSOR_RATE_HZ, MAX_THRUSTER_UNITS, PressureConfig, RigidBody, SensorSuite,
    ThrusterSet, ThrusterStateConfig, ThrusterUnit, VehicleDescription, VehicleError,
};
// --- end vehicle re-exports ---
