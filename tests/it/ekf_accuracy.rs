//! The filters on simulator data: every process model runs on the same simulated telemetry,
//! and its error against ground truth is measured. Prints tables (run with `--nocapture`);
//! the figures go into docs/accuracy.md.
//!
//! One simulation feeds several filter variants at once (models, gyro updates on or off,
//! fixes at their stamp or at their arrival), so that variants are compared on identical
//! telemetry. The campaign (3 courses x 2 scenarios x 5 seeds) runs once per test binary and
//! is shared by the tests that read it.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use nalgebra::{DMatrix, DVector, Matrix2, SVector, Vector2, Vector3};
use shoal_agents::{CourseSpec, FleetConfig, FleetSim, SensorPreset, SimEvent, layout_fleet};
use shoal_estimator::layout::{
    IX_ACCEL_ERROR, IX_BIAS_X, IX_DOWN, IX_EAST, IX_GYRO_BIAS_X, IX_GYRO_BIAS_Y, IX_GYRO_BIAS_Z,
    IX_NORTH, IX_R, IX_ROLL_INS, IX_U, IX_V, IX_W, IX_YAW,
};
use shoal_estimator::{
    DynamicConfig, DynamicGmModel, DynamicModel, Ekf, EkfConfig, FixOutliers, InsModel,
    KinematicBiasModel, KinematicConfig, KinematicModel, ProcessModel, generalized_thrust,
    wrap_angle,
};
use shoal_protocol::{GroundTruth, Telemetry, VehicleDescription};

/// Seeds of the campaign (dvl-outage and nominal tables).
const SEEDS: [u64; 5] = [7, 8, 9, 10, 11];
/// Seeds of the consistency (NEES) runs on BE2 nominal.
const NEES_SEEDS: [u64; 5] = [100, 101, 102, 103, 104];
const RUN_S: u64 = 300;

/// Errors of one filter over one run.
#[derive(Default, Clone)]
struct Errors {
    /// Horizontal position error (m) at each 10 Hz truth sample once initialised.
    all: Vec<f64>,
    /// The same during the DVL outage (t = 120-210 s), dvl-outage only.
    outage: Vec<f64>,
    /// Horizontal-position NEES at each truth sample (NaN while not initialised).
    nees_pos: Vec<f64>,
    /// Full-state NEES at each truth sample (NaN while not initialised).
    nees_full: Vec<f64>,
    /// Sum over samples of e_i^2 / P_ii per state, and the sample count.
    per_state: Vec<f64>,
    per_state_n: usize,
    /// Divergence resets (lock-outs included) during the run.
    resets: u64,
    /// Re-anchorings on an outlier first fix during the run.
    reanchors: u64,
    /// Fixes at which the copy kept for an ambiguous fix replaced the filter.
    fix_switches: u64,
    /// State dimension.
    dim: usize,
}

fn rmse(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Sample standard deviation.
fn std_dev(v: &[f64]) -> f64 {
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len().max(2) - 1) as f64).sqrt()
}

fn min_max(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(*x), hi.max(*x))
        })
}

/// "mean +- std (min-max)".
fn spread(v: &[f64]) -> String {
    let (lo, hi) = min_max(v);
    format!("{:.3} +- {:.3} ({:.3}-{:.3})", mean(v), std_dev(v), lo, hi)
}

/// What the truth says about every state a filter may carry.
struct Truth {
    base: [f64; 8],
    pitch_rad: f64,
    roll_rad: f64,
    gyro_bias_radps: Vector3<f64>,
    accel_bias_mps2: Vector3<f64>,
}

impl Truth {
    fn new(t: &GroundTruth, biases: (Vector3<f64>, Vector3<f64>)) -> Self {
        let q = &t.ned_from_body;
        let (roll, pitch, yaw) = nalgebra::UnitQuaternion::from_quaternion(
            nalgebra::Quaternion::new(q.w, q.x, q.y, q.z),
        )
        .euler_angles();
        let v = &t.velocity_body_mps;
        let mut base = [0.0; 8];
        base[IX_NORTH] = t.position_ned_m.x;
        base[IX_EAST] = t.position_ned_m.y;
        base[IX_DOWN] = t.position_ned_m.z;
        base[IX_YAW] = yaw;
        base[IX_U] = v.x;
        base[IX_V] = v.y;
        base[IX_W] = v.z;
        base[IX_R] = t.angular_rate_body_radps.z;
        Self {
            base,
            pitch_rad: pitch,
            roll_rad: roll,
            gyro_bias_radps: biases.1,
            accel_bias_mps2: biases.0,
        }
    }
}

/// Whether state `i` of model `name` has a ground truth to compare with: all but the
/// Gauss-Markov acceleration errors of `dynamic-gm` (model error, not a physical state).
fn has_truth(name: &str, i: usize) -> bool {
    name != "dynamic-gm" || !(IX_ACCEL_ERROR..IX_ACCEL_ERROR + 4).contains(&i)
}

trait Filter {
    fn apply(&mut self, msg: &Telemetry);
    fn position(&self) -> Option<Vector2<f64>>;
    /// Horizontal position covariance (north, east).
    fn position_cov(&self) -> Matrix2<f64>;
    /// Full-state error (yaw wrapped) and covariance, while initialised.
    fn full_error(&self, truth: &Truth) -> Option<(DVector<f64>, DMatrix<f64>)>;
    fn resets(&self) -> u64;
    fn reanchors(&self) -> u64;
    fn fix_switches(&self) -> u64;
    fn dim(&self) -> usize;
    fn set_fix_outliers(&mut self, outliers: Option<FixOutliers>);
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
    fn position_cov(&self) -> Matrix2<f64> {
        self.covariance()
            .fixed_view::<2, 2>(IX_NORTH, IX_NORTH)
            .into_owned()
    }
    fn full_error(&self, truth: &Truth) -> Option<(DVector<f64>, DMatrix<f64>)> {
        if !self.is_initialised() {
            return None;
        }
        let mut t = SVector::<f64, N>::zeros();
        t.fixed_rows_mut::<8>(0).copy_from_slice(&truth.base);
        if self.model().gyro_bias_index() == Some(IX_GYRO_BIAS_Z) {
            t[IX_GYRO_BIAS_Z] = truth.gyro_bias_radps.z;
        }
        if let Some(ip) = self.model().pitch_index() {
            t[ip] = truth.pitch_rad;
        }
        // The accelerometer biases, in the kinematic (bias) and INS models; roll and the
        // gyro x, y biases in the INS.
        let name = self.model().name();
        if name == "kinematic" || name == "kinematic-ins" {
            for k in 0..3 {
                t[IX_BIAS_X + k] = truth.accel_bias_mps2[k];
            }
        }
        if name == "kinematic-ins" {
            t[IX_ROLL_INS] = truth.roll_rad;
            t[IX_GYRO_BIAS_X] = truth.gyro_bias_radps.x;
            t[IX_GYRO_BIAS_Y] = truth.gyro_bias_radps.y;
        }
        let mut e = self.state() - t;
        e[IX_YAW] = wrap_angle(e[IX_YAW]);
        if name == "kinematic-ins" {
            e[IX_ROLL_INS] = wrap_angle(e[IX_ROLL_INS]);
        }
        let p = self.covariance();
        // The acceleration errors have no truth: the other states are compared, against
        // their marginal covariance.
        let compared: Vec<usize> = (0..N).filter(|&i| has_truth(name, i)).collect();
        let n = compared.len();
        Some((
            DVector::from_fn(n, |i, _| e[compared[i]]),
            DMatrix::from_fn(n, n, |i, k| p[(compared[i], compared[k])]),
        ))
    }
    fn resets(&self) -> u64 {
        self.counters().resets
    }
    fn reanchors(&self) -> u64 {
        self.counters().reanchors
    }
    fn fix_switches(&self) -> u64 {
        self.counters().fix_switches
    }
    fn dim(&self) -> usize {
        (0..N)
            .filter(|&i| has_truth(self.model().name(), i))
            .count()
    }
    fn set_fix_outliers(&mut self, outliers: Option<FixOutliers>) {
        Ekf::set_fix_outliers(self, outliers);
    }
}

#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
enum Model {
    Kinematic,
    KinematicBias,
    /// The strapdown INS (`InsModel`): full attitude from the gyro, noise from the IMU's
    /// figures.
    KinematicIns,
    Dynamic,
    /// The dynamic model on the nominal description (`rexrov-nominal`: the coefficients a
    /// user starts from, tens of percent off), the condition its model-error density is
    /// sized for.
    DynamicNominal,
    /// The dynamic model with Gauss-Markov acceleration-error states (`DynamicGmModel`),
    /// true description.
    DynamicGm,
    /// The same on the nominal description.
    DynamicGmNominal,
}

impl Model {
    /// Every model, in the order of the tables.
    const ALL: [Self; 7] = [
        Self::Kinematic,
        Self::KinematicBias,
        Self::KinematicIns,
        Self::Dynamic,
        Self::DynamicNominal,
        Self::DynamicGm,
        Self::DynamicGmNominal,
    ];

    fn name(self) -> &'static str {
        match self {
            Self::Kinematic => "kinematic-nobias",
            Self::KinematicBias => "kinematic",
            Self::KinematicIns => "kinematic-ins",
            Self::Dynamic => "dynamic",
            Self::DynamicNominal => "dynamic-nominal",
            Self::DynamicGm => "dynamic-gm",
            Self::DynamicGmNominal => "dynamic-gm-nominal",
        }
    }
}

/// How position fixes reach a filter.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
enum Fixes {
    /// At their measurement stamp (the late path of the filter).
    AtStamp,
    /// Re-stamped with their arrival time, as a naive filter would apply them.
    AtArrival,
}

/// One filter configuration fed by a simulation.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
struct Variant {
    model: Model,
    gyro_updates: bool,
    fixes: Fixes,
    /// `EkfConfig::robust_fixes` (fixes weighed by their outlier probability).
    robust_fixes: bool,
    /// `EkfConfig::confirm_initial_fix` (re-anchoring on an outlier first fix).
    confirm_initial_fix: bool,
    /// `EkfConfig::fix_hypotheses` (an ambiguous fix decided by the next one).
    fix_hypotheses: bool,
}

impl Variant {
    /// A model with the default configuration, fixes at their stamp.
    fn default_of(model: Model) -> Self {
        Self {
            model,
            gyro_updates: EkfConfig::default().gyro_updates,
            fixes: Fixes::AtStamp,
            robust_fixes: EkfConfig::default().robust_fixes,
            confirm_initial_fix: EkfConfig::default().confirm_initial_fix,
            fix_hypotheses: EkfConfig::default().fix_hypotheses,
        }
    }

    fn build(self, desc: &VehicleDescription) -> Box<dyn Filter> {
        let mut filter = self.build_model(desc);
        // As the service does: fixes weighed by their outlier probability, from the
        // description's acoustic figures.
        filter.set_fix_outliers(FixOutliers::from_acoustic(&desc.sensors.acoustic));
        filter
    }

    fn build_model(self, desc: &VehicleDescription) -> Box<dyn Filter> {
        let imu = &desc.sensors.imu;
        let cfg = EkfConfig {
            gyro_updates: self.gyro_updates,
            robust_fixes: self.robust_fixes,
            confirm_initial_fix: self.confirm_initial_fix,
            fix_hypotheses: self.fix_hypotheses,
            ..EkfConfig::default()
        };
        match self.model {
            Model::Kinematic => Box::new(
                Ekf::new(
                    KinematicModel::new(imu, &KinematicConfig::default()).unwrap(),
                    cfg,
                )
                .unwrap(),
            ),
            Model::KinematicBias => Box::new(
                Ekf::new(
                    KinematicBiasModel::new(imu, &KinematicConfig::default()).unwrap(),
                    cfg,
                )
                .unwrap(),
            ),
            Model::KinematicIns => Box::new(
                Ekf::new(
                    InsModel::new(imu, &KinematicConfig::default()).unwrap(),
                    cfg,
                )
                .unwrap(),
            ),
            Model::Dynamic | Model::DynamicNominal | Model::DynamicGm | Model::DynamicGmNominal => {
                let d = if matches!(self.model, Model::DynamicNominal | Model::DynamicGmNominal) {
                    VehicleDescription::builtin_or_file("rexrov-nominal").unwrap()
                } else {
                    desc.clone()
                };
                let config = DynamicConfig::default();
                if matches!(self.model, Model::DynamicGm | Model::DynamicGmNominal) {
                    thrust_driven(DynamicGmModel::new(&d, &config).unwrap(), cfg, d)
                } else {
                    thrust_driven(DynamicModel::new(&d, &config).unwrap(), cfg, d)
                }
            }
        }
    }
}

/// A filter of a thrust-driven model on description `d`.
fn thrust_driven<M: ProcessModel<N> + 'static, const N: usize>(
    model: M,
    cfg: EkfConfig,
    d: VehicleDescription,
) -> Box<dyn Filter> {
    let mut ekf = Ekf::new(model, cfg).unwrap();
    ekf.set_thrust_fn(Box::new(move |cmds| generalized_thrust(&d, cmds)));
    Box::new(ekf)
}

/// Runs one simulation and feeds every variant the same telemetry.
fn run(
    course: &CourseSpec,
    scenario: SensorPreset,
    seed: u64,
    seconds: u64,
    variants: &[Variant],
) -> Vec<Errors> {
    let desc = VehicleDescription::builtin_or_file("rexrov").unwrap();
    let vehicles = layout_fleet("rov", 1, std::slice::from_ref(course), scenario).unwrap();
    let mut sim = FleetSim::new(&FleetConfig::new(vehicles, scenario, seed, desc.clone())).unwrap();
    let mut filters: Vec<Box<dyn Filter>> = variants.iter().map(|v| v.build(&desc)).collect();
    let mut errors: Vec<Errors> = filters
        .iter()
        .map(|f| Errors {
            per_state: vec![0.0; f.dim()],
            dim: f.dim(),
            ..Errors::default()
        })
        .collect();
    let mut out = Vec::new();
    let end_ns = seconds * 1_000_000_000;
    while sim.now_ns() < end_ns {
        out.clear();
        sim.step(&mut out);
        let mut truth = None;
        for e in &out {
            match &e.event {
                SimEvent::Telemetry(Telemetry::Fix(fix)) => {
                    let mut late = *fix;
                    late.header.stamp = shoal_protocol::Time::from_ns(e.arrival_ns);
                    for (f, v) in filters.iter_mut().zip(variants) {
                        match v.fixes {
                            Fixes::AtStamp => f.apply(&Telemetry::Fix(*fix)),
                            Fixes::AtArrival => f.apply(&Telemetry::Fix(late)),
                        }
                    }
                }
                SimEvent::Telemetry(msg) => filters.iter_mut().for_each(|f| f.apply(msg)),
                SimEvent::Truth(t) => truth = Some(*t),
            }
        }
        // Compare after the step's telemetry (the IMU at the same stamp) is applied.
        let Some(t) = truth else { continue };
        let stamp_s = t.header.stamp.as_secs_f64();
        let truth = Truth::new(&t, sim.imu_biases(0).expect("the vehicle has an IMU"));
        let p = Vector2::new(t.position_ned_m.x, t.position_ned_m.y);
        for (f, errs) in filters.iter().zip(errors.iter_mut()) {
            let Some(est) = f.position() else {
                errs.nees_pos.push(f64::NAN);
                errs.nees_full.push(f64::NAN);
                continue;
            };
            let d = est - p;
            errs.all.push(d.norm());
            if scenario == SensorPreset::DvlOutage && (120.0..210.0).contains(&stamp_s) {
                errs.outage.push(d.norm());
            }
            let nees = f.position_cov().cholesky().map(|c| d.dot(&c.solve(&d)));
            errs.nees_pos.push(nees.unwrap_or(f64::INFINITY));
            let (e, cov) = f.full_error(&truth).expect("initialised");
            let full = cov.clone().cholesky().map(|c| e.dot(&c.solve(&e)));
            errs.nees_full.push(full.unwrap_or(f64::INFINITY));
            if stamp_s >= 30.0 {
                for i in 0..errs.dim {
                    errs.per_state[i] += e[i] * e[i] / cov[(i, i)];
                }
                errs.per_state_n += 1;
            }
        }
        for (f, errs) in filters.iter().zip(errors.iter_mut()) {
            errs.resets = f.resets();
            errs.reanchors = f.reanchors();
            errs.fix_switches = f.fix_switches();
        }
    }
    errors
}

/// [`run`] of [`RUN_S`] per seed, one thread per seed; the results in seed order.
fn run_seeds(
    course: &CourseSpec,
    scenario: SensorPreset,
    seeds: &[u64],
    variants: &[Variant],
) -> Vec<Vec<Errors>> {
    std::thread::scope(|s| {
        let handles: Vec<_> = seeds
            .iter()
            .map(|&seed| s.spawn(move || run(course, scenario, seed, RUN_S, variants)))
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

type Key = (String, &'static str, u64, Variant);

/// Results of the whole campaign, keyed by (course, scenario, seed, variant).
struct Campaign {
    runs: BTreeMap<Key, Errors>,
}

fn courses() -> [CourseSpec; 3] {
    [CourseSpec::Be1, CourseSpec::Be2, CourseSpec::Be3]
}

fn scenario_name(s: SensorPreset) -> &'static str {
    match s {
        SensorPreset::Nominal => "nominal",
        SensorPreset::DvlOutage => "dvl-outage",
        SensorPreset::SurfaceGps => "surface-gps",
    }
}

/// Every variant of the campaign: each model with gyro updates off and on, the bias models
/// with fixes at arrival (default gyro setting), and the dynamic variants of [`Model`] on
/// their defaults.
fn campaign_variants() -> Vec<Variant> {
    let mut v = Vec::new();
    // The INS (its gyro updates are always on), the dynamic model on the nominal
    // description, and with coloured model error.
    for model in [
        Model::KinematicIns,
        Model::DynamicNominal,
        Model::DynamicGm,
        Model::DynamicGmNominal,
    ] {
        v.push(Variant::default_of(model));
    }
    for model in [Model::Kinematic, Model::KinematicBias, Model::Dynamic] {
        for gyro_updates in [false, true] {
            v.push(Variant {
                gyro_updates,
                ..Variant::default_of(model)
            });
        }
    }
    for model in [Model::KinematicBias, Model::Dynamic] {
        v.push(Variant {
            fixes: Fixes::AtArrival,
            ..Variant::default_of(model)
        });
    }
    v
}

fn campaign() -> &'static Campaign {
    static CAMPAIGN: OnceLock<Campaign> = OnceLock::new();
    CAMPAIGN.get_or_init(|| {
        let variants = campaign_variants();
        let mut jobs = Vec::new();
        for course in courses() {
            for scenario in [SensorPreset::Nominal, SensorPreset::DvlOutage] {
                for seed in SEEDS {
                    jobs.push((course.clone(), scenario, seed));
                }
            }
        }
        // Two worker threads (the machine has two cores); results are keyed, so the order
        // of completion does not matter.
        let jobs = std::sync::Mutex::new(jobs);
        let runs = std::sync::Mutex::new(BTreeMap::new());
        std::thread::scope(|s| {
            for _ in 0..2 {
                s.spawn(|| {
                    loop {
                        let Some((course, scenario, seed)) = jobs.lock().unwrap().pop() else {
                            break;
                        };
                        let errors = run(&course, scenario, seed, RUN_S, &variants);
                        let mut runs = runs.lock().unwrap();
                        for (v, e) in variants.iter().zip(errors) {
                            runs.insert(
                                (
                                    String::from(course.clone()),
                                    scenario_name(scenario),
                                    seed,
                                    *v,
                                ),
                                e,
                            );
                        }
                    }
                });
            }
        });
        Campaign {
            runs: runs.into_inner().unwrap(),
        }
    })
}

impl Campaign {
    fn get(&self, course: &str, scenario: &'static str, seed: u64, v: Variant) -> &Errors {
        &self.runs[&(course.to_owned(), scenario, seed, v)]
    }

    /// One figure of a variant over the seeds.
    fn over_seeds(
        &self,
        course: &str,
        scenario: &'static str,
        v: Variant,
        f: impl Fn(&Errors) -> f64,
    ) -> Vec<f64> {
        SEEDS
            .iter()
            .map(|&s| f(self.get(course, scenario, s, v)))
            .collect()
    }
}

fn course_names() -> [&'static str; 3] {
    ["be1", "be2", "be3"]
}

#[test]
fn filters_on_simulated_courses() {
    let c = campaign();
    let models = Model::ALL;
    println!(
        "Horizontal RMSE (m), {} seeds {:?}, default config (gyro updates {}): mean +- std (min-max)",
        SEEDS.len(),
        SEEDS,
        EkfConfig::default().gyro_updates
    );
    println!(
        "{:<5} {:<11} {:<15} {:<34} {:<34} {:>6}",
        "course", "scenario", "model", "rmse_m", "outage_rmse_m", "resets"
    );
    for course in course_names() {
        for scenario in ["nominal", "dvl-outage"] {
            for model in models {
                let v = Variant::default_of(model);
                let all = c.over_seeds(course, scenario, v, |e| rmse(&e.all));
                let outage = c.over_seeds(course, scenario, v, |e| rmse(&e.outage));
                let resets: u64 = SEEDS
                    .iter()
                    .map(|&s| c.get(course, scenario, s, v).resets)
                    .sum();
                println!(
                    "{course:<5} {scenario:<11} {:<15} {:<34} {:<34} {resets:>6}",
                    model.name(),
                    spread(&all),
                    if scenario == "nominal" {
                        "-".to_owned()
                    } else {
                        spread(&outage)
                    },
                );
                for (seed, e) in SEEDS.iter().map(|&s| (s, c.get(course, scenario, s, v))) {
                    assert!(e.all.iter().all(|x| x.is_finite()));
                    // Initialised from the first fix and never reset (the plain kinematic
                    // filter diverges in outages and is reset by the lock-out guard: not
                    // asserted).
                    if model != Model::Kinematic {
                        assert!(
                            e.all.len() > 2900 && e.resets == 0,
                            "{} {course} {scenario} seed {seed}: {} samples, {} resets",
                            model.name(),
                            e.all.len(),
                            e.resets
                        );
                    }
                    // All sensors on: every model tracks the vehicle (the design's 1 m target).
                    if scenario == "nominal" {
                        let r = rmse(&e.all);
                        assert!(
                            r < 1.0,
                            "{} {course} nominal seed {seed}: {r}",
                            model.name()
                        );
                    }
                }
            }
        }
    }
    // The design's targets against the fair (bias-estimating) kinematic filter, on every
    // course and seed: during the 90 s DVL outage at most 0.6 x its RMSE, over the whole
    // run no worse than it + 5 %.
    // The same targets hold for the dynamic model with Gauss-Markov model error.
    for model in [Model::Dynamic, Model::DynamicGm] {
        println!(
            "{} / kinematic-bias during the outage, per seed:",
            model.name()
        );
        for course in course_names() {
            let dynamic = Variant::default_of(model);
            let kin = Variant::default_of(Model::KinematicBias);
            let mut ratios = Vec::new();
            for seed in SEEDS {
                let (d, k) = (
                    c.get(course, "dvl-outage", seed, dynamic),
                    c.get(course, "dvl-outage", seed, kin),
                );
                let (d_out, k_out) = (rmse(&d.outage), rmse(&k.outage));
                let (d_all, k_all) = (rmse(&d.all), rmse(&k.all));
                ratios.push(d_out / k_out);
                assert!(
                    d_out <= 0.6 * k_out,
                    "{} {course} seed {seed}: outage {d_out} vs {k_out}",
                    model.name()
                );
                assert!(
                    d_all <= 1.05 * k_all,
                    "{} {course} seed {seed}: run {d_all} vs {k_all}",
                    model.name()
                );
            }
            println!("{course}: {}", spread(&ratios));
        }
    }
    // On the nominal coefficients (tens of percent off), the Gauss-Markov states carry the
    // model error they learnt with the DVL into the outage: a lower outage RMSE than the
    // white-noise dynamic model's on every course (over the seeds; measured 14-36 % lower
    // on held-out seeds too, docs/accuracy.md).
    for course in course_names() {
        let outage = |m| {
            let v = c.over_seeds(course, "dvl-outage", Variant::default_of(m), |e| {
                rmse(&e.outage)
            });
            mean(&v)
        };
        let (white, gm) = (
            outage(Model::DynamicNominal),
            outage(Model::DynamicGmNominal),
        );
        println!(
            "{course}: nominal coefficients, outage RMSE white {white:.3} m, gauss-markov {gm:.3} m"
        );
        assert!(
            gm < 0.9 * white,
            "{course}: dynamic-gm-nominal {gm} m vs dynamic-nominal {white} m"
        );
    }
}

#[test]
fn delayed_fixes_are_better_applied_at_their_stamp() {
    // dvl-outage: fixes about 1 s late are what keeps the position during the outage.
    let c = campaign();
    println!(
        "Whole-run RMSE (m), dvl-outage, {} seeds: mean +- std (min-max)",
        SEEDS.len()
    );
    println!(
        "{:<5} {:<15} {:<34} {:<34}",
        "course", "model", "at_stamp_m", "at_arrival_m"
    );
    for course in course_names() {
        for model in [Model::KinematicBias, Model::Dynamic] {
            let stamp = Variant::default_of(model);
            let arrival = Variant {
                fixes: Fixes::AtArrival,
                ..stamp
            };
            let a = c.over_seeds(course, "dvl-outage", stamp, |e| rmse(&e.all));
            let b = c.over_seeds(course, "dvl-outage", arrival, |e| rmse(&e.all));
            println!(
                "{course:<5} {:<15} {:<34} {:<34}",
                model.name(),
                spread(&a),
                spread(&b)
            );
            // The dynamic filter, whose prediction is good enough for 1 s to matter, gains
            // clearly on every seed; the kinematic one is dominated by its own drift
            // (reported, not asserted).
            if model == Model::Dynamic {
                for (seed, (ra, rb)) in SEEDS.iter().zip(a.iter().zip(&b)) {
                    assert!(
                        *ra < 0.8 * rb,
                        "dynamic {course} seed {seed}: at stamp {ra} m, at arrival {rb} m"
                    );
                }
            }
        }
    }
}

#[test]
fn gyro_updates_with_the_gyro_bias_state() {
    // Each model with the gyro applied at 50 Hz (r + b_gz where the model has the bias state)
    // against without, on identical telemetry.
    let c = campaign();
    println!(
        "Gyro updates off vs on, {} seeds: whole-run RMSE (m) mean +- std (min-max), outage RMSE, resets",
        SEEDS.len()
    );
    println!(
        "{:<5} {:<11} {:<15} {:<34} {:<34} {:<15} {:<15} {:>4} {:>4}",
        "course",
        "scenario",
        "model",
        "rmse_off",
        "rmse_on",
        "outage_off",
        "outage_on",
        "r_off",
        "r_on"
    );
    for course in course_names() {
        for scenario in ["nominal", "dvl-outage"] {
            for model in [Model::Kinematic, Model::KinematicBias, Model::Dynamic] {
                let off = Variant {
                    gyro_updates: false,
                    ..Variant::default_of(model)
                };
                let on = Variant {
                    gyro_updates: true,
                    ..off
                };
                let f = |v, g: fn(&Errors) -> f64| c.over_seeds(course, scenario, v, g);
                let resets = |v| -> u64 {
                    SEEDS
                        .iter()
                        .map(|&s| c.get(course, scenario, s, v).resets)
                        .sum()
                };
                let (out_off, out_on) = (f(off, |e| rmse(&e.outage)), f(on, |e| rmse(&e.outage)));
                let outage = |v: &[f64]| {
                    if scenario == "nominal" {
                        "-".to_owned()
                    } else {
                        format!("{:.3}", mean(v))
                    }
                };
                println!(
                    "{course:<5} {scenario:<11} {:<15} {:<34} {:<34} {:<15} {:<15} {:>4} {:>4}",
                    model.name(),
                    spread(&f(off, |e| rmse(&e.all))),
                    spread(&f(on, |e| rmse(&e.all))),
                    outage(&out_off),
                    outage(&out_on),
                    resets(off),
                    resets(on)
                );
                // With the bias state the gyro never locks a filter out.
                if model != Model::Kinematic {
                    assert_eq!(resets(on), 0, "{} {course} {scenario}", model.name());
                }
            }
        }
    }
}

/// Wilson-Hilferty approximation of the chi-square quantile (good to about 1 % here).
fn chi2_quantile(p: f64, dof: f64) -> f64 {
    // z for the two quantiles used here.
    let z = if p > 0.5 { 1.959_964 } else { -1.959_964 };
    let a = 2.0 / (9.0 * dof);
    dof * (1.0 - a + z * a.sqrt()).powi(3)
}

/// Mean, median and the fraction inside the 95 % band of the M-run average NEES of `dof`
/// degrees of freedom, from sample 300 (30 s) on.
fn nees_summary(runs: &[&[f64]], dof: usize) -> (f64, f64, f64, (f64, f64)) {
    let m = runs.len() as f64;
    let band = (
        chi2_quantile(0.025, dof as f64 * m) / m,
        chi2_quantile(0.975, dof as f64 * m) / m,
    );
    let len = runs.iter().map(|r| r.len()).min().unwrap();
    // Skip the first 30 s: initialisation from the first fix is not what is measured.
    let avg: Vec<f64> = (300..len)
        .map(|t| runs.iter().map(|r| r[t]).sum::<f64>() / m)
        .collect();
    let inside = avg
        .iter()
        .filter(|v| (band.0..=band.1).contains(*v))
        .count() as f64
        / avg.len() as f64;
    let mut sorted = avg.clone();
    sorted.sort_by(f64::total_cmp);
    (mean(&avg), sorted[sorted.len() / 2], inside, band)
}

#[test]
fn nees_on_nominal_runs() {
    // Monte Carlo over seeds: at each instant, the NEES averaged over M runs should fall in
    // the 95 % band [chi2(0.025, d M), chi2(0.975, d M)] / M about 95 % of the time (d the
    // number of states compared).
    // The default configuration of each model, and the bias models with gyro updates on
    // (where the gyro bias state is observable).
    let mut variants: Vec<Variant> = Model::ALL.into_iter().map(Variant::default_of).collect();
    for model in [Model::KinematicBias, Model::Dynamic] {
        variants.push(Variant {
            gyro_updates: !EkfConfig::default().gyro_updates,
            ..Variant::default_of(model)
        });
    }
    let runs = run_seeds(
        &CourseSpec::Be2,
        SensorPreset::Nominal,
        &NEES_SEEDS,
        &variants,
    );
    println!(
        "BE2 nominal, seeds {NEES_SEEDS:?}: NEES of the {}-run average from t = 30 s",
        NEES_SEEDS.len()
    );
    let mut full_means = Vec::new();
    for (k, v) in variants.iter().enumerate() {
        let label = format!(
            "{}{}",
            v.model.name(),
            if v.gyro_updates { "+gyro" } else { "" }
        );
        let name = label.as_str();
        let pos: Vec<&[f64]> = runs.iter().map(|r| r[k].nees_pos.as_slice()).collect();
        let full: Vec<&[f64]> = runs.iter().map(|r| r[k].nees_full.as_slice()).collect();
        let dim = runs[0][k].dim;
        let (mean_p, median_p, inside_p, band_p) = nees_summary(&pos, 2);
        let (mean_f, median_f, inside_f, band_f) = nees_summary(&full, dim);
        println!(
            "{name:<20} position (2): mean {mean_p:.3}, median {median_p:.3}, inside [{:.3}, {:.3}] {:.1} %",
            band_p.0,
            band_p.1,
            100.0 * inside_p
        );
        println!(
            "{name:<20} full ({dim}):    mean {mean_f:.3}, median {median_f:.3}, inside [{:.3}, {:.3}] {:.1} %",
            band_f.0,
            band_f.1,
            100.0 * inside_f
        );
        // Per state: the mean of e_i^2 / P_ii (1 for a consistent filter).
        let per_state: Vec<f64> = (0..dim)
            .map(|i| {
                let s: f64 = runs.iter().map(|r| r[k].per_state[i]).sum();
                let n: usize = runs.iter().map(|r| r[k].per_state_n).sum();
                s / n as f64
            })
            .collect();
        let shown: Vec<String> = per_state.iter().map(|v| format!("{v:.2}")).collect();
        println!("{name:<20} per state e^2/P: [{}]", shown.join(", "));
        if v.model != Model::Kinematic {
            // The models with a trim-pitch state: no state is overconfident. Level, depth
            // sat at e^2/P = 11-12 (the trim read as a climb) and the surge accelerometer
            // bias at 47 (the trim's gravity leak absorbed as bias).
            for (i, &r) in per_state.iter().enumerate() {
                assert!(r < 2.0, "{name}: state {i} has e^2/P = {r:.2}");
            }
        }
        assert!(
            (band_p.0..=band_p.1).contains(&mean_p),
            "{name}: mean position NEES {mean_p} outside {band_p:?}"
        );
        full_means.push((v.model, v.gyro_updates, mean_f, band_f));
        assert!(
            inside_p >= 0.9,
            "{name}: only {:.1} % of position NEES inside the band",
            100.0 * inside_p
        );
    }
    // Coloured model error: the Gauss-Markov states let the white density drop to the
    // model's own floor, which raises the full-state NEES of the (conservative) dynamic
    // filter on both descriptions; on the nominal one, whose error they are for, the mean
    // is inside its band (also on held-out seeds, docs/accuracy.md).
    let full = |model| {
        full_means
            .iter()
            .find(|m| m.0 == model && !m.1)
            .map(|m| (m.2, m.3))
            .expect("variant run")
    };
    for (white, gm) in [
        (Model::Dynamic, Model::DynamicGm),
        (Model::DynamicNominal, Model::DynamicGmNominal),
    ] {
        let ((w, _), (g, _)) = (full(white), full(gm));
        assert!(g > w + 0.5, "{}: full NEES {g} vs {w}", gm.name());
    }
    let (g, band) = full(Model::DynamicGmNominal);
    assert!(
        (band.0..=band.1).contains(&g),
        "dynamic-gm-nominal: full NEES {g} outside {band:?}"
    );
    // The INS, whose every density is an IMU figure: the full-state NEES is inside its band
    // at (about) the 95 % of instants a consistent filter gives (measured 96.7 % here and
    // 95.0 % on the held-out seeds 200-204, docs/accuracy.md).
    let k = variants
        .iter()
        .position(|v| v.model == Model::KinematicIns)
        .expect("the INS is run");
    let full: Vec<&[f64]> = runs.iter().map(|r| r[k].nees_full.as_slice()).collect();
    let (mean_f, _, inside_f, band_f) = nees_summary(&full, runs[0][k].dim);
    assert!(
        (band_f.0..=band_f.1).contains(&mean_f),
        "kinematic-ins: full NEES {mean_f} outside {band_f:?}"
    );
    assert!(
        inside_f >= 0.85,
        "kinematic-ins: only {:.1} % of full NEES inside the band",
        100.0 * inside_f
    );
}

/// An outlier fix 60 s into the DVL outage (BE1, seed 42, the fix stamped at 180 s: the
/// scenario's 2 % outliers of 5-20 m) passes the gate of the kinematic filter, whose
/// position sigma is then several metres. Taken as a good fix it moves the filter by about
/// its displacement, the next fixes are gated and the filter is reset (docs/accuracy.md,
/// "Outlier fixes, weighed"). Weighed by its outlier probability it does not reset the
/// filter.
#[test]
fn an_outlier_fix_in_the_outage_is_weighed_not_trusted() {
    let weighed = Variant::default_of(Model::KinematicBias);
    assert!(weighed.robust_fixes, "the default");
    let plain = Variant {
        robust_fixes: false,
        ..weighed
    };
    let dynamic = Variant::default_of(Model::Dynamic);
    let runs = run(
        &CourseSpec::Be1,
        SensorPreset::DvlOutage,
        42,
        RUN_S,
        &[weighed, plain, dynamic],
    );
    let [w, p, d] = &runs[..] else { unreachable!() };
    let (w_out, p_out) = (rmse(&w.outage), rmse(&p.outage));
    println!(
        "BE1 dvl-outage seed 42, kinematic-bias outage RMSE: weighed {w_out:.3} m ({} resets), \
         plain {p_out:.3} m ({} resets); dynamic {:.3} m",
        w.resets,
        p.resets,
        rmse(&d.outage)
    );
    assert_eq!(p.resets, 1, "the plain filter is locked out by the outlier");
    assert_eq!(w.resets, 0);
    assert!(w_out < 0.3 * p_out, "{w_out} vs {p_out}");
    assert_eq!(d.resets, 0);
}

/// Fixes decided by the next fix (`EkfConfig::fix_hypotheses`) on held-out seeds 40-44 of
/// the three courses in `dvl-outage`, where outliers in the outage moved the kinematic
/// filters (docs/accuracy.md, "Outlier fixes, weighed"): outage RMSE per course with it on
/// and off, and the switches it made. Prints the table of docs/accuracy.md, "An outlier in
/// the outage, decided by the next fix".
#[test]
fn an_ambiguous_fix_is_decided_by_the_next_one() {
    let seeds = [40, 41, 42, 43, 44];
    let mut variants = Vec::new();
    for model in [Model::KinematicBias, Model::KinematicIns, Model::Dynamic] {
        let on = Variant::default_of(model);
        assert!(on.fix_hypotheses, "the default");
        variants.push(on);
        variants.push(Variant {
            fix_hypotheses: false,
            ..on
        });
    }
    println!("dvl-outage, seeds {seeds:?}: outage RMSE (m) on / off, resets on / off, switches");
    for course in [CourseSpec::Be1, CourseSpec::Be2, CourseSpec::Be3] {
        let runs = run_seeds(&course, SensorPreset::DvlOutage, &seeds, &variants);
        for (k, pair) in variants.chunks(2).enumerate() {
            let outage = |j: usize| {
                let per_seed: Vec<f64> = runs.iter().map(|r| rmse(&r[2 * k + j].outage)).collect();
                (mean(&per_seed), per_seed)
            };
            let ((on, on_seeds), (off, off_seeds)) = (outage(0), outage(1));
            let count = |j: usize, f: fn(&Errors) -> u64| {
                runs.iter().map(|r| f(&r[2 * k + j])).sum::<u64>()
            };
            let switches = count(0, |e| e.fix_switches);
            println!(
                "{course:?} {:<15} {on:7.3} / {off:7.3}   resets {} / {}   switches {switches}   per seed on {:?} off {:?}",
                pair[0].model.name(),
                count(0, |e| e.resets),
                count(1, |e| e.resets),
                on_seeds
                    .iter()
                    .map(|v| (v * 100.0).round() / 100.0)
                    .collect::<Vec<_>>(),
                off_seeds
                    .iter()
                    .map(|v| (v * 100.0).round() / 100.0)
                    .collect::<Vec<_>>(),
            );
            assert_eq!(count(1, |e| e.fix_switches), 0, "off means off");
            let name = pair[0].model.name();
            // Never worse by more than 1 % on a course's mean; the dynamic filter, whose
            // fixes are never ambiguous here, is not moved at all.
            assert!(on <= 1.01 * off, "{course:?} {name}: {on} vs {off}");
            if pair[0].model == Model::Dynamic {
                assert_eq!(on_seeds, off_seeds, "{course:?} dynamic");
            }
            // BE2 seed 42: the outlier that the weighing alone lets through (docs).
            if course == CourseSpec::Be2 && pair[0].model != Model::Dynamic {
                assert!(
                    on_seeds[2] < 0.4 * off_seeds[2],
                    "BE2 seed 42 {name}: {} vs {}",
                    on_seeds[2],
                    off_seeds[2]
                );
                assert_eq!(runs[2][2 * k].resets, 0, "BE2 seed 42 {name}");
            }
        }
    }
}

/// An outlier as the first fix (BE1 `dvl-outage`, seed 46, found by scanning seeds 1-120
/// with `shoal sim` and `shoal replay`: 4 of them start with one). Both filters start about
/// 10 m off, and the good fixes after it are gated. With the confirmation of the initial
/// fix, the fixes of 10 and 20 s agree with each other and the filter is re-anchored at 20
/// s; without it, it is reset at the third gated fix (30 s) and has no estimate until the
/// next one (40 s).
#[test]
fn an_outlier_first_fix_is_outvoted_by_the_next_two() {
    let mut variants = Vec::new();
    for model in [Model::KinematicBias, Model::Dynamic] {
        let on = Variant::default_of(model);
        assert!(on.confirm_initial_fix, "the default");
        variants.push(on);
        variants.push(Variant {
            confirm_initial_fix: false,
            ..on
        });
    }
    let runs = run(&CourseSpec::Be1, SensorPreset::DvlOutage, 46, 60, &variants);
    for (v, pair) in variants.chunks(2).zip(runs.chunks(2)) {
        let [on, off] = pair else { unreachable!() };
        // Truth samples at 10 Hz from the first fix (t = 0) to 60 s, once initialised.
        let (first_on, first_off) = (rmse(&on.all[..200]), rmse(&off.all[..200]));
        let (late_on, late_off) = (rmse(&on.all[250..]), rmse(&off.all[250..]));
        println!(
            "BE1 dvl-outage seed 46, {}: first 20 s {first_on:.2} / {first_off:.2} m, after \
             25 s {late_on:.2} / {late_off:.2} m, samples {} / {}, re-anchorings {} / {}, \
             resets {} / {} (confirmed / not)",
            v[0].model.name(),
            on.all.len(),
            off.all.len(),
            on.reanchors,
            off.reanchors,
            on.resets,
            off.resets,
        );
        assert!(first_on > 5.0, "the first fix is an outlier: {first_on}");
        assert_eq!((on.reanchors, on.resets), (1, 0));
        assert_eq!((off.reanchors, off.resets), (0, 1));
        // Re-anchored, the filter is on the fixes' level of error from the third fix on;
        // the reset one is off until 30 s and without an estimate for 10 s.
        assert!(late_on < 1.0, "{late_on}");
        assert!(
            off.all.len() + 90 < on.all.len(),
            "{} {}",
            off.all.len(),
            on.all.len()
        );
        assert!(rmse(&on.all) < 0.8 * rmse(&off.all));
    }
}

/// The `random` course (random body-velocity set points every second, the identification
/// course) rolls and pitches the vehicle far more than BE1-BE3. The level kinematic models
/// read the gravity that leaks through that tilt as acceleration; the INS removes it
/// through the attitude it integrates from the gyro.
#[test]
fn the_ins_holds_the_random_course() {
    let variants = [
        Variant::default_of(Model::KinematicBias),
        Variant::default_of(Model::KinematicIns),
        Variant::default_of(Model::Dynamic),
    ];
    let runs = run_seeds(
        &CourseSpec::Random,
        SensorPreset::Nominal,
        &SEEDS,
        &variants,
    );
    println!("random course, nominal, seeds {SEEDS:?}: horizontal RMSE (m), resets");
    for (k, v) in variants.iter().enumerate() {
        let rmses: Vec<f64> = runs.iter().map(|r| rmse(&r[k].all)).collect();
        let resets: u64 = runs.iter().map(|r| r[k].resets).sum();
        println!("{:<15} {} {resets}", v.model.name(), spread(&rmses));
    }
    for (seed, r) in SEEDS.iter().zip(&runs) {
        let (bias, ins) = (&r[0], &r[1]);
        let (bias_rmse, ins_rmse) = (rmse(&bias.all), rmse(&ins.all));
        assert_eq!(ins.resets, 0, "seed {seed}");
        assert!(ins_rmse < 1.0, "seed {seed}: INS {ins_rmse} m");
        assert!(
            ins_rmse < bias_rmse,
            "seed {seed}: INS {ins_rmse} m vs kinematic-bias {bias_rmse} m"
        );
    }
}
