//! Statistical and timing tests of the simulated sensors: the noise they produce matches the
//! configured figures, they fire exactly at their rates, fixes arrive late as modelled, and
//! everything is seeded and deterministic. Run with `--nocapture` to see the measured figures.

use nalgebra::{UnitQuaternion, Vector3};
use shoal_agents::{SensorPreset, SensorSuiteSim, TimedTelemetry, TruthSample};
use shoal_protocol::{FixSource, Imu, PositionFix, SensorSuite, Telemetry, encode};

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;

/// A suite with only the named sensors enabled.
fn only(mut s: SensorSuite, keep: &[&str]) -> SensorSuite {
    s.imu.enabled = keep.contains(&"imu");
    s.dvl.enabled = keep.contains(&"dvl");
    s.pressure.enabled = keep.contains(&"pressure");
    s.heading.enabled = keep.contains(&"heading");
    s.acoustic.enabled = keep.contains(&"acoustic");
    s.gps.enabled = keep.contains(&"gps");
    s.thrusters.enabled = keep.contains(&"thrusters");
    s
}

fn imu_without_bias(mut s: SensorSuite) -> SensorSuite {
    s.imu.gyro_bias_random_walk_radps2_per_sqrt_hz = 0.0;
    s.imu.gyro_turn_on_bias_sigma_radps = 0.0;
    s.imu.accel_bias_random_walk_mps3_per_sqrt_hz = 0.0;
    s.imu.accel_turn_on_bias_sigma_mps2 = 0.0;
    s
}

/// Straight, constant-velocity motion at `depth_m`: linear, so interpolated truth is exact and
/// `truth(stamp)` is the truth a sensor sampled.
fn cruising(depth_m: f64) -> impl Fn(u64) -> TruthSample {
    move |t_ns| {
        let t = t_ns as f64 * 1e-9;
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5);
        let v_body = Vector3::new(1.0, 0.2, 0.0);
        let v_ned = q * v_body;
        TruthSample {
            stamp_ns: t_ns,
            position_ned_m: Vector3::new(10.0, -5.0, depth_m) + v_ned * t,
            ned_from_body: q,
            velocity_body_mps: v_body,
            angular_rate_body_radps: Vector3::zeros(),
            accel_body_mps2: Vector3::zeros(),
            current_ned_mps: Vector3::zeros(),
        }
    }
}

fn drive(
    suite: &SensorSuite,
    seed: u64,
    step_ns: u64,
    steps: u64,
    truth: impl Fn(u64) -> TruthSample,
) -> Vec<TimedTelemetry> {
    let mut sim = SensorSuiteSim::new(suite, seed, 0).unwrap();
    let mut out = Vec::new();
    for k in 0..steps {
        sim.sample(&truth(k * step_ns), &[100.0, -50.0], &mut out);
    }
    out
}

fn imus(out: &[TimedTelemetry]) -> Vec<Imu> {
    out.iter()
        .filter_map(|m| match &m.msg {
            Telemetry::Imu(i) => Some(*i),
            _ => None,
        })
        .collect()
}

fn fixes(out: &[TimedTelemetry], source: FixSource) -> Vec<(u64, PositionFix)> {
    out.iter()
        .filter_map(|m| match &m.msg {
            Telemetry::Fix(f) if f.source().unwrap() == source => Some((m.arrival_ns, *f)),
            _ => None,
        })
        .collect()
}

fn std_dev(x: &[f64]) -> f64 {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

fn within(measured: f64, expected: f64, rel: f64, what: &str) {
    println!("{what}: measured {measured:.6e}, configured {expected:.6e}");
    assert!(
        (measured / expected - 1.0).abs() < rel,
        "{what}: measured {measured}, configured {expected}"
    );
}

/// The three axes of a vector field of the IMU samples.
fn axes(samples: &[Imu], f: impl Fn(&Imu) -> shoal_protocol::Vector3) -> [Vec<f64>; 3] {
    [
        samples.iter().map(|s| f(s).x).collect(),
        samples.iter().map(|s| f(s).y).collect(),
        samples.iter().map(|s| f(s).z).collect(),
    ]
}

fn first_differences(x: &[f64]) -> Vec<f64> {
    x.windows(2).map(|w| w[1] - w[0]).collect()
}

#[test]
fn imu_white_noise_matches_the_noise_densities() {
    // Default figures, biases on: first differences remove the slowly varying bias
    // (var(dy) = 2 sigma_w^2 + a bias step variance five orders of magnitude smaller).
    let suite = only(SensorSuite::default(), &["imu"]);
    let out = drive(&suite, 11, 20 * MS, 100_000, |t| {
        let mut s = TruthSample::at_rest(Vector3::new(0.0, 0.0, 20.0), 0.3);
        s.stamp_ns = t;
        s
    });
    let samples = imus(&out);
    assert_eq!(samples.len(), 100_000);
    let cfg = &suite.imu;
    for (name, data, sigma) in [
        (
            "accel",
            axes(&samples, |s| s.specific_force_body_mps2),
            cfg.accel_white_sigma_mps2(),
        ),
        (
            "gyro",
            axes(&samples, |s| s.angular_rate_body_radps),
            cfg.gyro_white_sigma_radps(),
        ),
    ] {
        for (axis, x) in data.iter().enumerate() {
            let measured = std_dev(&first_differences(x)) / 2f64.sqrt();
            within(
                measured,
                sigma,
                0.10,
                &format!("{name}[{axis}] white sigma"),
            );
        }
    }
}

#[test]
fn imu_bias_random_walk_increments_match_the_configuration() {
    let mut suite = only(SensorSuite::default(), &["imu"]);
    suite.imu.gyro_noise_density_radps_per_sqrt_hz = 0.0;
    suite.imu.accel_noise_density_mps2_per_sqrt_hz = 0.0;
    suite.imu.gyro_bias_correlation_time_s = f64::INFINITY;
    suite.imu.accel_bias_correlation_time_s = f64::INFINITY;
    let out = drive(&suite, 12, 20 * MS, 100_000, |t| {
        let mut s = TruthSample::at_rest(Vector3::zeros(), 0.0);
        s.stamp_ns = t;
        s
    });
    let samples = imus(&out);
    let dt = 1.0 / suite.imu.rate_hz;
    let cfg = &suite.imu;
    for (name, data, rw) in [
        (
            "accel",
            axes(&samples, |s| s.specific_force_body_mps2),
            cfg.accel_bias_random_walk_mps3_per_sqrt_hz,
        ),
        (
            "gyro",
            axes(&samples, |s| s.angular_rate_body_radps),
            cfg.gyro_bias_random_walk_radps2_per_sqrt_hz,
        ),
    ] {
        for (axis, x) in data.iter().enumerate() {
            let increments = first_differences(x);
            let variance = std_dev(&increments).powi(2);
            within(
                variance,
                rw * rw * dt,
                0.10,
                &format!("{name}[{axis}] bias increment variance"),
            );
        }
    }
}

#[test]
fn imu_gauss_markov_bias_has_the_configured_correlation_and_spread() {
    let mut suite = only(imu_without_bias(SensorSuite::default()), &["imu"]);
    suite.imu.accel_noise_density_mps2_per_sqrt_hz = 0.0;
    suite.imu.accel_bias_random_walk_mps3_per_sqrt_hz = 0.006;
    suite.imu.accel_bias_correlation_time_s = 0.5;
    let out = drive(&suite, 13, 20 * MS, 100_000, |t| {
        let mut s = TruthSample::at_rest(Vector3::zeros(), 0.0);
        s.stamp_ns = t;
        s
    });
    let x: Vec<f64> = imus(&out)[500..]
        .iter()
        .map(|s| s.specific_force_body_mps2.x)
        .collect();
    let m = mean(&x);
    let var = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64;
    let lag1 = x.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum::<f64>() / (x.len() - 1) as f64;
    within(
        var,
        suite.imu.accel_bias_stationary_sigma_mps2().powi(2),
        0.10,
        "GM stationary variance",
    );
    within(
        lag1 / var,
        (-0.02f64 / 0.5).exp(),
        0.01,
        "GM lag-1 autocorrelation",
    );
}

#[test]
fn imu_turn_on_bias_is_drawn_once_per_run_with_the_configured_sigma() {
    let mut suite = only(SensorSuite::default(), &["imu"]);
    suite.imu.gyro_noise_density_radps_per_sqrt_hz = 0.0;
    suite.imu.accel_noise_density_mps2_per_sqrt_hz = 0.0;
    suite.imu.gyro_bias_random_walk_radps2_per_sqrt_hz = 0.0;
    suite.imu.accel_bias_random_walk_mps3_per_sqrt_hz = 0.0;
    let (mut accel, mut gyro) = (Vec::new(), Vec::new());
    for seed in 0..2000 {
        let out = drive(&suite, seed, 20 * MS, 3, |t| {
            let mut s = TruthSample::at_rest(Vector3::zeros(), 0.0);
            s.stamp_ns = t;
            s
        });
        let samples = imus(&out);
        assert_eq!(
            samples[0],
            Imu {
                header: samples[0].header,
                ..samples[2]
            },
            "constant per run"
        );
        let f = samples[0].specific_force_body_mps2;
        let w = samples[0].angular_rate_body_radps;
        accel.extend([f.x, f.y, f.z + 9.81]);
        gyro.extend([w.x, w.y, w.z]);
    }
    within(std_dev(&accel), 0.196, 0.10, "accel turn-on bias sigma");
    within(std_dev(&gyro), 0.0087, 0.10, "gyro turn-on bias sigma");
}

#[test]
fn gravity_level_at_rest_averages_minus_g_and_pitch_rotates_it() {
    let suite = only(imu_without_bias(SensorSuite::default()), &["imu"]);
    let sigma = suite.imu.accel_white_sigma_mps2();
    let n = 50_000u64;
    for (pitch_deg, expected) in [
        (0.0_f64, Vector3::new(0.0, 0.0, -9.81)),
        (
            20.0,
            Vector3::new(
                9.81 * 20f64.to_radians().sin(),
                0.0,
                -9.81 * 20f64.to_radians().cos(),
            ),
        ),
        (
            -45.0,
            Vector3::new(
                -9.81 * 45f64.to_radians().sin(),
                0.0,
                -9.81 * 45f64.to_radians().cos(),
            ),
        ),
    ] {
        let out = drive(&suite, 14, 20 * MS, n, |t| {
            let mut s = TruthSample::at_rest(Vector3::new(0.0, 0.0, 20.0), 0.0);
            s.ned_from_body = UnitQuaternion::from_euler_angles(0.0, pitch_deg.to_radians(), 1.2);
            s.stamp_ns = t;
            s
        });
        let [x, y, z] = axes(&imus(&out), |s| s.specific_force_body_mps2);
        let avg = Vector3::new(mean(&x), mean(&y), mean(&z));
        println!("pitch {pitch_deg} deg: mean specific force {avg:?}, expected {expected:?}");
        // 5 standard errors of the mean.
        assert!(
            (avg - expected).amax() < 5.0 * sigma / (n as f64).sqrt(),
            "{avg:?} vs {expected:?}"
        );
    }
}

#[test]
fn dvl_pressure_heading_noise_match_the_configuration() {
    let suite = only(SensorSuite::default(), &["dvl", "pressure", "heading"]);
    let truth = cruising(20.0);
    let out = drive(&suite, 15, 10 * MS, 300_000, &truth);
    let (mut dvl, mut pressure, mut depth, mut heading) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for m in &out {
        let t = truth(m.stamp_ns());
        match &m.msg {
            Telemetry::Dvl(d) => {
                assert!(d.bottom_lock);
                assert_eq!(d.velocity_sigma_mps, 0.015);
                dvl.push(d.velocity_body_mps.x - t.velocity_body_mps.x);
                dvl.push(d.velocity_body_mps.y - t.velocity_body_mps.y);
                dvl.push(d.velocity_body_mps.z - t.velocity_body_mps.z);
            }
            Telemetry::Depth(d) => {
                pressure.push(d.pressure_pa - (101_325.0 + 1028.0 * 9.81 * t.position_ned_m.z));
                depth.push(d.depth_m - t.position_ned_m.z);
                assert!((d.depth_sigma_m - 0.297_48).abs() < 1e-4);
            }
            Telemetry::Heading(h) => {
                assert_eq!(h.yaw_sigma_rad, 0.02);
                heading.push(h.yaw_rad - 0.5);
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert_eq!(dvl.len(), 3 * 21_000);
    within(std_dev(&dvl), 0.015, 0.10, "DVL velocity sigma (m/s)");
    within(std_dev(&pressure), 3000.0, 0.10, "pressure sigma (Pa)");
    within(
        std_dev(&depth),
        3000.0 / (1028.0 * 9.81),
        0.10,
        "depth sigma (m)",
    );
    within(std_dev(&heading), 0.02, 0.10, "heading sigma (rad)");
    assert!(mean(&dvl).abs() < 1e-3 && mean(&depth).abs() < 0.01 && mean(&heading).abs() < 1e-3);
}

#[test]
fn every_sensor_fires_exactly_at_its_rate_on_its_grid() {
    let suite = SensorPreset::Nominal.suite();
    let out = drive(&suite, 16, 10 * MS, 6_000, cruising(20.0));
    let count = |kind: &dyn Fn(&Telemetry) -> bool| out.iter().filter(|m| kind(&m.msg)).count();
    let imu = count(&|m| matches!(m, Telemetry::Imu(_)));
    let dvl = count(&|m| matches!(m, Telemetry::Dvl(_)));
    let depth = count(&|m| matches!(m, Telemetry::Depth(_)));
    let heading = count(&|m| matches!(m, Telemetry::Heading(_)));
    let thrusters = count(&|m| matches!(m, Telemetry::Thrusters(_)));
    let acoustic = fixes(&out, FixSource::Acoustic).len();
    let gps = fixes(&out, FixSource::Gps).len();
    println!(
        "60 s: imu {imu}, dvl {dvl}, depth {depth}, heading {heading}, thrusters {thrusters}, acoustic {acoustic}, gps {gps}"
    );
    assert_eq!(
        (imu, dvl, depth, heading, thrusters, acoustic, gps),
        (3000, 420, 600, 600, 3000, 6, 0)
    );

    let mut seqs = std::collections::HashMap::new();
    for m in &out {
        let kind = m.msg.kind();
        let seq = seqs.entry(kind).or_insert(0u32);
        assert_eq!(m.msg.header().seq, *seq, "{kind:?} sequence");
        *seq += 1;
        let k = u64::from(m.msg.header().seq);
        let expected = match &m.msg {
            Telemetry::Imu(_) | Telemetry::Thrusters(_) => k * 20 * MS,
            Telemetry::Dvl(_) => (k as f64 * 1e9 / 7.0).round() as u64,
            Telemetry::Fix(_) => k * 10 * S,
            _ => k * 100 * MS,
        };
        assert_eq!(m.stamp_ns(), expected, "{kind:?} #{k} off its grid");
        if !matches!(m.msg, Telemetry::Fix(_)) {
            assert_eq!(m.arrival_ns, m.stamp_ns());
        }
    }
    // A 7 Hz grid keeps exact whole seconds: sample 7 is at 1 s, sample 413 at 59 s.
    let dvl_stamps: Vec<u64> = out
        .iter()
        .filter(|m| matches!(m.msg, Telemetry::Dvl(_)))
        .map(TimedTelemetry::stamp_ns)
        .collect();
    assert_eq!((dvl_stamps[7], dvl_stamps[413]), (S, 59 * S));

    // Started late and stepped at 30 ms (not a divisor of the IMU period): same grid.
    let mut sim = SensorSuiteSim::new(&suite, 16, 0).unwrap();
    let mut late = Vec::new();
    let truth = cruising(20.0);
    for k in 0..1000u64 {
        sim.sample(&truth(5 * S + 1 + 30 * MS * k), &[], &mut late);
    }
    let imu: Vec<u64> = late
        .iter()
        .filter(|m| matches!(m.msg, Telemetry::Imu(_)))
        .map(TimedTelemetry::stamp_ns)
        .collect();
    assert_eq!(imu[0], 5 * S + 20 * MS);
    assert!(imu.windows(2).all(|w| w[1] - w[0] == 20 * MS));
    assert_eq!(imu.len(), 1498); // 5.02 s ..= 34.96 s on the 20 ms grid
}

#[test]
fn acoustic_fixes_arrive_late_by_the_delay_model_with_range_dependent_sigma() {
    let mut suite = only(SensorSuite::default(), &["acoustic"]);
    suite.acoustic.outlier_probability = 0.0;
    suite.acoustic.period_s = 1.0;
    let cfg = suite.acoustic.clone();
    let mut spreads = Vec::new();
    for position in [
        Vector3::new(0.0, 0.0, 20.0),
        Vector3::new(600.0, 800.0, 20.0),
    ] {
        let range = position.norm();
        let out = drive(&suite, 17, S, 5_000, |t| {
            let mut s = TruthSample::at_rest(position, 0.0);
            s.stamp_ns = t;
            s
        });
        let f = fixes(&out, FixSource::Acoustic);
        assert_eq!(f.len(), 5_000);
        let sigma = cfg.sigma_m(range);
        let mut err = Vec::new();
        for (arrival, fix) in &f {
            let delay = arrival - fix.header.stamp_ns();
            assert_eq!(delay, ((range / 1500.0 + 1.0) * 1e9).round() as u64);
            assert!((fix.covariance_ned_m2[0] - sigma * sigma).abs() < 1e-12);
            assert_eq!(fix.covariance_ned_m2[4], fix.covariance_ned_m2[0]);
            assert_eq!(fix.covariance_ned_m2[1], 0.0);
            err.extend([
                fix.position_ned_m.x - position.x,
                fix.position_ned_m.y - position.y,
                fix.position_ned_m.z - position.z,
            ]);
        }
        let measured = std_dev(&err);
        within(
            measured,
            sigma,
            0.10,
            &format!("acoustic sigma at range {range:.1} m"),
        );
        println!(
            "acoustic delay at range {range:.1} m: {:.4} s",
            cfg.delay_s(range)
        );
        spreads.push(measured);
    }
    assert!(spreads[1] > 5.0 * spreads[0]);
}

#[test]
fn acoustic_outliers_have_the_configured_rate_and_size() {
    let mut suite = only(SensorSuite::default(), &["acoustic"]);
    suite.acoustic.period_s = 1.0;
    let n = 20_000u64;
    let position = Vector3::new(0.0, 0.0, 20.0);
    let out = drive(&suite, 18, S, n, |t| {
        let mut s = TruthSample::at_rest(position, 0.0);
        s.stamp_ns = t;
        s
    });
    let sigma = suite.acoustic.sigma_m(20.0);
    let mut magnitudes = Vec::new();
    for (_, fix) in fixes(&out, FixSource::Acoustic) {
        let dn = fix.position_ned_m.x - position.x;
        let de = fix.position_ned_m.y - position.y;
        let dd = fix.position_ned_m.z - position.z;
        assert!(dd.abs() < 6.0 * sigma, "outliers are horizontal");
        let horizontal = dn.hypot(de);
        if horizontal > 3.0 {
            assert!(horizontal > 5.0 - 5.0 * sigma && horizontal < 20.0 + 5.0 * sigma);
            magnitudes.push(horizontal);
        }
    }
    let p = 0.02;
    let expected = n as f64 * p;
    let bound = 4.0 * (n as f64 * p * (1.0 - p)).sqrt();
    let count = magnitudes.len() as f64;
    println!(
        "outliers: {count} of {n} (expected {expected} +- {bound:.0}), mean size {:.2} m",
        mean(&magnitudes)
    );
    assert!((count - expected).abs() < bound);
    assert!((mean(&magnitudes) - 12.5).abs() < 1.0);
}

#[test]
fn gps_fixes_only_at_the_surface_with_the_configured_noise() {
    let suite = only(SensorSuite::default(), &["gps"]);
    let surface = drive(&suite, 19, 100 * MS, 50_000, cruising(0.2));
    let submerged = drive(&suite, 19, 100 * MS, 1_000, cruising(20.0));
    assert!(fixes(&submerged, FixSource::Gps).is_empty());
    let truth = cruising(0.2);
    let f = fixes(&surface, FixSource::Gps);
    assert_eq!(f.len(), 5_000);
    let (mut horizontal, mut vertical) = (Vec::new(), Vec::new());
    for (arrival, fix) in &f {
        assert_eq!(*arrival, fix.header.stamp_ns(), "no delay");
        let p = truth(fix.header.stamp_ns()).position_ned_m;
        horizontal.extend([fix.position_ned_m.x - p.x, fix.position_ned_m.y - p.y]);
        vertical.push(fix.position_ned_m.z - p.z);
    }
    within(std_dev(&horizontal), 2.5, 0.10, "GPS horizontal sigma (m)");
    within(std_dev(&vertical), 5.0, 0.10, "GPS vertical sigma (m)");
}

#[test]
fn dvl_outage_scenario_loses_lock_for_90_s_from_120_s_and_nothing_else() {
    let suite = SensorPreset::DvlOutage.suite();
    let out = drive(&suite, 20, 10 * MS, 30_000, cruising(20.0));
    let (mut locked, mut lost) = (0, 0);
    for m in &out {
        let t = m.stamp_ns();
        if let Telemetry::Dvl(d) = &m.msg {
            let in_window = (120 * S..210 * S).contains(&t);
            assert_eq!(d.bottom_lock, !in_window, "t = {t}");
            if d.bottom_lock {
                locked += 1
            } else {
                lost += 1
            }
        }
    }
    println!("dvl-outage, 300 s: {locked} DVL pings with lock, {lost} without");
    assert_eq!((locked, lost), (1470, 630));
    let during = |kind: shoal_protocol::TelemetryKind| {
        out.iter()
            .filter(|m| m.msg.kind() == kind && (120 * S..210 * S).contains(&m.stamp_ns()))
            .count()
    };
    use shoal_protocol::TelemetryKind as K;
    assert_eq!(during(K::Imu), 4500);
    assert_eq!(during(K::Heading), 900);
    assert_eq!(during(K::Depth), 900);
    assert_eq!(during(K::Fix), 9);
    assert!(fixes(&out, FixSource::Gps).is_empty(), "20 m deep: no GPS");
}

fn encoded(out: &[TimedTelemetry], kind: Option<shoal_protocol::TelemetryKind>) -> Vec<u8> {
    let mut bytes = Vec::new();
    for m in out
        .iter()
        .filter(|m| kind.is_none_or(|k| m.msg.kind() == k))
    {
        bytes.extend(m.arrival_ns.to_le_bytes());
        let payload = match &m.msg {
            Telemetry::Imu(x) => encode(x),
            Telemetry::Dvl(x) => encode(x),
            Telemetry::Depth(x) => encode(x),
            Telemetry::Heading(x) => encode(x),
            Telemetry::Fix(x) => encode(x),
            Telemetry::Thrusters(x) => encode(x),
        };
        bytes.extend(payload.unwrap());
    }
    bytes
}

#[test]
fn same_seed_same_bytes_and_sensors_are_independent() {
    use shoal_protocol::TelemetryKind as K;
    let suite = SensorPreset::DvlOutage.suite();
    let run = |suite: &SensorSuite, seed| drive(suite, seed, 10 * MS, 25_000, cruising(20.0));
    let a = run(&suite, 7);
    let b = run(&suite, 7);
    let c = run(&suite, 8);
    assert_eq!(encoded(&a, None), encoded(&b, None));
    assert_ne!(encoded(&a, None), encoded(&c, None));
    for kind in [K::Imu, K::Dvl, K::Depth, K::Heading, K::Fix] {
        assert_ne!(
            encoded(&a, Some(kind)),
            encoded(&c, Some(kind)),
            "{kind:?} ignores the seed"
        );
    }
    // Another vehicle of the same run draws different noise.
    let mut sim = SensorSuiteSim::new(&suite, 7, 1).unwrap();
    let mut other = Vec::new();
    for k in 0..25_000 {
        sim.sample(&cruising(20.0)(k * 10 * MS), &[100.0, -50.0], &mut other);
    }
    assert_ne!(encoded(&a, Some(K::Imu)), encoded(&other, Some(K::Imu)));

    // A different DVL rate changes the DVL only.
    let mut faster = suite.clone();
    faster.dvl.rate_hz = 10.0;
    let d = run(&faster, 7);
    assert_ne!(encoded(&a, Some(K::Dvl)), encoded(&d, Some(K::Dvl)));
    for kind in [K::Imu, K::Depth, K::Heading, K::Fix, K::Thrusters] {
        assert_eq!(
            encoded(&a, Some(kind)),
            encoded(&d, Some(kind)),
            "{kind:?} changed"
        );
    }
    // The outage does not change the noise of the pings around it.
    let nominal = run(&SensorPreset::Nominal.apply(&suite), 7);
    let outside = |out: &[TimedTelemetry]| -> Vec<TimedTelemetry> {
        out.iter()
            .filter(|m| m.msg.kind() == K::Dvl && !(120 * S..210 * S).contains(&m.stamp_ns()))
            .cloned()
            .collect()
    };
    assert_eq!(
        encoded(&outside(&a), None),
        encoded(&outside(&nominal), None)
    );
}
