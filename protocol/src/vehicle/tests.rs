//! Unit tests of the vehicle description: shipped files, conversions, every error kind.

use super::*;

const TRUTH_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../deploy/vehicles/rexrov.toml"
);
const NOMINAL_PATH: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../deploy/vehicles/rexrov-nominal.toml"
);

fn truth() -> VehicleDescription {
    VehicleDescription::load(TRUTH_PATH).expect("shipped rexrov.toml loads")
}

fn truth_text() -> String {
    std::fs::read_to_string(TRUTH_PATH).unwrap()
}

/// Replaces exactly one occurrence of `from` in the shipped truth file.
fn edited(from: &str, to: &str) -> String {
    let text = truth_text();
    assert_eq!(
        text.matches(from).count(),
        1,
        "pattern {from:?} must be unique"
    );
    text.replace(from, to)
}

fn invalid(text: &str) -> (String, String) {
    match VehicleDescription::from_toml_str(text) {
        Err(VehicleError::Invalid { key, message }) => (key, message),
        other => panic!("expected a validation error, got {other:?}"),
    }
}

#[test]
fn shipped_truth_file_parses_with_the_reference_numbers() {
    let d = truth();
    assert_eq!(d.name, "rexrov");
    assert_eq!(d.rigid_body.mass_kg, 1862.87);
    assert_eq!(d.thrusters.len(), 8);
    assert!((d.weight_n() - 18274.7547).abs() < 1e-3);
    assert!((d.buoyancy_n() - 18538.3).abs() < 0.05);
    assert!((d.net_buoyancy_n() - 263.5).abs() < 0.05);
    assert_eq!(d.hydrodynamics.linear_damping[2], -728.4);
    assert_eq!(d.hydrodynamics.added_mass[2][2], 3659.9);
    // symmetrised
    let a = d.added_mass();
    assert!((a[(2, 5)] - 10.7745).abs() < 1e-12);
    assert_eq!(a, a.transpose());
    assert!((d.thrusters.max_command() - 2540.0).abs() < 1.0);
}

#[test]
fn shipped_nominal_file_parses_and_differs_only_in_hydrodynamics() {
    let n = VehicleDescription::load(NOMINAL_PATH).unwrap();
    let t = truth();
    assert_eq!(n.rigid_body, t.rigid_body);
    assert_eq!(n.thrusters, t.thrusters);
    let diag: Vec<f64> = (0..6).map(|i| n.hydrodynamics.added_mass[i][i]).collect();
    assert_eq!(diag, [700.0, 1200.0, 3500.0, 500.0, 800.0, 200.0]);
    assert_eq!(
        n.hydrodynamics.linear_damping,
        [-70.0, -70.0, -700.0, -200.0, -300.0, -100.0]
    );
    assert_eq!(
        n.hydrodynamics.quadratic_damping,
        [-700.0, -900.0, -1800.0, -600.0, -700.0, -500.0]
    );
    assert_eq!(n.added_mass().sum() - n.added_mass().trace(), 0.0);
}

#[test]
fn toml_round_trip_preserves_the_description() {
    let d = truth();
    let text = d.to_toml_string().unwrap();
    assert_eq!(VehicleDescription::from_toml_str(&text).unwrap(), d);
}

#[test]
fn thruster_conversion_from_the_z_up_frame() {
    // Thruster 0 in the z-up frame: rpy (0, -74.53, -53.21) deg at (-0.890895, 0.334385, 0.528822).
    let (pitch, yaw) = ((-74.53_f64).to_radians(), (-53.21_f64).to_radians());
    let d_zup = Vector3::new(
        pitch.cos() * yaw.cos(),
        pitch.cos() * yaw.sin(),
        -pitch.sin(),
    );
    let unit = &truth().thrusters.units[0];
    let d = Vector3::from(unit.direction_body);
    assert!((d - Vector3::new(d_zup.x, -d_zup.y, -d_zup.z)).norm() < 1e-11);
    assert_eq!(unit.position_body_m, [-0.890895, -0.334385, -0.528822]);
    // Vertical thrusters push up (negative z in SNAME), the horizontal ones are level.
    for (i, u) in truth().thrusters.units.iter().enumerate() {
        if i < 4 {
            assert!(u.direction_body[2] < -0.96);
        } else {
            assert_eq!(u.direction_body[2], 0.0);
        }
    }
}

#[test]
fn allocation_matrix_columns_are_force_and_moment_of_unit_thrust() {
    let d = truth();
    let b = d.allocation_matrix();
    assert_eq!(b.shape(), (6, 8));
    let unit = &d.thrusters.units[5];
    let r = Vector3::from(unit.position_body_m);
    let f = Vector3::from(unit.direction_body);
    let m = r.cross(&f);
    let expected = [f.x, f.y, f.z, m.x, m.y, m.z];
    for (row, e) in expected.iter().enumerate() {
        assert!((b[(row, 5)] - e).abs() < 1e-15);
    }
    // Thruster 5 (rear starboard, pointing forward-starboard): m_z = x f_y - y f_x
    // = -0.412125 * 0.70711 - 0.505415 * 0.70711 = -0.64880.
    assert!((b[(5, 5)] + 0.648_799_5).abs() < 1e-6);
    // RexROV is fully actuated: the 6 x 8 matrix has rank 6.
    assert_eq!(b.clone().svd(false, false).rank(1e-9), 6);
}

#[test]
fn basic_thruster_model_and_its_inverse() {
    let t = truth().thrusters;
    assert!((t.thrust_from_command(1000.0) - 310.0).abs() < 1e-9);
    assert!((t.thrust_from_command(-1000.0) + 310.0).abs() < 1e-9);
    assert_eq!(t.thrust_from_command(0.0), 0.0);
    for thrust in [-2000.0, -12.5, 0.0, 3.0, 777.0, 2000.0] {
        let x = t.command_for_thrust(thrust);
        assert!((t.thrust_from_command(x) - thrust).abs() < 1e-9 * (1.0 + thrust.abs()));
    }
    assert!((t.command_for_thrust(2000.0) - (2000.0_f64 / 0.00031).sqrt()).abs() < 1e-9);
}

#[test]
fn rigid_body_mass_matrix_with_offset_cg_follows_fossen() {
    let mut rb = truth().rigid_body;
    rb.cg_body_m = [0.1, -0.2, 0.3];
    let m = rb.mass_kg;
    let mrb = rb.mass_matrix();
    assert_eq!(mrb, mrb.transpose());
    // -m S(r_g): row 0 col 4 = -m * (-z_g)... S(r)[0][1] = -z, so -m S(r)[0][1] = m z.
    assert!((mrb[(0, 4)] - m * 0.3).abs() < 1e-9);
    assert!((mrb[(0, 0)] - m).abs() < 1e-12);
    // Parallel axis: I_o,xx = I_g,xx + m (y^2 + z^2).
    assert!((mrb[(3, 3)] - (525.39 + m * (0.04 + 0.09))).abs() < 1e-9);
    assert!(mrb.cholesky().is_some());
    // CG at the origin: block diagonal.
    let plain = truth().mass_matrix_rigid_body();
    assert_eq!(plain.fixed_view::<3, 3>(0, 3).norm(), 0.0);
}

#[test]
fn restoring_force_level_and_pitched() {
    let d = truth();
    let level = d.restoring_force(&UnitQuaternion::identity());
    // Level: net upward force (g on the left-hand side is +(B - W) in z), no moment.
    assert!((level[2] - d.net_buoyancy_n()).abs() < 1e-9);
    assert!(level.fixed_rows::<3>(3).norm() < 1e-12);
    // Pitched nose up by 0.1 rad: CB above CG gives a moment that pitches it back
    // (the applied moment -g[4] is negative, nose down), magnitude z_b B sin(theta).
    let q = UnitQuaternion::from_euler_angles(0.0, 0.1, 0.0);
    let g = d.restoring_force(&q);
    let expected = 0.3 * d.buoyancy_n() * 0.1_f64.sin();
    assert!((g[4] - expected).abs() < 1e-9, "{}", g[4]);
}

#[test]
fn damping_force_opposes_motion() {
    let h = truth().hydrodynamics;
    let f = h.damping_force(&Vector6::new(1.0, -0.5, 0.0, 0.0, 0.0, 0.2));
    assert!((f[0] - (-74.82 - 748.22)).abs() < 1e-9);
    assert!((f[1] - (69.48 * 0.5 + 992.53 * 0.25)).abs() < 1e-9);
    assert!((f[5] - (-105.0 * 0.2 - 523.27 * 0.04)).abs() < 1e-9);
}

#[test]
fn syntax_error_is_a_parse_error_with_line() {
    let err = VehicleDescription::from_toml_str("name = \"x\"\n[rigid_body\n").unwrap_err();
    assert!(matches!(err, VehicleError::Parse { .. }), "{err}");
    assert!(err.to_string().contains("line 2"), "{err}");
}

#[test]
fn unknown_key_is_a_parse_error_naming_the_key() {
    let text = edited("mass_kg = 1862.87", "mass_kg = 1862.87\nmass_lb = 4107.0");
    let err = VehicleDescription::from_toml_str(&text).unwrap_err();
    assert!(matches!(err, VehicleError::Parse { .. }));
    let msg = err.to_string();
    assert!(msg.contains("mass_lb"), "{msg}");
    assert!(msg.contains("line 15"), "{msg}");
}

#[test]
fn missing_key_and_wrong_type_are_parse_errors() {
    let err = VehicleDescription::from_toml_str(&edited("volume_m3 = 1.83826\n", "")).unwrap_err();
    assert!(err.to_string().contains("volume_m3"), "{err}");
    let err =
        VehicleDescription::from_toml_str(&edited("volume_m3 = 1.83826", "volume_m3 = \"big\""))
            .unwrap_err();
    assert!(matches!(err, VehicleError::Parse { .. }), "{err}");
}

#[test]
fn io_error_names_the_path() {
    let err = VehicleDescription::load("/nonexistent/vehicle.toml").unwrap_err();
    assert!(matches!(err, VehicleError::Io { .. }));
    assert!(err.to_string().contains("/nonexistent/vehicle.toml"));
}

#[test]
fn positive_damping_is_rejected_naming_the_key() {
    let text = edited("-728.4", "5.0");
    let err = VehicleDescription::from_toml_str(&text).unwrap_err();
    assert_eq!(
        err.to_string(),
        "hydrodynamics.linear_damping[2] must be <= 0 (damping opposes motion), got 5"
    );
    let (key, _) = invalid(&edited("-523.27]", "0.1]"));
    assert_eq!(key, "hydrodynamics.quadratic_damping[5]");
}

#[test]
fn non_positive_mass_is_rejected() {
    let (key, message) = invalid(&edited("mass_kg = 1862.87", "mass_kg = 0.0"));
    assert_eq!(key, "rigid_body.mass_kg");
    assert_eq!(message, "must be > 0, got 0");
}

#[test]
fn non_finite_numbers_are_rejected() {
    let (key, message) = invalid(&edited(
        "cb_body_m = [0.0, 0.0, -0.3]",
        "cb_body_m = [0.0, nan, -0.3]",
    ));
    assert_eq!(key, "rigid_body.cb_body_m[1]");
    assert!(message.contains("finite"));
    let (key, _) = invalid(&edited("[-1.44, 794.20, 2.6]", "[-1.44, inf, 2.6]"));
    assert_eq!(key, "rigid_body.inertia_cg_kgm2[1][1]");
}

#[test]
fn asymmetric_inertia_is_rejected() {
    let (key, message) = invalid(&edited("[-1.44, 794.20, 2.6]", "[-1.44, 794.20, 20.6]"));
    assert_eq!(key, "rigid_body.inertia_cg_kgm2[1][2]");
    assert!(message.contains("symmetric"), "{message}");
}

#[test]
fn indefinite_or_unphysical_inertia_is_rejected() {
    let (key, message) = invalid(&edited(
        "[525.39, -1.44, -33.41]",
        "[-525.39, -1.44, -33.41]",
    ));
    assert_eq!(key, "rigid_body.inertia_cg_kgm2");
    assert!(message.contains("positive definite"), "{message}");
    let (key, message) = invalid(&edited(
        "[525.39, -1.44, -33.41]",
        "[5250.39, -1.44, -33.41]",
    ));
    assert_eq!(key, "rigid_body.inertia_cg_kgm2");
    assert!(message.contains("not a physical inertia"), "{message}");
}

#[test]
fn asymmetric_or_indefinite_added_mass_is_rejected() {
    let (key, _) = invalid(&edited("51.29, 409.44", "51.29, 509.44"));
    assert_eq!(key, "hydrodynamics.added_mass[1][3]");
    // Coupling so large the matrix is indefinite: Y_v_dot K_p_dot < coupling^2.
    let text =
        edited("51.29, 409.44", "51.29, 4090.44").replace("409.44, 6.1112", "4090.44, 6.1112");
    let (key, message) = invalid(&text);
    assert_eq!(key, "hydrodynamics.added_mass");
    assert!(message.contains("semi-definite"), "{message}");
}

#[test]
fn bad_thrusters_are_rejected() {
    let (key, message) = invalid(&edited(
        "direction_body = [0.707106781187, 0.707106781187, 0.0]",
        "direction_body = [0.7, 0.7, 0.0]",
    ));
    assert_eq!(key, "thrusters.units[5].direction_body");
    assert!(message.contains("unit vector"), "{message}");

    let mut d = truth();
    d.thrusters.units.clear();
    let err = d.validate().unwrap_err();
    assert_eq!(
        err.to_string(),
        "thrusters.units must list 1 to 16 thrusters, got 0"
    );
    let unit = truth().thrusters.units[0].clone();
    d.thrusters.units = vec![unit; 17];
    assert!(d.validate().unwrap_err().to_string().contains("got 17"));

    let (key, _) = invalid(&edited("basic_gain = 0.00031", "basic_gain = -0.00031"));
    assert_eq!(key, "thrusters.basic_gain");
    let (key, _) = invalid(&edited(
        "rotor_time_constant_s = 0.05",
        "rotor_time_constant_s = -0.05",
    ));
    assert_eq!(key, "thrusters.rotor_time_constant_s");
}

#[test]
fn empty_name_is_rejected() {
    let (key, _) = invalid(&edited("name = \"rexrov\"", "name = \" \""));
    assert_eq!(key, "name");
}
