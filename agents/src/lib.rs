//! # shoal-agents: the vehicle side of Shoal
//!
//! Simulated RexROVs that behave, and report, like real vehicles:
//!
//! - **Physics** ([`FossenModel`], [`SixDofSimulator`], [`SimulatedVehicle`]): the full
//!   Fossen 6-DOF model from a [`shoal_protocol::VehicleDescription`] (added mass, Coriolis,
//!   linear and quadratic damping on water-relative velocity, weight and buoyancy), RK4 with
//!   a unit-quaternion attitude, and a seeded [`WaterCurrent`].
//! - **Thrusters** ([`ThrusterAllocator`], [`ThrusterBank`]): pseudo-inverse allocation with
//!   direction-preserving saturation, the Basic rotor model and first-order rotor dynamics.
//! - **Sensors** ([`SensorSuiteSim`]): IMU, DVL, pressure, heading, acoustic fixes, GPS and
//!   thruster state with noise and bias on by default, each on its own nanosecond schedule
//!   and random stream; delays move arrival ([`TimedTelemetry::arrival_ns`]), never stamps.
//!   Scenarios ([`SensorPreset`]): `nominal`, `dvl-outage`, `surface-gps`.
//! - **Guidance and control** ([`Guidance`]): courses BE1-BE3, `random` and waypoint files
//!   ([`Course`]), pure pursuit and PID loops producing the generalized force.
//! - **Fleets** ([`FleetSim`]): many vehicles on one clock, emitting telemetry and ground
//!   truth in deterministic arrival order; what `shoal sim` logs and `shoal agents`
//!   publishes.
//!
//! Every random number comes from [`stream_rng`]: the same seed gives the same data.
//! This crate never depends on `shoal-estimator`.

mod current;
mod dynamics;
mod fleet;
mod guidance;
mod rng;
mod sensors;
mod thrusters;
mod truth;

pub use current::{CurrentConfig, CurrentConfigError, WaterCurrent};
pub use dynamics::{DynamicsError, FossenModel, RigidBodyState, SimulatedVehicle, SixDofSimulator};
pub use fleet::{
    Emitted, FLEET_SPACING_M, FleetConfig, FleetSim, SCENARIO_DEPTH_M, SimError, SimEvent,
    VehicleSpec, layout_fleet, scenario_depth_m,
};
pub use guidance::{
    BodyRates, Controller, ControllerConfig, Course, CourseError, CourseOptions, CourseSpec,
    DEFAULT_COURSE_SPEED_MPS, DEFAULT_START_DEPTH_M, Guidance, GuidanceConfig,
    MAX_COURSE_SPEED_MPS, MAX_WAYPOINT_DEPTH_M, PathCourse, Pid, PidGains, PurePursuit,
    PursuitCommand, PursuitConfig, RandomCourse, RandomCourseConfig, RandomSetpoints,
    ReferencePath, SAMPLE_SPACING_M, Segment, SetPoints, StartPose, VelocitySetpoint, Waypoint,
    WaypointError, be1_segments, be2_segments, be3_segments, cross_track_error_m, load_waypoints,
    parse_waypoints_csv, parse_waypoints_toml, pure_pursuit_curvature, sample_segments,
    wrap_angle_rad,
};
pub use rng::{SimRng, stream_rng};
pub use sensors::{
    ArrivalQueue, SensorPreset, SensorSuiteSim, TimedTelemetry, UnknownSensorPreset,
};
pub use thrusters::{Allocation, ThrusterAllocator, ThrusterBank};
pub use truth::TruthSample;
