//! Synthetic data with known coefficients: the accelerations come from the estimator's own
//! `DynamicModel` (not from the regressor), so these tests also check the regression
//! against the model the coefficients are handed to.

use nalgebra::{SVector, Vector6};
use shoal_protocol::{CoefficientStatus, VehicleDescription};

use super::refit::noise_power_given_residual;
use super::*;
use crate::layout::{IX_R, IX_U, IX_V, IX_W};
use crate::{DynamicConfig, DynamicModel, Inputs, ProcessModel};

/// xorshift64*: deterministic numbers in [-1, 1] without a rand dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let x = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
        (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

fn truth() -> VehicleDescription {
    VehicleDescription::builtin_or_file("rexrov").unwrap()
}

/// The truth with its identified entries scaled (the surge-sway coupling `X_vdot` moved by
/// 40 kg, six times its true size, and the sway-yaw coupling `Y_rdot` by 80 kg m): the other
/// off-diagonals are the truth's, so the held part of the model is exact.
fn perturbed(desc: &VehicleDescription, factor: f64) -> VehicleDescription {
    let mut d = desc.clone();
    let h = &mut d.hydrodynamics;
    for (k, i) in [0usize, 1, 2, 5].into_iter().enumerate() {
        let f = if k % 2 == 0 { factor } else { 2.0 - factor };
        h.added_mass[i][i] *= f;
        h.linear_damping[i] *= 2.0 - f;
        h.quadratic_damping[i] *= f;
    }
    let uv = h.added_mass[0][1] + 40.0 * (factor - 1.0).signum();
    h.added_mass[0][1] = uv;
    h.added_mass[1][0] = uv;
    let vr = h.added_mass[1][5] + 80.0 * (factor - 1.0).signum();
    h.added_mass[1][5] = vr;
    h.added_mass[5][1] = vr;
    d
}

/// Exact samples: random velocity and thrust, acceleration from `DynamicModel`.
fn exact_sample(model: &DynamicModel, rng: &mut Rng, excite: bool) -> Sample {
    let (nu, tau) = if excite {
        (
            [
                0.3 + 0.7 * rng.next(),
                0.4 * rng.next(),
                0.25 * rng.next(),
                0.25 * rng.next(),
            ],
            [
                800.0 * rng.next(),
                800.0 * rng.next(),
                600.0 * rng.next(),
                300.0 * rng.next(),
            ],
        )
    } else {
        ([0.0; 4], [0.0; 4])
    };
    let mut x = SVector::<f64, { DynamicModel::N }>::zeros();
    x[IX_U] = nu[0];
    x[IX_V] = nu[1];
    x[IX_W] = nu[2];
    x[IX_R] = nu[3];
    let inputs = Inputs {
        tau_body: Vector6::new(tau[0], tau[1], tau[2], 0.0, 0.0, tau[3]),
        thrust_valid: true,
        ..Inputs::default()
    };
    let (f, _) = model.derivative(&x, &inputs);
    Sample {
        nu,
        acc: [f[IX_U], f[IX_V], f[IX_W], f[IX_R]],
        tau,
        ..Sample::default()
    }
}

fn feed(ident: &mut Identifier, model: &DynamicModel, seconds: u64, excite: bool) -> IdentUpdate {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut last = None;
    for k in 0..seconds * 2 {
        let stamp_ns = k * 500_000_000;
        ident.observe_sample(stamp_ns, &exact_sample(model, &mut rng, excite));
        if let Some(u) = ident.refit_if_due(stamp_ns) {
            last = Some(u);
        }
    }
    last.unwrap()
}

#[test]
fn noise_free_data_recovers_the_true_coefficients_exactly() {
    let truth = truth();
    let model = DynamicModel::new(&truth, &DynamicConfig::default()).unwrap();
    let prior = perturbed(&truth, 1.3);
    let mut ident = Identifier::new(&prior, IdentConfig::default()).unwrap();
    feed(&mut ident, &model, 200, true);
    let want = regressor::params_of(&truth);
    for (c, w) in ident.coefficients().iter().zip(want) {
        assert_eq!(c.status, CoefficientStatus::Identified, "{}", c.name);
        assert!(
            (c.value - w).abs() <= 1e-7 * w.abs().max(1.0),
            "{}: {} vs {}",
            c.name,
            c.value,
            w
        );
    }
    // Adopted step by step (rate limit), reaching the truth in force too.
    assert!(ident.stats().adoptions >= 1);
    let h = ident.hydrodynamics_in_force();
    assert!(
        (h.added_mass[0][0] - 779.79).abs() < 1e-4,
        "{}",
        h.added_mass[0][0]
    );
    assert!((h.quadratic_damping[5] - -523.27).abs() < 1e-4);
    // The surge-sway coupling, 40 kg off in the prior, symmetric in force.
    assert!(
        (h.added_mass[0][1] - -6.8773).abs() < 1e-4,
        "{}",
        h.added_mass[0][1]
    );
    assert_eq!(h.added_mass[0][1], h.added_mass[1][0]);
    // Untouched entries stay those of the prior.
    assert_eq!(h.added_mass[0][2], prior.hydrodynamics.added_mass[0][2]);
    assert_eq!(h.linear_damping[3], prior.hydrodynamics.linear_damping[3]);
}

#[test]
fn without_excitation_everything_but_the_heave_bias_is_held() {
    let truth = truth();
    let model = DynamicModel::new(&truth, &DynamicConfig::default()).unwrap();
    let prior = perturbed(&truth, 1.3);
    let mut ident = Identifier::new(&prior, IdentConfig::default()).unwrap();
    // Zero velocity and thrust: the vehicle rises under its net buoyancy (w_dot != 0 but
    // w = 0), which excites only the heave added mass and the heave bias.
    let u = feed(&mut ident, &model, 100, false);
    for (j, c) in ident.coefficients().iter().enumerate() {
        if j == IX_HEAVE_BIAS || j == 2 {
            continue;
        }
        assert_eq!(c.status, CoefficientStatus::NotExcited, "{}", c.name);
        assert_eq!(c.value, c.nominal, "{} drifted", c.name);
        assert_eq!(c.in_force, c.nominal, "{} drifted in force", c.name);
    }
    assert_eq!(
        u.hydrodynamics.linear_damping,
        prior.hydrodynamics.linear_damping
    );
}

#[test]
fn an_unphysical_truth_is_clamped_to_the_sign_bound() {
    let mut truth = truth();
    // Negative "damping" on surge (energy input): the fit must not cross zero.
    truth.hydrodynamics.linear_damping[0] = 15.0;
    let model = DynamicModel::new(&truth, &DynamicConfig::default()).unwrap();
    let mut ident =
        Identifier::new(&perturbed(&self::truth(), 1.0), IdentConfig::default()).unwrap();
    feed(&mut ident, &model, 120, true);
    let c = ident.coefficients();
    assert_eq!(c[4].status, CoefficientStatus::Constrained, "{:?}", c[4]);
    assert_eq!(c[4].value, 0.0);
    assert!(
        c.iter()
            .all(|c| c.value.is_finite() && c.std_dev.is_finite())
    );
}

#[test]
fn gross_outliers_are_down_weighted() {
    let truth = truth();
    let model = DynamicModel::new(&truth, &DynamicConfig::default()).unwrap();
    let mut ident = Identifier::new(&perturbed(&truth, 1.3), IdentConfig::default()).unwrap();
    let mut rng = Rng(7);
    // Small Gaussian-like noise everywhere and 3 % of rows with 2000 N thrust errors.
    for k in 0..400u64 {
        let mut s = exact_sample(&model, &mut rng, true);
        for t in &mut s.tau {
            *t += 5.0 * rng.next();
        }
        if k % 33 == 0 {
            s.tau[0] += 2000.0;
            s.tau[3] -= 800.0;
        }
        ident.observe_sample(k * 500_000_000, &s);
        ident.refit_if_due(k * 500_000_000);
    }
    let want = regressor::params_of(&truth);
    for (c, w) in ident.coefficients().iter().zip(want) {
        // Within four standard deviations, and the standard deviations small: the outliers
        // (4 % of the force rows, 2000 N) neither bias the fit nor blow up its spread.
        let err = c.value - w;
        println!(
            "{:<7} {:>10.2} {:>10.2} {:>8.2} {:?}",
            c.name, c.value, w, c.std_dev, c.status
        );
        assert!(
            err.abs() < 4.0 * c.std_dev,
            "{}: {} vs {} (sd {})",
            c.name,
            c.value,
            w,
            c.std_dev
        );
        assert!(c.std_dev < 0.1 * w.abs(), "{}: sd {}", c.name, c.std_dev);
    }
}

#[test]
fn config_defaults_and_unknown_fields() {
    let c: IdentConfig = toml::from_str("").unwrap();
    assert_eq!(c, IdentConfig::default());
    let c: IdentConfig = toml::from_str("window_s = 60\nacceleration_source = \"imu\"").unwrap();
    assert_eq!(c.window_s, 60.0);
    assert_eq!(c.acceleration_source, AccelerationSource::Imu);
    assert!(toml::from_str::<IdentConfig>("window = 60").is_err());
    let bad = IdentConfig {
        window_s: -1.0,
        ..IdentConfig::default()
    };
    assert!(matches!(
        Identifier::new(&truth(), bad),
        Err(IdentError::InvalidConfig {
            field: "window_s",
            ..
        })
    ));
}

#[test]
fn report_is_a_valid_coefficients_message() {
    let truth = truth();
    let ident = Identifier::new(&truth, IdentConfig::default()).unwrap();
    let msg = ident.report(5);
    assert_eq!(msg.names.len(), N_PARAMS);
    assert_eq!(msg.values.len(), N_PARAMS);
    shoal_protocol::encode(&msg).unwrap();
    assert!(!msg.adopted);
}

/// Feeds the same samples to a block-path and a full-window-path identifier, refitting
/// both every second, and returns the largest relative difference of the coefficients, of
/// the standard deviations and of the excitation ratios over all refits, checking that
/// verdicts and hand-over decisions agree at every refit.
fn block_vs_full(
    prior: &VehicleDescription,
    config: IdentConfig,
    mut sample: impl FnMut(u64) -> Sample,
    rows: u64,
) -> (f64, f64, f64) {
    let mut blocks = Identifier::new(prior, config.clone()).unwrap();
    let mut full = Identifier::new(prior, config).unwrap();
    full.set_full_window_reference(true);
    let rel = |a: f64, b: f64| {
        if a == b {
            0.0
        } else {
            (a - b).abs() / a.abs().max(b.abs())
        }
    };
    let (mut d_theta, mut d_std, mut d_exc) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..rows {
        let stamp_ns = k * 500_000_000;
        let s = sample(k);
        blocks.observe_sample(stamp_ns, &s);
        full.observe_sample(stamp_ns, &s);
        let (ub, uf) = (blocks.refit_if_due(stamp_ns), full.refit_if_due(stamp_ns));
        assert_eq!(ub.is_some(), uf.is_some());
        let (Some(ub), Some(uf)) = (ub, uf) else {
            continue;
        };
        // The hand-over compares two held-out costs: agree unless both are rounding level
        // (noise-free data once converged: residuals of 1e-6 sigma and below) or tie.
        if let Decision::Adopted {
            candidate_cost,
            in_force_cost,
        }
        | Decision::NotBetter {
            candidate_cost,
            in_force_cost,
        } = uf.decision
            && in_force_cost > 1e-6
            && (candidate_cost - in_force_cost).abs() > 1e-9 * in_force_cost
        {
            assert_eq!(
                ub.adopted, uf.adopted,
                "hand-over at row {k}: {:?} vs {:?}",
                ub.decision, uf.decision
            );
        }
        assert_eq!(ub.fit_rows, uf.fit_rows);
        for (b, f) in blocks.coefficients().iter().zip(full.coefficients()) {
            assert_eq!(b.status, f.status, "{} at row {k}", b.name);
            d_theta = d_theta.max(rel(b.value, f.value));
            d_std = d_std.max(rel(b.std_dev, f.std_dev));
            if f.excitation_ratio.is_finite() {
                d_exc = d_exc.max(rel(b.excitation_ratio, f.excitation_ratio));
            }
        }
    }
    (d_theta, d_std, d_exc)
}

#[test]
fn block_path_matches_the_full_window_path_on_noise_free_data() {
    let truth = truth();
    let model = DynamicModel::new(&truth, &DynamicConfig::default()).unwrap();
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    // 250 s: the window (180 s + 20 s held out) fills and slides for 50 s.
    let (d_theta, d_std, d_exc) = block_vs_full(
        &perturbed(&truth, 1.3),
        IdentConfig::default(),
        |_| exact_sample(&model, &mut rng, true),
        500,
    );
    println!(
        "noise-free: coefficients {d_theta:.2e}, std devs {d_std:.2e}, excitation {d_exc:.2e}"
    );
    // The verdicts agree at every refit (checked inside). The standard deviations are not
    // compared: without noise the residual sigmas (MAD) are rounding noise of either path.
    assert!(d_theta <= 1e-9, "coefficients differ by {d_theta:e}");
}

#[test]
fn block_path_matches_the_full_window_path_on_noisy_data_with_outliers() {
    let truth = truth();
    let model = DynamicModel::new(&truth, &DynamicConfig::default()).unwrap();
    let mut rng = Rng(7);
    // Thrust noise, noisy accelerations (the errors-in-variables correction is active:
    // acc_var is zero for observe_sample rows, so the noise is in tau only) and 3 % gross
    // outliers: Huber weights below 1 on a fifth of the rows, changing at every refit.
    let mut sample = |k: u64| {
        let mut s = exact_sample(&model, &mut rng, true);
        for t in &mut s.tau {
            *t += 40.0 * rng.next();
        }
        if k.is_multiple_of(33) {
            s.tau[0] += 2000.0;
            s.tau[3] -= 800.0;
        }
        s
    };
    let (d_theta, d_std, d_exc) = block_vs_full(
        &perturbed(&truth, 1.3),
        IdentConfig::default(),
        &mut sample,
        600,
    );
    println!("noisy: coefficients {d_theta:.2e}, std devs {d_std:.2e}, excitation {d_exc:.2e}");
    assert!(d_theta <= 1e-9, "coefficients differ by {d_theta:e}");
    assert!(d_std <= 1e-9, "std devs differ by {d_std:e}");
    assert!(d_exc <= 1e-9, "excitation differs by {d_exc:e}");
    // Offline settings (whole log, 5 reweighting passes per refit, no hold-out).
    let mut rng2 = Rng(11);
    let (d_theta, _, _) = block_vs_full(
        &perturbed(&truth, 1.3),
        IdentConfig::offline(200.0),
        |_| {
            let mut s = exact_sample(&model, &mut rng2, true);
            for t in &mut s.tau {
                *t += 40.0 * rng2.next();
            }
            s
        },
        400,
    );
    println!("offline: coefficients {d_theta:.2e}");
    assert!(
        d_theta <= 1e-9,
        "offline coefficients differ by {d_theta:e}"
    );
}

/// `Physics::velocity_noise_power` against central differences of `Physics::regress`: the
/// regressors are polynomials of degree two in the velocities (and `|x| x`, smooth away
/// from zero), so the differences are exact to rounding.
#[test]
fn velocity_noise_power_matches_the_regressor_derivatives() {
    let physics = regressor::Physics::new(&truth());
    let mut rng = Rng(0x5eed);
    let var = [1e-4, 2e-4, 3e-4, 4e-5];
    for _ in 0..20 {
        let s = Sample {
            nu: [
                0.2 + rng.next(),
                0.1 + 0.5 * rng.next(),
                -0.1 + 0.3 * rng.next(),
                0.05 + 0.2 * rng.next(),
            ],
            acc: [
                0.1 * rng.next(),
                0.1 * rng.next(),
                0.1 * rng.next(),
                0.05 * rng.next(),
            ],
            tau: [0.0; 4],
            pq: [0.05 * rng.next(), 0.05 * rng.next()],
            pq_dot: [0.05 * rng.next(), 0.05 * rng.next()],
            trend_s: 0.0,
        };
        let mut want = [[0.0; N_PARAMS]; 4];
        let h = 1e-6;
        for i in 0..4 {
            let (mut hi, mut lo) = (s, s);
            hi.nu[i] += h;
            lo.nu[i] -= h;
            let (_, p_hi) = physics.regress(&hi);
            let (_, p_lo) = physics.regress(&lo);
            for d in 0..4 {
                for j in 0..N_PARAMS {
                    let der = (p_hi[d][j] - p_lo[d][j]) / (2.0 * h);
                    want[d][j] += var[i] * der * der;
                }
            }
        }
        let got = physics.velocity_noise_power(&s, &var);
        for d in 0..4 {
            for j in 0..N_PARAMS {
                let tol = 1e-7 * want[d][j].abs().max(1e-6);
                assert!(
                    (got[d][j] - want[d][j]).abs() <= tol,
                    "row {d}, {}: {} vs {}",
                    PARAM_NAMES[j],
                    got[d][j],
                    want[d][j]
                );
            }
        }
    }
}

/// The rows with roll and pitch rates against the 6-DOF model written out directly:
/// `tau = M a6 + C(M, nu6) nu6 - d(nu) + g` (`g` Fossen's restoring vector, left-hand
/// side) with the truth's full 6 x 6 `M = M_RB + M_A`
/// (Fossen's `C_RB` with the CG at the origin and `C_A` from `M_A`), rows (u, v, w, r).
/// With the true coefficients the regression residual is zero.
#[test]
fn rows_with_roll_and_pitch_rates_match_the_six_dof_model() {
    use nalgebra::{Matrix3, Vector3, Vector6};
    let desc = truth();
    let physics = regressor::Physics::new(&desc);
    let theta = regressor::params_of(&desc);
    let m_rb = desc.mass_matrix_rigid_body();
    let m_a = desc.hydrodynamics.added_mass_matrix();
    let h = &desc.hydrodynamics;
    let g = desc.restoring_force(&nalgebra::UnitQuaternion::identity());
    // Fossen's S(x) y = x cross y.
    let skew = |x: Vector3<f64>| Matrix3::new(0.0, -x.z, x.y, x.z, 0.0, -x.x, -x.y, x.x, 0.0);
    let mut rng = Rng(0xc0ffee);
    for _ in 0..20 {
        let nu6 = Vector6::from_fn(|_, _| 0.5 * rng.next());
        let a6 = Vector6::from_fn(|_, _| 0.2 * rng.next());
        // C_RB (CG at the origin): [0, -m S(nu1); -m S(nu1), -S(I nu2)].
        let m = m_rb[(0, 0)];
        let n1 = Vector3::new(nu6[0], nu6[1], nu6[2]);
        let n2 = Vector3::new(nu6[3], nu6[4], nu6[5]);
        let inertia = m_rb.fixed_view::<3, 3>(3, 3).into_owned();
        let c_rb_f = -m * skew(n1) * n2;
        let c_rb_m = -m * skew(n1) * n1 - skew(inertia * n2) * n2;
        // C_A: [0, -S(A11 nu1 + A12 nu2); -S(A11 nu1 + A12 nu2), -S(A21 nu1 + A22 nu2)].
        let b = m_a * nu6;
        let b1 = Vector3::new(b[0], b[1], b[2]);
        let b2 = Vector3::new(b[3], b[4], b[5]);
        let c_a_f = -skew(b1) * n2;
        let c_a_m = -skew(b1) * n1 - skew(b2) * n2;
        let f6 = (m_rb + m_a) * a6
            + Vector6::new(
                c_rb_f.x + c_a_f.x,
                c_rb_f.y + c_a_f.y,
                c_rb_f.z + c_a_f.z,
                c_rb_m.x + c_a_m.x,
                c_rb_m.y + c_a_m.y,
                c_rb_m.z + c_a_m.z,
            );
        let dof = [0usize, 1, 2, 5];
        let tau: [f64; 4] = std::array::from_fn(|k| {
            let i = dof[k];
            let x = nu6[i];
            let damping = (h.linear_damping[i] + h.quadratic_damping[i] * x.abs()) * x;
            f6[i] - damping + g[i]
        });
        let s = Sample {
            nu: dof.map(|i| nu6[i]),
            acc: dof.map(|i| a6[i]),
            tau,
            pq: [nu6[3], nu6[4]],
            pq_dot: [a6[3], a6[4]],
            trend_s: 0.0,
        };
        let (y, phi) = physics.regress(&s);
        for d in 0..4 {
            let fit: f64 = (0..N_PARAMS).map(|j| phi[d][j] * theta[j]).sum();
            assert!(
                (y[d] - fit).abs() <= 1e-9 * y[d].abs().max(1.0),
                "row {d}: y {} vs phi theta {fit}",
                y[d]
            );
        }
    }
}

/// With `trend_s`, the rows are the mean of the model over a window in which the velocities
/// follow their trend: here the mean over a fine uniform grid of `nu + t nu_dot`,
/// `t` in `[-a, a]` (standard deviation `a / sqrt(3)`), against the two-point evaluation.
/// The velocities stay positive, so every term is a polynomial of degree two in `t` and
/// the two agree to the grid's quadrature error.
#[test]
fn trend_rows_are_the_window_mean_of_the_model() {
    let physics = regressor::Physics::new(&truth());
    let s = Sample {
        nu: [1.1, 0.3, 0.12, 0.15],
        acc: [0.2, -0.1, 0.05, 0.08],
        tau: [400.0, -100.0, 250.0, 30.0],
        pq: [0.04, 0.06],
        pq_dot: [0.05, -0.04],
        trend_s: 0.0,
    };
    let a = 0.5;
    let n = 20_001;
    let (mut y_mean, mut phi_mean) = ([0.0; 4], [[0.0; N_PARAMS]; 4]);
    for k in 0..n {
        let t = -a + 2.0 * a * k as f64 / (n - 1) as f64;
        let mut x = s;
        for i in 0..4 {
            x.nu[i] += t * s.acc[i];
        }
        for i in 0..2 {
            x.pq[i] += t * s.pq_dot[i];
        }
        let (y, phi) = physics.regress(&x);
        for d in 0..4 {
            y_mean[d] += y[d] / n as f64;
            for j in 0..N_PARAMS {
                phi_mean[d][j] += phi[d][j] / n as f64;
            }
        }
    }
    let (y_trend, phi_trend) = physics.regress(&Sample {
        trend_s: a / 3f64.sqrt(),
        ..s
    });
    let (y_plain, _) = physics.regress(&s);
    let mut moved = 0.0_f64;
    for d in 0..4 {
        assert!(
            (y_trend[d] - y_mean[d]).abs() < 1e-6 * (1.0 + y_mean[d].abs()),
            "y[{d}]"
        );
        moved = moved.max((y_plain[d] - y_mean[d]).abs());
        for j in 0..N_PARAMS {
            let (got, want) = (phi_trend[d][j], phi_mean[d][j]);
            assert!(
                (got - want).abs() < 1e-6 * (1.0 + want.abs()),
                "phi[{d}][{j}] {got} {want}"
            );
        }
    }
    // The products of means differ from the means of products: the correction is not nil.
    assert!(moved > 1e-3, "{moved}");
}

#[test]
fn at_rest_needs_every_value_within_its_noise() {
    let vars = [1e-4, 1e-4, 1e-4, 1e-6, 4e-4, 4e-4, 4e-4, 1e-6];
    let sigma = vars.map(f64::sqrt);
    // 3.9 sigmas on every value: at rest.
    let near = sigma.map(|s| 3.9 * s);
    assert!(at_rest(&near, &vars));
    // One value at 4.1 sigmas (sway moving at 4 cm/s here): moving.
    for i in 0..8 {
        let mut x = near;
        x[i] = -4.1 * sigma[i];
        assert!(!at_rest(&x, &vars), "value {i}");
    }
    // A value of unknown noise never counts as at rest, even at zero.
    let mut unknown = vars;
    unknown[2] = 0.0;
    assert!(!at_rest(&[0.0; 8], &unknown));
}

/// The expected noise power given the residual: its average over Gaussian residuals is the
/// noise variance (nothing changes while every weight is 1); it grows with the residual's
/// size, so down-weighting the large residuals removes more than their share of the
/// variance; and it is the variance itself when the residual carries none of the noise.
#[test]
fn noise_power_given_the_residual_averages_to_the_variance() {
    let (acc_var, inertia) = (0.02f64.powi(2), 2600.0);
    let noise_sd = inertia * acc_var.sqrt();
    let other_sd = 30.0;
    let sigma = noise_sd.hypot(other_sd);
    // Deterministic standard normals (Box-Muller on the xorshift stream).
    let mut rng = Rng(7);
    let mut normal = || {
        let u1 = 0.5 * (rng.next() + 1.0) + 1e-12;
        let u2 = 0.5 * (rng.next() + 1.0);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    let n = 200_000;
    let mean = (0..n)
        .map(|_| noise_power_given_residual(acc_var, inertia, sigma * normal(), sigma))
        .sum::<f64>()
        / f64::from(n);
    assert!((mean / acc_var - 1.0).abs() < 0.01, "{}", mean / acc_var);
    let small = noise_power_given_residual(acc_var, inertia, 0.1 * sigma, sigma);
    let large = noise_power_given_residual(acc_var, inertia, 3.0 * sigma, sigma);
    assert!(
        small < acc_var && acc_var < large,
        "{small} {acc_var} {large}"
    );
    // All of the residual is noise: the noise is the residual over the inertia.
    let all = noise_power_given_residual(acc_var, inertia, 100.0, 0.5 * noise_sd);
    assert!((all - (100.0 / inertia).powi(2)).abs() < 1e-15);
    // A degenerate inertia or sigma falls back to the variance.
    assert_eq!(
        noise_power_given_residual(acc_var, 0.0, 100.0, sigma),
        acc_var
    );
    assert_eq!(
        noise_power_given_residual(acc_var, inertia, 100.0, 0.0),
        acc_var
    );
}
