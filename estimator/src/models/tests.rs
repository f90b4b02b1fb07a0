//! Tests of the process models: exact Jacobians against central differences, hand
//! computations, and physical sanity checks.

use nalgebra::{Matrix6, SMatrix, SVector, Vector3, Vector6};
use shoal_protocol::{ImuConfig, VehicleDescription};

use super::*;
use crate::model::{Inputs, ProcessModel};

/// Small deterministic generator (no test-time dependency on `rand`).
struct Lcg(u64);

impl Lcg {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        let unit = (self.0 >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * unit
    }
}

fn nominal() -> VehicleDescription {
    VehicleDescription::builtin_or_file("rexrov-nominal").expect("nominal description")
}

fn truth() -> VehicleDescription {
    VehicleDescription::builtin_or_file("rexrov").expect("rexrov description")
}

fn random_state<const N: usize>(rng: &mut Lcg) -> SVector<f64, N> {
    let mut x = SVector::<f64, N>::zeros();
    x[0] = rng.uniform(-100.0, 100.0);
    x[1] = rng.uniform(-100.0, 100.0);
    x[2] = rng.uniform(0.0, 50.0);
    x[3] = rng.uniform(-3.1, 3.1);
    x[4] = rng.uniform(-1.5, 1.5);
    x[5] = rng.uniform(-0.6, 0.6);
    x[6] = rng.uniform(-0.4, 0.4);
    x[7] = rng.uniform(-0.3, 0.3);
    for i in 8..N {
        x[i] = rng.uniform(-0.4, 0.4);
    }
    x
}

fn random_inputs(rng: &mut Lcg) -> Inputs {
    Inputs {
        specific_force_body_mps2: Vector3::new(
            rng.uniform(-0.5, 0.5),
            rng.uniform(-0.5, 0.5),
            -9.81 + rng.uniform(-0.5, 0.5),
        ),
        angular_rate_body_radps: Vector3::new(0.0, 0.0, rng.uniform(-0.3, 0.3)),
        imu_valid: true,
        tau_body: Vector6::from_fn(|_, _| rng.uniform(-1500.0, 1500.0)),
        thrust_valid: true,
    }
}

/// Central differences of f at x, compared entry by entry with the analytic Jacobian.
fn check_jacobian<const N: usize>(
    model: &impl ProcessModel<N>,
    x: &SVector<f64, N>,
    inputs: &Inputs,
) {
    let (_, jac) = model.derivative(x, inputs);
    for k in 0..N {
        let h = 1e-6 * x[k].abs().max(1.0);
        let mut xp = *x;
        let mut xm = *x;
        xp[k] += h;
        xm[k] -= h;
        let column =
            (model.derivative(&xp, inputs).0 - model.derivative(&xm, inputs).0) / (2.0 * h);
        for i in 0..N {
            let row_max = (0..N).map(|c| jac[(i, c)].abs()).fold(0.0, f64::max);
            let scale = jac[(i, k)].abs().max(1e-3 * row_max).max(1e-4);
            let err = (column[i] - jac[(i, k)]).abs();
            assert!(
                err <= 1e-6 * scale,
                "{}: d f[{i}] / d x[{k}] analytic {} vs central difference {} (x = {x:?})",
                model.name(),
                jac[(i, k)],
                column[i]
            );
        }
    }
}

fn check_all_jacobians<const N: usize>(model: &impl ProcessModel<N>, seed: u64) {
    let mut rng = Lcg(seed);
    for trial in 0..25 {
        let x = random_state::<N>(&mut rng);
        let mut inputs = random_inputs(&mut rng);
        // Also exercise the no-input branches.
        inputs.imu_valid = trial % 5 != 4;
        inputs.thrust_valid = trial % 5 != 3;
        check_jacobian(model, &x, &inputs);
        if !model.uses_imu() {
            // The filter skips IMU samples for such a model: they must not matter.
            let without = Inputs {
                imu_valid: false,
                specific_force_body_mps2: Vector3::zeros(),
                angular_rate_body_radps: Vector3::zeros(),
                ..inputs
            };
            assert_eq!(
                model.derivative(&x, &inputs),
                model.derivative(&x, &without),
                "{} declares uses_imu() = false but reads the IMU",
                model.name()
            );
        }
    }
}

#[test]
fn kinematic_jacobians_match_central_differences() {
    let imu = ImuConfig::default();
    let config = KinematicConfig::default();
    check_all_jacobians(&KinematicModel::new(&imu, &config).unwrap(), 1);
    check_all_jacobians(&KinematicBiasModel::new(&imu, &config).unwrap(), 2);
    let gm = KinematicConfig {
        bias_correlation_time_s: Some(300.0),
        ..config
    };
    check_all_jacobians(&KinematicBiasModel::new(&imu, &gm).unwrap(), 3);
}

#[test]
fn dynamic_jacobians_match_central_differences() {
    let config = DynamicConfig::default();
    for (seed, description) in [(10, nominal()), (20, truth())] {
        check_all_jacobians(&DynamicModel::new(&description, &config).unwrap(), seed);
        check_all_jacobians(
            &DynamicCurrentModel::new(&description, &config).unwrap(),
            seed + 1,
        );
        check_all_jacobians(
            &DynamicGmModel::new(&description, &config).unwrap(),
            seed + 2,
        );
    }
}

/// The Gauss-Markov states add to the Fossen accelerations and decay with their own
/// correlation time; the rest of the derivative is the plain dynamic model's.
#[test]
fn gauss_markov_states_add_to_the_fossen_accelerations() {
    let config = DynamicConfig {
        gauss_markov: GaussMarkovConfig {
            sigma: [0.02, 0.03, 0.04, 0.005],
            tau_s: [10.0, 20.0, 40.0, 80.0],
            white_accel_psd: [1e-5, 2e-5, 3e-5, 4e-6],
        },
        ..DynamicConfig::default()
    };
    let d = truth();
    let plain = DynamicModel::new(&d, &config).unwrap();
    let gm = DynamicGmModel::new(&d, &config).unwrap();
    let mut rng = Lcg(7);
    for _ in 0..20 {
        let x = random_state::<14>(&mut rng);
        let inputs = random_inputs(&mut rng);
        let mut x10 = SVector::<f64, 10>::zeros();
        x10.fixed_rows_mut::<9>(0).copy_from(&x.fixed_rows::<9>(0));
        x10[IX_PITCH_DYNAMIC] = x[IX_PITCH_DYNAMIC_GM];
        let (f10, _) = plain.derivative(&x10, &inputs);
        let (f, _) = gm.derivative(&x, &inputs);
        for i in 0..4 {
            let a = x[IX_ACCEL_ERROR + i];
            assert!((f[4 + i] - (f10[4 + i] + a)).abs() < 1e-12, "dof {i}");
            let tau = config.gauss_markov.tau_s[i];
            assert!((f[IX_ACCEL_ERROR + i] + a / tau).abs() < 1e-15);
        }
        for i in 0..4 {
            assert_eq!(f[i], f10[i], "pose row {i}");
        }
        assert_eq!(f[IX_PITCH_DYNAMIC_GM], 0.0);
    }
    let q = gm.process_noise();
    let s0 = gm.initial_extra_sigma();
    for i in 0..4 {
        let g = &config.gauss_markov;
        assert_eq!(q[(4 + i, 4 + i)], g.white_accel_psd[i]);
        let k = IX_ACCEL_ERROR + i;
        let expected = 2.0 * g.sigma[i] * g.sigma[i] / g.tau_s[i];
        assert!((q[(k, k)] - expected).abs() < 1e-18);
        // Initialised at the stationary sigma.
        assert_eq!(s0[k], g.sigma[i]);
    }
    assert_eq!(
        q[(IX_PITCH_DYNAMIC_GM, IX_PITCH_DYNAMIC_GM)],
        config.pitch_psd
    );
    assert_eq!(gm.pitch_index(), Some(IX_PITCH_DYNAMIC_GM));
    assert!(!gm.uses_imu());
    // The plain models keep their white density.
    assert_eq!(plain.process_noise()[(4, 4)], config.accel_psd[0]);
}

#[test]
fn kinematic_bias_derivative_matches_hand_computation() {
    let model =
        KinematicBiasModel::new(&ImuConfig::default(), &KinematicConfig::default()).unwrap();
    // The gyro bias (index 8) does not enter the derivative: r drives yaw.
    let mut x = SVector::<f64, 13>::from_column_slice(&[
        1.0, 2.0, 3.0, 0.5, 1.0, 0.2, -0.1, 0.05, 0.004, 0.01, -0.02, 0.03, 0.0,
    ]);
    let inputs = Inputs {
        specific_force_body_mps2: Vector3::new(0.3, -0.1, -9.7),
        imu_valid: true,
        ..Inputs::default()
    };
    let (f, _) = model.derivative(&x, &inputs);
    let (s, c) = 0.5f64.sin_cos();
    let expected = [
        1.0 * c - 0.2 * s,
        1.0 * s + 0.2 * c,
        -0.1,
        0.05,
        0.3 - 0.01 + 0.05 * 0.2,
        -0.1 + 0.02 - 0.05 * 1.0,
        -9.7 - 0.03 + 9.81,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    for (i, e) in expected.iter().enumerate() {
        assert!((f[i] - e).abs() < 1e-12, "f[{i}] = {} expected {e}", f[i]);
    }
    // Pitched 2 deg nose up: the body velocity is rotated (the depth rate picks up
    // -sin(theta) u), yaw_dot = r / cos(theta), and gravity leaks into surge.
    let theta = 2.0f64.to_radians();
    x[IX_PITCH_KINEMATIC] = theta;
    let (f, _) = model.derivative(&x, &inputs);
    let (st, ct) = theta.sin_cos();
    let forward = ct * 1.0 + st * -0.1;
    let pitched = [
        (0, forward * c - 0.2 * s),
        (1, forward * s + 0.2 * c),
        (2, -st * 1.0 + ct * -0.1),
        (3, 0.05 / ct),
        (4, 0.3 - 0.01 - 9.81 * st + 0.05 * 0.2),
        (6, -9.7 - 0.03 + 9.81 * ct),
    ];
    for (i, e) in pitched {
        assert!(
            (f[i] - e).abs() < 1e-12,
            "pitched f[{i}] = {} expected {e}",
            f[i]
        );
    }
    // Level at rest, no bias: no acceleration.
    let plain = KinematicModel::new(&ImuConfig::default(), &KinematicConfig::default()).unwrap();
    let rest = Inputs {
        specific_force_body_mps2: Vector3::new(0.0, 0.0, -9.81),
        imu_valid: true,
        ..Inputs::default()
    };
    let (f, _) = plain.derivative(&SVector::<f64, 8>::zeros(), &rest);
    assert!(f.norm() < 1e-12);
}

#[test]
fn dynamic_derivative_matches_hand_computation_on_the_diagonal_model() {
    let d = nominal();
    let model = DynamicCurrentModel::new(&d, &DynamicConfig::default()).unwrap();
    let (yaw, u, v, w, r, cn, ce) = (0.7, 1.2, -0.3, 0.2, 0.1, 0.25, -0.15);
    let x = SVector::<f64, 12>::from_column_slice(&[
        0.0, 0.0, 10.0, yaw, u, v, w, r, 0.003, cn, ce, 0.0,
    ]);
    let tau = Vector6::new(800.0, -200.0, 150.0, 30.0, -40.0, 90.0);
    let inputs = Inputs {
        tau_body: tau,
        thrust_valid: true,
        ..Inputs::default()
    };
    let (f, _) = model.derivative(&x, &inputs);

    let m = 1862.87;
    let (a11, a22, a33, a66) = (700.0, 1200.0, 3500.0, 200.0);
    let izz = 691.23;
    let (s, c) = f64::sin_cos(yaw);
    let ur = u - (cn * c + ce * s);
    let vr = v - (-cn * s + ce * c);
    let wr = w;
    let b_minus_w = 1028.0 * 9.81 * 1.83826 - m * 9.81;
    let u_dot = (800.0 + m * v * r + a22 * vr * r - 70.0 * ur - 700.0 * ur.abs() * ur) / (m + a11);
    let v_dot = (-200.0 - m * u * r - a11 * ur * r - 70.0 * vr - 900.0 * vr.abs() * vr) / (m + a22);
    let w_dot = (150.0 - b_minus_w - 700.0 * wr - 1800.0 * wr.abs() * wr) / (m + a33);
    let r_dot = (90.0 - (a22 - a11) * ur * vr - 100.0 * r - 500.0 * r.abs() * r) / (izz + a66);
    let expected = [
        u * c - v * s,
        u * s + v * c,
        w,
        r,
        u_dot,
        v_dot,
        w_dot,
        r_dot,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    for (i, e) in expected.iter().enumerate() {
        assert!(
            (f[i] - e).abs() < 1e-12 * e.abs().max(1.0),
            "f[{i}] = {} expected {e}",
            f[i]
        );
    }
}

/// Independent 6-DOF evaluation (full matrices, p = q = 0), restricted to (u, v, w, r).
#[test]
fn dynamic_derivative_matches_six_dof_equations_on_the_full_model() {
    let d = truth();
    let model = DynamicCurrentModel::new(&d, &DynamicConfig::default()).unwrap();
    let mut rng = Lcg(99);
    for _ in 0..5 {
        let x = random_state::<12>(&mut rng);
        let inputs = random_inputs(&mut rng);
        let (f, _) = model.derivative(&x, &inputs);

        let yaw = x[3];
        let rot = nalgebra::Rotation3::from_euler_angles(0.0, 0.0, yaw);
        let current_body = rot.inverse() * Vector3::new(x[9], x[10], 0.0);
        let nu = Vector6::new(x[4], x[5], x[6], 0.0, 0.0, x[7]);
        let mut nu_r = nu;
        nu_r[0] -= current_body.x;
        nu_r[1] -= current_body.y;
        let kirchhoff = |m: &Matrix6<f64>, n: &Vector6<f64>| {
            let b = m * n;
            let (v1, w1) = (n.fixed_rows::<3>(0), n.fixed_rows::<3>(3));
            let (b1, b2) = (b.fixed_rows::<3>(0), b.fixed_rows::<3>(3));
            let top = w1.cross(&b1);
            let bottom = v1.cross(&b1) + w1.cross(&b2);
            Vector6::new(top.x, top.y, top.z, bottom.x, bottom.y, bottom.z)
        };
        let rhs = inputs.tau_body
            - kirchhoff(&d.mass_matrix_rigid_body(), &nu)
            - kirchhoff(&d.added_mass(), &nu_r)
            + d.hydrodynamics.damping_force(&nu_r)
            - d.restoring_force(&nalgebra::UnitQuaternion::identity());
        let idx = [0, 1, 2, 5];
        let m = d.mass_matrix();
        let m4 = SMatrix::<f64, 4, 4>::from_fn(|i, j| m[(idx[i], idx[j])]);
        let rhs4 = nalgebra::Vector4::from_fn(|i, _| rhs[idx[i]]);
        let acc = m4.lu().solve(&rhs4).unwrap();
        for i in 0..4 {
            assert!(
                (f[4 + i] - acc[i]).abs() < 1e-10 * acc[i].abs().max(1.0),
                "acc[{i}] {} vs {}",
                f[4 + i],
                acc[i]
            );
        }
    }
}

#[test]
fn at_rest_without_thrust_only_buoyancy_accelerates_upward() {
    let d = nominal();
    let model = DynamicModel::new(&d, &DynamicConfig::default()).unwrap();
    let x = SVector::<f64, 10>::zeros();
    let (f, _) = model.derivative(&x, &Inputs::default());
    let net = d.net_buoyancy_n();
    assert!(net > 0.0, "RexROV floats slightly");
    let expected_w_dot = -net / (1862.87 + 3500.0);
    assert!(
        (f[6] - expected_w_dot).abs() < 1e-12,
        "w_dot {} vs {expected_w_dot}",
        f[6]
    );
    assert!(
        f[6] < 0.0,
        "positive buoyancy accelerates toward negative z (up)"
    );
    for i in [0, 1, 2, 3, 4, 5, 7, 8, 9] {
        assert!(f[i].abs() < 1e-12, "f[{i}] = {}", f[i]);
    }
    // Thrust is ignored when no thruster state was received.
    let stale = Inputs {
        tau_body: Vector6::repeat(1000.0),
        thrust_valid: false,
        ..Inputs::default()
    };
    assert_eq!(model.derivative(&x, &stale).0, f);
}

#[test]
fn steady_surge_at_the_root_of_the_damping_balance() {
    let model = DynamicModel::new(&nominal(), &DynamicConfig::default()).unwrap();
    for thrust in [100.0, 800.0, 2500.0] {
        // -70 u - 700 u^2 + T = 0 for u > 0.
        let u = (-70.0 + (70.0f64 * 70.0 + 4.0 * 700.0 * thrust).sqrt()) / (2.0 * 700.0);
        let mut x = SVector::<f64, 10>::zeros();
        x[3] = 1.0;
        x[4] = u;
        let inputs = Inputs {
            tau_body: Vector6::new(thrust, 0.0, 0.0, 0.0, 0.0, 0.0),
            thrust_valid: true,
            ..Inputs::default()
        };
        let (f, _) = model.derivative(&x, &inputs);
        assert!(f[4].abs() < 1e-12, "u_dot {} at u {u}", f[4]);
        let mut slower = x;
        slower[4] = 0.9 * u;
        let below = model.derivative(&slower, &inputs).0[4];
        assert!(below > 0.0, "slower than steady state accelerates");
    }
}

#[test]
fn set_hydrodynamics_matches_a_fresh_model_and_rejects_bad_inertia() {
    let config = DynamicConfig::default();
    let mut model = DynamicCurrentModel::new(&nominal(), &config).unwrap();
    let t = truth();
    model.set_hydrodynamics(&t.hydrodynamics).unwrap();
    let mut fresh_desc = nominal();
    fresh_desc.hydrodynamics = t.hydrodynamics.clone();
    let fresh = DynamicCurrentModel::new(&fresh_desc, &config).unwrap();
    let mut rng = Lcg(5);
    let x = random_state::<12>(&mut rng);
    let inputs = random_inputs(&mut rng);
    let (fa, ja) = model.derivative(&x, &inputs);
    let (fb, jb) = fresh.derivative(&x, &inputs);
    assert!((fa - fb).norm() < 1e-12 && (ja - jb).norm() < 1e-12);

    let before = model.derivative(&x, &inputs);
    let mut bad = t.hydrodynamics.clone();
    bad.added_mass[0][0] = -1e6;
    assert_eq!(
        model.set_hydrodynamics(&bad),
        Err(ModelError::MassMatrixNotPositiveDefinite)
    );
    bad.added_mass[0][0] = f64::NAN;
    assert!(model.set_hydrodynamics(&bad).is_err());
    assert_eq!(
        model.derivative(&x, &inputs),
        before,
        "old coefficients stay in force"
    );
    assert_eq!(model.hydrodynamics(), &t.hydrodynamics);
}

#[test]
fn generalized_thrust_matches_a_hand_computed_case() {
    let d = nominal();
    // Thruster 4: position (-0.412125, -0.505415, -0.129), direction (s, -s, 0), s = 1/sqrt 2.
    // Thruster 0: position (-0.890895, -0.334385, -0.528822),
    //             direction (0.159742551440, 0.213609991923, -0.963770246796).
    let mut commands = [0.0; 8];
    commands[4] = 1000.0; // 0.00031 * 1000^2 = 310 N
    commands[0] = -500.0; // -0.00031 * 500^2 = -77.5 N
    let tau = generalized_thrust(&d, &commands);

    let s = std::f64::consts::FRAC_1_SQRT_2;
    let t4 = 310.0;
    let (px, py, pz) = (-0.412125, -0.505415, -0.129);
    let (dx, dy, dz) = (s, -s, 0.0);
    let mut expected = [
        t4 * dx,
        t4 * dy,
        t4 * dz,
        t4 * (py * dz - pz * dy),
        t4 * (pz * dx - px * dz),
        t4 * (px * dy - py * dx),
    ];
    let t0 = -77.5;
    let (px, py, pz) = (-0.890895, -0.334385, -0.528822);
    let (dx, dy, dz) = (0.159742551440, 0.213609991923, -0.963770246796);
    let e0 = [
        dx,
        dy,
        dz,
        py * dz - pz * dy,
        pz * dx - px * dz,
        px * dy - py * dx,
    ];
    for (e, a) in expected.iter_mut().zip(e0) {
        *e += t0 * a;
    }
    for i in 0..6 {
        assert!(
            (tau[i] - expected[i]).abs() < 1e-9,
            "tau[{i}] {} vs {}",
            tau[i],
            expected[i]
        );
    }
    // Same as the allocation matrix route.
    let thrusts = nalgebra::DVector::from_iterator(
        8,
        commands.iter().map(|&x| d.thrusters.thrust_from_command(x)),
    );
    let via_matrix = d.allocation_matrix() * thrusts;
    assert!((tau - via_matrix).norm() < 1e-9);
    // Saturation at max thrust, and non-finite commands ignored.
    let mut big = [0.0; 8];
    big[4] = 1e5;
    big[5] = f64::NAN;
    let tau_big = generalized_thrust(&d, &big);
    assert!((tau_big[0] - 2000.0 * s).abs() < 1e-6);
}

#[test]
fn process_noise_comes_from_the_sensor_figures() {
    let imu = ImuConfig::default();
    let config = KinematicConfig::default();
    let model = KinematicBiasModel::new(&imu, &config).unwrap();
    let q = model.process_noise();
    let accel = 0.004f64.powi(2) + config.model_error_accel_psd;
    assert!((q[(4, 4)] - accel).abs() < 1e-15);
    assert!((q[(IX_BIAS_X, IX_BIAS_X)] - 0.006f64.powi(2)).abs() < 1e-15);
    assert_eq!(q, q.transpose());
    let s0 = model.initial_extra_sigma();
    assert!(s0[IX_BIAS_X] > 0.196 && s0[IX_BIAS_X] < 0.25 && s0[7] == 0.0);

    // Gyro z bias: random walk 3.8785e-5 rad/s^2/sqrt(Hz); initial sigma from the 0.0087
    // rad/s turn-on bias and the 1000 s Gauss-Markov part (3.8785e-5 * sqrt(500)).
    let gyro_q = 3.8785e-5f64.powi(2);
    let gyro_s0 = (0.0087f64.powi(2) + gyro_q * 500.0).sqrt();
    let g = crate::layout::IX_GYRO_BIAS_Z;
    assert_eq!(model.gyro_bias_index(), Some(g));
    assert!((q[(g, g)] - gyro_q).abs() < 1e-20);
    assert!((s0[g] - gyro_s0).abs() < 1e-15);

    let dynamic = DynamicCurrentModel::new(&nominal(), &DynamicConfig::default()).unwrap();
    let q = dynamic.process_noise();
    assert_eq!(q[(IX_CURRENT_E, IX_CURRENT_E)], 1e-5);
    assert_eq!(q[(4, 4)], 5e-3);
    assert!((q[(g, g)] - gyro_q).abs() < 1e-20);
    let s0 = dynamic.initial_extra_sigma();
    assert_eq!(s0[IX_CURRENT_N], 0.3);
    assert!((s0[g] - gyro_s0).abs() < 1e-15);
    let still = DynamicModel::new(&nominal(), &DynamicConfig::default()).unwrap();
    assert_eq!(still.gyro_bias_index(), Some(g));
    assert!((still.initial_extra_sigma()[g] - gyro_s0).abs() < 1e-15);
    // The plain kinematic model has no bias states: the gyro measures r alone there.
    let plain = KinematicModel::new(&imu, &config).unwrap();
    assert_eq!(plain.gyro_bias_index(), None);
}

#[test]
fn configs_reject_unknown_fields_and_fill_defaults() {
    let partial: KinematicConfig = toml::from_str("gravity_mps2 = 9.8").unwrap();
    assert_eq!(partial.gravity_mps2, 9.8);
    assert_eq!(
        partial.yaw_accel_psd,
        KinematicConfig::default().yaw_accel_psd
    );
    assert!(toml::from_str::<KinematicConfig>("gravity = 9.8").is_err());
    let dynamic: DynamicConfig = toml::from_str("accel_psd = [1e-3, 1e-3, 2e-3, 1e-4]").unwrap();
    assert_eq!(dynamic.current_psd, 1e-5);
    assert!(toml::from_str::<DynamicConfig>("current = 1").is_err());
    let bad = DynamicConfig {
        accel_psd: [1e-3, -1.0, 0.0, 0.0],
        ..DynamicConfig::default()
    };
    let err = DynamicModel::new(&nominal(), &bad).unwrap_err();
    assert!(err.to_string().contains("accel_psd[1]"), "{err}");
    let gm: DynamicConfig = toml::from_str("[gauss_markov]\ntau_s = [5.0, 5.0, 5.0, 5.0]").unwrap();
    assert_eq!(gm.gauss_markov.sigma, GaussMarkovConfig::default().sigma);
    assert!(toml::from_str::<DynamicConfig>("[gauss_markov]\ntau = 5.0").is_err());
    for (field, config) in [
        (
            "gauss_markov.tau_s[2]",
            GaussMarkovConfig {
                tau_s: [1.0, 1.0, 0.0, 1.0],
                ..GaussMarkovConfig::default()
            },
        ),
        (
            "gauss_markov.sigma[3]",
            GaussMarkovConfig {
                sigma: [0.1, 0.1, 0.1, f64::NAN],
                ..GaussMarkovConfig::default()
            },
        ),
        (
            "gauss_markov.white_accel_psd[0]",
            GaussMarkovConfig {
                white_accel_psd: [-1.0, 0.0, 0.0, 0.0],
                ..GaussMarkovConfig::default()
            },
        ),
    ] {
        let bad = DynamicConfig {
            gauss_markov: config,
            ..DynamicConfig::default()
        };
        let err = DynamicGmModel::new(&nominal(), &bad).unwrap_err();
        assert!(err.to_string().contains(field), "{err}");
    }
}

#[test]
fn ins_jacobians_match_central_differences() {
    let imu = ImuConfig::default();
    let model = InsModel::new(&imu, &KinematicConfig::default()).unwrap();
    check_all_jacobians(&model, 4);
    // With roll and pitch rates too (the shared inputs drive the gyro z only), and an
    // accelerometer-bias Gauss-Markov model.
    let gm = InsModel::new(
        &imu,
        &KinematicConfig {
            bias_correlation_time_s: Some(300.0),
            ..KinematicConfig::default()
        },
    )
    .unwrap();
    let mut rng = Lcg(5);
    for trial in 0..25 {
        let x = random_state::<16>(&mut rng);
        let mut inputs = random_inputs(&mut rng);
        inputs.angular_rate_body_radps.x = rng.uniform(-0.2, 0.2);
        inputs.angular_rate_body_radps.y = rng.uniform(-0.2, 0.2);
        inputs.imu_valid = trial % 5 != 4;
        check_jacobian(&gm, &x, &inputs);
    }
}

#[test]
fn ins_derivative_matches_hand_computation() {
    let imu = ImuConfig::default();
    let model = InsModel::new(&imu, &KinematicConfig::default()).unwrap();
    let g = 9.81;
    // At rest, rolled and pitched, with biases: the accelerometer reads -R^T g + b, and
    // the model sees no acceleration and no attitude change.
    let (phi, theta) = (0.05f64, -0.03f64);
    let b = Vector3::new(0.02, -0.01, 0.03);
    let mut x = SVector::<f64, 16>::zeros();
    x[IX_ROLL_INS] = phi;
    x[IX_PITCH_INS] = theta;
    x[IX_BIAS_X] = b.x;
    x[IX_BIAS_Y] = b.y;
    x[IX_BIAS_Z] = b.z;
    x[IX_GYRO_BIAS_X] = 0.001;
    x[IX_GYRO_BIAS_Y] = -0.002;
    let gravity_body = Vector3::new(
        -g * theta.sin(),
        g * theta.cos() * phi.sin(),
        g * theta.cos() * phi.cos(),
    );
    let at_rest = Inputs {
        specific_force_body_mps2: -gravity_body + b,
        angular_rate_body_radps: Vector3::new(0.001, -0.002, 0.0),
        imu_valid: true,
        ..Inputs::default()
    };
    let (f, _) = model.derivative(&x, &at_rest);
    assert!(f.norm() < 1e-12, "{f:?}");

    // Level, surging at 1 m/s and pitched nose up by theta: the vehicle climbs at
    // sin(theta) and moves north at cos(theta); a pure roll rate p rolls it at p.
    let mut x = SVector::<f64, 16>::zeros();
    x[IX_U] = 1.0;
    x[IX_PITCH_INS] = 0.1;
    let inputs = Inputs {
        angular_rate_body_radps: Vector3::new(0.02, 0.0, 0.0),
        ..at_rest
    };
    let (f, _) = model.derivative(&x, &inputs);
    assert!((f[IX_NORTH] - 0.1f64.cos()).abs() < 1e-12);
    assert!((f[IX_DOWN] + 0.1f64.sin()).abs() < 1e-12);
    assert!((f[IX_ROLL_INS] - 0.02).abs() < 1e-12);
    assert_eq!(f[IX_PITCH_INS], 0.0);
    // A yaw rate while pitched: yaw turns at r / cos(theta), and pitch does not move.
    x[IX_R] = 0.1;
    let (f, _) = model.derivative(&x, &Inputs::default());
    assert!((f[IX_YAW] - 0.1 / 0.1f64.cos()).abs() < 1e-12);
    assert_eq!(f[IX_PITCH_INS], 0.0);
}

#[test]
fn ins_noise_is_the_imus() {
    let imu = ImuConfig::default();
    let config = KinematicConfig::default();
    let model = InsModel::new(&imu, &config).unwrap();
    let q = model.process_noise();
    // Velocities: the accelerometer's density alone; roll and pitch: the gyro's.
    for i in [IX_U, IX_V, IX_W] {
        assert_eq!(q[(i, i)], 0.004f64.powi(2));
    }
    for i in [IX_ROLL_INS, IX_PITCH_INS] {
        assert_eq!(q[(i, i)], 0.000_339_4f64.powi(2));
    }
    for i in [
        crate::layout::IX_GYRO_BIAS_Z,
        IX_GYRO_BIAS_X,
        IX_GYRO_BIAS_Y,
    ] {
        assert_eq!(q[(i, i)], 3.8785e-5f64.powi(2));
    }
    assert_eq!(q[(IX_BIAS_Y, IX_BIAS_Y)], 0.006f64.powi(2));
    for i in [IX_NORTH, IX_EAST, IX_DOWN, IX_YAW] {
        assert_eq!(q[(i, i)], 0.0);
    }
    assert_eq!(q, SMatrix::from_diagonal(&q.diagonal()));
    // The gyro z is its measurement at the IMU's per-sample noise.
    let sigma = model.gyro_measurement_sigma().unwrap();
    assert!((sigma - 0.000_339_4 * 50f64.sqrt()).abs() < 1e-15);
    assert_eq!(model.pitch_index(), Some(IX_PITCH_INS));
    let s0 = model.initial_extra_sigma();
    assert_eq!(s0[IX_ROLL_INS], 0.035);
    assert!(s0[IX_GYRO_BIAS_X] > 0.0087 && s0[IX_BIAS_Z] > 0.196);
    assert_eq!(s0[IX_U], 0.0);

    // Its own settings, under `ins`, name the bad key.
    let parsed: KinematicConfig = toml::from_str("[ins]\nposition_psd = 1e-6").unwrap();
    assert_eq!(parsed.ins.position_psd, 1e-6);
    assert_eq!(parsed.ins.initial_tilt_sigma_rad, 0.035);
    assert!(toml::from_str::<KinematicConfig>("[ins]\nposition = 1e-6").is_err());
    let bad = KinematicConfig {
        ins: InsConfig {
            yaw_psd: -1.0,
            ..InsConfig::default()
        },
        ..config
    };
    let err = InsModel::new(&imu, &bad).unwrap_err();
    assert!(err.to_string().contains("ins.yaw_psd"), "{err}");
}
