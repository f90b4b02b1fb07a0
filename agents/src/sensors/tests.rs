//! Unit tests of the sensor models (the statistical ones are in `agents/tests/sensor_stats.rs`).

use std::f64::consts::PI;

use nalgebra::{UnitQuaternion, Vector3};
use shoal_protocol::{FixSource, SensorSuite, Telemetry};

use super::*;

/// Every noise, bias and outlier switched off.
fn noiseless() -> SensorSuite {
    let mut s = SensorSuite::default();
    let i = &mut s.imu;
    i.gyro_noise_density_radps_per_sqrt_hz = 0.0;
    i.gyro_bias_random_walk_radps2_per_sqrt_hz = 0.0;
    i.gyro_turn_on_bias_sigma_radps = 0.0;
    i.accel_noise_density_mps2_per_sqrt_hz = 0.0;
    i.accel_bias_random_walk_mps3_per_sqrt_hz = 0.0;
    i.accel_turn_on_bias_sigma_mps2 = 0.0;
    i.orientation_sigma_rad = 0.0;
    s.dvl.velocity_sigma_mps = 0.0;
    s.pressure.pressure_sigma_pa = 0.0;
    s.heading.yaw_sigma_rad = 0.0;
    s.acoustic.sigma_base_m = 0.0;
    s.acoustic.sigma_range_fraction = 0.0;
    s.acoustic.outlier_probability = 0.0;
    s.gps.horizontal_sigma_m = 0.0;
    s.gps.vertical_sigma_m = 0.0;
    s
}

fn run(
    suite: &SensorSuite,
    truth: impl Fn(u64) -> TruthSample,
    steps: u64,
    step_ns: u64,
) -> Vec<TimedTelemetry> {
    let mut sim = SensorSuiteSim::new(suite, 1, 0).unwrap();
    let mut out = Vec::new();
    for k in 0..steps {
        let mut t = truth(k * step_ns);
        t.stamp_ns = k * step_ns;
        sim.sample(&t, &[1.0, -2.0], &mut out);
    }
    out
}

fn imus(out: &[TimedTelemetry]) -> Vec<shoal_protocol::Imu> {
    out.iter()
        .filter_map(|m| match &m.msg {
            Telemetry::Imu(i) => Some(*i),
            _ => None,
        })
        .collect()
}

fn v(m: &shoal_protocol::Vector3) -> Vector3<f64> {
    Vector3::new(m.x, m.y, m.z)
}

#[test]
fn level_at_rest_reads_minus_g_and_pitch_rotates_it() {
    let suite = noiseless();
    let level = run(
        &suite,
        |_| TruthSample::at_rest(Vector3::new(0.0, 0.0, 20.0), 1.0),
        10,
        10_000_000,
    );
    for imu in imus(&level) {
        assert!((v(&imu.specific_force_body_mps2) - Vector3::new(0.0, 0.0, -9.81)).norm() < 1e-12);
        assert_eq!(v(&imu.angular_rate_body_radps), Vector3::zeros());
        assert!(!imu.has_orientation);
    }
    // Nose up by 30 degrees (positive pitch in NED/SNAME): gravity has a -x body component,
    // so the reaction the accelerometer senses points +x.
    let theta = 30f64.to_radians();
    let pitched = run(
        &suite,
        |_| {
            let mut t = TruthSample::at_rest(Vector3::new(0.0, 0.0, 20.0), 0.0);
            t.ned_from_body = UnitQuaternion::from_euler_angles(0.0, theta, 0.7);
            t
        },
        4,
        10_000_000,
    );
    let f = v(&imus(&pitched)[0].specific_force_body_mps2);
    let expected = Vector3::new(9.81 * theta.sin(), 0.0, -9.81 * theta.cos());
    assert!((f - expected).norm() < 1e-12, "{f:?} vs {expected:?}");
    // Rolled starboard-down by 90 degrees: gravity along +y body, reads -g on y.
    let rolled = run(
        &suite,
        |_| {
            let mut t = TruthSample::at_rest(Vector3::zeros(), 0.0);
            t.ned_from_body = UnitQuaternion::from_euler_angles(PI / 2.0, 0.0, 0.0);
            t
        },
        1,
        10_000_000,
    );
    let f = v(&imus(&rolled)[0].specific_force_body_mps2);
    assert!((f - Vector3::new(0.0, -9.81, 0.0)).norm() < 1e-12, "{f:?}");
}

#[test]
fn accelerating_vehicle_adds_its_acceleration() {
    let suite = noiseless();
    let out = run(
        &suite,
        |_| {
            let mut t = TruthSample::at_rest(Vector3::zeros(), 0.3);
            t.accel_body_mps2 = Vector3::new(0.5, -0.2, 0.1);
            t.angular_rate_body_radps = Vector3::new(0.01, 0.02, -0.03);
            t
        },
        2,
        20_000_000,
    );
    let imu = imus(&out)[0];
    assert!(
        (v(&imu.specific_force_body_mps2) - Vector3::new(0.5, -0.2, 0.1 - 9.81)).norm() < 1e-12
    );
    assert!((v(&imu.angular_rate_body_radps) - Vector3::new(0.01, 0.02, -0.03)).norm() < 1e-15);
}

#[test]
fn orientation_output_when_enabled() {
    let mut suite = SensorSuite::default();
    suite.imu.has_orientation = true;
    let q = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.0);
    let out = run(
        &suite,
        |_| {
            let mut t = TruthSample::at_rest(Vector3::zeros(), 0.0);
            t.ned_from_body = q;
            t
        },
        2000,
        20_000_000,
    );
    let mut sq = 0.0;
    let n = imus(&out).len();
    for imu in imus(&out) {
        assert!(imu.has_orientation);
        let o = imu.ned_from_body;
        let m = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(o.w, o.x, o.y, o.z));
        let err = (q.inverse() * m).scaled_axis();
        sq += err.norm_squared();
        shoal_protocol::encode(&imu).unwrap();
    }
    let per_axis = (sq / (3 * n) as f64).sqrt();
    assert!(
        (per_axis - 0.01).abs() < 0.001,
        "orientation sigma {per_axis}"
    );
}

#[test]
fn heading_is_wrapped_near_pi() {
    let mut suite = SensorSuite::default();
    suite.heading.yaw_sigma_rad = 0.05;
    let out = run(
        &suite,
        |_| TruthSample::at_rest(Vector3::zeros(), PI - 0.01),
        1000,
        100_000_000,
    );
    let mut wrapped = 0;
    for m in &out {
        if let Telemetry::Heading(h) = &m.msg {
            assert!(h.yaw_rad > -PI && h.yaw_rad <= PI);
            assert!(wrap_pi(h.yaw_rad - (PI - 0.01)).abs() < 0.3);
            wrapped += usize::from(h.yaw_rad < 0.0);
            shoal_protocol::encode(h).unwrap();
        }
    }
    assert!(
        wrapped > 300,
        "about 42 % of samples cross pi, got {wrapped} of 1000"
    );
    assert_eq!(wrap_pi(PI), PI);
    assert_eq!(wrap_pi(-PI), PI);
    assert!((wrap_pi(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
}

#[test]
fn dvl_reports_lost_lock_during_outages_dropouts_and_out_of_range() {
    let mut suite = noiseless();
    suite.dvl.outages_s = vec![[1.0, 0.5]];
    let moving = |_| {
        let mut t = TruthSample::at_rest(Vector3::new(0.0, 0.0, 20.0), 0.0);
        t.velocity_body_mps = Vector3::new(1.0, 0.1, 0.0);
        t
    };
    let out = run(&suite, moving, 300, 10_000_000);
    let mut seq = 0;
    for m in &out {
        if let Telemetry::Dvl(d) = &m.msg {
            let t = m.stamp_ns();
            let lost = (1_000_000_000..1_500_000_000).contains(&t);
            assert_eq!(d.bottom_lock, !lost, "t = {t}");
            let expected = if lost {
                Vector3::zeros()
            } else {
                Vector3::new(1.0, 0.1, 0.0)
            };
            assert_eq!(v(&d.velocity_body_mps), expected);
            assert_eq!(d.header.seq, seq);
            seq += 1;
        }
    }
    assert_eq!(seq, 21); // 3 s at 7 Hz (t = 0 .. 2.99 s)

    suite.dvl.outages_s.clear();
    suite.dvl.seabed_depth_m = Some(50.0);
    suite.dvl.max_altitude_m = 20.0;
    let locks = |suite: &SensorSuite, depth: f64| {
        run(
            suite,
            |_| TruthSample::at_rest(Vector3::new(0.0, 0.0, depth), 0.0),
            100,
            10_000_000,
        )
        .iter()
        .filter_map(|m| match &m.msg {
            Telemetry::Dvl(d) => Some(d.bottom_lock),
            _ => None,
        })
        .collect::<Vec<_>>()
    };
    assert!(locks(&suite, 35.0).iter().all(|&l| l));
    assert!(locks(&suite, 25.0).iter().all(|&l| !l));
    suite.dvl.seabed_depth_m = None;
    suite.dvl.dropout_probability = 1.0;
    assert!(locks(&suite, 25.0).iter().all(|&l| !l));
}

#[test]
fn pressure_gives_depth_and_its_sigma() {
    let suite = noiseless();
    let out = run(
        &suite,
        |_| TruthSample::at_rest(Vector3::new(0.0, 0.0, 20.0), 0.0),
        10,
        100_000_000,
    );
    let d = out
        .iter()
        .find_map(|m| match &m.msg {
            Telemetry::Depth(d) => Some(*d),
            _ => None,
        })
        .unwrap();
    assert!((d.pressure_pa - (101_325.0 + 20.0 * 1028.0 * 9.81)).abs() < 1e-6);
    assert!((d.depth_m - 20.0).abs() < 1e-9);
    assert_eq!(d.depth_sigma_m, 0.0);
    let depth_sigma = SensorSuite::default().pressure.depth_sigma_m();
    assert!((depth_sigma - 3000.0 / 10_084.68).abs() < 1e-12);
}

#[test]
fn gps_only_at_the_surface() {
    let suite = SensorSuite::default();
    // Dives at 0.1 m/s from the surface: the antenna goes under at 0.5 m, i.e. after 5 s.
    let out = run(
        &suite,
        |t| TruthSample::at_rest(Vector3::new(0.0, 0.0, t as f64 * 1e-9 * 0.1), 0.0),
        2000,
        10_000_000,
    );
    let gps: Vec<_> = out
        .iter()
        .filter(|m| matches!(&m.msg, Telemetry::Fix(f) if f.source().unwrap() == FixSource::Gps))
        .collect();
    assert_eq!(gps.len(), 5, "fixes at t = 0..4 s only");
    for (k, m) in gps.iter().enumerate() {
        assert_eq!(m.stamp_ns(), k as u64 * 1_000_000_000);
        assert_eq!(m.arrival_ns, m.stamp_ns());
        assert_eq!(m.msg.header().seq, k as u32);
        let Telemetry::Fix(f) = &m.msg else {
            unreachable!()
        };
        assert_eq!(f.covariance_ned_m2[0], 6.25);
        assert_eq!(f.covariance_ned_m2[8], 25.0);
    }
}

#[test]
fn thruster_state_echoes_the_commands_in_effect() {
    let mut suite = noiseless();
    suite.thrusters.rate_hz = 7.0; // off the 100 Hz grid: reports between steps
    let mut sim = SensorSuiteSim::new(&suite, 3, 0).unwrap();
    let mut out = Vec::new();
    for k in 0..100u64 {
        let mut t = TruthSample::at_rest(Vector3::zeros(), 0.0);
        t.stamp_ns = k * 10_000_000;
        sim.sample(&t, &[k as f64], &mut out);
    }
    let reports: Vec<_> = out
        .iter()
        .filter_map(|m| match &m.msg {
            Telemetry::Thrusters(s) => Some((m.stamp_ns(), s.clone())),
            _ => None,
        })
        .collect();
    assert_eq!(reports.len(), 7);
    for (stamp, s) in reports {
        // Commands of step k apply on [k, k + 1) * 10 ms.
        assert_eq!(
            s.rotor_command,
            vec![(stamp / 10_000_000) as f64],
            "stamp {stamp}"
        );
        assert!(s.thrust_n.is_empty());
    }
}

#[test]
fn output_is_in_stamp_order_and_late_fixes_arrive_late() {
    let suite = SensorSuite::default();
    let mut sim = SensorSuiteSim::new(&suite, 9, 2).unwrap();
    let mut out = Vec::new();
    let mut queue = ArrivalQueue::new();
    let mut released = Vec::new();
    // A coarse 0.1 s step: several samples of every sensor per call.
    for k in 0..200u64 {
        let mut t = TruthSample::at_rest(Vector3::new(30.0, 40.0, 0.0), 0.0);
        t.stamp_ns = k * 100_000_000;
        let start = out.len();
        sim.sample(&t, &[], &mut out);
        let new = &out[start..];
        assert!(new.windows(2).all(|w| w[0].stamp_ns() <= w[1].stamp_ns()));
        assert!(
            new.iter()
                .all(|m| m.stamp_ns() <= t.stamp_ns && m.arrival_ns >= m.stamp_ns())
        );
        queue.extend(new.iter().cloned());
        while let Some(m) = queue.pop_due(t.stamp_ns) {
            assert!(m.arrival_ns <= t.stamp_ns);
            released.push(m);
        }
    }
    assert!(
        released
            .windows(2)
            .all(|w| w[0].arrival_ns <= w[1].arrival_ns)
    );
    // At the surface: GPS every second (no delay) and acoustic fixes at 0 and 10 s, which
    // arrive 50 m / 1500 m/s + 1 s = 1.0333 s after their stamps.
    let source = |m: &TimedTelemetry| match &m.msg {
        Telemetry::Fix(f) => Some(f.source().unwrap()),
        _ => None,
    };
    let acoustic: Vec<_> = released
        .iter()
        .filter(|m| source(m) == Some(FixSource::Acoustic))
        .collect();
    let gps = released
        .iter()
        .filter(|m| source(m) == Some(FixSource::Gps))
        .count();
    assert_eq!(gps, 20);
    assert_eq!(acoustic.len(), 2);
    for (k, m) in acoustic.iter().enumerate() {
        assert_eq!(m.stamp_ns(), k as u64 * 10_000_000_000);
        assert_eq!(m.arrival_ns - m.stamp_ns(), 1_033_333_333);
    }
    assert_eq!(queue.len(), out.len() - released.len());
}

#[test]
fn time_going_backwards_is_ignored() {
    let suite = SensorSuite::default();
    let mut sim = SensorSuiteSim::new(&suite, 9, 0).unwrap();
    let mut out = Vec::new();
    let mut t = TruthSample::at_rest(Vector3::new(0.0, 0.0, 5.0), 0.0);
    t.stamp_ns = 1_000_000_000;
    sim.sample(&t, &[], &mut out);
    let n = out.len();
    t.stamp_ns = 500_000_000;
    sim.sample(&t, &[], &mut out);
    assert_eq!(out.len(), n);
    t.stamp_ns = 1_000_000_000;
    sim.sample(&t, &[], &mut out);
    assert_eq!(out.len(), n, "the same stamp again fires nothing new");
}

#[test]
fn presets_parse_and_configure_the_scenarios() {
    for p in SensorPreset::ALL {
        assert_eq!(p.name().parse::<SensorPreset>().unwrap(), p);
        assert_eq!(p.to_string(), p.name());
        p.suite().validate().unwrap();
    }
    assert!("dvl_outage".parse::<SensorPreset>().is_err());
    let s = SensorPreset::DvlOutage.suite();
    assert_eq!(s.dvl.outages_s, vec![[120.0, 90.0]]);
    assert_eq!(s.acoustic.period_s, 10.0);
    assert_eq!(s.acoustic.outlier_probability, 0.02);
    assert!(s.imu.enabled && s.heading.enabled && s.pressure.enabled);
    assert!(SensorPreset::Nominal.apply(&s).dvl.outages_s.is_empty());
    assert!(SensorPreset::SurfaceGps.suite().gps.enabled);
}

#[test]
fn invalid_suite_is_refused() {
    let mut s = SensorSuite::default();
    s.dvl.rate_hz = 0.0;
    let err = SensorSuiteSim::new(&s, 0, 0).unwrap_err().to_string();
    assert!(err.starts_with("sensors.dvl.rate_hz must be > 0"), "{err}");
}
