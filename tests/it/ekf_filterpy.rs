//! Cross-check of the EKF core against Python `filterpy`'s `KalmanFilter` (Joseph-form
//! update): a linear 8-state model, explicit per-sub-step Phi and Qd from
//! `shoal_estimator::discretise` handed to filterpy, and a sequence of DVL, yaw-rate,
//! heading, depth and position (3-D and 2-D) updates with gating off. States and
//! covariances must agree to 1e-9 after every step.

use crate::support;

use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, Vector3};
use serde_json::{Value, json};
use shoal_estimator::layout::{IX_DOWN, IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW};
use shoal_estimator::{Ekf, EkfConfig, LinearModel, UpdateOutcome, discretise, substep_plan};

type M8 = SMatrix<f64, 8, 8>;
type V8 = SVector<f64, 8>;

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

fn rows(m: &DMatrix<f64>) -> Value {
    json!(
        (0..m.nrows())
            .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    )
}

fn dm<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> DMatrix<f64> {
    DMatrix::from_column_slice(R, C, m.as_slice())
}

fn model() -> LinearModel<8> {
    let mut f = M8::zeros();
    f[(IX_NORTH, IX_U)] = 1.0;
    f[(IX_NORTH, IX_V)] = -0.2;
    f[(IX_EAST, IX_V)] = 1.0;
    f[(IX_EAST, IX_U)] = 0.2;
    f[(IX_DOWN, IX_W)] = 1.0;
    f[(IX_YAW, IX_R)] = 1.0;
    f[(IX_U, IX_U)] = -0.1;
    f[(IX_U, IX_V)] = 0.05;
    f[(IX_V, IX_V)] = -0.2;
    f[(IX_W, IX_W)] = -0.3;
    f[(IX_R, IX_R)] = -0.4;
    let mut qc = M8::from_diagonal(&V8::from_column_slice(&[
        1e-3, 1e-3, 1e-3, 1e-5, 1e-2, 1e-2, 1e-3, 1e-4,
    ]));
    qc[(IX_U, IX_V)] = 2e-3;
    qc[(IX_V, IX_U)] = 2e-3;
    LinearModel::new(f, qc)
}

struct Run {
    case: Value,
    xs: Vec<V8>,
    ps: Vec<M8>,
}

fn selector(idx: &[usize]) -> DMatrix<f64> {
    let mut h = DMatrix::zeros(idx.len(), 8);
    for (r, c) in idx.iter().enumerate() {
        h[(r, *c)] = 1.0;
    }
    h
}

fn run(fix_updates_down: bool, seed: u64) -> Run {
    let cfg = EkfConfig {
        fix_updates_down,
        gating: shoal_estimator::GateConfig {
            enabled: false,
            ..Default::default()
        },
        ..Default::default()
    };
    let max_sub = cfg.max_substep_s;
    let m = model();
    let (f, qc) = (m.f, m.qc);
    let mut ekf = Ekf::new(m, cfg).expect("config");
    let x0 = V8::from_column_slice(&[10.0, -5.0, 20.0, 0.3, 0.8, 0.1, 0.0, 0.01]);
    let sigma0 = V8::from_column_slice(&[3.0, 3.0, 1.0, 0.3, 0.5, 0.5, 0.2, 0.05]);
    let mut t: u64 = 1_000_000_000;
    ekf.initialise(x0, sigma0, t);
    let case_x0: Vec<f64> = ekf.state().iter().copied().collect();
    let case_p0 = rows(&dm(ekf.covariance()));
    let mut rng = Lcg(seed);
    let mut steps = Vec::new();
    let (mut xs, mut ps) = (Vec::new(), Vec::new());
    for k in 0..160 {
        // Mostly 10-60 ms, every 13th step a 0.12-0.9 s gap (several sub-steps).
        let dt_ns = if k % 13 == 12 {
            120_000_000 + ((rng.next() + 1.0) * 390_000_000.0) as u64
        } else {
            10_000_000 + ((rng.next() + 1.0) * 25_000_000.0) as u64
        };
        let (n, h) = substep_plan(dt_ns, max_sub);
        let (phi, qd) = discretise(&f, &qc, h);
        let predict: Vec<Value> = (0..n)
            .map(|_| json!({"F": rows(&dm(&phi)), "Q": rows(&dm(&qd))}))
            .collect();
        t += dt_ns;
        let x = *ekf.state();
        let kind = k % 6;
        let (update, out) = match kind {
            0 => {
                let z = Vector3::new(x[IX_U], x[IX_V], x[IX_W])
                    + Vector3::new(rng.next(), rng.next(), rng.next()) * 0.05;
                let s = 0.02 + 0.03 * rng.next().abs();
                let r = DMatrix::identity(3, 3) * (s * s);
                let out = ekf.update_dvl(t, z, s);
                let h = selector(&[IX_U, IX_V, IX_W]);
                (
                    Some(json!({"z": z.as_slice(), "H": rows(&h), "R": rows(&r)})),
                    out,
                )
            }
            1 => {
                let z = x[IX_R] + 0.01 * rng.next();
                let s = 0.005;
                let out = ekf.update_yaw_rate(t, z, s);
                let r = DMatrix::from_element(1, 1, s * s);
                (
                    Some(json!({"z": [z], "H": rows(&selector(&[IX_R])), "R": rows(&r)})),
                    out,
                )
            }
            2 => {
                let z = x[IX_YAW] + 0.05 * rng.next();
                let s = 0.03;
                let out = ekf.update_heading(t, z, s);
                let r = DMatrix::from_element(1, 1, s * s);
                (
                    Some(json!({"z": [z], "H": rows(&selector(&[IX_YAW])), "R": rows(&r)})),
                    out,
                )
            }
            3 => {
                let z = x[IX_DOWN] + 0.1 * rng.next();
                let s = 0.05 + 0.05 * rng.next().abs();
                let out = ekf.update_depth(t, z, s);
                let r = DMatrix::from_element(1, 1, s * s);
                (
                    Some(json!({"z": [z], "H": rows(&selector(&[IX_DOWN])), "R": rows(&r)})),
                    out,
                )
            }
            4 => {
                let a = Matrix3::from_fn(|_, _| rng.next());
                let c = a * a.transpose() + Matrix3::identity() * 0.5;
                let z = Vector3::new(x[IX_NORTH], x[IX_EAST], x[IX_DOWN])
                    + Vector3::new(rng.next(), rng.next(), rng.next()) * 2.0;
                let out = ekf.update_position(t, z, c);
                let upd = if fix_updates_down {
                    let h = selector(&[IX_NORTH, IX_EAST, IX_DOWN]);
                    json!({"z": z.as_slice(), "H": rows(&h), "R": rows(&dm(&c))})
                } else {
                    let h = selector(&[IX_NORTH, IX_EAST]);
                    let c2 = dm(&c).view((0, 0), (2, 2)).into_owned();
                    json!({"z": [z.x, z.y], "H": rows(&h), "R": rows(&c2)})
                };
                (Some(upd), out)
            }
            _ => {
                ekf.predict_to(t);
                (None, UpdateOutcome::Accepted)
            }
        };
        assert_eq!(out, UpdateOutcome::Accepted, "step {k}");
        assert_eq!(ekf.stamp_ns(), t);
        steps.push(json!({"predict": predict, "update": update}));
        xs.push(*ekf.state());
        ps.push(*ekf.covariance());
    }
    Run {
        case: json!({"x0": case_x0, "P0": case_p0, "steps": steps}),
        xs,
        ps,
    }
}

#[test]
fn ekf_matches_filterpy_kalman_filter() {
    let runs = [run(true, 11), run(false, 23)];
    let input = json!({"cases": runs.iter().map(|r| r.case.clone()).collect::<Vec<_>>()});
    let dir = support::temp_dir("ekf-filterpy");
    let path = dir.join("sequence.json");
    std::fs::write(&path, serde_json::to_vec(&input).unwrap()).unwrap();
    let script = support::repo_root().join("tests/python/ekf_filterpy.py");
    let out = support::run_python(&script, &[path.to_str().unwrap()]);
    let out: Value = serde_json::from_str(&out).expect("filterpy output is JSON");
    let _ = std::fs::remove_dir_all(&dir);

    // |a - b| / max(1, |b|): absolute for small entries, relative for large ones.
    let diff = |a: f64, b: f64| (a - b).abs() / b.abs().max(1.0);
    for (c, run) in runs.iter().enumerate() {
        let case = &out["cases"][c];
        let (mut dx_max, mut dp_max) = (0.0f64, 0.0f64);
        assert_eq!(case["x"].as_array().unwrap().len(), run.xs.len());
        for (k, (x, p)) in run.xs.iter().zip(&run.ps).enumerate() {
            for i in 0..8 {
                let xr = case["x"][k][i].as_f64().unwrap();
                dx_max = dx_max.max(diff(x[i], xr));
                for j in 0..8 {
                    let pr = case["P"][k][i][j].as_f64().unwrap();
                    dp_max = dp_max.max(diff(p[(i, j)], pr));
                }
            }
        }
        println!("case {c}: max state diff {dx_max:.3e}, max covariance diff {dp_max:.3e}");
        assert!(dx_max < 1e-9, "case {c}: state differs by {dx_max}");
        assert!(dp_max < 1e-9, "case {c}: covariance differs by {dp_max}");
    }
}
