//! Many simulated vehicles stepped together: physics, guidance, sensors and the delays
//! between measurement and arrival, producing one deterministic stream of timed events.
//!
//! Every vehicle steps at the physics rate (100 Hz by default, RK4), its controller runs at
//! a divisor of it (50 Hz), and each sensor fires on its own integer-nanosecond schedule.
//! Events come out in arrival order, ties broken by vehicle index and then by the order the
//! vehicle produced them, so the same configuration and seed always give the same sequence
//! (and `shoal sim` the same bytes).

use nalgebra::Vector3;
use shoal_protocol::{
    GroundTruth, Id, MAX_PATH_POINTS, MsgHeader, Point, Quaternion, ReferencePath as PathMsg,
    Telemetry, Vector3 as Vec3Msg, VehicleDescription, VehicleError,
};

use crate::{
    ArrivalQueue, Course, CourseError, CourseSpec, CurrentConfig, CurrentConfigError,
    DynamicsError, Guidance, GuidanceConfig, SensorPreset, SensorSuiteSim, SimulatedVehicle,
    StartPose, TimedTelemetry, TruthSample, WaterCurrent, stream_rng,
};

/// Horizontal spacing of the start grid of a fleet, metres. The reference courses stay
/// within about 100 m of their start, so neighbours never meet.
pub const FLEET_SPACING_M: f64 = 250.0;

/// Depth of the standard underwater scenarios, metres.
pub const SCENARIO_DEPTH_M: f64 = 20.0;

/// What a [`FleetSim`] cannot be built from.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The vehicle description is unusable.
    #[error("vehicle description: {0}")]
    Vehicle(#[from] VehicleError),
    /// The mass matrix is not positive definite.
    #[error("dynamics: {0}")]
    Dynamics(#[from] DynamicsError),
    /// A course could not be built.
    #[error("course: {0}")]
    Course(#[from] CourseError),
    /// The water-current configuration is invalid.
    #[error("current: {0}")]
    Current(#[from] CurrentConfigError),
    /// Another invalid setting, named.
    #[error("{0}")]
    Invalid(String),
}

/// One vehicle of a fleet: its id, course and start pose.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleSpec {
    /// Vehicle id (its key segment).
    pub id: Id,
    /// The course it flies.
    pub course: CourseSpec,
    /// Where it starts (the course is laid out from here).
    pub start: StartPose,
}

/// Everything that defines a simulated run.
#[derive(Debug, Clone)]
pub struct FleetConfig {
    /// The vehicles.
    pub vehicles: Vec<VehicleSpec>,
    /// Sensor scenario (`nominal`, `dvl-outage`, `surface-gps`).
    pub scenario: SensorPreset,
    /// Run seed: every random stream derives from it.
    pub seed: u64,
    /// The true vehicle (physics, thrusters, sensors).
    pub description: VehicleDescription,
    /// Guidance and control settings.
    pub guidance: GuidanceConfig,
    /// Water current.
    pub current: CurrentConfig,
    /// Physics step rate, Hz (RK4). Must give a whole number of nanoseconds.
    pub physics_rate_hz: f64,
    /// Controller rate as a divisor of the physics rate (2: 50 Hz at 100 Hz physics).
    pub control_every: u32,
    /// Ground-truth output rate, Hz; its period must be a multiple of the physics step.
    pub truth_rate_hz: f64,
}

impl FleetConfig {
    /// A run of `vehicles` with the standard rates (100 Hz physics, 50 Hz control, 10 Hz
    /// truth), still water and default guidance.
    pub fn new(
        vehicles: Vec<VehicleSpec>,
        scenario: SensorPreset,
        seed: u64,
        description: VehicleDescription,
    ) -> Self {
        Self {
            vehicles,
            scenario,
            seed,
            description,
            guidance: GuidanceConfig::default(),
            current: CurrentConfig::default(),
            physics_rate_hz: 100.0,
            control_every: 2,
            truth_rate_hz: 10.0,
        }
    }
}

/// Start depth of a scenario: at the surface for `surface-gps`, else [`SCENARIO_DEPTH_M`].
pub fn scenario_depth_m(scenario: SensorPreset) -> f64 {
    match scenario {
        SensorPreset::SurfaceGps => 0.0,
        SensorPreset::Nominal | SensorPreset::DvlOutage => SCENARIO_DEPTH_M,
    }
}

/// Lays out `count` vehicles named `<prefix>1..` on a square grid [`FLEET_SPACING_M`]
/// apart, heading north at the scenario depth, cycling through `courses`.
pub fn layout_fleet(
    prefix: &str,
    count: usize,
    courses: &[CourseSpec],
    scenario: SensorPreset,
) -> Result<Vec<VehicleSpec>, SimError> {
    if courses.is_empty() {
        return Err(SimError::Invalid("at least one course is needed".into()));
    }
    let columns = (count as f64).sqrt().ceil().max(1.0) as usize;
    (0..count)
        .map(|i| {
            let id = Id::new(format!("{prefix}{}", i + 1))
                .map_err(|e| SimError::Invalid(format!("vehicle id: {e}")))?;
            let north = (i / columns) as f64 * FLEET_SPACING_M;
            let east = (i % columns) as f64 * FLEET_SPACING_M;
            Ok(VehicleSpec {
                id,
                course: courses[i % courses.len()].clone(),
                start: StartPose::new(north, east, scenario_depth_m(scenario), 0.0),
            })
        })
        .collect()
}

/// What a simulated vehicle emits.
#[derive(Debug, Clone, PartialEq)]
pub enum SimEvent {
    /// Telemetry, as the vehicle would publish it.
    Telemetry(Telemetry),
    /// Ground truth (simulator only).
    Truth(GroundTruth),
}

/// An event and when it reaches the receiver.
#[derive(Debug, Clone, PartialEq)]
pub struct Emitted {
    /// Arrival time, simulated ns (the measurement stamp plus any delay).
    pub arrival_ns: u64,
    /// Index of the vehicle in [`FleetConfig::vehicles`].
    pub vehicle: usize,
    /// The event.
    pub event: SimEvent,
}

/// One vehicle: plant, guidance, sensors, and the messages still in flight.
struct VehicleSim {
    vehicle: SimulatedVehicle,
    guidance: Guidance,
    sensors: SensorSuiteSim,
    in_flight: ArrivalQueue,
    scratch: Vec<TimedTelemetry>,
    truth_seq: u32,
    reference: Option<PathMsg>,
}

impl VehicleSim {
    fn new(cfg: &FleetConfig, index: u32, spec: &VehicleSpec) -> Result<Self, SimError> {
        let course = Course::new(&spec.course, spec.start, &cfg.guidance.course)?;
        let reference = course.reference_path().map(|path| {
            let points = path.points();
            // Keep the message within the protocol bound by decimating very long paths.
            let stride = points.len().div_ceil(MAX_PATH_POINTS).max(1);
            let kept: Vec<&Vector3<f64>> = points.iter().step_by(stride).collect();
            PathMsg {
                header: MsgHeader::new(0, 0),
                course: course
                    .name()
                    .chars()
                    .take(shoal_protocol::MAX_STRING_BYTES)
                    .collect(),
                north_m: kept.iter().map(|p| p.x).collect(),
                east_m: kept.iter().map(|p| p.y).collect(),
                down_m: kept.iter().map(|p| p.z).collect(),
            }
        });
        let guidance = Guidance::new(
            course,
            &cfg.guidance,
            stream_rng(cfg.seed, index, "random-course"),
        );
        let current = WaterCurrent::seeded(cfg.current.clone(), cfg.seed, index)?;
        let initial = TruthSample::at_rest(spec.start.position_ned_m, spec.start.yaw_rad);
        let vehicle = SimulatedVehicle::new(&cfg.description, current, &initial)?;
        let mut suite = cfg.scenario.apply(&cfg.description.sensors);
        // Each vehicle has its own acoustic transceiver at the surface above its start, as a
        // support vessel would: ranges (and so fix noise) stay alike across a large fleet.
        suite.acoustic.transceiver_position_ned_m = [
            spec.start.position_ned_m.x,
            spec.start.position_ned_m.y,
            0.0,
        ];
        let sensors = SensorSuiteSim::new(&suite, cfg.seed, index)?;
        Ok(Self {
            vehicle,
            guidance,
            sensors,
            in_flight: ArrivalQueue::new(),
            scratch: Vec::new(),
            truth_seq: 0,
            reference,
        })
    }

    fn truth_msg(&mut self, truth: &TruthSample) -> GroundTruth {
        let q = truth.ned_from_body.quaternion();
        let v3 = |v: &Vector3<f64>| Vec3Msg {
            x: v.x,
            y: v.y,
            z: v.z,
        };
        let msg = GroundTruth {
            header: MsgHeader::new(truth.stamp_ns, self.truth_seq),
            position_ned_m: Point {
                x: truth.position_ned_m.x,
                y: truth.position_ned_m.y,
                z: truth.position_ned_m.z,
            },
            ned_from_body: Quaternion {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            },
            velocity_body_mps: v3(&truth.velocity_body_mps),
            angular_rate_body_radps: v3(&truth.angular_rate_body_radps),
            current_ned_mps: v3(&truth.current_ned_mps),
        };
        self.truth_seq = self.truth_seq.wrapping_add(1);
        msg
    }

    /// Samples the sensors at the present state and queues what they produce.
    fn sample(&mut self, truth: &TruthSample) {
        self.scratch.clear();
        self.sensors
            .sample(truth, self.vehicle.rotor_commands(), &mut self.scratch);
        self.in_flight.extend(self.scratch.drain(..));
    }
}

/// A fleet of simulated vehicles sharing one clock.
pub struct FleetSim {
    vehicles: Vec<VehicleSim>,
    ids: Vec<Id>,
    step_ns: u64,
    dt_s: f64,
    control_every: u64,
    truth_every: u64,
    steps: u64,
    pending: Vec<Emitted>,
}

impl FleetSim {
    /// Builds every vehicle and takes the first sensor samples at t = 0.
    pub fn new(cfg: &FleetConfig) -> Result<Self, SimError> {
        cfg.description.validate()?;
        let step_ns = 1e9 / cfg.physics_rate_hz;
        if !(cfg.physics_rate_hz.is_finite()
            && cfg.physics_rate_hz >= 50.0
            && step_ns.fract() == 0.0)
        {
            return Err(SimError::Invalid(format!(
                "physics_rate_hz must be at least 50 Hz with a whole-nanosecond step, got {}",
                cfg.physics_rate_hz
            )));
        }
        let step_ns = step_ns as u64;
        let truth_period_ns = 1e9 / cfg.truth_rate_hz;
        if !(truth_period_ns.is_finite()
            && truth_period_ns > 0.0
            && (truth_period_ns as u64).is_multiple_of(step_ns))
        {
            return Err(SimError::Invalid(format!(
                "truth_rate_hz {} must have a period that is a multiple of the physics step",
                cfg.truth_rate_hz
            )));
        }
        if cfg.control_every == 0 {
            return Err(SimError::Invalid("control_every must be at least 1".into()));
        }
        let mut vehicles = Vec::with_capacity(cfg.vehicles.len());
        for (i, spec) in cfg.vehicles.iter().enumerate() {
            let index =
                u32::try_from(i).map_err(|_| SimError::Invalid("too many vehicles".into()))?;
            vehicles.push(VehicleSim::new(cfg, index, spec)?);
        }
        let mut sim = Self {
            ids: cfg.vehicles.iter().map(|v| v.id.clone()).collect(),
            vehicles,
            step_ns,
            dt_s: step_ns as f64 * 1e-9,
            control_every: u64::from(cfg.control_every),
            truth_every: truth_period_ns as u64 / step_ns,
            steps: 0,
            pending: Vec::new(),
        };
        for i in 0..sim.vehicles.len() {
            sim.observe(i);
        }
        Ok(sim)
    }

    /// The vehicle ids, by index.
    pub fn ids(&self) -> &[Id] {
        &self.ids
    }

    /// Current simulated time, ns.
    pub fn now_ns(&self) -> u64 {
        self.steps * self.step_ns
    }

    /// Physics step, ns.
    pub fn step_ns(&self) -> u64 {
        self.step_ns
    }

    /// The reference path of each vehicle (none for `random`), stamped at t = 0.
    pub fn reference_paths(&self) -> impl Iterator<Item = (usize, &PathMsg)> {
        self.vehicles
            .iter()
            .enumerate()
            .filter_map(|(i, v)| v.reference.as_ref().map(|r| (i, r)))
    }

    /// The true IMU biases of vehicle `index` (accelerometer, gyro), for evaluation.
    pub fn imu_biases(&self, index: usize) -> Option<(Vector3<f64>, Vector3<f64>)> {
        self.vehicles.get(index)?.sensors.imu_biases()
    }

    /// Samples sensors and truth of vehicle `i` at the present instant.
    fn observe(&mut self, i: usize) {
        let v = &mut self.vehicles[i];
        let truth = v.vehicle.truth();
        v.sample(&truth);
        if self.steps.is_multiple_of(self.truth_every) {
            let msg = v.truth_msg(&truth);
            self.pending.push(Emitted {
                arrival_ns: truth.stamp_ns,
                vehicle: i,
                event: SimEvent::Truth(msg),
            });
        }
    }

    /// Advances every vehicle by one physics step and appends to `out` everything that
    /// has arrived by the new time, in deterministic arrival order.
    pub fn step(&mut self, out: &mut Vec<Emitted>) {
        let control = self.steps.is_multiple_of(self.control_every);
        let control_dt_s = self.dt_s * self.control_every as f64;
        for v in &mut self.vehicles {
            if control {
                let truth = v.vehicle.truth();
                let tau = v.guidance.update(&truth, control_dt_s);
                v.vehicle.command_generalized_force(&tau);
            }
            v.vehicle.step(self.dt_s);
        }
        self.steps += 1;
        for i in 0..self.vehicles.len() {
            self.observe(i);
        }
        let now = self.now_ns();
        let start = out.len();
        out.append(&mut self.pending);
        for (i, v) in self.vehicles.iter_mut().enumerate() {
            while let Some(m) = v.in_flight.pop_due(now) {
                out.push(Emitted {
                    arrival_ns: m.arrival_ns,
                    vehicle: i,
                    event: SimEvent::Telemetry(m.msg),
                });
            }
        }
        // Stable: equal keys keep the order produced (truth first, then telemetry by stamp).
        out[start..].sort_by_key(|e| (e.arrival_ns, e.vehicle));
    }

    /// Steps until simulated time reaches `end_ns`, handing every event to `sink`.
    pub fn run_until(&mut self, end_ns: u64, mut sink: impl FnMut(&Emitted)) {
        let mut out = Vec::new();
        while self.now_ns() < end_ns {
            out.clear();
            self.step(&mut out);
            out.iter().for_each(&mut sink);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shoal_protocol::TelemetryKind;

    fn rexrov() -> VehicleDescription {
        VehicleDescription::from_toml_str(include_str!("../../deploy/vehicles/rexrov.toml"))
            .unwrap()
    }

    fn run(seed: u64, seconds: u64) -> Vec<Emitted> {
        let vehicles = layout_fleet(
            "rov",
            2,
            &[CourseSpec::Be1, CourseSpec::Random],
            SensorPreset::DvlOutage,
        )
        .unwrap();
        let mut sim = FleetSim::new(&FleetConfig::new(
            vehicles,
            SensorPreset::DvlOutage,
            seed,
            rexrov(),
        ))
        .unwrap();
        let mut all = Vec::new();
        sim.run_until(seconds * 1_000_000_000, |e| all.push(e.clone()));
        all
    }

    #[test]
    fn events_are_deterministic_ordered_and_at_the_expected_rates() {
        let a = run(3, 30);
        assert_eq!(a, run(3, 30), "same seed, same events");
        assert_ne!(a, run(4, 30), "another seed, other noise");
        assert!(
            a.windows(2)
                .all(|w| (w[0].arrival_ns, w[0].vehicle) <= (w[1].arrival_ns, w[1].vehicle))
        );

        let count = |vehicle: usize, kind: Option<TelemetryKind>| {
            a.iter()
                .filter(|e| e.vehicle == vehicle)
                .filter(|e| match (&e.event, kind) {
                    (SimEvent::Telemetry(t), Some(k)) => t.kind() == k,
                    (SimEvent::Truth(_), None) => true,
                    _ => false,
                })
                .count()
        };
        for v in 0..2 {
            // t = 0 .. 30 s inclusive of both ends of the grid.
            assert_eq!(count(v, Some(TelemetryKind::Imu)), 1501);
            assert_eq!(count(v, Some(TelemetryKind::Depth)), 301);
            assert_eq!(count(v, Some(TelemetryKind::Heading)), 301);
            assert_eq!(count(v, Some(TelemetryKind::Dvl)), 211);
            assert_eq!(count(v, Some(TelemetryKind::Thrusters)), 1501);
            // Fixes at 0, 10, 20 s arrive about 1 s late; the one at 30 s is still in flight.
            assert_eq!(count(v, Some(TelemetryKind::Fix)), 3);
            assert_eq!(count(v, None), 301);
        }
        // Delays apply to arrival only.
        for e in &a {
            if let SimEvent::Telemetry(Telemetry::Fix(f)) = &e.event {
                let late_ns = e.arrival_ns - f.header.stamp_ns();
                assert!(
                    (1_000_000_000..1_100_000_000).contains(&late_ns),
                    "{late_ns}"
                );
            }
        }
    }

    #[test]
    fn vehicles_move_and_stay_apart() {
        let vehicles = layout_fleet(
            "rov",
            4,
            &[CourseSpec::Be1, CourseSpec::Be2],
            SensorPreset::Nominal,
        )
        .unwrap();
        assert_eq!(
            vehicles[3].start.position_ned_m,
            Vector3::new(FLEET_SPACING_M, FLEET_SPACING_M, 20.0)
        );
        let mut sim = FleetSim::new(&FleetConfig::new(
            vehicles,
            SensorPreset::Nominal,
            1,
            rexrov(),
        ))
        .unwrap();
        let mut last = [None; 4];
        sim.run_until(20_000_000_000, |e| {
            if let SimEvent::Truth(t) = &e.event {
                last[e.vehicle] = Some(t.position_ned_m);
            }
        });
        for (i, p) in last.iter().enumerate() {
            let p = p.unwrap();
            let start = sim.vehicles[i].vehicle.dynamics().state().position_ned_m;
            assert!(
                (p.x - start.x).abs() < 1e-9,
                "last truth is the current state"
            );
            // 20 s at up to 0.8 m/s: well under the grid spacing, and clearly moving.
            let start_n = (i / 2) as f64 * FLEET_SPACING_M;
            assert!(
                p.x - start_n > 5.0 && p.x - start_n < 20.0,
                "vehicle {i} at {p:?}"
            );
            assert!((p.z - 20.0).abs() < 0.5);
        }
    }

    #[test]
    fn bad_rates_are_refused_with_the_setting_named() {
        let vehicles = layout_fleet("rov", 1, &[CourseSpec::Be1], SensorPreset::Nominal).unwrap();
        let mut cfg = FleetConfig::new(vehicles, SensorPreset::Nominal, 1, rexrov());
        cfg.truth_rate_hz = 30.0;
        let err = FleetSim::new(&cfg).err().unwrap().to_string();
        assert!(err.contains("truth_rate_hz"), "{err}");
        cfg.truth_rate_hz = 10.0;
        cfg.physics_rate_hz = 10.0;
        let err = FleetSim::new(&cfg).err().unwrap().to_string();
        assert!(err.contains("physics_rate_hz"), "{err}");
        assert!(layout_fleet("rov", 1, &[], SensorPreset::Nominal).is_err());
    }
}
