//! Guidance and control of the simulated RexROV: courses, pure pursuit and PID loops.
//!
//! [`Guidance`] is the single entry point: it is built from a [`Course`] (or a
//! [`CourseSpec`] and a [`StartPose`]) and, every control step, turns the true state
//! ([`TruthSample`]) into the body-frame generalized force tau = [X, Y, Z, K, M, N]
//! (N, N m) that thruster allocation realises.
//!
//! - Path courses (BE1-BE3, waypoint files): pure pursuit gives the yaw rate and surge speed
//!   ([`PurePursuit`]), the depth loop the heave speed, sway is held at zero.
//! - `random`: seeded random body-velocity set points ([`RandomSetpoints`]).
//!
//! Both feed the same velocity loops ([`Controller`]).

mod course;
mod path;
mod pid;
mod pursuit;
mod random;
mod waypoints;

pub use course::{
    Course, CourseError, CourseOptions, CourseSpec, DEFAULT_COURSE_SPEED_MPS,
    DEFAULT_START_DEPTH_M, MAX_COURSE_SPEED_MPS, PathCourse, RandomCourse, Segment, StartPose,
    be1_segments, be2_segments, be3_segments, sample_segments,
};
pub use path::{ReferencePath, SAMPLE_SPACING_M, cross_track_error_m};
pub use pid::{
    BodyRates, Controller, ControllerConfig, Pid, PidGains, VelocitySetpoint, wrap_angle_rad,
};
pub use pursuit::{PurePursuit, PursuitCommand, PursuitConfig, pure_pursuit_curvature};
pub use random::{RandomCourseConfig, RandomSetpoints};
pub use waypoints::{
    MAX_WAYPOINT_DEPTH_M, Waypoint, WaypointError, load_waypoints, parse_waypoints_csv,
    parse_waypoints_toml,
};

use nalgebra::{Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::{SimRng, TruthSample};

/// Everything configurable about guidance and control.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuidanceConfig {
    /// Course speed and `random` course settings.
    pub course: CourseOptions,
    /// Pure pursuit settings.
    pub pursuit: PursuitConfig,
    /// PID gains, feed-forward coefficients and limits.
    pub controller: ControllerConfig,
}

/// The set points of the current step (what the controller was asked to track).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SetPoints {
    /// Body velocity set point (u, v, w in m/s, r in rad/s).
    pub velocity: VelocitySetpoint,
    /// Desired heading, radians from north (path courses: bearing to the look-ahead point).
    pub heading_rad: Option<f64>,
    /// Desired depth, metres (path courses and holding after the end).
    pub depth_m: Option<f64>,
    /// Look-ahead point in NED, metres (path courses).
    pub lookahead_ned_m: Option<Vector3<f64>>,
    /// Progress along the reference path, metres (path courses).
    pub progress_m: Option<f64>,
    /// Horizontal distance to the reference path near the progress point, metres.
    pub cross_track_m: Option<f64>,
}

#[derive(Debug, Clone)]
enum Mode {
    Pursuit(PurePursuit),
    Random(Box<RandomSetpoints>),
}

/// Heading (rad) and depth (m) held once the course is finished.
#[derive(Debug, Clone, Copy)]
struct Hold {
    heading_rad: f64,
    depth_m: f64,
}

/// Guidance and control for one vehicle on one course.
#[derive(Debug, Clone)]
pub struct Guidance {
    course: Course,
    mode: Mode,
    controller: Controller,
    setpoints: SetPoints,
    tau: Vector6<f64>,
    hold: Option<Hold>,
}

impl Guidance {
    /// Guidance for `course`; `rng` drives the `random` course's set points (unused otherwise).
    pub fn new(course: Course, config: &GuidanceConfig, rng: SimRng) -> Self {
        let mode = match &course {
            Course::Path(p) => Mode::Pursuit(PurePursuit::new(
                p.reference_path().clone(),
                config.pursuit.clone(),
            )),
            Course::Random(r) => Mode::Random(Box::new(RandomSetpoints::new(
                r.config().clone(),
                *r.start(),
                rng,
            ))),
        };
        Self {
            course,
            mode,
            controller: Controller::new(config.controller.clone()),
            setpoints: SetPoints::default(),
            tau: Vector6::zeros(),
            hold: None,
        }
    }

    /// Builds the course `spec` from `start` with `config.course`, then its guidance.
    pub fn from_spec(
        spec: &CourseSpec,
        start: StartPose,
        config: &GuidanceConfig,
        rng: SimRng,
    ) -> Result<Self, CourseError> {
        let course = Course::new(spec, start, &config.course)?;
        Ok(Self::new(course, config, rng))
    }

    /// One control step of `dt_s` seconds from the true state: returns the desired body-frame
    /// generalized force tau = [X, Y, Z, K, M, N] in N and N m. A non-positive or non-finite
    /// `dt_s` returns the previous tau unchanged.
    pub fn update(&mut self, truth: &TruthSample, dt_s: f64) -> Vector6<f64> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return self.tau;
        }
        let t_s = truth.stamp_ns as f64 * 1e-9;
        let pos = truth.position_ned_m;
        let yaw = truth.yaw_rad();
        let vel = truth.velocity_body_mps;
        let (roll, pitch, _) = truth.ned_from_body.euler_angles();
        let meas = BodyRates {
            roll_pitch_rad: [roll, pitch],
            velocity_mps: [vel.x, vel.y, vel.z],
            angular_rate_radps: [
                truth.angular_rate_body_radps.x,
                truth.angular_rate_body_radps.y,
                truth.angular_rate_body_radps.z,
            ],
        };
        let mut sp = SetPoints::default();
        match &mut self.mode {
            Mode::Pursuit(pp) => {
                let cmd = pp.update(&pos, yaw, vel.x);
                sp.lookahead_ned_m = Some(cmd.lookahead_ned_m);
                sp.progress_m = Some(cmd.progress_m);
                sp.cross_track_m = Some(cmd.cross_track_m);
                if pp.finished() && self.hold.is_none() {
                    self.hold = Some(Hold {
                        heading_rad: yaw,
                        depth_m: pp.path().end().z,
                    });
                }
                if self.hold.is_none() {
                    sp.heading_rad = Some(cmd.heading_rad);
                    sp.depth_m = Some(cmd.depth_m);
                    sp.velocity = VelocitySetpoint {
                        surge_mps: cmd.surge_mps,
                        sway_mps: 0.0,
                        heave_mps: self.controller.depth_to_heave(cmd.depth_m, pos.z, dt_s)
                            + cmd.heave_feedforward_mps,
                        yaw_rate_radps: cmd.yaw_rate_radps,
                    };
                }
            }
            Mode::Random(generator) => {
                let duration = self.course.nominal_duration_s();
                if t_s >= duration && self.hold.is_none() {
                    self.hold = Some(Hold {
                        heading_rad: yaw,
                        depth_m: pos.z,
                    });
                }
                if self.hold.is_none() {
                    sp.velocity = generator.update(t_s, &pos, yaw);
                }
            }
        }
        if let Some(h) = self.hold {
            sp.heading_rad = Some(h.heading_rad);
            sp.depth_m = Some(h.depth_m);
            sp.velocity = VelocitySetpoint {
                surge_mps: 0.0,
                sway_mps: 0.0,
                heave_mps: self.controller.depth_to_heave(h.depth_m, pos.z, dt_s),
                yaw_rate_radps: self.controller.heading_to_yaw_rate(h.heading_rad, yaw),
            };
        }
        self.tau = self.controller.velocity_tau(&sp.velocity, &meas, dt_s);
        self.setpoints = sp;
        self.tau
    }

    /// The set points of the last step.
    pub fn setpoints(&self) -> &SetPoints {
        &self.setpoints
    }

    /// The last tau returned by [`Guidance::update`], N and N m.
    pub fn last_tau(&self) -> Vector6<f64> {
        self.tau
    }

    /// The course being flown.
    pub fn course(&self) -> &Course {
        &self.course
    }

    /// The reference path (`None` for `random`).
    pub fn reference_path(&self) -> Option<&ReferencePath> {
        self.course.reference_path()
    }

    /// True once the end of the path is reached (path courses) or the course's duration has
    /// elapsed (`random`). The vehicle then holds its heading and depth at zero speed.
    pub fn finished(&self) -> bool {
        self.hold.is_some()
    }

    /// The controller (gains, integrators).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stream_rng;

    fn rng() -> SimRng {
        stream_rng(3, 0, "guidance")
    }

    #[test]
    fn at_the_start_of_be1_it_pushes_forward_and_holds_depth() {
        let cfg = GuidanceConfig::default();
        let start = StartPose::default();
        let mut g = Guidance::from_spec(&CourseSpec::Be1, start, &cfg, rng()).unwrap();
        let truth = TruthSample::at_rest(start.position_ned_m, 0.0);
        let tau = g.update(&truth, 0.05);
        let sp = *g.setpoints();
        assert!((sp.velocity.surge_mps - 0.8).abs() < 1e-12);
        assert_eq!(sp.velocity.sway_mps, 0.0);
        assert_eq!(sp.velocity.yaw_rate_radps, 0.0);
        assert_eq!(sp.depth_m, Some(20.0));
        assert_eq!(sp.velocity.heave_mps, 0.0);
        // Surge: saturated at the 1500 N limit (feed-forward 539 N + P 2000 * 0.8).
        assert_eq!(tau[0], 1500.0);
        assert_eq!(tau[1], 0.0);
        assert!((tau[2] - 263.5).abs() < 1e-9); // buoyancy compensation only
        assert_eq!(tau[5], 0.0);
        assert!(!g.finished());
        assert!(g.reference_path().is_some());
        // Bad dt: unchanged.
        assert_eq!(g.update(&truth, 0.0), tau);
    }

    #[test]
    fn turns_toward_the_path_and_holds_at_the_end() {
        let cfg = GuidanceConfig::default();
        let start = StartPose::default();
        let mut g = Guidance::from_spec(&CourseSpec::Be3, start, &cfg, rng()).unwrap();
        // 3 m to port of the first leg: turn clockwise (positive yaw moment).
        let truth = TruthSample::at_rest(Vector3::new(5.0, -3.0, 20.0), 0.0);
        let tau = g.update(&truth, 0.05);
        assert!(g.setpoints().velocity.yaw_rate_radps > 0.0 && tau[5] > 0.0);
        assert!((g.setpoints().cross_track_m.unwrap() - 3.0).abs() < 1e-9);
        // Walk the vehicle along the path to the end: it finishes and holds.
        let path = g.reference_path().unwrap().clone();
        let mut s = 0.0;
        while s <= path.length_m() {
            let p = path.point_at(s);
            let h = path.heading_at(s).unwrap();
            let mut t = TruthSample::at_rest(p, h);
            t.velocity_body_mps.x = 0.8;
            g.update(&t, 0.05);
            s += 0.5;
        }
        assert!(g.finished());
        let sp = *g.setpoints();
        assert_eq!(sp.velocity.surge_mps, 0.0);
        assert_eq!(sp.depth_m, Some(20.0));
        assert!(sp.heading_rad.unwrap().abs() < 1e-6); // BE3 ends heading north
    }

    #[test]
    fn random_course_uses_the_seed_and_finishes_after_its_duration() {
        let mut cfg = GuidanceConfig::default();
        cfg.course.random.duration_s = 5.0;
        let start = StartPose::default();
        let run = |seed: u64| {
            let mut g = Guidance::from_spec(
                &CourseSpec::Random,
                start,
                &cfg,
                stream_rng(seed, 0, "random-course"),
            )
            .unwrap();
            let mut out = vec![];
            for k in 0..120 {
                let mut t = TruthSample::at_rest(start.position_ned_m, 0.0);
                t.stamp_ns = k * 50_000_000;
                g.update(&t, 0.05);
                out.push(g.setpoints().velocity);
            }
            (out, g.finished())
        };
        let (a, fa) = run(11);
        let (b, _) = run(11);
        let (c, _) = run(12);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(fa);
        assert_eq!(a[119], VelocitySetpoint::default());
        assert!(a[..100].iter().any(|s| s.surge_mps != 0.0));
        assert!(
            Guidance::from_spec(&CourseSpec::Random, start, &cfg, rng())
                .unwrap()
                .reference_path()
                .is_none()
        );
    }

    #[test]
    fn guidance_config_parses_with_defaults_and_rejects_unknown_keys() {
        let c: GuidanceConfig =
            toml::from_str("[pursuit]\nlookahead_m = 6.0\n[course]\nspeed_mps = 0.6\n").unwrap();
        assert_eq!(c.pursuit.lookahead_m, 6.0);
        assert_eq!(c.course.speed_mps, 0.6);
        assert_eq!(c.controller, ControllerConfig::default());
        assert!(toml::from_str::<GuidanceConfig>("[pursuit]\nlook_ahead = 6.0\n").is_err());
        assert!(toml::from_str::<GuidanceConfig>("[course.random]\nperiod = 2.0\n").is_err());
    }
}
