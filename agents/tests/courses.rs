//! Closed-loop flights of the courses: guidance and PID control at 50 Hz driving the 6-DOF
//! RexROV truth model (full added-mass matrix, net buoyancy +263.5 N, RK4 at 100 Hz) through
//! pseudo-inverse thruster allocation and first-order rotor dynamics. The controller sees the
//! true state (no estimator in the loop). Cross-track error is the horizontal distance to the
//! whole reference polyline, sampled at 10 Hz.

use nalgebra::{Vector3, Vector6};
use shoal_agents::{
    Course, CourseSpec, Guidance, GuidanceConfig, SimulatedVehicle, StartPose, TruthSample,
    WaterCurrent, cross_track_error_m, stream_rng,
};
use shoal_protocol::VehicleDescription;

const DT_S: f64 = 0.01;
/// Control every second dynamics step: 50 Hz, as UUV Simulator's allocation.
const CONTROL_EVERY: usize = 2;
/// Cross-track sampled every fifth control step: 10 Hz.
const CTE_EVERY: usize = 5;

fn rexrov() -> VehicleDescription {
    VehicleDescription::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/vehicles/rexrov.toml"
    ))
    .expect("deploy/vehicles/rexrov.toml loads")
}

/// Statistics of one flight.
#[derive(Debug, Default)]
struct Flight {
    finished: bool,
    duration_s: f64,
    nominal_s: f64,
    mean_cte_m: f64,
    max_cte_m: f64,
    /// Largest |depth - path depth at the look-ahead point| after the first 10 s, metres.
    max_depth_error_m: f64,
    max_roll_pitch_rad: f64,
    max_roll_rad: f64,
    saturated_fraction: f64,
    /// Body velocities (u, v, w, r) at every control step.
    velocities: Vec<[f64; 4]>,
    /// Largest horizontal distance from the start, metres.
    max_range_m: f64,
    /// Largest |depth - start depth|, metres.
    max_depth_excursion_m: f64,
}

fn fly(
    spec: &CourseSpec,
    start: StartPose,
    current: WaterCurrent,
    config: &GuidanceConfig,
) -> Flight {
    let course = Course::new(spec, start, &config.course).unwrap();
    let path = course.reference_path().cloned();
    let nominal_s = course.nominal_duration_s();
    let time_limit_s = 1.3 * nominal_s + 30.0;
    let mut guidance = Guidance::new(course, config, stream_rng(5, 0, "random-course"));
    let initial = TruthSample::at_rest(start.position_ned_m, start.yaw_rad);
    let mut vehicle = SimulatedVehicle::new(&rexrov(), current, &initial).unwrap();
    let mut f = Flight {
        nominal_s,
        ..Default::default()
    };
    let (mut sum, mut n, mut controls, mut saturated) = (0.0, 0usize, 0usize, 0usize);
    let mut step = 0usize;
    while (step as f64) * DT_S < time_limit_s && !guidance.finished() {
        if step.is_multiple_of(CONTROL_EVERY) {
            let truth = vehicle.truth();
            let tau: Vector6<f64> = guidance.update(&truth, DT_S * CONTROL_EVERY as f64);
            assert!(tau.iter().all(|x| x.is_finite()));
            saturated += usize::from(vehicle.command_generalized_force(&tau).saturated);
            controls += 1;
            let p: Vector3<f64> = truth.position_ned_m;
            if let Some(path) = &path
                && controls.is_multiple_of(CTE_EVERY)
            {
                let e = cross_track_error_m(path.points(), &p);
                sum += e;
                n += 1;
                f.max_cte_m = f.max_cte_m.max(e);
            }
            if let Some(depth) = guidance.setpoints().depth_m
                && step as f64 * DT_S > 10.0
            {
                f.max_depth_error_m = f.max_depth_error_m.max((p.z - depth).abs());
            }
            let (roll, pitch, _) = truth.ned_from_body.euler_angles();
            f.max_roll_pitch_rad = f.max_roll_pitch_rad.max(roll.abs()).max(pitch.abs());
            f.max_roll_rad = f.max_roll_rad.max(roll.abs());
            f.max_range_m = f
                .max_range_m
                .max((p.xy() - start.position_ned_m.xy()).norm());
            f.max_depth_excursion_m = f
                .max_depth_excursion_m
                .max((p.z - start.position_ned_m.z).abs());
            let v = truth.velocity_body_mps;
            f.velocities
                .push([v.x, v.y, v.z, truth.angular_rate_body_radps.z]);
        }
        vehicle.step(DT_S);
        step += 1;
    }
    f.finished = guidance.finished();
    f.duration_s = step as f64 * DT_S;
    f.mean_cte_m = if n > 0 { sum / n as f64 } else { 0.0 };
    f.saturated_fraction = saturated as f64 / controls as f64;
    f
}

fn check_path_flight(name: &str, f: &Flight, mean_bound_m: f64, max_bound_m: f64) {
    println!(
        "{name}: finished {} in {:.1} s (nominal {:.1} s), cross-track mean {:.3} m max {:.3} m, \
         depth error max {:.3} m, roll/pitch max {:.2} deg, saturated {:.1} %",
        f.finished,
        f.duration_s,
        f.nominal_s,
        f.mean_cte_m,
        f.max_cte_m,
        f.max_depth_error_m,
        f.max_roll_pitch_rad.to_degrees(),
        100.0 * f.saturated_fraction
    );
    assert!(f.finished, "{name}: not finished after {} s", f.duration_s);
    assert!(
        f.duration_s < 1.15 * f.nominal_s + 10.0,
        "{name}: took {} s for a nominal {} s",
        f.duration_s,
        f.nominal_s
    );
    assert!(
        f.mean_cte_m < mean_bound_m,
        "{name}: mean cross-track {} m",
        f.mean_cte_m
    );
    assert!(
        f.max_cte_m < max_bound_m,
        "{name}: max cross-track {} m",
        f.max_cte_m
    );
    assert!(
        f.max_depth_error_m < 0.3,
        "{name}: depth error {} m",
        f.max_depth_error_m
    );
    // Passive roll and pitch: a few degrees from the Munk moment when depth changes.
    assert!(
        f.max_roll_pitch_rad < 8f64.to_radians(),
        "{name}: roll/pitch {}",
        f.max_roll_pitch_rad
    );
}

// Measured (default configuration, 10 Hz samples of the error to the whole polyline):
//
// | flight | mean | max | duration (nominal) |
// |---|---|---|---|
// | BE1, still water | 0.027 m | 0.39 m (the R 4 m sharp turn) | 320.7 s (303.7 s) |
// | BE2, still water, moved and rotated start | 0.085 m | 0.27 m | 327.1 s (313.0 s) |
// | BE3, still water | 0.038 m | 0.17 m | 313.2 s (300.3 s) |
// | BE3, 0.21 m/s current | 0.072 m | 0.37 m | 314.3 s (300.3 s) |
// | box.csv (square corners, 20-25 m depth) | 0.10 m | 0.82 m | 216.6 s (192.7 s) |
//
// The bounds below leave a factor of two or more.

#[test]
fn be1_closed_loop_cross_track() {
    let f = fly(
        &CourseSpec::Be1,
        StartPose::default(),
        WaterCurrent::still(),
        &GuidanceConfig::default(),
    );
    check_path_flight("be1", &f, 0.08, 0.8);
}

#[test]
fn be2_closed_loop_cross_track() {
    // Also from a moved and rotated start: the course is laid out from it.
    let start = StartPose::new(-40.0, 25.0, 30.0, 2.0);
    let f = fly(
        &CourseSpec::Be2,
        start,
        WaterCurrent::still(),
        &GuidanceConfig::default(),
    );
    check_path_flight("be2", &f, 0.2, 0.6);
}

#[test]
fn be3_closed_loop_cross_track() {
    let f = fly(
        &CourseSpec::Be3,
        StartPose::default(),
        WaterCurrent::still(),
        &GuidanceConfig::default(),
    );
    check_path_flight("be3", &f, 0.1, 0.4);
}

#[test]
fn be3_in_a_current_closed_loop_cross_track() {
    // 0.21 m/s from the south-west, a quarter of the cruising speed.
    let current = WaterCurrent::constant(Vector3::new(0.15, 0.15, 0.0));
    let f = fly(
        &CourseSpec::Be3,
        StartPose::default(),
        current,
        &GuidanceConfig::default(),
    );
    check_path_flight("be3 in current", &f, 0.25, 1.0);
}

#[test]
fn waypoint_box_with_depth_changes_closed_loop() {
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/box.csv");
    let spec: CourseSpec = file.parse().unwrap();
    let f = fly(
        &spec,
        StartPose::default(),
        WaterCurrent::still(),
        &GuidanceConfig::default(),
    );
    // Square corners: pure pursuit cuts them by design.
    check_path_flight("box.csv", &f, 0.3, 2.0);
}

#[test]
fn random_course_excites_every_axis_and_stays_near_the_start() {
    let f = fly(
        &CourseSpec::Random,
        StartPose::default(),
        WaterCurrent::still(),
        &GuidanceConfig::default(),
    );
    assert!(
        f.finished && (f.duration_s - 300.0).abs() < 0.1,
        "{}",
        f.duration_s
    );
    let names = ["u", "v", "w", "r"];
    let mut spans = [0.0; 4];
    for (axis, name) in names.iter().enumerate() {
        let x: Vec<f64> = f.velocities.iter().map(|v| v[axis]).collect();
        let mean = x.iter().sum::<f64>() / x.len() as f64;
        let sd = (x.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / x.len() as f64).sqrt();
        let mut sorted = x.clone();
        sorted.sort_by(f64::total_cmp);
        let p05 = sorted[sorted.len() / 20];
        let p95 = sorted[sorted.len() * 19 / 20];
        spans[axis] = p95 - p05;
        println!("random {name}: mean {mean:.3} sd {sd:.3} p05 {p05:.3} p95 {p95:.3}");
    }
    println!(
        "random: range max {:.1} m, depth excursion max {:.2} m, roll/pitch max {:.2} deg (roll {:.2}), saturated {:.1} %",
        f.max_range_m,
        f.max_depth_excursion_m,
        f.max_roll_pitch_rad.to_degrees(),
        f.max_roll_rad.to_degrees(),
        100.0 * f.saturated_fraction
    );
    // The vehicle really moves on every axis (5-95 % spans), at several surge speeds.
    assert!(spans[0] > 0.6, "surge span {}", spans[0]);
    assert!(spans[1] > 0.25, "sway span {}", spans[1]);
    assert!(spans[2] > 0.15, "heave span {}", spans[2]);
    assert!(spans[3] > 0.15, "yaw rate span {}", spans[3]);
    // And stays near the start: homing from 30 m (full at 50 m), depth band +-3 m (full +-6 m).
    assert!(f.max_range_m < 60.0, "{}", f.max_range_m);
    assert!(f.max_depth_excursion_m < 6.0, "{}", f.max_depth_excursion_m);
    // Passive roll and pitch (default controller): the Munk moment (A33 - A11) u w pitches
    // the vehicle by up to about 10 deg when fast surge meets heave (measured 10.2 deg).
    assert!(
        f.max_roll_pitch_rad < 13f64.to_radians(),
        "{}",
        f.max_roll_pitch_rad
    );
}

#[test]
fn roll_pitch_stiffness_levels_the_vehicle_on_the_random_course() {
    let mut cfg = GuidanceConfig::default();
    cfg.controller.roll_pitch_stiffness_nm_per_rad = 6000.0;
    cfg.controller.roll_pitch_damping_nms = 2500.0;
    let f = fly(
        &CourseSpec::Random,
        StartPose::default(),
        WaterCurrent::still(),
        &cfg,
    );
    println!(
        "random, levelled: roll/pitch max {:.2} deg",
        f.max_roll_pitch_rad.to_degrees()
    );
    // Measured 4.4 deg (10.2 deg passive).
    assert!(
        f.max_roll_pitch_rad < 6f64.to_radians(),
        "{}",
        f.max_roll_pitch_rad
    );
}
