//! Vehicle side of Shoal. (Module docs are completed as the simulator lands.)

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
