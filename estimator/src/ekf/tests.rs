//! Unit tests of the EKF core with linear and small test models.
#![allow(clippy::field_reassign_with_default)]

use nalgebra::{Matrix3, SMatrix, SVector, Vector3, Vector6};
use shoal_protocol::Telemetry;
use shoal_protocol::{Dvl, MsgHeader, ThrusterState};

use super::config::CHI2_999_3;
use super::*;
use crate::model::{IX_DOWN, IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW};

type M8 = SMatrix<f64, 8, 8>;
type V8 = SVector<f64, 8>;

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;

/// Deterministic uniform noise in [-1, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

/// NED kinematics with velocities as world rates, lightly damped, plus a cross term.
fn cv_f() -> M8 {
    let mut f = M8::zeros();
    f[(IX_NORTH, IX_U)] = 1.0;
    f[(IX_EAST, IX_V)] = 1.0;
    f[(IX_DOWN, IX_W)] = 1.0;
    f[(IX_YAW, IX_R)] = 1.0;
    f[(IX_U, IX_U)] = -0.1;
    f[(IX_U, IX_V)] = 0.05;
    f[(IX_V, IX_V)] = -0.2;
    f[(IX_W, IX_W)] = -0.3;
    f[(IX_R, IX_R)] = -0.4;
    f
}

fn cv_model() -> LinearModel<8> {
    let qc = M8::from_diagonal(&V8::from_column_slice(&[
        1e-3, 1e-3, 1e-3, 1e-5, 1e-2, 1e-2, 1e-3, 1e-4,
    ]));
    LinearModel::new(cv_f(), qc)
}

fn x0() -> V8 {
    V8::from_column_slice(&[10.0, -5.0, 20.0, 0.3, 0.8, 0.1, 0.0, 0.01])
}

fn filter(cfg: EkfConfig) -> Ekf<LinearModel<8>, 8> {
    let mut ekf = Ekf::new(cv_model(), cfg).unwrap();
    let sigma = V8::from_column_slice(&[2.0, 2.0, 1.0, 0.2, 0.3, 0.3, 0.1, 0.05]);
    ekf.initialise(x0(), sigma, S);
    ekf
}

fn assert_spd(p: &M8) {
    assert_eq!(*p, p.transpose(), "P symmetric");
    assert!(p.cholesky().is_some(), "P positive definite: {p}");
    let min = p.symmetric_eigenvalues().min();
    assert!(min > 0.0, "min eigenvalue {min}");
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / x.abs().max(y.abs()).max(1.0))
        .fold(0.0, f64::max)
}

#[test]
fn wrap_angle_range() {
    use std::f64::consts::PI;
    assert_eq!(wrap_angle(PI), PI);
    assert_eq!(wrap_angle(-PI), PI);
    assert_eq!(wrap_angle(0.3), 0.3);
    assert_eq!(wrap_angle(-0.3), -0.3);
    assert!((wrap_angle(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
    assert!((wrap_angle(-6.2) - (2.0 * PI - 6.2)).abs() < 1e-12);
}

#[test]
fn joseph_keeps_p_spd_over_random_updates() {
    let mut cfg = EkfConfig::default();
    cfg.gating.enabled = false;
    cfg.gyro_updates = true; // exercise the yaw-rate update too
    let mut ekf = filter(cfg);
    let mut rng = Lcg(7);
    let mut t = S;
    for i in 0..5000 {
        t += (1.0 + 99.0 * (rng.next() + 1.0) / 2.0) as u64 * MS;
        let x = *ekf.state();
        let out = match i % 5 {
            0 => ekf.update_dvl(
                t,
                Vector3::new(x[IX_U], x[IX_V], x[IX_W])
                    + Vector3::new(rng.next(), rng.next(), rng.next()) * 0.05,
                10f64.powf(-3.0 + 3.0 * rng.next().abs()),
            ),
            1 => ekf.update_heading(
                t,
                x[IX_YAW] + 0.1 * rng.next(),
                1e-3 + 0.1 * rng.next().abs(),
            ),
            2 => ekf.update_depth(t, x[IX_DOWN] + rng.next(), 1e-4 + rng.next().abs()),
            3 => {
                let a = Matrix3::new(
                    rng.next(),
                    rng.next(),
                    rng.next(),
                    rng.next(),
                    rng.next(),
                    rng.next(),
                    rng.next(),
                    rng.next(),
                    rng.next(),
                );
                let c = a * a.transpose() + Matrix3::identity() * 1e-3;
                let z = Vector3::new(x[IX_NORTH], x[IX_EAST], x[IX_DOWN])
                    + Vector3::new(rng.next(), rng.next(), rng.next()) * 3.0;
                ekf.update_position(t, z, c)
            }
            _ => ekf.set_imu(
                t,
                Vector3::new(0.0, 0.0, -9.81),
                Vector3::new(0.0, 0.0, x[IX_R] + 0.01 * rng.next()),
            ),
        };
        assert_eq!(out, UpdateOutcome::Accepted, "step {i}");
        if i % 7 == 0 {
            assert_spd(ekf.covariance());
        }
    }
    assert_spd(ekf.covariance());
    assert!(ekf.is_initialised());
    let c = ekf.counters();
    assert_eq!(c.dvl.accepted + c.heading.accepted + c.depth.accepted, 3000);
    assert_eq!(c.position.accepted + c.yaw_rate.accepted, 2000);
}

#[test]
fn gating_rejects_20_sigma_outlier() {
    let mut ekf = filter(EkfConfig::default());
    let (x, p) = (*ekf.state(), *ekf.covariance());
    let sigma = 0.1;
    let s = (p[(IX_DOWN, IX_DOWN)] + sigma * sigma).sqrt();
    let out = ekf.update_depth(S, x[IX_DOWN] + 20.0 * s, sigma);
    assert_eq!(out, UpdateOutcome::Gated);
    assert_eq!(ekf.counters().depth.gated, 1);
    assert_eq!(ekf.counters().depth.accepted, 0);
    assert_eq!(*ekf.state(), x);
    assert_eq!(*ekf.covariance(), p);
    // A 2-sigma one passes.
    assert_eq!(
        ekf.update_depth(S, x[IX_DOWN] + 2.0 * s, sigma),
        UpdateOutcome::Accepted
    );
    // A 20-sigma 3-D fix is gated too.
    let z = Vector3::new(x[0] + 40.0, x[1] - 40.0, x[2]);
    assert_eq!(
        ekf.update_position(S, z, Matrix3::identity()),
        UpdateOutcome::Gated
    );
    assert_eq!(ekf.counters().position.gated, 1);
}

/// With outlier figures, a far fix to an uncertain filter moves it by less than the full
/// update and leaves it less certain; a near fix to a confident one is nearly the plain
/// update; `robust_fixes = false` or no figures is the plain update exactly.
#[test]
fn fixes_are_weighed_by_their_outlier_probability() {
    use crate::FixOutliers;
    let figures = FixOutliers {
        probability: 0.02,
        min_m: 5.0,
        max_m: 20.0,
    };
    let broad = |cfg: EkfConfig, outliers: Option<FixOutliers>| {
        let mut ekf = Ekf::new(cv_model(), cfg).unwrap();
        let sigma = V8::from_column_slice(&[6.0, 6.0, 1.0, 0.2, 0.3, 0.3, 0.1, 0.05]);
        ekf.initialise(x0(), sigma, S);
        ekf.set_fix_outliers(outliers);
        ekf
    };
    let far = Vector3::new(x0()[0] + 16.0, x0()[1] + 12.0, x0()[2]);
    let cov = Matrix3::identity();
    let mut plain = broad(EkfConfig::default(), None);
    let mut weighed = broad(EkfConfig::default(), Some(figures));
    let mut off = broad(
        EkfConfig {
            robust_fixes: false,
            ..EkfConfig::default()
        },
        Some(figures),
    );
    for ekf in [&mut plain, &mut weighed, &mut off] {
        assert_eq!(ekf.update_position(S, far, cov), UpdateOutcome::Accepted);
        assert_spd(ekf.covariance());
    }
    assert_eq!(off.state(), plain.state());
    assert_eq!(off.covariance(), plain.covariance());
    let moved = |e: &Ekf<LinearModel<8>, 8>| (e.state() - x0()).fixed_rows::<2>(0).norm();
    // Prior sigma 6 m, a 20 m innovation: S = diag(37, 37, 2), beta about a quarter; the
    // state moves (1 - beta) of the plain step.
    let s = Matrix3::from_diagonal(&Vector3::new(37.0, 37.0, 2.0));
    let beta = figures.outlier_probability(&Vector3::new(16.0, 12.0, 0.0), &s);
    assert!(beta > 0.1 && beta < 0.5, "{beta}");
    assert!(moved(&plain) > 19.0, "{}", moved(&plain));
    assert!((moved(&weighed) - (1.0 - beta) * moved(&plain)).abs() < 1e-9);
    let var = |e: &Ekf<LinearModel<8>, 8>| e.covariance()[(0, 0)];
    assert!(
        var(&weighed) > 20.0 * var(&plain),
        "{} {}",
        var(&weighed),
        var(&plain)
    );
    // A confident filter (sigma 2 m) and a near fix: within a millimetre of the plain
    // update (beta below 1e-3).
    let mut plain = filter(EkfConfig::default());
    let mut weighed = filter(EkfConfig::default());
    weighed.set_fix_outliers(Some(figures));
    let near = Vector3::new(x0()[0] + 1.0, x0()[1] - 0.5, x0()[2]);
    plain.update_position(S, near, cov);
    weighed.update_position(S, near, cov);
    assert!((plain.state() - weighed.state()).abs().max() < 1e-3);
}

/// An uncertain filter (sigma 6 m) and the outlier figures of `fixes_are_weighed_...`.
fn uncertain(cfg: EkfConfig) -> Ekf<LinearModel<8>, 8> {
    let mut ekf = Ekf::new(cv_model(), cfg).unwrap();
    let sigma = V8::from_column_slice(&[6.0, 6.0, 1.0, 0.2, 0.3, 0.3, 0.1, 0.05]);
    ekf.initialise(x0(), sigma, S);
    ekf.set_fix_outliers(Some(crate::FixOutliers {
        probability: 0.02,
        min_m: 5.0,
        max_m: 20.0,
    }));
    ekf
}

/// A far fix to an uncertain filter (outlier probability about a quarter) leaves a copy
/// of the filter without it; when the next fix agrees with the copy, the copy goes on,
/// exactly the filter that never saw the far fix, with the counters of the filter. Off,
/// the far fix stays in.
#[test]
fn an_ambiguous_fix_is_decided_by_the_next_one() {
    let cov = Matrix3::identity();
    let far = Vector3::new(x0()[0] + 16.0, x0()[1] + 12.0, x0()[2]);
    let mut never = uncertain(EkfConfig::default());
    never.predict_to(11 * S);
    let good = never.state().fixed_rows::<3>(IX_NORTH).into_owned() + Vector3::new(0.3, -0.2, 0.0);

    let mut on = uncertain(EkfConfig::default());
    assert!(on.config().fix_hypotheses, "the default");
    assert_eq!(on.update_position(S, far, cov), UpdateOutcome::Accepted);
    assert!(on.holds_alternative());
    assert_eq!(on.counters().fix_forks, 1);
    // Events between the fixes reach both hypotheses.
    on.update_depth(6 * S, x0()[IX_DOWN], 0.1);
    assert_eq!(
        on.update_position(11 * S, good, cov),
        UpdateOutcome::Accepted
    );
    assert_eq!(on.counters().fix_switches, 1);

    let mut off = uncertain(EkfConfig {
        fix_hypotheses: false,
        ..EkfConfig::default()
    });
    off.update_position(S, far, cov);
    assert!(!off.holds_alternative());
    off.update_depth(6 * S, x0()[IX_DOWN], 0.1);
    off.update_position(11 * S, good, cov);
    assert_eq!(off.counters().fix_switches, 0);

    // The reference saw the depth too.
    let mut reference = uncertain(EkfConfig::default());
    reference.update_depth(6 * S, x0()[IX_DOWN], 0.1);
    reference.update_position(11 * S, good, cov);
    assert_eq!(on.state(), reference.state());
    assert_eq!(on.covariance(), reference.covariance());
    // Without hypotheses the far fix leaves its trace (the weighed filter's wide
    // covariance lets the good fix pull most of it back, here 0.3 m).
    let err = (off.state() - reference.state()).fixed_rows::<2>(0).norm();
    assert!(err > 0.1, "{err}");
    // Counted once each, by the filter: two fixes, one depth.
    assert_eq!(on.counters().position.accepted, 2);
    assert_eq!(on.counters().depth.accepted, 1);
    assert_eq!(on.counters().position, off.counters().position);
}

/// When the next fix agrees with the far one instead, the filter goes on (no switch), and
/// a confident filter never keeps a copy.
#[test]
fn a_far_fix_confirmed_by_the_next_one_stays() {
    let cov = Matrix3::identity();
    let far = Vector3::new(x0()[0] + 16.0, x0()[1] + 12.0, x0()[2]);
    let mut on = uncertain(EkfConfig::default());
    let mut off = uncertain(EkfConfig {
        fix_hypotheses: false,
        ..EkfConfig::default()
    });
    for ekf in [&mut on, &mut off] {
        ekf.update_position(S, far, cov);
        ekf.predict_to(11 * S);
    }
    let next = on.state().fixed_rows::<3>(IX_NORTH).into_owned();
    on.update_position(11 * S, next, cov);
    off.update_position(11 * S, next, cov);
    assert_eq!(on.counters().fix_switches, 0);
    assert_eq!(on.state(), off.state());
    assert_eq!(on.covariance(), off.covariance());

    let mut confident = filter(EkfConfig::default());
    confident.set_fix_outliers(uncertain(EkfConfig::default()).fixes.outliers);
    let near = Vector3::new(x0()[0] + 1.0, x0()[1] - 0.5, x0()[2]);
    confident.update_position(S, near, cov);
    assert!(!confident.holds_alternative());
    assert_eq!(confident.counters().fix_forks, 0);
}

/// The copy goes with a re-initialisation, a model change and new outlier figures.
#[test]
fn the_copy_is_dropped_when_the_filter_changes() {
    let far = Vector3::new(x0()[0] + 16.0, x0()[1] + 12.0, x0()[2]);
    let forked = || {
        let mut ekf = uncertain(EkfConfig::default());
        ekf.update_position(S, far, Matrix3::identity());
        assert!(ekf.holds_alternative());
        ekf
    };
    let mut a = forked();
    a.initialise(x0(), V8::from_element(1.0), 2 * S);
    assert!(!a.holds_alternative());
    let mut b = forked();
    let _ = b.model_mut();
    assert!(!b.holds_alternative());
    let mut c = forked();
    c.set_fix_outliers(None);
    assert!(!c.holds_alternative());
}

#[test]
fn heading_innovation_wraps_across_pi() {
    let mut ekf = filter(EkfConfig::default());
    let mut x = x0();
    x[IX_YAW] = 3.1;
    ekf.initialise(x, V8::from_element(0.1), S);
    let out = ekf.update_heading(S, -3.1, 0.05);
    assert_eq!(out, UpdateOutcome::Accepted);
    let yaw = ekf.state()[IX_YAW];
    // Innovation is 2 pi - 6.2 = +0.0832 (not -6.2); the gain is 0.01 / 0.0125 = 0.8.
    let moved = wrap_angle(yaw - 3.1);
    let nu = 2.0 * std::f64::consts::PI - 6.2;
    assert!((moved - 0.8 * nu).abs() < 1e-12, "moved {moved}");
    assert!(yaw > -std::f64::consts::PI && yaw <= std::f64::consts::PI);
    // Yaw 3.1 + 0.0666 > pi: wrapped to the negative side.
    assert!(yaw < 0.0, "yaw {yaw}");
}

#[test]
fn non_finite_measurements_are_invalid_and_leave_state() {
    let mut ekf = filter(EkfConfig::default());
    let (x, p) = (*ekf.state(), *ekf.covariance());
    assert_eq!(ekf.update_depth(S, f64::NAN, 0.1), UpdateOutcome::Invalid);
    assert_eq!(
        ekf.update_depth(S, 20.0, f64::INFINITY),
        UpdateOutcome::Invalid
    );
    assert_eq!(ekf.update_depth(S, 20.0, 0.0), UpdateOutcome::Invalid);
    assert_eq!(
        ekf.update_heading(S, f64::INFINITY, 0.1),
        UpdateOutcome::Invalid
    );
    assert_eq!(
        ekf.update_dvl(S, Vector3::new(0.0, f64::NAN, 0.0), 0.01),
        UpdateOutcome::Invalid
    );
    let mut c = Matrix3::identity();
    c[(1, 2)] = f64::NAN;
    assert_eq!(
        ekf.update_position(S, Vector3::new(10.0, -5.0, 20.0), c),
        UpdateOutcome::Invalid
    );
    // Not positive definite: S = P + R with R = -P - 1 is negative.
    let c = -Matrix3::identity() * 100.0;
    assert_eq!(
        ekf.update_position(S, Vector3::new(10.0, -5.0, 20.0), c),
        UpdateOutcome::Invalid
    );
    assert_eq!(
        ekf.set_imu(S, Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros()),
        UpdateOutcome::Invalid
    );
    let cnt = ekf.counters();
    assert_eq!(cnt.depth.invalid, 3);
    assert_eq!(cnt.heading.invalid, 1);
    assert_eq!(cnt.dvl.invalid, 1);
    assert_eq!(cnt.position.invalid, 2);
    assert_eq!(cnt.invalid_inputs, 1);
    assert_eq!(*ekf.state(), x);
    assert_eq!(*ekf.covariance(), p);
}

/// Feeds a 7 s scenario; the fix stamped at 5.0 s arrives at `fix_arrival_ns`.
fn scenario(
    ekf: &mut Ekf<LinearModel<8>, 8>,
    fix_arrival_ns: u64,
    fix_stamp_ns: u64,
) -> UpdateOutcome {
    let fix = Vector3::new(13.5, -4.0, 20.5);
    let fix_cov = Matrix3::new(1.0, 0.2, 0.0, 0.2, 2.0, 0.1, 0.0, 0.1, 0.5);
    let mut fix_out = None;
    let mut rng = Lcg(42);
    let mut t = S;
    while t <= 8 * S {
        if fix_out.is_none() && t > fix_arrival_ns {
            fix_out = Some(ekf.update_position(fix_stamp_ns, fix, fix_cov));
        }
        let k = (t - S) / (10 * MS);
        ekf.set_imu(
            t,
            Vector3::new(0.0, 0.0, -9.81),
            Vector3::new(0.0, 0.0, 0.01 + 0.002 * rng.next()),
        );
        if k % 20 == 5 {
            ekf.update_dvl(
                t,
                Vector3::new(0.8, 0.1, 0.0)
                    + Vector3::new(rng.next(), rng.next(), rng.next()) * 0.01,
                0.01,
            );
        }
        if k % 10 == 3 {
            ekf.update_depth(t + 3 * MS, 20.0 + 0.05 * rng.next(), 0.05);
        }
        if k % 50 == 7 {
            ekf.update_heading(t + 1, 0.3 + 0.01 * rng.next(), 0.02);
        }
        if k % 100 == 11 {
            ekf.set_thrust(t, Vector6::repeat(rng.next()));
        }
        t += 10 * MS;
    }
    ekf.predict_to(8 * S + 500 * MS);
    fix_out.unwrap_or(UpdateOutcome::Ignored)
}

#[test]
fn late_fix_equals_in_order() {
    let fix_stamp = 5 * S + 4 * MS;
    let mut on_time = filter(EkfConfig::default());
    let a = scenario(&mut on_time, fix_stamp - 1, fix_stamp);
    let mut late = filter(EkfConfig::default());
    let b = scenario(&mut late, fix_stamp + 1_800 * MS, fix_stamp);
    assert_eq!(a, UpdateOutcome::Accepted);
    assert_eq!(b, UpdateOutcome::Accepted);
    assert_eq!(on_time.counters().late_applied, 0);
    assert_eq!(late.counters().late_applied, 1);
    assert_eq!(late.counters().position.accepted, 1);
    assert_eq!(late.stamp_ns(), on_time.stamp_ns());
    let dx = max_diff(on_time.state().as_slice(), late.state().as_slice());
    let dp = max_diff(
        on_time.covariance().as_slice(),
        late.covariance().as_slice(),
    );
    assert!(dx < 1e-9 && dp < 1e-9, "dx {dx} dp {dp}");
    // The fix mattered (it is not a no-op comparison).
    let mut none = filter(EkfConfig::default());
    scenario(&mut none, 100 * S, 0);
    assert!(max_diff(none.state().as_slice(), late.state().as_slice()) > 1e-3);
}

#[test]
fn older_than_history_is_dropped() {
    let mut ekf = filter(EkfConfig::default());
    for k in 1..=500u64 {
        ekf.set_imu(S + k * 10 * MS, Vector3::zeros(), Vector3::zeros());
    }
    let (x, p) = (*ekf.state(), *ekf.covariance());
    let now = ekf.stamp_ns();
    let out = ekf.update_position(
        now - 3_100 * MS,
        Vector3::new(10.0, -5.0, 20.0),
        Matrix3::identity(),
    );
    assert_eq!(out, UpdateOutcome::LateDropped);
    assert_eq!(ekf.counters().late_dropped, 1);
    assert_eq!(ekf.counters().late_applied, 0);
    assert_eq!(*ekf.state(), x);
    assert_eq!(*ekf.covariance(), p);
    // Within the window it is applied.
    let out = ekf.update_depth(now - 2_900 * MS, 20.0, 0.1);
    assert_eq!(out, UpdateOutcome::Accepted);
    assert_eq!(ekf.counters().late_applied, 1);
    assert_eq!(ekf.stamp_ns(), now);
}

/// A linear model that produces NaN when the thrust X input exceeds 1e9.
#[derive(Clone)]
struct Poisoned(LinearModel<8>);
impl ProcessModel<8> for Poisoned {
    fn name(&self) -> &str {
        "poisoned"
    }
    fn derivative(&self, x: &V8, inputs: &Inputs) -> (V8, M8) {
        let (mut f, j) = self.0.derivative(x, inputs);
        if inputs.tau_body[0] > 1e9 {
            f[IX_NORTH] = f64::NAN;
        }
        (f, j)
    }
    fn process_noise(&self) -> M8 {
        self.0.process_noise()
    }
}

#[test]
fn divergence_guard_resets_on_nan_and_recovers_at_next_fix() {
    let mut ekf = Ekf::new(Poisoned(cv_model()), EkfConfig::default()).unwrap();
    assert!(!ekf.is_initialised());
    assert_eq!(
        ekf.update_heading(S, 1.0, 0.05),
        UpdateOutcome::NotInitialised
    );
    assert_eq!(
        ekf.update_position(S, Vector3::new(1.0, 2.0, 3.0), Matrix3::identity()),
        UpdateOutcome::Initialised
    );
    assert!(ekf.is_initialised());
    assert_eq!(ekf.state()[IX_YAW], 1.0, "heading seeded yaw");
    assert_eq!(ekf.covariance()[(IX_YAW, IX_YAW)], 0.05 * 0.05);
    ekf.set_thrust(2 * S, Vector6::repeat(1e10));
    ekf.predict_to(3 * S);
    assert!(!ekf.is_initialised());
    assert_eq!(ekf.last_reset(), Some(ResetReason::NonFiniteState));
    assert_eq!(ekf.counters().resets, 1);
    assert!(ekf.state().iter().all(|v| v.is_finite()));
    assert!(ekf.covariance().iter().all(|v| v.is_finite()));
    assert_eq!(
        ekf.update_depth(3 * S, 3.0, 0.1),
        UpdateOutcome::NotInitialised
    );
    ekf.set_thrust(3 * S, Vector6::zeros());
    let out = ekf.update_position(4 * S, Vector3::new(7.0, 8.0, 9.0), Matrix3::identity());
    assert_eq!(out, UpdateOutcome::Initialised);
    assert!(ekf.is_initialised());
    let x = ekf.state();
    assert_eq!(
        (x[IX_NORTH], x[IX_EAST], x[IX_DOWN]),
        (7.0, 8.0, 3.0),
        "down from the depth seed"
    );
    assert_eq!(x[IX_U], 0.0);
    assert_eq!(
        ekf.covariance()[(IX_NORTH, IX_NORTH)],
        1.0,
        "position sigma from the fix's own covariance"
    );
    ekf.predict_to(5 * S);
    assert!(ekf.is_initialised());
    assert_eq!(ekf.counters().initialisations, 2);
}

/// A fix before any heading initialises an unknown yaw: the first heading, whatever its
/// angle, is accepted and sets the yaw, instead of being gated against a made-up prior.
#[test]
fn a_first_heading_after_an_unseeded_initialisation_is_accepted_at_any_angle() {
    for yaw_rad in [0.3, 1.5, 2.5, -3.0] {
        let mut ekf = Ekf::new(cv_model(), EkfConfig::default()).unwrap();
        let fix = ekf.update_position(S, Vector3::new(1.0, 2.0, 3.0), Matrix3::identity());
        assert_eq!(fix, UpdateOutcome::Initialised);
        assert_eq!(ekf.state()[IX_YAW], 0.0);
        let out = ekf.update_heading(S + S / 10, yaw_rad, 0.01);
        assert_eq!(out, UpdateOutcome::Accepted, "heading {yaw_rad} rad");
        let err = wrap_angle(ekf.state()[IX_YAW] - yaw_rad).abs();
        assert!(err < 1e-3, "heading {yaw_rad} rad: yaw off by {err}");
        assert!(ekf.covariance()[(IX_YAW, IX_YAW)].sqrt() < 0.011);
    }
    // With the former default of 0.5 rad the same heading of 2.5 rad was an outlier.
    let mut cfg = EkfConfig::default();
    cfg.initial_sigma.yaw_rad = 0.5;
    let mut ekf = Ekf::new(cv_model(), cfg).unwrap();
    ekf.update_position(S, Vector3::new(1.0, 2.0, 3.0), Matrix3::identity());
    assert_eq!(
        ekf.update_heading(S + S / 10, 2.5, 0.01),
        UpdateOutcome::Gated
    );
}

#[test]
fn divergence_guard_resets_on_huge_covariance() {
    let mut model = cv_model();
    model.f[(IX_NORTH, IX_NORTH)] = 2.0; // unstable: variance grows like e^(4 t)
    let mut ekf = Ekf::new(model, EkfConfig::default()).unwrap();
    ekf.update_position(0, Vector3::new(0.0, 0.0, 0.0), Matrix3::identity());
    ekf.predict_to(10 * S);
    assert!(!ekf.is_initialised());
    assert_eq!(ekf.last_reset(), Some(ResetReason::VarianceBound(IX_NORTH)));
    assert!(ekf.covariance()[(0, 0)] <= 1e6);
    let out = ekf.update_position(11 * S, Vector3::new(5.0, 6.0, 7.0), Matrix3::identity());
    assert_eq!(out, UpdateOutcome::Initialised);
    assert_eq!(ekf.state()[IX_NORTH], 5.0);
}

#[test]
fn consecutive_gated_fixes_reset_the_filter_to_the_next_fix() {
    let mut ekf = filter(EkfConfig::default());
    let cov = Matrix3::identity() * 0.25;
    let far = Vector3::new(100.0, 0.0, 20.0);
    // Confident filter at the origin: a fix 100 m away is gated, twice without effect...
    for k in 1..=2 {
        assert_eq!(ekf.update_position(k * S, far, cov), UpdateOutcome::Gated);
        assert!(ekf.is_initialised());
    }
    // ...an accepted fix in between restarts the count...
    let x = ekf.state();
    let near = Vector3::new(x[IX_NORTH], x[IX_EAST], x[IX_DOWN]);
    assert_eq!(
        ekf.update_position(3 * S, near, cov),
        UpdateOutcome::Accepted
    );
    for k in 4..=5 {
        assert_eq!(ekf.update_position(k * S, far, cov), UpdateOutcome::Gated);
    }
    assert!(ekf.is_initialised());
    // ...and the third in a row declares a lock-out: reset, re-initialised by the next fix.
    assert_eq!(ekf.update_position(6 * S, far, cov), UpdateOutcome::Gated);
    assert!(!ekf.is_initialised());
    assert_eq!(ekf.last_reset(), Some(ResetReason::GatedFixes(3)));
    assert_eq!(
        ekf.update_position(7 * S, far, cov),
        UpdateOutcome::Initialised
    );
    assert_eq!(ekf.state()[IX_NORTH], 100.0);

    let mut off = EkfConfig::default();
    off.divergence.max_consecutive_gated_fixes = 0;
    let mut ekf = filter(off);
    for k in 1..=10 {
        assert_eq!(ekf.update_position(k * S, far, cov), UpdateOutcome::Gated);
    }
    assert!(ekf.is_initialised(), "disabled guard never resets");
}

#[test]
fn long_predict_equals_many_short_ones() {
    let mut long = filter(EkfConfig::default());
    let mut short = filter(EkfConfig::default());
    long.set_thrust(S, Vector6::zeros());
    short.set_thrust(S, Vector6::zeros());
    long.predict_to(11 * S);
    for k in 1..=200u64 {
        short.predict_to(S + k * 50 * MS);
    }
    assert_eq!(long.stamp_ns(), short.stamp_ns());
    let dx = max_diff(long.state().as_slice(), short.state().as_slice());
    let dp = max_diff(long.covariance().as_slice(), short.covariance().as_slice());
    assert!(dx < 1e-12 && dp < 1e-12, "dx {dx} dp {dp}");
    // And a single Euler-like step would be far off: the sub-steps matter.
    let mut coarse_cfg = EkfConfig::default();
    coarse_cfg.max_substep_s = 10.0;
    let mut coarse = filter(coarse_cfg);
    coarse.predict_to(11 * S);
    assert!(max_diff(coarse.covariance().as_slice(), long.covariance().as_slice()) > 1e-3);
    // The exact solution (matrix exponential of F t) is matched closely by the sub-steps.
    let exact = (cv_f() * 10.0).exp() * x0();
    assert!(max_diff(exact.as_slice(), long.state().as_slice()) < 1e-5);
}

#[test]
fn telemetry_routing() {
    let mut ekf = filter(EkfConfig::default());
    ekf.set_thrust_fn(Box::new(|cmd: &[f64]| {
        Vector6::new(cmd.iter().sum(), 0.0, 0.0, 0.0, 0.0, 0.0)
    }));
    let dvl = Dvl {
        header: MsgHeader::new(2 * S, 1),
        velocity_body_mps: shoal_protocol::Vector3 {
            x: 0.8,
            y: 0.1,
            z: 0.0,
        },
        bottom_lock: false,
        velocity_sigma_mps: 0.01,
    };
    assert_eq!(
        ekf.apply_telemetry(&Telemetry::Dvl(dvl)),
        UpdateOutcome::Ignored
    );
    let locked = Dvl {
        bottom_lock: true,
        ..dvl
    };
    assert_eq!(
        ekf.apply_telemetry(&Telemetry::Dvl(locked)),
        UpdateOutcome::Accepted
    );
    assert_eq!(ekf.stamp_ns(), 2 * S);
    let thr = ThrusterState {
        header: MsgHeader::new(2 * S + 1, 2),
        rotor_command: vec![1.0, 2.0, 3.0],
        thrust_n: vec![],
    };
    assert_eq!(
        ekf.apply_telemetry(&Telemetry::Thrusters(thr)),
        UpdateOutcome::InputSet
    );
    assert_eq!(ekf.inputs().tau_body[0], 6.0);
    assert!(ekf.inputs().thrust_valid);
    assert_eq!(ekf.rotor_commands(), &[1.0, 2.0, 3.0]);
}

#[test]
fn config_rejects_bad_values() {
    let mut cfg = EkfConfig::default();
    cfg.max_substep_s = 0.0;
    assert!(Ekf::new(cv_model(), cfg).is_err());
    let mut cfg = EkfConfig::default();
    cfg.gating.dvl = f64::INFINITY;
    assert!(Ekf::new(cv_model(), cfg).is_ok());
}

/// The linear model plus a thrust input: u_dot += tau_X / 100, r_dot += tau_N / 100.
#[derive(Clone)]
struct Driven(LinearModel<8>);
impl ProcessModel<8> for Driven {
    fn name(&self) -> &str {
        "driven"
    }
    fn derivative(&self, x: &V8, inputs: &Inputs) -> (V8, M8) {
        let (mut f, j) = self.0.derivative(x, inputs);
        f[IX_U] += inputs.tau_body[0] / 100.0;
        f[IX_R] += inputs.tau_body[5] / 100.0;
        (f, j)
    }
    fn process_noise(&self) -> M8 {
        self.0.process_noise()
    }
}

#[test]
fn late_input_change_is_replayed_at_its_stamp() {
    let sigma = V8::from_element(0.5);
    let mk = || {
        let mut ekf = Ekf::new(Driven(cv_model()), EkfConfig::default()).unwrap();
        ekf.initialise(x0(), sigma, S);
        ekf
    };
    let tau = Vector6::new(50.0, 0.0, 0.0, 0.0, 0.0, 3.0);
    let tau_stamp = 2 * S + 505 * MS;
    let (mut a, mut b) = (mk(), mk());
    for (ekf, late) in [(&mut a, false), (&mut b, true)] {
        for k in 1..=300u64 {
            let t = S + k * 10 * MS;
            if !late && t > tau_stamp && ekf.inputs().tau_body[0] == 0.0 {
                ekf.set_thrust(tau_stamp, tau);
            }
            if late && t == 3 * S + 700 * MS {
                assert_eq!(ekf.set_thrust(tau_stamp, tau), UpdateOutcome::InputSet);
            }
            ekf.set_imu(t, Vector3::zeros(), Vector3::new(0.0, 0.0, 0.01));
            if k % 20 == 0 {
                ekf.update_dvl(t, Vector3::new(0.8, 0.1, 0.0), 0.02);
            }
        }
    }
    assert_eq!(b.counters().late_applied, 1);
    assert_eq!(a.inputs().tau_body, tau);
    assert_eq!(b.inputs().tau_body, tau);
    let dx = max_diff(a.state().as_slice(), b.state().as_slice());
    let dp = max_diff(a.covariance().as_slice(), b.covariance().as_slice());
    assert!(dx < 1e-9 && dp < 1e-9, "dx {dx} dp {dp}");
}

/// `Driven` declaring that it does not read the IMU (as the Fossen and neural models).
#[derive(Clone)]
struct ThrustOnly(Driven);
impl ProcessModel<8> for ThrustOnly {
    fn name(&self) -> &str {
        "thrust-only"
    }
    fn derivative(&self, x: &V8, inputs: &Inputs) -> (V8, M8) {
        self.0.derivative(x, inputs)
    }
    fn process_noise(&self) -> M8 {
        self.0.process_noise()
    }
    fn uses_imu(&self) -> bool {
        false
    }
}

#[test]
fn imu_samples_are_skipped_by_a_model_that_does_not_read_them() {
    let mk = |cfg: EkfConfig| {
        let mut ekf = Ekf::new(ThrustOnly(Driven(cv_model())), cfg).unwrap();
        ekf.initialise(x0(), V8::from_element(0.5), S);
        ekf.set_thrust(S, Vector6::new(50.0, 0.0, 0.0, 0.0, 0.0, 3.0));
        ekf
    };
    let (mut with_imu, mut without) = (mk(EkfConfig::default()), mk(EkfConfig::default()));
    for k in 1..=200u64 {
        let t = S + k * 20 * MS;
        let out = with_imu.set_imu(t, Vector3::new(0.3, 0.0, -9.8), Vector3::new(0.0, 0.0, 0.1));
        assert_eq!(out, UpdateOutcome::Ignored);
        if k % 7 == 0 {
            for ekf in [&mut with_imu, &mut without] {
                assert_eq!(
                    ekf.update_dvl(t, Vector3::new(0.8, 0.1, 0.0), 0.02),
                    UpdateOutcome::Accepted
                );
            }
        }
    }
    // Same integration grid, same numbers, bit for bit; the clock only moved with the DVL.
    assert_eq!(with_imu.state(), without.state());
    assert_eq!(with_imu.covariance(), without.covariance());
    assert_eq!(with_imu.stamp_ns(), S + 196 * 20 * MS);
    // Non-finite samples are still counted as invalid inputs.
    let nan = Vector3::new(f64::NAN, 0.0, 0.0);
    assert_eq!(
        with_imu.set_imu(5 * S, nan, Vector3::zeros()),
        UpdateOutcome::Invalid
    );
    assert_eq!(with_imu.counters().invalid_inputs, 1);
    // With gyro updates on, the sample is a measurement again.
    let mut cfg = EkfConfig::default();
    cfg.gyro_updates = true;
    let mut gyro = mk(cfg);
    let out = gyro.set_imu(S + 20 * MS, Vector3::zeros(), Vector3::new(0.0, 0.0, 0.01));
    assert_eq!(out, UpdateOutcome::Accepted);
    assert_eq!(gyro.stamp_ns(), S + 20 * MS);
}

/// A random symmetric positive-definite N x N matrix with entries spread over several
/// orders of magnitude (like a filter's covariance: metres, radians, biases).
fn random_spd<const N: usize>(rng: &mut Lcg) -> SMatrix<f64, N, N> {
    let a = SMatrix::<f64, N, N>::from_fn(|_, _| rng.next());
    let scale =
        SVector::<f64, N>::from_fn(|i, _| 10f64.powf(-2.0 + 3.0 * ((i * 7) % 5) as f64 / 4.0));
    let d = SMatrix::<f64, N, N>::from_diagonal(&scale);
    let p = d * (a * a.transpose() + SMatrix::identity() * 0.1) * d;
    (p + p.transpose()) * 0.5
}

/// max |a - b| / max |b|: relative to the matrix's scale.
fn rel_diff<const R: usize, const C: usize>(a: &SMatrix<f64, R, C>, b: &SMatrix<f64, R, C>) -> f64 {
    (a - b).amax() / b.amax()
}

fn check_fast_update<const N: usize, const M: usize>(rng: &mut Lcg, h: &fast::Selector<M>) -> f64 {
    let p = random_spd::<N>(rng);
    let x = SVector::<f64, N>::from_fn(|_, _| rng.next());
    let z = SVector::<f64, M>::from_fn(|_, _| rng.next());
    let r = random_spd::<M>(rng);
    let (x_ref, p_ref) = update::textbook_update(&x, &p, &z, &h.dense::<N>(), &r);
    let update::RawOutcome::Accepted(x_fast, p_fast, _) =
        update::kalman_update(&x, &p, &z, h, &r, [false; M], f64::INFINITY)
    else {
        panic!("the update was not applied");
    };
    assert_eq!(p_fast, p_fast.transpose());
    // The dispatched (AVX2 where the CPU has it) and the portable build agree to the bit.
    let update::RawOutcome::Accepted(x_port, p_port, _) =
        update::kalman_update_portable(&x, &p, &z, h, &r, [false; M], f64::INFINITY)
    else {
        panic!("the portable update was not applied");
    };
    let bits = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(u, v)| u.to_bits() == v.to_bits());
    assert!(bits(x_fast.as_slice(), x_port.as_slice()));
    assert!(bits(p_fast.as_slice(), p_port.as_slice()));
    rel_diff(&p_fast, &p_ref).max(rel_diff(&x_fast, &x_ref))
}

#[test]
fn fast_joseph_update_matches_the_textbook_form() {
    let mut rng = Lcg(2024);
    let mut worst = 0.0f64;
    // DVL, fix (3-D and 2-D), depth, and the gyro with its bias (r + b_gz).
    let dvl = fast::Selector::new([IX_U, IX_V, IX_W]);
    let fix2 = fast::Selector::new([IX_NORTH, IX_EAST]);
    let fix3 = fast::Selector::new([IX_NORTH, IX_EAST, IX_DOWN]);
    let depth = fast::Selector::new([IX_DOWN]);
    let gyro = fast::Selector {
        ix: [IX_R],
        plus: [Some(8)],
    };
    for _ in 0..200 {
        worst = worst
            .max(check_fast_update::<9, 3>(&mut rng, &dvl))
            .max(check_fast_update::<12, 2>(&mut rng, &fix2))
            .max(check_fast_update::<12, 3>(&mut rng, &fix3))
            .max(check_fast_update::<8, 1>(&mut rng, &depth))
            .max(check_fast_update::<9, 1>(&mut rng, &gyro));
    }
    assert!(worst < 1e-12, "fast vs textbook Joseph: {worst:e}");
}

/// `mul_small` is nalgebra's product in nalgebra's order: equal values (`==`, which only
/// ignores the sign of a zero) at the update's shapes.
#[test]
fn small_products_equal_nalgebras() {
    fn check<const R: usize, const M: usize, const C: usize>(rng: &mut Lcg) {
        let a = SMatrix::<f64, R, M>::from_fn(|_, _| rng.next() * 1e3);
        let b = SMatrix::<f64, M, C>::from_fn(|_, _| rng.next() * 1e-3);
        assert_eq!(fast::mul_small(&a, &b), a * b);
    }
    let mut rng = Lcg(5);
    for _ in 0..100 {
        check::<10, 3, 3>(&mut rng);
        check::<10, 3, 1>(&mut rng);
        check::<13, 2, 2>(&mut rng);
        check::<14, 1, 1>(&mut rng);
    }
}

#[test]
fn sparse_propagation_matches_the_dense_discretisation() {
    let mut rng = Lcg(77);
    let mut worst = 0.0f64;
    // One pattern across trials, as in a filter: it grows as new non-zeros appear.
    let mut pattern = fast::Pattern::default();
    for trial in 0..200 {
        // A Jacobian with the models' kind of sparsity (half the entries zero), and a
        // dense-ish Qc.
        let f = SMatrix::<f64, 11, 11>::from_fn(|i, j| {
            let v = rng.next();
            if (i * 5 + j * 3 + trial) % 2 == 0 {
                v
            } else {
                0.0
            }
        });
        let qc = random_spd::<11>(&mut rng) * 1e-3;
        let p = random_spd::<11>(&mut rng);
        let h = 0.001 + 0.05 * (rng.next() + 1.0) / 2.0;
        let (phi, qd) = discretise(&f, &qc, h);
        let dense = phi * p * phi.transpose() + qd;
        let dense = (dense + dense.transpose()) * 0.5;
        let fast = fast::propagate_covariance(&p, &f, &qc, h, &mut pattern);
        assert_eq!(fast, fast.transpose());
        worst = worst.max(rel_diff(&fast, &dense));
        // The dispatched (AVX2 where the CPU has it) and the portable build agree to the
        // bit, so estimates do not depend on the machine.
        let portable = fast::propagate_covariance_portable(&p, &f, &qc, h, &mut pattern);
        assert!(
            fast.iter()
                .zip(portable.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "trial {trial}: the vectorised propagation differs from the portable one"
        );
    }
    assert!(worst < 1e-12, "sparse vs dense propagation: {worst:e}");
}

#[test]
fn health_check_flags_each_kind_of_divergence() {
    let ekf = filter(EkfConfig::default());
    let (x, p) = (*ekf.state(), *ekf.covariance());
    assert_eq!(health(&x, &p, &ekf.var_bound), None);
    let mut bad_x = x;
    bad_x[3] = f64::INFINITY;
    assert_eq!(
        health(&bad_x, &p, &ekf.var_bound),
        Some(ResetReason::NonFiniteState)
    );
    let mut bad_p = p;
    bad_p[(2, 5)] = f64::NAN; // off-diagonal: the diagonal check alone would miss it
    assert_eq!(
        health(&x, &bad_p, &ekf.var_bound),
        Some(ResetReason::NonFiniteCovariance)
    );
    let mut neg = p;
    neg[(6, 6)] = -1e-9;
    assert_eq!(
        health(&x, &neg, &ekf.var_bound),
        Some(ResetReason::NegativeVariance(6))
    );
    let mut big = p;
    big[(IX_U, IX_U)] = 2e4;
    assert_eq!(
        health(&x, &big, &ekf.var_bound),
        Some(ResetReason::VarianceBound(IX_U))
    );
}

/// The linear test model with a gyro z-bias state at index 8 (a random walk).
#[derive(Clone)]
struct GyroBiased(LinearModel<9>);
impl ProcessModel<9> for GyroBiased {
    fn name(&self) -> &str {
        "gyro-biased"
    }
    fn derivative(
        &self,
        x: &SVector<f64, 9>,
        inputs: &Inputs,
    ) -> (SVector<f64, 9>, SMatrix<f64, 9, 9>) {
        self.0.derivative(x, inputs)
    }
    fn process_noise(&self) -> SMatrix<f64, 9, 9> {
        self.0.process_noise()
    }
    fn gyro_bias_index(&self) -> Option<usize> {
        Some(8)
    }
}

#[test]
fn gyro_updates_estimate_the_gyro_bias_from_the_heading() {
    // A vehicle holding its heading; the gyro reads its 0.01 rad/s bias plus noise. With the
    // bias state the heading splits the gyro reading into r = 0 and b_gz = 0.01; without it
    // the gyro pins r to 0.01 and the heading fights the drift.
    let mut f = SMatrix::<f64, 9, 9>::zeros();
    f[(IX_YAW, IX_R)] = 1.0;
    let mut qc = SMatrix::<f64, 9, 9>::zeros();
    qc[(IX_YAW, IX_YAW)] = 1e-6;
    qc[(IX_R, IX_R)] = 2.5e-3;
    qc[(8, 8)] = 1.5e-9;
    let mut cfg = EkfConfig::default();
    cfg.gyro_updates = true;
    let mut ekf = Ekf::new(GyroBiased(LinearModel::new(f, qc)), cfg).unwrap();
    let sigma =
        SVector::<f64, 9>::from_column_slice(&[1.0, 1.0, 1.0, 0.05, 0.1, 0.1, 0.1, 0.05, 0.01]);
    ekf.initialise(SVector::zeros(), sigma, 0);
    let mut rng = Lcg(3);
    let bias = 0.01;
    for k in 1..=30_000u64 {
        let t = k * 20 * MS; // 600 s of 50 Hz IMU, 10 Hz heading
        let out = ekf.set_imu(
            t,
            Vector3::new(0.0, 0.0, -9.81),
            Vector3::new(0.0, 0.0, bias + 0.002 * rng.next()),
        );
        assert_eq!(out, UpdateOutcome::Accepted);
        if k % 5 == 0 {
            assert_eq!(
                ekf.update_heading(t, 0.02 * rng.next(), 0.02),
                UpdateOutcome::Accepted
            );
        }
    }
    let x = ekf.state();
    let p = ekf.covariance();
    assert!(
        (x[8] - bias).abs() < 3.0 * p[(8, 8)].sqrt() + 1e-4,
        "b_gz {} +- {}",
        x[8],
        p[(8, 8)].sqrt()
    );
    assert!((x[8] - bias).abs() < 1e-3, "b_gz {}", x[8]);
    assert!(x[IX_R].abs() < 1e-3, "r {}", x[IX_R]);
    assert!(x[IX_YAW].abs() < 0.02, "yaw {}", x[IX_YAW]);
    assert_eq!(ekf.counters().yaw_rate.accepted, 30_000);
}

#[test]
fn two_late_fixes_in_a_row_equal_in_order() {
    // The second late fix rolls back past checkpoints that the first one's re-run re-made.
    let fixes = [
        (3 * S + 7 * MS, Vector3::new(12.0, -4.5, 20.2)),
        (3 * S + 900 * MS, Vector3::new(12.6, -4.4, 20.1)),
    ];
    let cov = Matrix3::new(1.0, 0.2, 0.0, 0.2, 2.0, 0.1, 0.0, 0.1, 0.5);
    let feed = |ekf: &mut Ekf<LinearModel<8>, 8>, lag_ns: u64| {
        let mut rng = Lcg(9);
        let mut pending: Vec<_> = fixes.iter().map(|&(s, z)| (s + lag_ns, s, z)).collect();
        let mut t = S;
        while t <= 6 * S {
            pending.retain(|&(arrival, stamp, z)| {
                if arrival < t {
                    assert_eq!(ekf.update_position(stamp, z, cov), UpdateOutcome::Accepted);
                    false
                } else {
                    true
                }
            });
            ekf.set_imu(
                t,
                Vector3::new(0.0, 0.0, -9.81),
                Vector3::new(0.0, 0.0, 0.01 + 0.002 * rng.next()),
            );
            if (t / (10 * MS)) % 14 == 3 {
                ekf.update_dvl(t, Vector3::new(0.8, 0.1, 0.0), 0.02);
            }
            t += 20 * MS;
        }
    };
    let mut in_order = filter(EkfConfig::default());
    feed(&mut in_order, 0);
    let mut late = filter(EkfConfig::default());
    feed(&mut late, 1_500 * MS);
    assert_eq!(in_order.counters().late_applied, 0);
    assert_eq!(late.counters().late_applied, 2);
    assert_eq!(late.counters().position.accepted, 2);
    let dx = max_diff(in_order.state().as_slice(), late.state().as_slice());
    let dp = max_diff(
        in_order.covariance().as_slice(),
        late.covariance().as_slice(),
    );
    assert!(dx < 1e-9 && dp < 1e-9, "dx {dx} dp {dp}");
}

#[test]
fn innovations_are_recorded_once_per_update_with_their_verdict() {
    let mut ekf = Ekf::new(cv_model(), EkfConfig::default()).unwrap();
    ekf.set_record_innovations(true);
    ekf.update_position(0, Vector3::new(0.0, 0.0, 5.0), Matrix3::identity());
    assert_eq!(
        ekf.drain_innovations().count(),
        0,
        "initialisation is no update"
    );
    ekf.update_depth(S / 10, 5.5, 0.1);
    // 100 m off with a 1 m sigma: gated.
    ekf.update_position(S / 5, Vector3::new(100.0, 0.0, 5.0), Matrix3::identity());
    let events: Vec<_> = ekf.drain_innovations().collect();
    assert_eq!(events.len(), 2);
    let depth = &events[0];
    assert_eq!(depth.kind, MeasurementKind::Depth);
    assert_eq!(depth.stamp_ns, S / 10);
    assert!(!depth.gated);
    assert_eq!(depth.innovation.innovation().len(), 1);
    let y = depth.innovation.innovation()[0];
    let s = depth.innovation.covariance()[0];
    assert!((y - 0.5).abs() < 1e-9, "y = z - h(x) = 5.5 - 5.0, got {y}");
    assert!((depth.innovation.nis - y * y / s).abs() < 1e-12);
    let fix = &events[1];
    assert_eq!(fix.kind, MeasurementKind::Position);
    assert!(fix.gated);
    assert_eq!(fix.innovation.covariance().len(), 9);
    assert!(fix.innovation.nis > CHI2_999_3);
    // Off: nothing is kept.
    ekf.set_record_innovations(false);
    ekf.update_depth(S / 2, 5.0, 0.1);
    assert_eq!(ekf.drain_innovations().count(), 0);
}

/// `Driven`, poisoned (NaN) above 1e9 of thrust X, batchable: filters with the same
/// `group` share a derivative; `calls` counts the batch calls and the states they held.
#[derive(Clone)]
struct Lockstep {
    model: Driven,
    group: u8,
    calls: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    states: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}
impl ProcessModel<8> for Lockstep {
    fn name(&self) -> &str {
        "lockstep"
    }
    fn derivative(&self, x: &V8, inputs: &Inputs) -> (V8, M8) {
        let (mut f, j) = self.model.derivative(x, inputs);
        if inputs.tau_body[0] > 1e9 {
            f[IX_NORTH] = f64::NAN;
        }
        (f, j)
    }
    fn process_noise(&self) -> M8 {
        self.model.process_noise()
    }
    fn uses_imu(&self) -> bool {
        false
    }
}
impl BatchProcessModel<8> for Lockstep {
    fn same_derivative(&self, other: &Self) -> bool {
        self.group == other.group
    }
    fn derivative_batch(&self, x: &[V8], inputs: &[Inputs], out: &mut [(V8, M8)]) {
        use std::sync::atomic::Ordering::Relaxed;
        self.calls.fetch_add(1, Relaxed);
        self.states.fetch_add(x.len(), Relaxed);
        for ((x, inputs), out) in x.iter().zip(inputs).zip(out) {
            *out = self.derivative(x, inputs);
        }
    }
}

/// Batched prediction changes nothing: two fleets of filters fed the same telemetry, one
/// message per filter per round, one fleet predicted in batches before each round
/// (`prediction_stamp`, `predict_batch`), give the same states, covariances, clocks and
/// counters bit for bit, through different sub-step counts, two derivative groups, a filter
/// that starts uninitialised, ignored and invalid messages, late fixes and a divergence.
#[test]
fn batched_prediction_equals_one_filter_at_a_time() {
    use shoal_protocol::{Depth, Heading, Imu, Point, PositionFix};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};
    const FILTERS: usize = 6;
    let calls = Arc::new(AtomicUsize::new(0));
    let states = Arc::new(AtomicUsize::new(0));
    let fleet = || {
        (0..FILTERS)
            .map(|i| {
                let model = Lockstep {
                    model: Driven(cv_model()),
                    group: u8::from(i == 4),
                    calls: calls.clone(),
                    states: states.clone(),
                };
                let mut ekf = Ekf::new(model, EkfConfig::default()).unwrap();
                ekf.set_thrust_fn(Box::new(|cmd: &[f64]| {
                    Vector6::new(cmd[0], 0.0, 0.0, 0.0, 0.0, cmd[1])
                }));
                // Filter 5 waits for its first fix.
                if i != 5 {
                    ekf.initialise(x0(), V8::from_element(0.5), S + i as u64 * 7 * MS);
                }
                ekf
            })
            .collect::<Vec<_>>()
    };
    let (mut plain, mut batched) = (fleet(), fleet());
    let mut scratch = BatchScratch::default();
    let mut rng = Lcg(9);
    let mut clock = [S; FILTERS];
    let mut predicted = 0;
    for round in 0..300 {
        let msgs: Vec<Telemetry> = (0..FILTERS)
            .map(|i| {
                // 1-250 ms apart: from one sub-step to several.
                clock[i] += (1.0 + 125.0 * (rng.next() + 1.0)) as u64 * MS;
                let t = clock[i];
                let header = MsgHeader::new(t, round);
                let v3 = |x, y, z| shoal_protocol::Vector3 { x, y, z };
                match (round as usize + i) % 7 {
                    0 => Telemetry::Dvl(Dvl {
                        header,
                        velocity_body_mps: v3(0.8 + 0.01 * rng.next(), 0.1, 0.0),
                        bottom_lock: rng.next() > -0.6,
                        velocity_sigma_mps: 0.02,
                    }),
                    1 => Telemetry::Depth(Depth {
                        header,
                        pressure_pa: 0.0,
                        depth_m: 20.0 + 0.05 * rng.next(),
                        depth_sigma_m: 0.05,
                    }),
                    2 => Telemetry::Heading(Heading {
                        header,
                        yaw_rad: 0.3 + 0.01 * rng.next(),
                        yaw_sigma_rad: 0.02,
                    }),
                    3 => Telemetry::Thrusters(ThrusterState {
                        header,
                        // Filter 3's thrust poisons its model for a while: a divergence.
                        rotor_command: if i == 3 && round == 101 {
                            vec![2e9, 0.0]
                        } else if round == 52 {
                            vec![f64::NAN, 0.0]
                        } else {
                            vec![40.0 * rng.next(), 2.0 * rng.next()]
                        },
                        thrust_n: vec![],
                    }),
                    4 => Telemetry::Imu(Imu {
                        header,
                        specific_force_body_mps2: v3(0.0, 0.0, -9.81),
                        angular_rate_body_radps: v3(0.0, 0.0, 0.01),
                        has_orientation: false,
                        ned_from_body: Default::default(),
                    }),
                    5 => Telemetry::Fix(PositionFix {
                        header,
                        source: 0,
                        position_ned_m: Point {
                            x: 10.0 + rng.next(),
                            y: -5.0 + rng.next(),
                            z: 20.0,
                        },
                        covariance_ned_m2: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5],
                    }),
                    _ => {
                        // A late fix, 0.5 s old (re-run through the history).
                        let late = MsgHeader::new(t - 500 * MS, round);
                        Telemetry::Fix(PositionFix {
                            header: late,
                            source: 0,
                            position_ned_m: Point {
                                x: 10.0,
                                y: -5.0,
                                z: 20.0,
                            },
                            covariance_ned_m2: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5],
                        })
                    }
                }
            })
            .collect();
        let mut due: Vec<(&mut Ekf<Lockstep, 8>, u64)> = batched
            .iter_mut()
            .zip(&msgs)
            .filter_map(|(f, m)| f.prediction_stamp(m).map(|s| (f, s)))
            .collect();
        predicted += Ekf::predict_batch(&mut due, &mut scratch);
        for ((a, b), m) in plain.iter_mut().zip(batched.iter_mut()).zip(&msgs) {
            let (oa, ob) = (a.apply_telemetry(m), b.apply_telemetry(m));
            assert_eq!(oa, ob, "round {round}: {m:?}");
            assert_eq!(a.state(), b.state(), "round {round}");
            assert_eq!(a.covariance(), b.covariance(), "round {round}");
            assert_eq!(a.stamp_ns(), b.stamp_ns(), "round {round}");
            assert_eq!(a.counters(), b.counters(), "round {round}");
        }
    }
    // The comparison covered what it claims: batches of several filters, a reset, the
    // late path and the filter initialised by a fix.
    let (calls, states) = (calls.load(Relaxed), states.load(Relaxed));
    assert!(predicted > 500, "{predicted} predictions batched");
    assert!(
        2 * states > 3 * calls,
        "{states} states in {calls} batch calls"
    );
    assert!(batched[3].counters().resets >= 1);
    assert!(batched.iter().all(|f| f.counters().late_applied > 0));
    assert!(batched[5].counters().initialisations >= 1);
}

/// A vehicle moving at (0.5, 0.2) m/s north and east from the origin at 20 m depth, with
/// DVL at 10 Hz, from 0.1 s to `until_ns`. Fix `k` (stamp, north offset in m) is delivered
/// `delay_ns` after its stamp; the outcomes of the fixes come back in order.
fn drive_with_fixes(
    ekf: &mut Ekf<LinearModel<8>, 8>,
    fixes: &[(u64, f64)],
    delay_ns: u64,
    until_ns: u64,
) -> Vec<UpdateOutcome> {
    let truth = |t_ns: u64| {
        let t = t_ns as f64 * 1e-9;
        Vector3::new(0.5 * t, 0.2 * t, 20.0)
    };
    let cov = Matrix3::identity() * 0.25;
    let mut out = Vec::new();
    let mut next = 0;
    let mut t = 100 * MS;
    while t <= until_ns {
        while next < fixes.len() && fixes[next].0 + delay_ns <= t {
            let (stamp, offset_m) = fixes[next];
            let fix = truth(stamp) + Vector3::new(offset_m, 0.0, 0.0);
            out.push(ekf.update_position(stamp, fix, cov));
            next += 1;
        }
        ekf.update_dvl(t, Vector3::new(0.5, 0.2, 0.0), 0.01);
        t += 100 * MS;
    }
    out
}

fn horizontal_error_m(ekf: &Ekf<LinearModel<8>, 8>) -> f64 {
    let t = ekf.stamp_ns() as f64 * 1e-9;
    let x = ekf.state();
    (x[IX_NORTH] - 0.5 * t).hypot(x[IX_EAST] - 0.2 * t)
}

#[test]
fn an_outlier_first_fix_is_re_anchored_by_the_two_fixes_after_it() {
    use UpdateOutcome::{Accepted, Gated, Initialised};
    // The first fix is 12 m off; the next ones are good.
    let fixes = [(S, 12.0), (11 * S, 0.0), (21 * S, 0.0), (31 * S, 0.0)];
    for delay_ns in [0, 1_500 * MS] {
        let mut ekf = Ekf::new(cv_model(), EkfConfig::default()).unwrap();
        let out = drive_with_fixes(&mut ekf, &fixes, delay_ns, 45 * S);
        // The second fix disagrees: one against one, no majority. The third agrees with the
        // second and re-anchors (its own verdict stays gated); the fourth is accepted.
        assert_eq!(
            out,
            [Initialised, Gated, Gated, Accepted],
            "delay {delay_ns}"
        );
        let c = ekf.counters();
        assert_eq!((c.reanchors, c.resets), (1, 0));
        assert_eq!((c.position.gated, c.position.accepted), (2, 1));
        assert!(
            horizontal_error_m(&ekf) < 0.5,
            "{}",
            horizontal_error_m(&ekf)
        );
        assert_spd(ekf.covariance());
    }
    // Without the confirmation the gated-fix guard resets at the third gated fix: the
    // filter stays 12 m off until then.
    let cfg = EkfConfig {
        confirm_initial_fix: false,
        ..EkfConfig::default()
    };
    let mut ekf = Ekf::new(cv_model(), cfg).unwrap();
    let out = drive_with_fixes(&mut ekf, &fixes, 0, 45 * S);
    assert_eq!(out, [Initialised, Gated, Gated, Gated]);
    assert_eq!(ekf.last_reset(), Some(ResetReason::GatedFixes(3)));
    assert_eq!(ekf.counters().reanchors, 0);
}

#[test]
fn a_re_anchoring_is_not_undone_by_a_late_event_before_it() {
    // The third fix (stamped 21 s) arrives at 22 s and re-anchors; the drive stops at 22 s.
    let mut ekf = Ekf::new(cv_model(), EkfConfig::default()).unwrap();
    let fixes = [(S, 12.0), (11 * S, 0.0), (21 * S, 0.0)];
    drive_with_fixes(&mut ekf, &fixes, 1_000 * MS, 22 * S);
    assert_eq!(ekf.counters().reanchors, 1);
    assert_eq!(ekf.stamp_ns(), 22 * S);
    let before = *ekf.state();
    assert!(horizontal_error_m(&ekf) < 0.5);
    // A DVL sample stamped 20.5 s, within the 3-s history window: re-running from before
    // the re-anchoring would re-apply the third fix without its vote and put the filter
    // 12 m off again. There is no checkpoint before the re-anchoring, so it is dropped.
    let out = ekf.update_dvl(20 * S + 500 * MS, Vector3::new(0.5, 0.2, 0.0), 0.01);
    assert_eq!(out, UpdateOutcome::LateDropped);
    assert_eq!(*ekf.state(), before);
    // Later events still go through the late path.
    let out = ekf.update_dvl(21 * S + 950 * MS, Vector3::new(0.5, 0.2, 0.0), 0.01);
    assert_eq!(out, UpdateOutcome::Accepted);
    assert_eq!(
        ekf.counters().late_applied,
        3,
        "two late fixes, one DVL sample"
    );
}

#[test]
fn a_confirmed_filter_is_never_re_anchored() {
    use UpdateOutcome::{Accepted, Gated, Initialised};
    // A good first fix, an outlier, a good fix (confirms), then two outliers that agree with
    // each other: gated, as for any confirmed filter.
    let fixes = [
        (S, 0.0),
        (11 * S, 15.0),
        (21 * S, 0.0),
        (31 * S, 15.0),
        (41 * S, 15.0),
    ];
    let mut ekf = Ekf::new(cv_model(), EkfConfig::default()).unwrap();
    let out = drive_with_fixes(&mut ekf, &fixes, 0, 45 * S);
    assert_eq!(out, [Initialised, Gated, Accepted, Gated, Gated]);
    assert_eq!(ekf.counters().reanchors, 0);
    assert!(horizontal_error_m(&ekf) < 0.5);
    // Confirmed by the first fix after it: the same two outliers right after are gated.
    let fixes = [(S, 0.0), (11 * S, 0.0), (21 * S, 15.0), (31 * S, 15.0)];
    let mut ekf = Ekf::new(cv_model(), EkfConfig::default()).unwrap();
    let out = drive_with_fixes(&mut ekf, &fixes, 0, 45 * S);
    assert_eq!(out, [Initialised, Accepted, Gated, Gated]);
    assert_eq!(ekf.counters().reanchors, 0);
}

#[test]
fn a_model_driven_by_the_gyro_always_takes_its_z_sample() {
    // The INS model's attitude comes from the gyro: its filter applies the gyro z as a
    // measurement of r + b_gz at the IMU's own per-sample noise, with gyro updates off in
    // the configuration.
    let imu = shoal_protocol::ImuConfig::default();
    let model = crate::InsModel::new(&imu, &crate::KinematicConfig::default()).unwrap();
    let cfg = EkfConfig::default();
    assert!(!cfg.gyro_updates, "the default");
    let mut ekf = Ekf::new(model, cfg).unwrap();
    assert!(ekf.config().gyro_updates);
    let sigma = ekf.config().gyro_sigma_radps;
    assert!(
        (sigma - 0.000_339_4 * 50f64.sqrt()).abs() < 1e-15,
        "{sigma}"
    );
    ekf.initialise(SVector::zeros(), SVector::from_element(0.1), 0);
    for k in 1..=10u64 {
        let out = ekf.set_imu(
            k * 20 * MS,
            Vector3::new(0.0, 0.0, -9.81),
            Vector3::new(0.0, 0.0, 0.01),
        );
        assert_eq!(out, UpdateOutcome::Accepted);
    }
    assert_eq!(ekf.counters().yaw_rate.accepted, 10);
    // The others keep what the configuration says.
    let plain = Ekf::new(
        crate::KinematicBiasModel::new(&imu, &crate::KinematicConfig::default()).unwrap(),
        EkfConfig::default(),
    )
    .unwrap();
    assert!(!plain.config().gyro_updates);
}
