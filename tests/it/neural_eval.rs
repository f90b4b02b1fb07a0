//! The neural process model end to end: `shoal sim` -> `shoal train` (bit-reproducible
//! weights) -> `NeuralModel::load` -> `Ekf<NeuralModel, 14>` on simulated telemetry, and the
//! full evaluation against the dynamic and kinematic filters (ignored: it takes trained
//! models; docs/neural.md has the commands and the figures).

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{SMatrix, SVector, Vector2};
use shoal_agents::{CourseSpec, FleetConfig, FleetSim, SensorPreset, SimEvent, layout_fleet};
use shoal_estimator::layout::{IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W};
use shoal_estimator::{
    DynamicConfig, DynamicModel, Ekf, EkfConfig, Inputs, KinematicBiasModel, KinematicConfig,
    KinematicModel, ProcessModel, generalized_thrust,
};
use shoal_neural::{FeatureConfig, Network, NeuralConfig, NeuralModel, Precision, SeriesBuilder};
use shoal_protocol::{RunLog, Telemetry, VehicleDescription};

fn shoal(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args(args)
        .output()
        .expect("run shoal");
    support::assert_success(&out, &format!("shoal {args:?}"));
    String::from_utf8(out.stdout).expect("utf-8")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Horizontal errors of one filter over one run (all, and within the DVL outage).
#[derive(Default)]
struct Errors {
    all: Vec<f64>,
    outage: Vec<f64>,
}

fn rmse(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

trait Filter {
    fn apply(&mut self, msg: &Telemetry);
    fn position(&self) -> Option<Vector2<f64>>;
}

impl<M: ProcessModel<N>, const N: usize> Filter for Ekf<M, N> {
    fn apply(&mut self, msg: &Telemetry) {
        self.apply_telemetry(msg);
    }
    fn position(&self) -> Option<Vector2<f64>> {
        let x: &SVector<f64, N> = self.state();
        self.is_initialised()
            .then(|| Vector2::new(x[IX_NORTH], x[IX_EAST]))
    }
}

fn with_thrust<M: ProcessModel<N> + 'static, const N: usize>(
    model: M,
    desc: &VehicleDescription,
) -> Box<dyn Filter> {
    let mut ekf = Ekf::new(model, EkfConfig::default()).unwrap();
    let desc = desc.clone();
    ekf.set_thrust_fn(Box::new(move |cmds| generalized_thrust(&desc, cmds)));
    Box::new(ekf)
}

/// Runs the filters on one simulated vehicle; the outage window is t = 120-210 s.
fn run(
    course: CourseSpec,
    scenario: SensorPreset,
    seed: u64,
    seconds: u64,
    mut filters: Vec<(String, Box<dyn Filter>)>,
) -> Vec<(String, Errors)> {
    let desc = VehicleDescription::builtin_or_file("rexrov").unwrap();
    let vehicles = layout_fleet("rov", 1, &[course], scenario).unwrap();
    let mut sim = FleetSim::new(&FleetConfig::new(vehicles, scenario, seed, desc)).unwrap();
    let mut errors: Vec<Errors> = filters.iter().map(|_| Errors::default()).collect();
    let mut out = Vec::new();
    while sim.now_ns() < seconds * 1_000_000_000 {
        out.clear();
        sim.step(&mut out);
        let mut truth = None;
        for e in &out {
            match &e.event {
                SimEvent::Telemetry(msg) => filters.iter_mut().for_each(|(_, f)| f.apply(msg)),
                SimEvent::Truth(t) => truth = Some(*t),
            }
        }
        if let Some(t) = truth {
            let stamp_s = t.header.stamp.as_secs_f64();
            let p = Vector2::new(t.position_ned_m.x, t.position_ned_m.y);
            for ((_, f), errs) in filters.iter().zip(errors.iter_mut()) {
                if let Some(est) = f.position() {
                    let e = (est - p).norm();
                    errs.all.push(e);
                    if scenario == SensorPreset::DvlOutage && (120.0..210.0).contains(&stamp_s) {
                        errs.outage.push(e);
                    }
                }
            }
        }
    }
    filters.into_iter().map(|(n, _)| n).zip(errors).collect()
}

#[test]
fn train_cli_is_reproducible_and_the_model_drives_a_filter() {
    let dir = support::temp_dir("neural-cli");
    let log = dir.join("random.mcap");
    shoal(&[
        "sim",
        "--course",
        "random",
        "--duration",
        "90",
        "--seed",
        "5",
        "--quiet",
        "--out",
        s(&log),
    ]);
    let train = |out: &PathBuf, seed: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            s(&log),
            "--epochs",
            "6",
            "--hidden",
            "8",
            "--seed",
            seed,
            "--quiet",
            "--out",
            s(out),
        ];
        args.extend_from_slice(extra);
        shoal(&args);
        std::fs::read(out).unwrap()
    };
    let path = |name: &str| dir.join(format!("{name}.safetensors"));
    let (a, b, c) = (path("a"), path("b"), path("c"));
    // The default: an ensemble of five, members trained on parallel threads.
    let (a_bytes, b_bytes, c_bytes) = (
        train(&a, "3", &[]),
        train(&b, "3", &[]),
        train(&c, "4", &[]),
    );
    assert!(
        a_bytes == b_bytes,
        "same seed and data must give the same file, byte for byte"
    );
    assert!(a_bytes != c_bytes, "another seed gives other weights");
    // Member m is the single network of seed + m, whatever thread trained it.
    let members = Network::load_ensemble(&a).unwrap();
    assert_eq!(members.len(), 5);
    for (m, seed) in [(0, "3"), (1, "4"), (4, "7")] {
        let single = path(&format!("single-{seed}"));
        train(&single, seed, &["--ensemble", "1"]);
        assert_eq!(
            members[m],
            Network::load(&single).unwrap(),
            "member {m} is not the single network of seed {seed}"
        );
    }

    // The report names every DOF, on validation and on the test log; with window targets
    // (1 s windows of ten 0.1 s samples) against their own target and, row by row, against
    // the truth.
    let report = |extra: &[&str], needles: &[&str]| {
        let mut args = vec!["train", s(&log)];
        args.extend_from_slice(extra);
        args.extend([
            "--epochs",
            "3",
            "--hidden",
            "8",
            "--test",
            s(&log),
            "--out",
            s(&c),
        ]);
        let out = shoal(&args);
        for needle in needles {
            assert!(out.contains(needle), "report lacks {needle:?}:\n{out}");
        }
    };
    report(
        &[],
        &[
            "u_dot",
            "r_dot",
            "seed 5: best validation loss",
            "ensemble of 5",
            "validation, vs dvl target",
            "test, vs true acceleration",
        ],
    );
    report(
        &["--target", "dvl-window", "--ensemble", "1"],
        &[
            "10 samples per target",
            "validation, vs dvl-window target",
            "test, vs true acceleration",
        ],
    );
    Network::load(&c).unwrap();

    // `--sweep`: the 7 activations x 4 optimisers grid, one table per architecture, in the
    // shape of the thesis' Tables 8 and 9, every cell a finite positive MSE.
    let out = shoal(&[
        "train",
        s(&log),
        "--sweep",
        "--arch",
        "per-dof,joint",
        "--epochs",
        "1",
        "--hidden",
        "4",
        "--quiet",
    ]);
    let tables: Vec<&str> = out.split("\nMSE of the ").skip(1).collect();
    assert_eq!(tables.len(), 2, "{out}");
    for (table, arch) in tables.iter().zip(["1-D (per-DOF)", "4-D (joint)"]) {
        assert!(table.starts_with(arch), "{table}");
        let rows: Vec<Vec<&str>> = table
            .lines()
            .filter(|l| l.starts_with("| ") && !l.starts_with("| Non-Linearity"))
            .map(|l| l.trim_matches('|').split('|').map(str::trim).collect())
            .collect();
        assert_eq!(rows.len(), 7, "{table}");
        for row in &rows {
            assert_eq!(row.len(), 5, "{row:?}");
            for cell in &row[1..] {
                let mse: f64 = cell.parse().unwrap_or_else(|_| panic!("{row:?}"));
                assert!(mse.is_finite() && mse > 0.0, "{row:?}");
            }
        }
    }

    // The trained file is a working process model: with the DVL on, a filter tracks BE1.
    assert_eq!(members[0].spec().hidden, vec![8]);
    let desc = VehicleDescription::builtin_or_file("rexrov").unwrap();
    let results = run(
        CourseSpec::Be1,
        SensorPreset::Nominal,
        11,
        60,
        vec![(
            "neural".into(),
            with_thrust(NeuralModel::load(&a).unwrap(), &desc),
        )],
    );
    let e = &results[0].1;
    assert!(e.all.len() > 550, "not tracking: {} samples", e.all.len());
    assert!(
        rmse(&e.all) < 1.0,
        "neural filter with DVL: {} m",
        rmse(&e.all)
    );

    // And through the service: `shoal demo` with the ensemble file as its neural model,
    // three vehicles, whose neural predictions the workers batch.
    let runs = dir.join("runs");
    shoal(&[
        "demo",
        "--vehicles",
        "3",
        "--course",
        "be1",
        "--scenario",
        "nominal",
        "--duration",
        "40",
        "--models",
        "kinematic,neural",
        "--neural-model",
        s(&a),
        "--quiet",
        "--out",
        s(&runs),
    ]);
    let run_dir = support::demo_run_dir(&runs);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap())
            .unwrap();
    // (A working filter, not an accuracy figure: the network had three epochs; a broken
    // neural path gives tens of metres or none.)
    for v in 0..3 {
        let neural = &summary["vehicles"][v]["models"]["neural"];
        let rmse_m = neural["rmse_m"].as_f64().expect("a neural rmse_m");
        assert!(rmse_m < 1.5, "demo neural filter: {neural}");
    }
    assert_eq!(summary["messages"]["rejected"].as_u64(), Some(0));
    // Replayed (batched over the log's blocks instead of the live queue), the neural
    // estimates come back bit for bit: batching does not depend on what was batched.
    let live_log = run_dir.join("fleet.mcap");
    let replayed = dir.join("replayed.mcap");
    shoal(&[
        "replay",
        s(&live_log),
        "--out",
        s(&replayed),
        "--models",
        "kinematic,neural",
        "--neural-model",
        s(&a),
        "--quiet",
    ]);
    let neural_of = |path: &Path| {
        let log = RunLog::read(path).unwrap();
        let mut e = support::estimates(&log);
        e.retain(|k, _| k.1 == "neural");
        e
    };
    let (live, replay) = (neural_of(&live_log), neural_of(&replayed));
    assert!(live.len() > 300, "{} live neural estimates", live.len());
    assert!(
        live == replay,
        "replayed neural estimates differ from the live ones"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The evaluation of docs/neural.md: the dynamic filter with true coefficients, the two
/// kinematic filters and one neural filter per model named in `SHOAL_NEURAL_MODELS`
/// (comma-separated safetensors paths; `a+b+c` is an ensemble of the members of those
/// files) on BE1-BE3 `dvl-outage`, seed 7, 300 s, as in
/// docs/accuracy.md, each neural model in both inference precisions (`name` in f32, the
/// default, and `name@f64`). Prints the outage and whole-run RMSE.
#[test]
#[ignore = "needs trained models: SHOAL_NEURAL_MODELS=a.safetensors,b.safetensors"]
fn neural_ekf_against_dynamic_and_kinematic_on_dvl_outage() {
    let models: Vec<String> = std::env::var("SHOAL_NEURAL_MODELS")
        .expect("SHOAL_NEURAL_MODELS=path,path")
        .split(',')
        .map(str::to_owned)
        .collect();
    let desc = VehicleDescription::builtin_or_file("rexrov").unwrap();
    println!(
        "{:<6} {:<40} {:>10} {:>10} {:>12}",
        "course", "model", "outage_m", "run_m", "vs_dynamic"
    );
    for course in [CourseSpec::Be1, CourseSpec::Be2, CourseSpec::Be3] {
        let imu = &desc.sensors.imu;
        let mut filters: Vec<(String, Box<dyn Filter>)> = vec![
            (
                "kinematic-nobias".into(),
                Box::new(
                    Ekf::new(
                        KinematicModel::new(imu, &KinematicConfig::default()).unwrap(),
                        EkfConfig::default(),
                    )
                    .unwrap(),
                ),
            ),
            (
                "kinematic".into(),
                Box::new(
                    Ekf::new(
                        KinematicBiasModel::new(imu, &KinematicConfig::default()).unwrap(),
                        EkfConfig::default(),
                    )
                    .unwrap(),
                ),
            ),
            (
                "dynamic".into(),
                with_thrust(
                    DynamicModel::new(&desc, &DynamicConfig::default()).unwrap(),
                    &desc,
                ),
            ),
            (
                "dynamic+bias".into(),
                with_thrust(
                    WithAccelBias::new(
                        DynamicModel::new(&desc, &DynamicConfig::default()).unwrap(),
                    ),
                    &desc,
                ),
            ),
        ];
        // Each model in the filter's default precision (f32), and again in f64.
        for m in &models {
            let mut model = load(m);
            model.set_imu(&desc.sensors.imu).unwrap();
            let exact = model.with_precision(Precision::F64);
            filters.push((m.clone(), with_thrust(model, &desc)));
            filters.push((format!("{m}@f64"), with_thrust(exact, &desc)));
        }
        let results = run(course.clone(), SensorPreset::DvlOutage, 7, 300, filters);
        acceleration_errors(course.clone(), &desc, &models);
        let dyn_outage = rmse(&results[2].1.outage);
        for (name, e) in &results {
            assert!(
                e.all.iter().all(|v| v.is_finite()),
                "{name}: non-finite error"
            );
            println!(
                "{:<6} {:<40} {:>10.4} {:>10.4} {:>12.3}",
                String::from(course.clone()),
                name,
                rmse(&e.outage),
                rmse(&e.all),
                rmse(&e.outage) / dyn_outage
            );
        }
    }
}

/// A model file, or `a+b+c`: an ensemble of the members of the files.
fn load(spec: &str) -> NeuralModel {
    let members = spec
        .split('+')
        .flat_map(|p| Network::load_ensemble(p).unwrap_or_else(|e| panic!("{p}: {e}")))
        .collect();
    NeuralModel::ensemble(members, &NeuralConfig::default()).unwrap()
}

/// Why the filters differ: per-DOF MSE against the true acceleration of the dynamic model
/// (true coefficients) and of each network, on the same samples (the course, nominal sensors,
/// seed 7; inputs from DVL, gyro and thrust as in training).
fn acceleration_errors(course: CourseSpec, desc: &VehicleDescription, models: &[String]) {
    let vehicles = layout_fleet("rov", 1, &[course], SensorPreset::Nominal).unwrap();
    let mut sim = FleetSim::new(&FleetConfig::new(
        vehicles,
        SensorPreset::Nominal,
        7,
        desc.clone(),
    ))
    .unwrap();
    let mut builder = SeriesBuilder::default();
    sim.run_until(300 * 1_000_000_000, |e| match &e.event {
        SimEvent::Telemetry(msg) => builder.push(msg),
        SimEvent::Truth(t) => builder.push_truth(t),
    });
    let data = builder.build(desc, &FeatureConfig::default());
    let dynamic = DynamicModel::new(desc, &DynamicConfig::default()).unwrap();
    let mse = |predict: &dyn Fn(&[f64]) -> [f64; 4]| {
        let mut sum = [0.0; 4];
        let mut n = 0.0;
        for i in 0..data.len() {
            if !data.truth[i].iter().all(|v| v.is_finite()) {
                continue;
            }
            let p = predict(data.input(i));
            for k in 0..4 {
                sum[k] += (p[k] - data.truth[i][k]).powi(2);
            }
            n += 1.0;
        }
        sum.map(|v| v / n)
    };
    let fossen = |x: &[f64]| {
        // The dynamic model's states after r are the gyro z bias and the trim pitch (zero
        // here).
        let mut state = SVector::<f64, { DynamicModel::N }>::zeros();
        state.fixed_rows_mut::<4>(4).copy_from_slice(&x[..4]);
        let inputs = shoal_estimator::Inputs {
            tau_body: nalgebra::Vector6::new(x[4], x[5], x[6], 0.0, 0.0, x[7]),
            thrust_valid: true,
            ..Default::default()
        };
        let (f, _) = dynamic.derivative(&state, &inputs);
        [f[4], f[5], f[6], f[7]]
    };
    let row = |name: &str, m: [f64; 4]| {
        println!(
            "  accel MSE vs truth {:<40} {}",
            name,
            m.map(|v| format!("{v:>10.3e}")).join(" ")
        );
    };
    row("dynamic (true coefficients)", mse(&fossen));
    for m in models {
        let net = load(m);
        row(m, mse(&|x: &[f64]| net.predict(x)));
    }
}

/// A 10-state model (the dynamic model) with the neural model's acceleration-bias states
/// added, four random walks on (u, v, w, r) with `NeuralConfig`'s default figures: the
/// evaluation reports the dynamic filter with them too, so that the neural filter's bias
/// states are not an advantage the comparison hides.
#[derive(Clone)]
struct WithAccelBias<M> {
    inner: M,
    psd: [f64; 4],
    sigma: [f64; 4],
}

impl<M> WithAccelBias<M> {
    fn new(inner: M) -> Self {
        let c = NeuralConfig::default();
        Self {
            inner,
            psd: c.accel_bias_psd,
            sigma: c.initial_accel_bias_sigma,
        }
    }
}

const VEL: [usize; 4] = [IX_U, IX_V, IX_W, IX_R];

impl<M: ProcessModel<10>> ProcessModel<14> for WithAccelBias<M> {
    fn name(&self) -> &str {
        "dynamic+bias"
    }
    fn derivative(
        &self,
        x: &SVector<f64, 14>,
        inputs: &Inputs,
    ) -> (SVector<f64, 14>, SMatrix<f64, 14, 14>) {
        let (fi, ji) = self
            .inner
            .derivative(&x.fixed_rows::<10>(0).into_owned(), inputs);
        let mut f = SVector::<f64, 14>::zeros();
        let mut j = SMatrix::<f64, 14, 14>::zeros();
        f.fixed_rows_mut::<10>(0).copy_from(&fi);
        j.fixed_view_mut::<10, 10>(0, 0).copy_from(&ji);
        for (k, &i) in VEL.iter().enumerate() {
            f[i] += x[10 + k];
            j[(i, 10 + k)] = 1.0;
        }
        (f, j)
    }
    fn process_noise(&self) -> SMatrix<f64, 14, 14> {
        let mut q = SMatrix::<f64, 14, 14>::zeros();
        q.fixed_view_mut::<10, 10>(0, 0)
            .copy_from(&self.inner.process_noise());
        for k in 0..4 {
            q[(10 + k, 10 + k)] = self.psd[k];
        }
        q
    }
    fn initial_extra_sigma(&self) -> SVector<f64, 14> {
        let mut s = SVector::<f64, 14>::zeros();
        s.fixed_rows_mut::<10>(0)
            .copy_from(&self.inner.initial_extra_sigma());
        for k in 0..4 {
            s[10 + k] = self.sigma[k];
        }
        s
    }
    fn gyro_bias_index(&self) -> Option<usize> {
        self.inner.gyro_bias_index()
    }
    fn uses_imu(&self) -> bool {
        self.inner.uses_imu()
    }
    fn pitch_index(&self) -> Option<usize> {
        self.inner.pitch_index()
    }
}
