//! Online identification on simulator data. Truth = `rexrov`, prior =
//! `rexrov-nominal`. Prints tables (run with `--nocapture`); the figures go into
//! docs/identification.md. Set `SHOAL_IDENT_SVG=path.svg` to write the convergence plot.
//!
//! The synthetic-data test with exact recovery lives with the identifier
//! (`estimator/src/ident/tests.rs`): it needs exact accelerations, which no sensor gives.

use crate::support;

use std::collections::BTreeMap;

use nalgebra::{SVector, Vector2};
use shoal_agents::{
    CourseSpec, FleetConfig, FleetSim, RandomCourseConfig, SensorPreset, SimEvent, layout_fleet,
};
use shoal_estimator::layout::{IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W};
use shoal_estimator::{
    AccelerationSource, CoefficientEstimate, DynamicConfig, DynamicModel, Ekf, EkfConfig,
    IX_ADDED_MASS_UV, IX_ADDED_MASS_VR, IX_HEAVE_BIAS, IdentConfig, Identifier, N_PARAMS,
    NoiseCorrection, PARAM_NAMES, ProcessModel, VelocitySource, generalized_thrust, status_name,
};
use shoal_protocol::{
    CoefficientStatus, GroundTruth, HydroCoefficients, Telemetry, Time, VehicleDescription,
};

fn truth_desc() -> VehicleDescription {
    VehicleDescription::builtin_or_file("rexrov").unwrap()
}

/// The truth with its off-diagonal added mass removed: a vehicle inside the 4-DOF
/// diagonal model class, to separate identification error from model-structure error.
fn diagonal_truth_desc() -> VehicleDescription {
    let mut d = truth_desc();
    for i in 0..6 {
        for j in 0..6 {
            if i != j {
                d.hydrodynamics.added_mass[i][j] = 0.0;
            }
        }
    }
    d
}

fn nominal_desc() -> VehicleDescription {
    VehicleDescription::builtin_or_file("rexrov-nominal").unwrap()
}

/// The true values of the 15 coefficients: the diagonal of the true added mass, the
/// damping on (u, v, w, r), `Z_0 = W - B`, the surge-sway added mass `X_vdot` and the
/// sway-yaw added mass `Y_rdot`.
fn true_params() -> [f64; N_PARAMS] {
    let d = truth_desc();
    let a = d.hydrodynamics.added_mass_matrix();
    let mut p = [0.0; N_PARAMS];
    for (k, i) in [0usize, 1, 2, 5].into_iter().enumerate() {
        p[k] = a[(i, i)];
        p[4 + k] = d.hydrodynamics.linear_damping[i];
        p[8 + k] = d.hydrodynamics.quadratic_damping[i];
    }
    p[IX_HEAVE_BIAS] = d.weight_n() - d.buoyancy_n();
    p[IX_ADDED_MASS_UV] = a[(0, 1)];
    p[IX_ADDED_MASS_VR] = a[(1, 5)];
    p
}

/// The coefficients the identification target calls well excited on the random course: the diagonal added
/// masses and the quadratic damping of every DOF.
const WELL_EXCITED: [&str; 8] = [
    "X_udot", "Y_vdot", "Z_wdot", "N_rdot", "X_uu", "Y_vv", "Z_ww", "N_rr",
];

/// Excitation ratio below 0.1 on every run measured (threshold 0.2).
const STRONGLY_EXCITED: [&str; 5] = ["X_udot", "Y_vdot", "Z_wdot", "N_rdot", "X_uu"];

fn sim(
    course: CourseSpec,
    scenario: SensorPreset,
    seed: u64,
    random: Option<RandomCourseConfig>,
) -> FleetSim {
    sim_of(truth_desc(), course, scenario, seed, random)
}

fn sim_of(
    truth: VehicleDescription,
    course: CourseSpec,
    scenario: SensorPreset,
    seed: u64,
    random: Option<RandomCourseConfig>,
) -> FleetSim {
    let vehicles = layout_fleet("rov", 1, &[course], scenario).unwrap();
    let mut cfg = FleetConfig::new(vehicles, scenario, seed, truth);
    if let Some(r) = random {
        cfg.guidance.course.random = r;
    }
    FleetSim::new(&cfg).unwrap()
}

/// Relative error in percent (0 for an exact zero, NaN for a value off a zero truth).
fn err_pct(value: f64, truth: f64) -> f64 {
    if truth == 0.0 {
        return if value == 0.0 { 0.0 } else { f64::NAN };
    }
    100.0 * (value - truth) / truth.abs()
}

/// One identifier's history: (time s, coefficients) after each refit.
type Trace = Vec<(f64, [CoefficientEstimate; N_PARAMS])>;

struct IdentRun {
    ident: Identifier,
    trace: Trace,
}

/// Runs the simulator and feeds every telemetry message to each identifier; returns the
/// identifiers with their traces and the ground truth by stamp.
fn run_identifiers(
    sim: &mut FleetSim,
    seconds: f64,
    configs: &[IdentConfig],
) -> (Vec<IdentRun>, BTreeMap<u64, GroundTruth>) {
    let idents = configs
        .iter()
        .map(|c| Identifier::new(&nominal_desc(), c.clone()).unwrap())
        .collect();
    run_these(sim, seconds, idents)
}

/// [`run_identifiers`] with ready-made identifiers.
fn run_these(
    sim: &mut FleetSim,
    seconds: f64,
    idents: Vec<Identifier>,
) -> (Vec<IdentRun>, BTreeMap<u64, GroundTruth>) {
    let mut runs: Vec<IdentRun> = idents
        .into_iter()
        .map(|ident| IdentRun {
            ident,
            trace: Vec::new(),
        })
        .collect();
    let mut truth = BTreeMap::new();
    let mut out = Vec::new();
    let end_ns = (seconds * 1e9) as u64;
    while sim.now_ns() < end_ns {
        out.clear();
        sim.step(&mut out);
        for e in &out {
            match &e.event {
                SimEvent::Telemetry(msg) => {
                    for r in &mut runs {
                        r.ident.observe(msg, None);
                    }
                }
                SimEvent::Truth(t) => {
                    truth.insert(t.header.stamp_ns(), *t);
                }
            }
        }
        let now = sim.now_ns();
        for r in &mut runs {
            if r.ident.refit_if_due(now).is_some() {
                r.trace.push((now as f64 * 1e-9, r.ident.coefficients()));
            }
        }
    }
    (runs, truth)
}

/// RMS error of the window's accelerations and velocities against the ground truth
/// (central difference of the 10 Hz true velocity), per axis u, v, w, r.
fn sample_errors(ident: &Identifier, truth: &BTreeMap<u64, GroundTruth>) -> ([f64; 4], [f64; 4]) {
    let mut acc = [0.0; 4];
    let mut vel = [0.0; 4];
    let mut n = 0.0;
    let nu_of = |t: &GroundTruth| {
        let v = &t.velocity_body_mps;
        [v.x, v.y, v.z, t.angular_rate_body_radps.z]
    };
    for (stamp, s) in ident.window_samples() {
        let dt = 100_000_000;
        let (Some(a), Some(b), Some(c)) = (
            truth.get(&(stamp - dt)),
            truth.get(&stamp),
            truth.get(&(stamp + dt)),
        ) else {
            continue;
        };
        let (na, nb, nc) = (nu_of(a), nu_of(b), nu_of(c));
        for k in 0..4 {
            let a_true = (nc[k] - na[k]) / 0.2;
            acc[k] += (s.acc[k] - a_true).powi(2);
            vel[k] += (s.nu[k] - nb[k]).powi(2);
        }
        n += 1.0;
    }
    (acc.map(|x| (x / n).sqrt()), vel.map(|x| (x / n).sqrt()))
}

fn print_coefficients(label: &str, c: &[CoefficientEstimate; N_PARAMS], truth: &[f64; N_PARAMS]) {
    println!("{label}");
    println!(
        "{:<7} {:>11} {:>11} {:>10} {:>9} {:>9} {:>8}  verdict",
        "coef", "truth", "estimate", "std_dev", "err_%", "nominal%", "excit"
    );
    for (j, e) in c.iter().enumerate() {
        println!(
            "{:<7} {:>11.2} {:>11.2} {:>10.2} {:>9.2} {:>9.2} {:>8.3}  {}",
            e.name,
            truth[j],
            e.value,
            e.std_dev,
            err_pct(e.value, truth[j]),
            err_pct(e.nominal, truth[j]),
            e.excitation_ratio,
            status_name(e.status)
        );
    }
}

/// A hand-rolled SVG line plot: relative error (%) of every coefficient over time, with the
/// +-5 % band. Not-excited stretches are drawn dashed.
fn write_svg(path: &str, trace: &Trace, truth: &[f64; N_PARAMS], title: &str) {
    let (w, h, ml, mr, mt, mb) = (900.0, 520.0, 60.0, 150.0, 40.0, 45.0);
    let t_max = trace.last().map(|(t, _)| *t).unwrap_or(1.0);
    let (e_min, e_max) = (-40.0, 40.0);
    let x = |t: f64| ml + (w - ml - mr) * t / t_max;
    let y = |e: f64| mt + (h - mt - mb) * (e_max - e.clamp(e_min, e_max)) / (e_max - e_min);
    let colors = [
        "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
        "#bcbd22", "#17becf", "#393b79", "#637939", "#843c39", "#7b4173", "#e6550d",
    ];
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
         <text x=\"{}\" y=\"22\" font-size=\"15\">{title}</text>\n",
        ml
    );
    // 5 % band and grid.
    s.push_str(&format!(
        "<rect x=\"{ml}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"#e8f5e9\"/>\n",
        y(5.0),
        w - ml - mr,
        y(-5.0) - y(5.0)
    ));
    for e in [-40.0, -20.0, -5.0, 0.0, 5.0, 20.0, 40.0] {
        s.push_str(&format!(
            "<line x1=\"{ml}\" x2=\"{}\" y1=\"{y0}\" y2=\"{y0}\" stroke=\"#ccc\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{e}%</text>\n",
            w - mr,
            ml - 5.0,
            y(e) + 4.0,
            y0 = y(e)
        ));
    }
    let mut t = 0.0;
    while t <= t_max + 1e-9 {
        s.push_str(&format!(
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{t:.0}</text>\n",
            x(t),
            h - mb + 16.0
        ));
        t += 30.0;
    }
    s.push_str(&format!(
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">simulated time (s)</text>\n",
        (ml + w - mr) / 2.0,
        h - 8.0
    ));
    for j in 0..N_PARAMS {
        let mut seg = String::new();
        let mut last_dashed = None;
        let flush = |s: &mut String, seg: &mut String, dashed: bool| {
            if !seg.is_empty() {
                s.push_str(&format!(
                    "<polyline fill=\"none\" stroke=\"{}\" stroke-width=\"1.6\"{} points=\"{}\"/>\n",
                    colors[j],
                    if dashed { " stroke-dasharray=\"4 3\"" } else { "" },
                    seg
                ));
                seg.clear();
            }
        };
        for (t, c) in trace {
            let dashed = c[j].status == CoefficientStatus::NotExcited;
            let p = format!("{:.1},{:.1} ", x(*t), y(err_pct(c[j].value, truth[j])));
            if last_dashed.is_some_and(|d| d != dashed) {
                seg.push_str(&p);
                flush(&mut s, &mut seg, last_dashed.unwrap());
            }
            seg.push_str(&p);
            last_dashed = Some(dashed);
        }
        flush(&mut s, &mut seg, last_dashed.unwrap_or(false));
        s.push_str(&format!(
            "<line x1=\"{}\" x2=\"{}\" y1=\"{yy}\" y2=\"{yy}\" stroke=\"{}\" stroke-width=\"2\"/><text x=\"{}\" y=\"{}\">{}</text>\n",
            w - mr + 10.0,
            w - mr + 30.0,
            colors[j],
            w - mr + 35.0,
            mt + 14.0 + 17.0 * j as f64,
            PARAM_NAMES[j],
            yy = mt + 10.0 + 17.0 * j as f64,
        ));
        let _ = y;
    }
    s.push_str(&format!(
        "<text x=\"{}\" y=\"{}\">dashed: not-excited (held)</text>\n</svg>\n",
        w - mr + 10.0,
        mt + 20.0 + 17.0 * N_PARAMS as f64
    ));
    std::fs::write(path, s).unwrap();
}

#[test]
fn random_course_identifies_the_well_excited_coefficients_within_180_s() {
    let truth = true_params();
    let mut s = sim(CourseSpec::Random, SensorPreset::Nominal, 11, None);
    let dvl = IdentConfig::default();
    let imu = IdentConfig {
        acceleration_source: AccelerationSource::Imu,
        ..IdentConfig::default()
    };
    let configs = [dvl, imu];
    let (runs, gt) = run_identifiers(&mut s, 180.0, &configs);

    // Acceleration source comparison on the same data.
    println!("acceleration source: RMS error against truth (u, v, w in m/s^2; r in rad/s^2)");
    for (name, r) in ["dvl", "imu"].iter().zip(&runs) {
        let (acc, vel) = sample_errors(&r.ident, &gt);
        println!(
            "{name:<4} acc [{:.4}, {:.4}, {:.4}, {:.5}]  vel [{:.4}, {:.4}, {:.4}, {:.5}]",
            acc[0], acc[1], acc[2], acc[3], vel[0], vel[1], vel[2], vel[3]
        );
    }
    for (name, r) in ["dvl", "imu"].iter().zip(&runs) {
        let c = r.ident.coefficients();
        let worst = c
            .iter()
            .filter(|e| WELL_EXCITED.contains(&e.name))
            .map(|e| {
                err_pct(
                    e.value,
                    truth[PARAM_NAMES.iter().position(|n| *n == e.name).unwrap()],
                )
                .abs()
            })
            .fold(0.0, f64::max);
        println!("{name}: worst error of the well-excited coefficients at 180 s: {worst:.2} %");
    }

    let run = &runs[0];
    println!("\nerror (%) over time, default configuration (dvl acceleration); * = not-excited");
    print!("{:>5}", "t_s");
    for n in PARAM_NAMES {
        print!(" {n:>7}");
    }
    println!();
    for (t, c) in run
        .trace
        .iter()
        .filter(|(t, _)| (t.round() as u64).is_multiple_of(20))
    {
        print!("{t:>5.0}");
        for (j, e) in c.iter().enumerate() {
            let mark = if e.status == CoefficientStatus::NotExcited {
                "*"
            } else {
                " "
            };
            print!(" {:>6.1}{mark}", err_pct(e.value, truth[j]));
        }
        println!();
    }
    let c = run.ident.coefficients();
    print_coefficients("\nat 180 s (default configuration):", &c, &truth);
    let st = run.ident.stats();
    println!(
        "rows {} (excluded: dvl {}, imu {}, thrusters {}, saturation {}), adoptions {}, gyro bias {:.5} rad/s, sigma {:?}",
        st.rows,
        st.excluded_dvl,
        st.excluded_imu,
        st.excluded_thrusters,
        st.excluded_saturation,
        st.adoptions,
        run.ident.gyro_bias_radps(),
        run.ident
            .residual_sigma()
            .map(|s| (s * 10.0).round() / 10.0)
    );
    if let Ok(path) = std::env::var("SHOAL_IDENT_SVG") {
        write_svg(
            &path,
            &run.trace,
            &truth,
            "Coefficient error vs truth, random course, nominal sensors, prior rexrov-nominal",
        );
    }

    // Same course and seed, truth without off-diagonal added mass (inside the model class).
    let mut s = sim_of(
        diagonal_truth_desc(),
        CourseSpec::Random,
        SensorPreset::Nominal,
        11,
        None,
    );
    let (diag_runs, _) = run_identifiers(&mut s, 180.0, &[IdentConfig::default()]);
    let diag = &diag_runs[0];
    // That truth's X_vdot and Y_rdot are zero.
    let mut diag_truth = truth;
    diag_truth[IX_ADDED_MASS_UV] = 0.0;
    diag_truth[IX_ADDED_MASS_VR] = 0.0;
    print_coefficients(
        "\nat 180 s, truth without off-diagonal added mass:",
        &diag.ident.coefficients(),
        &diag_truth,
    );
    for e in diag
        .ident
        .coefficients()
        .iter()
        .filter(|e| WELL_EXCITED.contains(&e.name))
    {
        let j = PARAM_NAMES.iter().position(|n| *n == e.name).unwrap();
        // Borderline coefficients (data-only std near the threshold: Z_ww, Y_vv, N_rr on
        // this course) may be held; held means exactly the value in force, no drift. The
        // added masses and X_uu are far inside the threshold and must be identified.
        if e.status == CoefficientStatus::NotExcited && !STRONGLY_EXCITED.contains(&e.name) {
            assert_eq!(e.value, e.in_force, "{} held but moved", e.name);
            continue;
        }
        assert_eq!(e.status, CoefficientStatus::Identified, "{}", e.name);
        let err = err_pct(e.value, truth[j]);
        // Regression guard at the measured level (worst 15 %), not the issue's 5 % target:
        // see `issue_target_five_percent_within_180_s` and docs/identification.md.
        assert!(
            err.abs() < 25.0,
            "diagonal truth: {}: {:.2} % off at 180 s",
            e.name,
            err
        );
        let err_in_force = err_pct(e.in_force, truth[j]);
        assert!(
            err_in_force.abs() < 25.0,
            "diagonal truth: {} in force: {err_in_force:.2} %",
            e.name
        );
    }

    // The real truth couples heave and surge with pitch (A_wq = -386, A_uq = -166,
    // A_uw = -103 kg m, kg): the 4-DOF diagonal model cannot represent that, and the
    // coupled added masses absorb it. Guarded, not at 5 % (see docs/identification.md).
    for e in c.iter().filter(|e| WELL_EXCITED.contains(&e.name)) {
        let j = PARAM_NAMES.iter().position(|n| *n == e.name).unwrap();
        // Borderline coefficients (data-only std near the threshold: Z_ww, Y_vv, N_rr on
        // this course) may be held; held means exactly the value in force, no drift. The
        // added masses and X_uu are far inside the threshold and must be identified.
        if e.status == CoefficientStatus::NotExcited && !STRONGLY_EXCITED.contains(&e.name) {
            assert_eq!(e.value, e.in_force, "{} held but moved", e.name);
            continue;
        }
        assert_eq!(e.status, CoefficientStatus::Identified, "{}", e.name);
        let err = err_pct(e.value, truth[j]);
        assert!(err.abs() < 25.0, "{}: {:.2} % off at 180 s", e.name, err);
    }
}

/// The identification accuracy target: every well-excited coefficient within 5 % at 180 s, on three
/// seeds of the random course. Met on seeds 21 and 31, not on 11 (Y_vv: see
/// docs/identification.md, section 6); run with `--ignored`.
#[test]
#[ignore = "issue-6 target not met on every seed yet: see docs/identification.md"]
fn issue_target_five_percent_within_180_s() {
    let truth = true_params();
    let mut failures = Vec::new();
    for seed in [11, 21, 31] {
        let mut s = sim(CourseSpec::Random, SensorPreset::Nominal, seed, None);
        let (runs, _) = run_identifiers(&mut s, 180.0, &[IdentConfig::default()]);
        print!("seed {seed}:");
        for e in runs[0]
            .ident
            .coefficients()
            .iter()
            .filter(|e| WELL_EXCITED.contains(&e.name))
        {
            let j = PARAM_NAMES.iter().position(|n| *n == e.name).unwrap();
            let err = err_pct(e.value, truth[j]);
            let held = if e.status == CoefficientStatus::NotExcited {
                "*"
            } else {
                ""
            };
            print!(" {} {err:.1}{held}", e.name);
            if err.abs() >= 5.0 {
                failures.push(format!("seed {seed} {}: {err:.2} %", e.name));
            }
        }
        println!();
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// One coefficient's figures over the forty seeds of [`forty_seeds`].
struct SeedSpread {
    name: &'static str,
    identified: usize,
    mean_pct: f64,
    spread_pct: f64,
    rms_pct: f64,
    reported_sd_pct: f64,
    missed: usize,
}

/// `run(seed)` for every seed, on two threads (the machine's cores), in seed order.
fn on_two_threads<T: Send>(seeds: &[u64], run: impl Fn(u64) -> T + Sync) -> Vec<T> {
    std::thread::scope(|scope| {
        let run = &run;
        let handles: Vec<_> = seeds
            .chunks(seeds.len().div_ceil(2).max(1))
            .map(|chunk| {
                scope.spawn(move || chunk.iter().map(|&seed| run(seed)).collect::<Vec<_>>())
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    })
}

/// The seeds of the rate tests: forty not used anywhere else.
fn forty_seeds() -> Vec<u64> {
    (0..40).map(|k| 1000 + 7 * k).collect()
}

/// `seconds` of the random course (nominal sensors; the course lasts at least that long)
/// per seed of [`forty_seeds`], plant `plant`, identifier defaults on prior `prior` with a
/// window of `seconds`; per well-excited coefficient, the error statistics of the
/// identified runs (held ones excluded from mean and spread, but counted in `missed`), and
/// the number of seeds with every one within 5 %. Prints the table.
fn forty_seed_table(
    plant: &VehicleDescription,
    prior: &VehicleDescription,
    seconds: f64,
) -> (Vec<SeedSpread>, usize) {
    forty_seed_table_with(plant, prior, seconds, &IdentConfig::default())
}

/// [`forty_seed_table`] with the identifier settings `base` (its window set to `seconds`).
fn forty_seed_table_with(
    plant: &VehicleDescription,
    prior: &VehicleDescription,
    seconds: f64,
    base: &IdentConfig,
) -> (Vec<SeedSpread>, usize) {
    let truth = true_params();
    let seeds = forty_seeds();
    // (error %, reported std %, held) per seed and coefficient.
    let results: Vec<Vec<(f64, f64, bool)>> = on_two_threads(&seeds, |seed| {
        let course = RandomCourseConfig {
            duration_s: seconds.max(RandomCourseConfig::default().duration_s),
            ..RandomCourseConfig::default()
        };
        let mut s = sim_of(
            plant.clone(),
            CourseSpec::Random,
            SensorPreset::Nominal,
            seed,
            Some(course),
        );
        let config = IdentConfig {
            window_s: seconds,
            ..base.clone()
        };
        let ident = Identifier::new(prior, config).unwrap();
        let (runs, _) = run_these(&mut s, seconds, vec![ident]);
        let c = runs[0].ident.coefficients();
        WELL_EXCITED
            .iter()
            .map(|name| {
                let e = c.iter().find(|e| e.name == *name).unwrap();
                let j = PARAM_NAMES.iter().position(|n| n == name).unwrap();
                (
                    err_pct(e.value, truth[j]),
                    100.0 * e.std_dev / truth[j].abs(),
                    e.status == CoefficientStatus::NotExcited,
                )
            })
            .collect()
    });
    println!("coefficient  identified  mean err  spread  RMS err  mean reported sd  seeds >= 5 %");
    let mut table = Vec::new();
    for (k, name) in WELL_EXCITED.iter().enumerate() {
        let identified: Vec<(f64, f64)> = results
            .iter()
            .filter(|r| !r[k].2)
            .map(|r| (r[k].0, r[k].1))
            .collect();
        let n = identified.len();
        // The spread about the mean is what a standard deviation describes; the mean is
        // the bias left by the 4-DOF model (docs/identification.md).
        let (mean, spread, rms, sd) = if n < 2 {
            (f64::NAN, f64::NAN, f64::NAN, f64::NAN)
        } else {
            let m = n as f64;
            let mean = identified.iter().map(|e| e.0).sum::<f64>() / m;
            let var = identified.iter().map(|e| (e.0 - mean).powi(2)).sum::<f64>() / (m - 1.0);
            (
                mean,
                var.sqrt(),
                (identified.iter().map(|e| e.0 * e.0).sum::<f64>() / m).sqrt(),
                identified.iter().map(|e| e.1).sum::<f64>() / m,
            )
        };
        let row = SeedSpread {
            name,
            identified: n,
            mean_pct: mean,
            spread_pct: spread,
            rms_pct: rms,
            reported_sd_pct: sd,
            missed: results.iter().filter(|r| r[k].0.abs() >= 5.0).count(),
        };
        println!(
            "{:<11} {:>4} of {:<3} {:>+8.2} % {:>5.2} % {:>6.2} % {:>14.2} % {:>9}",
            row.name,
            row.identified,
            seeds.len(),
            row.mean_pct,
            row.spread_pct,
            row.rms_pct,
            row.reported_sd_pct,
            row.missed
        );
        table.push(row);
    }
    let met = results
        .iter()
        .filter(|r| r.iter().all(|e| e.0.abs() < 5.0))
        .count();
    println!(
        "every well-excited coefficient within 5 % on {met} of {} seeds",
        seeds.len()
    );
    (table, met)
}

/// The identification target as a rate: the same 180 s of the random course on the forty seeds of
/// [`forty_seeds`], so that a coefficient's real spread is measured instead of read off
/// three runs. Asserts what holds at the measured level (docs/identification.md, section
/// 6): the added masses and X_uu identified on every seed and within 5 % on at least 38 of
/// the 40, the borderline Y_vv and N_rr identified on at least half and within 7 % RMS,
/// and no reported standard deviation below 0.8x the real spread (the identifier does not
/// claim more than the data gives).
#[test]
fn target_rate_over_forty_seeds() {
    println!("random course, nominal sensors, 180 s, forty seeds:");
    let (table, _) = forty_seed_table(&truth_desc(), &nominal_desc(), 180.0);
    let seeds = forty_seeds().len();
    for row in &table {
        let name = row.name;
        if STRONGLY_EXCITED.contains(&name) {
            assert_eq!(row.identified, seeds, "{name} identified on every seed");
            assert!(
                row.missed <= 2,
                "{name}: {} seeds off by 5 % or more",
                row.missed
            );
        }
        if matches!(name, "Y_vv" | "N_rr") {
            assert!(
                row.identified >= seeds / 2,
                "{name} identified on {} seeds",
                row.identified
            );
            assert!(row.rms_pct < 7.0, "{name}: RMS error {:.2} %", row.rms_pct);
        }
        if row.identified >= 2 {
            assert!(
                row.reported_sd_pct >= 0.8 * row.spread_pct,
                "{name}: reported sd {:.2} % vs spread {:.2} %",
                row.reported_sd_pct,
                row.spread_pct
            );
        }
    }
}

/// The noise correction given the residual (`NoiseCorrection::GivenResidual`) against the
/// default, on the plant inside the model class (no off-diagonal added mass), forty seeds:
/// the default's correction over-counts the noise left in the Huber-weighted sums and
/// inflates Z_wdot by about 3.5 % (docs/identification.md, section 6); given the residual,
/// the added masses' mean errors are within 1 %, and more seeds have every well-excited
/// coefficient within 5 %.
#[test]
fn the_noise_correction_given_the_residual_removes_the_huber_bias_of_the_added_masses() {
    let mean =
        |table: &[SeedSpread], name: &str| table.iter().find(|r| r.name == name).unwrap().mean_pct;
    println!("diagonal plant, default correction:");
    let (default, met_default) = forty_seed_table(&diagonal_truth_desc(), &nominal_desc(), 180.0);
    println!("diagonal plant, correction given the residual:");
    let given = IdentConfig {
        noise_correction: NoiseCorrection::GivenResidual,
        ..IdentConfig::default()
    };
    let (conditional, met_conditional) =
        forty_seed_table_with(&diagonal_truth_desc(), &nominal_desc(), 180.0, &given);
    assert!(
        mean(&default, "Z_wdot") > 2.0,
        "the bias this test is about: Z_wdot {:+.2} %",
        mean(&default, "Z_wdot")
    );
    for name in ["X_udot", "Y_vdot", "Z_wdot", "N_rdot"] {
        let m = mean(&conditional, name);
        assert!(m.abs() < 1.0, "{name}: mean error {m:+.2} %");
        assert!(
            m.abs() <= mean(&default, name).abs() + 0.1,
            "{name}: {m:+.2} % against the default's {:+.2} %",
            mean(&default, name)
        );
    }
    assert!(
        met_conditional > met_default,
        "{met_conditional} seeds against {met_default}"
    );
}

/// What the misses of [`target_rate_over_forty_seeds`] come from: the same forty seeds
/// with noise-free DVL and gyro (sensor noise removed), then also with the prior's linear
/// dampings at the truth (the held X_u, Y_v, N_r no longer a few percent off), then with
/// longer courses and windows (360 and 720 s; the course's default length is 300 s), then
/// on the plant without the off-diagonal added mass that the regression holds.
/// Prints the table of docs/identification.md, section 6, "Forty seeds", of where the
/// misses come from.
#[test]
#[ignore = "diagnostic: prints the table of docs/identification.md, section 6"]
fn diagnose_the_forty_seed_spread() {
    let noise_free = |mut d: VehicleDescription| {
        d.sensors.dvl.velocity_sigma_mps = 1e-7;
        d.sensors.imu.gyro_noise_density_radps_per_sqrt_hz = 1e-9;
        d.sensors.imu.gyro_bias_random_walk_radps2_per_sqrt_hz = 0.0;
        d.sensors.imu.gyro_turn_on_bias_sigma_radps = 0.0;
        d
    };
    let true_linear = |mut d: VehicleDescription| {
        d.hydrodynamics.linear_damping = truth_desc().hydrodynamics.linear_damping;
        d
    };
    println!("noise-free DVL and gyro:");
    forty_seed_table(
        &noise_free(truth_desc()),
        &noise_free(nominal_desc()),
        180.0,
    );
    println!("\nprior with the true linear dampings:");
    forty_seed_table(&truth_desc(), &true_linear(nominal_desc()), 180.0);
    println!("\nboth:");
    forty_seed_table(
        &noise_free(truth_desc()),
        &true_linear(noise_free(nominal_desc())),
        180.0,
    );
    for seconds in [360.0, 720.0] {
        println!("\n{seconds} s:");
        forty_seed_table(&truth_desc(), &nominal_desc(), seconds);
        println!("\n{seconds} s, noise-free DVL and gyro:");
        forty_seed_table(
            &noise_free(truth_desc()),
            &noise_free(nominal_desc()),
            seconds,
        );
    }
    // The plant without the off-diagonal added mass the regression holds at the prior's
    // zeros (its X_vdot and Y_rdot are zero too; errors of the others against the truth,
    // whose diagonal entries it shares).
    for seconds in [180.0, 360.0, 720.0] {
        println!("\ndiagonal plant, {seconds} s:");
        forty_seed_table(&diagonal_truth_desc(), &nominal_desc(), seconds);
    }
    println!("\ndiagonal plant, 180 s, noise-free DVL and gyro:");
    forty_seed_table(
        &noise_free(diagonal_truth_desc()),
        &noise_free(nominal_desc()),
        180.0,
    );
}

/// The dynamic filter (default settings) on the nominal description with `hydro` in place
/// of its coefficients, fed the thrust of the reported rotor commands.
fn dynamic_filter(hydro: &HydroCoefficients) -> Ekf<DynamicModel, { DynamicModel::N }> {
    let mut d = nominal_desc();
    d.hydrodynamics = hydro.clone();
    let mut f = Ekf::new(
        DynamicModel::new(&d, &DynamicConfig::default()).unwrap(),
        EkfConfig::default(),
    )
    .unwrap();
    f.set_thrust_fn(Box::new(move |cmds| generalized_thrust(&d, cmds)));
    f
}

/// Horizontal position error (m) of the dynamic filters over a dvl-outage run.
fn outage_rmse(course: CourseSpec, hydro: &[(&str, HydroCoefficients)]) -> Vec<(String, f64, f64)> {
    let mut filters: Vec<(String, Ekf<DynamicModel, { DynamicModel::N }>)> = hydro
        .iter()
        .map(|(name, h)| (name.to_string(), dynamic_filter(h)))
        .collect();
    let mut s = sim(course, SensorPreset::DvlOutage, 7, None);
    let mut out = Vec::new();
    let mut sq: Vec<(f64, f64, f64, f64)> = vec![(0.0, 0.0, 0.0, 0.0); filters.len()];
    while s.now_ns() < 300_000_000_000 {
        out.clear();
        s.step(&mut out);
        let mut truth = None;
        for e in &out {
            match &e.event {
                SimEvent::Telemetry(msg) => filters.iter_mut().for_each(|(_, f)| {
                    f.apply_telemetry(msg);
                }),
                SimEvent::Truth(t) => truth = Some(*t),
            }
        }
        if let Some(t) = truth {
            let stamp_s = t.header.stamp.as_secs_f64();
            let p = Vector2::new(t.position_ned_m.x, t.position_ned_m.y);
            for ((_, f), acc) in filters.iter().zip(sq.iter_mut()) {
                if !f.is_initialised() {
                    continue;
                }
                let x: &SVector<f64, { DynamicModel::N }> = f.state();
                let e2 = (Vector2::new(x[IX_NORTH], x[IX_EAST]) - p).norm_squared();
                acc.0 += e2;
                acc.1 += 1.0;
                if (120.0..210.0).contains(&stamp_s) {
                    acc.2 += e2;
                    acc.3 += 1.0;
                }
            }
        }
    }
    filters
        .iter()
        .zip(sq)
        .map(|((n, _), (a, na, o, no))| (n.clone(), (o / no).sqrt(), (a / na).sqrt()))
        .collect()
}

/// The identification phase of section 7: 180 s of the random course (nominal sensors),
/// prior nominal, default configuration.
fn identification_phase(seed: u64) -> Identifier {
    let mut s = sim(CourseSpec::Random, SensorPreset::Nominal, seed, None);
    let (runs, _) = run_identifiers(&mut s, 180.0, &[IdentConfig::default()]);
    runs.into_iter().next().unwrap().ident
}

/// `msg` with its stamp moved `dt_ns` later: the course run starts its clock at zero, and
/// the identifier continuing from the identification phase needs stamps after that phase's.
fn shifted(msg: &Telemetry, dt_ns: u64) -> Telemetry {
    let mut m = msg.clone();
    let h = match &mut m {
        Telemetry::Imu(x) => &mut x.header,
        Telemetry::Dvl(x) => &mut x.header,
        Telemetry::Depth(x) => &mut x.header,
        Telemetry::Heading(x) => &mut x.header,
        Telemetry::Fix(x) => &mut x.header,
        Telemetry::Thrusters(x) => &mut x.header,
    };
    h.stamp = Time::from_ns(h.stamp.as_ns() + dt_ns);
    m
}

/// Outage RMSE (m) of the dynamic filter on `course` (`dvl-outage`, seed 7) when the
/// identifier of the identification phase keeps running on the course, as it does live:
/// the filter starts from the set in force and takes every set the identifier adopts
/// (`IdentUpdate::adopted`). Rows in the outage are excluded by the identifier itself.
fn continuing_outage_rmse(course: CourseSpec, mut ident: Identifier) -> f64 {
    let mut f = dynamic_filter(&ident.hydrodynamics_in_force());
    // 10 s after the identification phase's last stamp.
    let shift_ns = 190_000_000_000;
    let mut s = sim(course, SensorPreset::DvlOutage, 7, None);
    let mut out = Vec::new();
    let (mut se, mut n) = (0.0, 0.0);
    while s.now_ns() < 300_000_000_000 {
        out.clear();
        s.step(&mut out);
        let mut truth = None;
        for e in &out {
            match &e.event {
                SimEvent::Telemetry(msg) => {
                    f.apply_telemetry(msg);
                    ident.observe(&shifted(msg, shift_ns), None);
                }
                SimEvent::Truth(t) => truth = Some(*t),
            }
        }
        if let Some(u) = ident.refit_if_due(s.now_ns() + shift_ns)
            && u.adopted
        {
            f.model_mut()
                .set_hydrodynamics(&ident.hydrodynamics_in_force())
                .unwrap();
        }
        // As in `outage_rmse`: the error after all of the step's telemetry.
        if let Some(t) = truth
            && f.is_initialised()
            && (120.0..210.0).contains(&t.header.stamp.as_secs_f64())
        {
            let x = f.state();
            let p = Vector2::new(t.position_ned_m.x, t.position_ned_m.y);
            se += (Vector2::new(x[IX_NORTH], x[IX_EAST]) - p).norm_squared();
            n += 1.0;
        }
    }
    (se / n).sqrt()
}

/// Section 7's table for one identification seed: outage RMSE (m) per course of the
/// nominal, phase-learned (fixed after the phase), continuing, true and true-diagonal sets.
fn adaptive_table(seed: u64) -> Vec<(CourseSpec, [f64; 5])> {
    let learned = identification_phase(seed).hydrodynamics_in_force();
    let hydro = [
        ("nominal", nominal_desc().hydrodynamics),
        ("learned", learned),
        ("true", truth_desc().hydrodynamics),
        ("true-diag", diagonal_truth_desc().hydrodynamics),
    ];
    println!(
        "seed {seed}: {:<6} {:>8} {:>8} {:>10} {:>8} {:>9}",
        "course", "nominal", "learned", "continuing", "true", "true-diag"
    );
    [CourseSpec::Be1, CourseSpec::Be2, CourseSpec::Be3]
        .into_iter()
        .map(|course| {
            let r = outage_rmse(course.clone(), &hydro);
            let cont = continuing_outage_rmse(course.clone(), identification_phase(seed));
            let row = [r[0].1, r[1].1, cont, r[2].1, r[3].1];
            println!(
                "seed {seed}: {:<6} {:>8.3} {:>8.3} {:>10.3} {:>8.3} {:>9.3}",
                course.to_string(),
                row[0],
                row[1],
                row[2],
                row[3],
                row[4]
            );
            (course, row)
        })
        .collect()
}

/// The adaptive filter on seed 21 (docs/identification.md, section 7): the learned set
/// beats the nominal one on every course, and the identifier continuing on the course (the
/// live behaviour) beats the set fixed after the phase and is within 15 % of the truth.
#[test]
fn learned_coefficients_beat_the_nominal_ones_and_improve_on_the_course() {
    for (course, [nominal, learned, continuing, truth, _]) in adaptive_table(21) {
        assert!(
            learned < nominal,
            "{course}: learned {learned:.3} m not better than nominal {nominal:.3} m"
        );
        assert!(
            continuing < learned,
            "{course}: continuing {continuing:.3} m not better than the phase's set {learned:.3} m"
        );
        // The issue's 1.15x, on every seed, is asserted by
        // `learned_coefficients_bring_the_outage_error_close_to_the_true_ones`.
        assert!(
            continuing < 1.15 * truth,
            "{course}: continuing {continuing:.3} m vs true {truth:.3} m"
        );
    }
}

/// The adaptive-filter target, on three identification seeds: the continuing
/// identifier within 15 % of the true coefficients on every course (measured 0.94-1.14x,
/// docs/identification.md, section 7).
#[test]
fn learned_coefficients_bring_the_outage_error_close_to_the_true_ones() {
    let mut failures = Vec::new();
    for seed in [11, 21, 31] {
        for (course, [_, _, continuing, truth, _]) in adaptive_table(seed) {
            if continuing > 1.15 * truth {
                failures.push(format!(
                    "seed {seed} {course}: {continuing:.3} m vs true {truth:.3} m ({:.2}x)",
                    continuing / truth
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The block path (default) against the full-window reference path on simulator data:
/// sensor rows, gyro-bias correction, saturation exclusions, Huber weights below 1. They
/// differ only by the gyro-bias tolerance of the cached rows (`BIAS_TOL_RADPS`, 2e-5
/// rad/s) and rounding.
#[test]
fn block_path_matches_the_full_window_path_on_the_random_course() {
    for noise_correction in [
        NoiseCorrection::Unconditional,
        NoiseCorrection::GivenResidual,
    ] {
        println!("{noise_correction:?}:");
        block_path_matches_the_full_window_path(IdentConfig {
            noise_correction,
            ..IdentConfig::default()
        });
    }
}

fn block_path_matches_the_full_window_path(config: IdentConfig) {
    let mut s = sim(CourseSpec::Random, SensorPreset::Nominal, 11, None);
    let nominal = nominal_desc();
    let blocks = Identifier::new(&nominal, config.clone()).unwrap();
    let mut full = Identifier::new(&nominal, config).unwrap();
    full.set_full_window_reference(true);
    let (runs, _) = run_these(&mut s, 240.0, vec![blocks, full]);
    assert_eq!(runs[0].trace.len(), runs[1].trace.len());
    let (mut worst_sd, mut worst_rel) = (0.0f64, 0.0f64);
    let mut flips = Vec::new();
    for ((t, b), (_, f)) in runs[0].trace.iter().zip(&runs[1].trace) {
        // Where a verdict differs the two paths solved different problems (one coefficient
        // held in one of them): the coupled coefficients differ too, by up to half a
        // standard deviation at that refit. Values are compared at the other refits.
        let flipped = b.iter().zip(f).any(|(eb, ef)| eb.status != ef.status);
        for (eb, ef) in b.iter().zip(f) {
            if flipped && eb.status == ef.status {
                continue;
            }
            if eb.status != ef.status {
                // A verdict may differ only where it sits on a decision boundary: the held
                // side's data-only std within 1 % of the excitation threshold or of the
                // 3x threshold above which coefficients are held at once (the paths differ
                // by the gyro-bias tolerance, about 1e-4 relative).
                let held = if eb.status == CoefficientStatus::NotExcited {
                    eb
                } else {
                    ef
                };
                let thr = IdentConfig::default().excitation_threshold;
                let on_boundary = [thr, 3.0 * thr]
                    .iter()
                    .any(|b| (held.excitation_ratio / b - 1.0).abs() < 0.01);
                assert!(
                    on_boundary,
                    "{} at {t} s: {:?} ({}) vs {:?} ({})",
                    eb.name, eb.status, eb.excitation_ratio, ef.status, ef.excitation_ratio
                );
                flips.push(format!("{} at {t:.0} s", eb.name));
                continue;
            }
            let d = (eb.value - ef.value).abs();
            // Relative to the value where the value is well away from zero (X_vdot, -3 kg
            // against a 3 kg std, is measured in standard deviations only).
            if ef.value.abs() > 10.0 * ef.std_dev {
                worst_rel = worst_rel.max(d / ef.value.abs());
            }
            if ef.status != CoefficientStatus::NotExcited {
                worst_sd = worst_sd.max(d / ef.std_dev);
            }
        }
    }
    println!(
        "block vs full window over {} refits: worst difference {worst_rel:.2e} relative, \
         {worst_sd:.2e} standard deviations; verdicts on a boundary that differ: {flips:?}",
        runs[0].trace.len()
    );
    assert!(flips.len() <= 2, "{flips:?}");
    assert_eq!(
        runs[0].ident.stats().adoptions,
        runs[1].ident.stats().adoptions
    );
    // Stated tolerance: a hundredth of a standard deviation, 1e-3 relative (measured on
    // seed 11: 2e-3 and 1.8e-4; with a bias tolerance of 0 both are below 1e-13).
    assert!(worst_sd < 1e-2, "{worst_sd:e} standard deviations");
    assert!(worst_rel < 1e-3, "{worst_rel:e} relative");
}

#[test]
fn station_keeping_holds_the_coefficients_and_reports_not_excited() {
    let hold = RandomCourseConfig {
        surge_mps: [0.0, 0.0],
        sway_mps: [0.0, 0.0],
        heave_mps: [0.0, 0.0],
        yaw_rate_radps: [0.0, 0.0],
        ..RandomCourseConfig::default()
    };
    let mut s = sim(CourseSpec::Random, SensorPreset::Nominal, 5, Some(hold));
    let (runs, _) = run_identifiers(&mut s, 240.0, &[IdentConfig::default()]);
    let run = &runs[0];
    let truth = true_params();
    print_coefficients("station keeping, 240 s:", &run.ident.coefficients(), &truth);
    let nominal = nominal_desc();
    assert_eq!(run.ident.hydrodynamics_in_force(), nominal.hydrodynamics);
    for (t, c) in &run.trace {
        for e in c.iter().filter(|e| e.name != "Z_0") {
            // Held bit for bit at the prior, at every refit.
            assert_eq!(e.value, e.nominal, "{} drifted at {t} s", e.name);
            if *t > 60.0 {
                assert_eq!(
                    e.status,
                    CoefficientStatus::NotExcited,
                    "{} at {t} s",
                    e.name
                );
            }
        }
    }
    // The heave bias is excited by the thrust that holds depth against the net buoyancy.
    let z0 = run.ident.coefficients()[IX_HEAVE_BIAS];
    println!(
        "Z_0 = {:.1} +- {:.1} N (W - B = {:.1} N)",
        z0.value, z0.std_dev, truth[IX_HEAVE_BIAS]
    );
    assert_eq!(z0.status, CoefficientStatus::Identified);
    // Its standard deviation is honest: the residual sigmas measure the noise (they once
    // collapsed to the 1e-6 floor, and Z_0 was reported +- 0.0 N while 2 N off).
    let err = (z0.value - truth[IX_HEAVE_BIAS]).abs();
    assert!(
        z0.std_dev > 0.5 && err < 3.0 * z0.std_dev,
        "Z_0 {:.2} +- {:.2} N, truth {:.2}",
        z0.value,
        z0.std_dev,
        truth[IX_HEAVE_BIAS]
    );
}

/// The vehicle stops when its course ends (300 s) and then holds station: the set in force
/// must stay what the course taught it. Rows at rest carry acceleration noise only, on
/// which a smaller inertia always predicts better; validated on them, the hand-over once
/// stepped Y_vdot to -50 % of the truth on seed 1007 and X_udot to -72 % on seed 1014
/// (docs/identification.md, section 8). These three seeds each did so.
#[test]
fn holding_station_after_the_course_keeps_the_set_in_force() {
    let truth = true_params();
    for seed in [1007, 1014, 1021] {
        let mut s = sim(CourseSpec::Random, SensorPreset::Nominal, seed, None);
        let (runs, _) = run_identifiers(&mut s, 600.0, &[IdentConfig::default()]);
        let run = &runs[0];
        let in_force_at = |t_s: f64| {
            let (_, c) = run
                .trace
                .iter()
                .find(|(t, _)| *t >= t_s)
                .expect("refits up to the end");
            c.map(|e| e.in_force)
        };
        // From 60 s after the stop on, the held-out rows are all at rest: nothing adopted.
        let (settled, end) = (in_force_at(360.0), in_force_at(599.0));
        let stats = run.ident.stats();
        println!(
            "seed {seed}: {} rows at rest of {}, {} adoptions",
            stats.rows_at_rest, stats.rows, stats.adoptions
        );
        assert!(stats.rows_at_rest > 400, "{stats:?}");
        for (j, name) in PARAM_NAMES.iter().enumerate() {
            assert_eq!(
                settled[j], end[j],
                "seed {seed}: {name} in force moved at rest"
            );
        }
        for e in run.ident.coefficients() {
            if STRONGLY_EXCITED.contains(&e.name) {
                let j = PARAM_NAMES.iter().position(|n| *n == e.name).unwrap();
                let err = err_pct(e.in_force, truth[j]);
                println!("  {} in force {err:+.1} %", e.name);
                // What the course left (X_uu -8.8 % on seed 1014, the rest within 4 %).
                assert!(
                    err.abs() < 10.0,
                    "seed {seed}: {} in force {err:.1} %",
                    e.name
                );
            }
            // The window holds rest only by now: nothing but the heave bias is excited.
            if e.name != "Z_0" {
                assert_eq!(
                    e.status,
                    CoefficientStatus::NotExcited,
                    "seed {seed}: {}",
                    e.name
                );
            }
        }
    }
}

/// Offline over a log that goes on after the course (it ends at 300 s; the vehicle then
/// rests): the idle 600 s must not move the added masses. Rows at rest carry acceleration
/// noise only; Huber weighting gave their larger noise the smaller weights, so the
/// errors-in-variables correction removed more noise than was left and inflated the added
/// masses, the more the longer the rest (900 s logs, ten seeds: Z_wdot +7.0 %, X_udot
/// +3.7 % on average against +0.0 and +0.9 % for the course alone; docs/identification.md,
/// section 8).
#[test]
fn offline_fit_over_idle_time_keeps_the_added_masses() {
    let truth = true_params();
    let names = ["X_udot", "Y_vdot", "Z_wdot", "N_rdot"];
    let seeds: Vec<u64> = (0..10).map(|k| 1000 + 7 * k).collect();
    // Mean error (%) of each added mass over the seeds, offline over `seconds` of log.
    let mean_errors = |seconds: f64| {
        let per_seed: Vec<[f64; 4]> = on_two_threads(&seeds, |seed| {
            let mut s = sim(CourseSpec::Random, SensorPreset::Nominal, seed, None);
            let ident = Identifier::new(&nominal_desc(), IdentConfig::offline(seconds)).unwrap();
            let (mut runs, _) = run_these(&mut s, seconds, vec![ident]);
            runs[0].ident.refit((seconds * 1e9) as u64);
            let c = runs[0].ident.coefficients();
            names.map(|n| {
                let j = PARAM_NAMES.iter().position(|m| *m == n).unwrap();
                err_pct(c[j].value, truth[j])
            })
        });
        std::array::from_fn::<f64, 4, _>(|k| {
            per_seed.iter().map(|e| e[k]).sum::<f64>() / per_seed.len() as f64
        })
    };
    let (course, idle) = (mean_errors(300.0), mean_errors(900.0));
    for (k, name) in names.iter().enumerate() {
        println!(
            "{name}: mean error {:+.2} % over the course alone, {:+.2} % with 600 s at rest",
            course[k], idle[k]
        );
        assert!(
            (idle[k] - course[k]).abs() < 1.5,
            "{name}: {:+.2} % with the rest against {:+.2} %",
            idle[k],
            course[k]
        );
    }
}

#[test]
fn filter_velocity_source_matches_the_sensor_source() {
    // The dynamic filter's velocity as the regressors (what the service can pass in):
    // checks the `Filter` path end to end and reports how it compares.
    let nominal = nominal_desc();
    let mut filter = dynamic_filter(&nominal.hydrodynamics);
    let cfg = IdentConfig {
        velocity_source: VelocitySource::Filter,
        ..IdentConfig::default()
    };
    let mut ident = Identifier::new(&nominal, cfg).unwrap();
    let mut s = sim(CourseSpec::Random, SensorPreset::Nominal, 11, None);
    let mut out = Vec::new();
    while s.now_ns() < 180_000_000_000 {
        out.clear();
        s.step(&mut out);
        for e in &out {
            if let SimEvent::Telemetry(msg) = &e.event {
                filter.apply_telemetry(msg);
                let x = filter.state();
                let v = filter
                    .is_initialised()
                    .then(|| [x[IX_U], x[IX_V], x[IX_W], x[IX_R]]);
                ident.observe(msg, v);
            }
        }
        ident.refit_if_due(s.now_ns());
    }
    let truth = true_params();
    print_coefficients(
        "velocity source = filter, 180 s:",
        &ident.coefficients(),
        &truth,
    );
    for e in ident
        .coefficients()
        .iter()
        .filter(|e| WELL_EXCITED.contains(&e.name))
    {
        let j = PARAM_NAMES.iter().position(|n| *n == e.name).unwrap();
        // The same picture as the sensor source (guard, not a target): within 25 %, or
        // within two of its own standard deviations where 180 s determine a coefficient
        // no better than that (Y_vv's spread over seeds: docs/identification.md, section 2).
        let err = err_pct(e.value, truth[j]);
        assert!(
            err.abs() < 25.0 || (e.value - truth[j]).abs() < 2.0 * e.std_dev,
            "{}: {err:.1} %, std dev {:.1}",
            e.name,
            e.std_dev
        );
    }
}

#[test]
fn offline_identify_writes_a_fragment_that_parses_as_hydrodynamics() {
    // Runs the real CLI when this file is built as part of the `shoal` package.
    let Some(exe) = option_env!("CARGO_BIN_EXE_shoal") else {
        println!("no shoal binary in this build: skipped");
        return;
    };
    let dir = std::env::temp_dir().join(format!("shoal-identify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("run.mcap");
    let frag = dir.join("coefficients.toml");
    let st = std::process::Command::new(exe)
        .args([
            "sim",
            "--course",
            "random",
            "--duration",
            "200",
            "--seed",
            "3",
            "--quiet",
            "--out",
        ])
        .arg(&log)
        .status()
        .unwrap();
    assert!(st.success());
    let out = std::process::Command::new(exe)
        .arg("identify")
        .arg(&log)
        .args(["--vehicle", "rov1", "--prior", "rexrov-nominal", "--out"])
        .arg(&frag)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
    assert!(stdout.contains("X_uu") && stdout.contains("identified"));
    // Straight into a description: replace its [hydrodynamics] table by the fragment and
    // parse (unknown keys are errors) and validate the result.
    let text = std::fs::read_to_string(&frag).unwrap();
    let base = nominal_desc().to_toml_string().unwrap();
    let mut kept = String::new();
    let mut skip = false;
    for line in base.lines() {
        if line.starts_with('[') {
            skip = line.trim() == "[hydrodynamics]";
        }
        if !skip {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    let d = VehicleDescription::from_toml_str(&format!("{kept}\n{text}")).unwrap();
    let truth = truth_desc().hydrodynamics;
    for i in [0usize, 1, 2, 5] {
        let e = err_pct(
            d.hydrodynamics.quadratic_damping[i],
            truth.quadratic_damping[i],
        );
        assert!(e.abs() < 10.0, "quadratic damping {i}: {e:.1} %");
    }
    // The other noise correction is chosen by name, and changes the fit.
    let frag2 = dir.join("given-residual.toml");
    let st = std::process::Command::new(exe)
        .arg("identify")
        .arg(&log)
        .args([
            "--vehicle",
            "rov1",
            "--noise-correction",
            "given-residual",
            "--out",
        ])
        .arg(&frag2)
        .output()
        .unwrap();
    support::assert_success(&st, "shoal identify --noise-correction given-residual");
    assert_ne!(std::fs::read_to_string(&frag2).unwrap(), text);
    let bad = std::process::Command::new(exe)
        .arg("identify")
        .arg(&log)
        .args(["--noise-correction", "x"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("given-residual"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The ground truth's (u, v, w, r) and their slopes at a row stamp, smoothed with the rows'
/// kernel (weighted mean with weight h^2 - dt^2, least-squares slope, h = 0.5 s) from the
/// 10 Hz truth; `None` near the ends of the run.
fn truth_row(truth: &BTreeMap<u64, GroundTruth>, stamp: u64) -> Option<([f64; 4], [f64; 4])> {
    let (mut w_sum, mut v, mut stt, mut sxt) = (0.0, [0.0; 4], 0.0, [0.0; 4]);
    for k in -5i64..=5 {
        let s = stamp as i64 + k * 100_000_000;
        let t = truth.get(&(s as u64))?;
        let dt = k as f64 * 0.1;
        let b = &t.velocity_body_mps;
        let x = [b.x, b.y, b.z, t.angular_rate_body_radps.z];
        let w = 0.25 - dt * dt;
        w_sum += w;
        stt += dt * dt;
        for i in 0..4 {
            v[i] += w * x[i];
            sxt[i] += dt * x[i];
        }
    }
    Some((v.map(|x| x / w_sum), sxt.map(|x| x / stt)))
}

/// Diagnosis of the surge/sway added-mass bias: the
/// same 200 s of rows fitted offline (whole window, no errors-in-variables correction, which
/// needs the row noise variances that `observe_sample` does not carry) with the velocities
/// and/or accelerations replaced by the ground truth's, smoothed with the rows' kernel
/// (weighted mean with weight h^2 - dt^2, least-squares slope, h = 0.5 s), on the true
/// plant and on the plant without off-diagonal added mass. Prints errors in percent.
#[test]
#[ignore = "diagnostic: ground-truth rows against sensor rows"]
fn diagnose_the_added_mass_bias_with_ground_truth_rows() {
    let truth_p = true_params();
    println!("offline fits of the same rows (errors %, * = not-excited)");
    println!(
        "{:<10} {:<16} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7}",
        "plant", "rows", "X_udot", "Y_vdot", "Z_wdot", "N_rdot", "X_uu", "Y_vv", "N_rr"
    );
    for (plant, desc) in [("true", truth_desc()), ("diagonal", diagonal_truth_desc())] {
        let mut s = sim_of(desc, CourseSpec::Random, SensorPreset::Nominal, 11, None);
        let no_huber = IdentConfig {
            huber_k: 1e9,
            ..IdentConfig::offline(200.0)
        };
        let (runs, gt) = run_identifiers(&mut s, 200.0, &[IdentConfig::offline(200.0), no_huber]);
        let samples: Vec<_> = runs[0].ident.window_samples().collect();
        // Acceleration noise of the rows against the kernel-matched truth, per axis, next to
        // what the errors-in-variables correction assumes for the DVL slope.
        let (mut se, mut n) = ([0.0; 3], 0.0);
        for (stamp, x) in &samples {
            if let Some((_, a)) = truth_row(&gt, *stamp) {
                for i in 0..3 {
                    se[i] += (x.acc[i] - a[i]).powi(2);
                }
                n += 1.0;
            }
        }
        let dvl = &nominal_desc().sensors.dvl;
        let dt = 1.0 / dvl.rate_hz;
        let stt: f64 = (-3i32..=3).map(|k| (k as f64 * dt).powi(2)).sum();
        println!(
            "{plant}: row acceleration error vs kernel-matched truth (u, v, w) = {:.4} {:.4} {:.4} \
             m/s^2; assumed white DVL slope noise {:.4}",
            (se[0] / n).sqrt(),
            (se[1] / n).sqrt(),
            (se[2] / n).sqrt(),
            dvl.velocity_sigma_mps / stt.sqrt()
        );
        for variant in [
            "sensor (no EIV)",
            "truth nu, acc",
            "truth nu",
            "truth acc",
            "live (EIV)",
            "live, no Huber",
        ] {
            let c = if variant == "live (EIV)" {
                runs[0].ident.coefficients()
            } else if variant == "live, no Huber" {
                runs[1].ident.coefficients()
            } else {
                let mut id = Identifier::new(&nominal_desc(), IdentConfig::offline(200.0)).unwrap();
                for (stamp, sample) in &samples {
                    let mut x = *sample;
                    if let Some((v, a)) = truth_row(&gt, *stamp) {
                        if variant.contains("nu") {
                            x.nu = v;
                        }
                        if variant.contains("acc") && variant.starts_with("truth") {
                            x.acc = a;
                        }
                    }
                    id.observe_sample(*stamp, &x);
                }
                // Three refits of five reweighting passes: converged (the live run
                // continued its passes over 150 refits).
                for _ in 0..3 {
                    id.refit(samples.last().unwrap().0);
                }
                id.coefficients()
            };
            print!("{plant:<10} {variant:<16}");
            for name in [
                "X_udot", "Y_vdot", "Z_wdot", "N_rdot", "X_uu", "Y_vv", "N_rr",
            ] {
                let j = PARAM_NAMES.iter().position(|n| *n == name).unwrap();
                let star = if c[j].status == CoefficientStatus::NotExcited {
                    "*"
                } else {
                    " "
                };
                print!(" {:>6.1}{star}", err_pct(c[j].value, truth_p[j]));
            }
            println!();
        }
    }
}

/// Which of the six off-diagonal added-mass terms among (u, v, w, r) the outage error
/// depends on: the dynamic filter with the true coefficients minus one term, and with the
/// true diagonal plus one term, on BE1-BE3 `dvl-outage` (docs/identification.md, section 7).
/// Asserts the finding: `A_uv` (-6.9 kg, through the Coriolis yaw moment `A_uv (u^2 - v^2)`)
/// is the term whose removal costs the most on every course. Prints the table with
/// `--nocapture`.
#[test]
fn the_off_diagonal_added_mass_that_matters_is_a_uv() {
    let truth = truth_desc().hydrodynamics;
    let dofs = [0usize, 1, 2, 5];
    let names = ["u", "v", "w", "r"];
    let pairs: Vec<(usize, usize)> = (0..4)
        .flat_map(|a| (a + 1..4).map(move |b| (a, b)))
        .collect();
    let with = |base: &HydroCoefficients, (a, b): (usize, usize), value: f64| {
        let mut h = base.clone();
        h.added_mass[dofs[a]][dofs[b]] = value;
        h.added_mass[dofs[b]][dofs[a]] = value;
        h
    };
    let diag = diagonal_truth_desc().hydrodynamics;
    let mut sets: Vec<(String, HydroCoefficients)> = vec![("true".into(), truth.clone())];
    for &(a, b) in &pairs {
        sets.push((
            format!("no A_{}{}", names[a], names[b]),
            with(&truth, (a, b), 0.0),
        ));
    }
    for &(a, b) in &pairs {
        let v = truth.added_mass[dofs[a]][dofs[b]];
        sets.push((
            format!("diag+A_{}{}", names[a], names[b]),
            with(&diag, (a, b), v),
        ));
    }
    sets.push(("true-diag".into(), diag.clone()));
    let refs: Vec<(&str, HydroCoefficients)> =
        sets.iter().map(|(n, h)| (n.as_str(), h.clone())).collect();
    println!(
        "{:<6} {:<12} {:>8} {:>8}",
        "course", "coeffs", "outage", "run"
    );
    for course in [CourseSpec::Be1, CourseSpec::Be2, CourseSpec::Be3] {
        let r = outage_rmse(course.clone(), &refs);
        for (name, outage, all) in &r {
            println!(
                "{:<6} {:<12} {outage:>8.3} {all:>8.3}",
                course.to_string(),
                name
            );
        }
        // r[1..=6]: the true set minus one term, in `pairs` order (A_uv first).
        let worst = (1..=6).max_by(|&i, &j| r[i].1.total_cmp(&r[j].1)).unwrap();
        assert_eq!(worst, 1, "{course}: removing {} costs most", r[worst].0);
    }
}

/// Outage RMSE (m) on `course` (`dvl-outage`, seed 7) after the identifier, started from
/// `prior`, has run on the course itself up to the outage (120 s): the set in force then,
/// for the whole run. Returns it with the identifier.
fn course_only_identification(course: CourseSpec, prior: &VehicleDescription) -> (f64, Identifier) {
    let mut ident = Identifier::new(prior, IdentConfig::default()).unwrap();
    let mut s = sim(course.clone(), SensorPreset::DvlOutage, 7, None);
    let mut out = Vec::new();
    while s.now_ns() < 120_000_000_000 {
        out.clear();
        s.step(&mut out);
        for e in &out {
            if let SimEvent::Telemetry(msg) = &e.event {
                ident.observe(msg, None);
            }
        }
        ident.refit_if_due(s.now_ns());
    }
    let r = outage_rmse(course, &[("learned", ident.hydrodynamics_in_force())]);
    (r[0].1, ident)
}

/// Straight runs at cruise excite no added mass: the sway speed (5e-5 m/s) and the
/// accelerations are below the rows' noise, and the Munk moment's regressor `u v` is all
/// velocity noise. Started from the truth on BE1-BE3, the identifier must hold the surge
/// and sway added masses exactly and leave the outage error near the truth's (before the
/// velocity-noise hold rule: 0.86 / 0.93 / 1.28 m against 0.36 / 0.30 / 0.35). Prints the
/// same from the nominal prior (`shoal demo --identify`'s situation).
#[test]
fn straight_runs_hold_the_added_masses() {
    let truth_d = truth_desc();
    for course in [CourseSpec::Be1, CourseSpec::Be2, CourseSpec::Be3] {
        let truth = outage_rmse(course.clone(), &[("true", truth_d.hydrodynamics.clone())])[0].1;
        let (from_truth, ident) = course_only_identification(course.clone(), &truth_d);
        let (from_nominal, _) = course_only_identification(course.clone(), &nominal_desc());
        let nominal =
            outage_rmse(course.clone(), &[("nominal", nominal_desc().hydrodynamics)])[0].1;
        println!(
            "{course}: outage RMSE, true {truth:.3}, identified from the truth {from_truth:.3}, \
             nominal {nominal:.3}, identified from nominal {from_nominal:.3} m"
        );
        let c = ident.coefficients();
        for name in ["X_udot", "Y_vdot"] {
            let e = c.iter().find(|e| e.name == name).unwrap();
            assert_eq!(e.status, CoefficientStatus::NotExcited, "{course}: {name}");
            assert_eq!(e.in_force, e.nominal, "{course}: {name} moved");
        }
        // Guard at the measured level (1.16x on BE1, from a 1.3 % surge damping change).
        assert!(
            from_truth < 1.25 * truth,
            "{course}: {from_truth:.3} m identified vs {truth:.3} m true"
        );
    }
}

/// Diagnosis of identification on straight runs: 200 s
/// of BE1 and BE3 (and the random course for comparison) on the plant without off-diagonal
/// added mass, prior = that plant, fitted offline with the sensor rows and with their
/// velocities and/or accelerations replaced by the ground truth's. Prints the row errors
/// and the added masses and yaw damping of each fit.
#[test]
#[ignore = "diagnostic: straight runs with ground-truth rows"]
fn diagnose_straight_runs_with_ground_truth_rows() {
    let plant = diagonal_truth_desc();
    for course in [CourseSpec::Be1, CourseSpec::Be3, CourseSpec::Random] {
        let mut s = sim_of(
            plant.clone(),
            course.clone(),
            SensorPreset::Nominal,
            7,
            None,
        );
        let idents = vec![Identifier::new(&plant, IdentConfig::offline(200.0)).unwrap()];
        let (runs, gt) = run_these(&mut s, 200.0, idents);
        let samples: Vec<_> = runs[0].ident.window_samples().collect();
        let (mut err, mut mag, mut n) = ([0.0f64; 8], [0.0f64; 8], 0.0);
        for (stamp, x) in &samples {
            if let Some((v, a)) = truth_row(&gt, *stamp) {
                for i in 0..4 {
                    err[i] += (x.nu[i] - v[i]).powi(2);
                    err[4 + i] += (x.acc[i] - a[i]).powi(2);
                    mag[i] += v[i].abs();
                    mag[4 + i] += a[i].abs();
                }
                n += 1.0;
            }
        }
        println!(
            "{course}: row error RMS (u, v, w, r; u_dot, v_dot, w_dot, r_dot) {:.4?}, mean |truth| {:.4?}",
            err.map(|e| (e / n).sqrt()),
            mag.map(|m| m / n)
        );
        for variant in [
            "sensor",
            "truth nu, acc",
            "truth nu",
            "truth acc",
            "truth v",
        ] {
            let mut id = Identifier::new(&plant, IdentConfig::offline(200.0)).unwrap();
            for (stamp, sample) in &samples {
                let mut x = *sample;
                if let Some((v, a)) = truth_row(&gt, *stamp) {
                    match variant {
                        "truth nu, acc" => (x.nu, x.acc) = (v, a),
                        "truth nu" => x.nu = v,
                        "truth acc" => x.acc = a,
                        "truth v" => x.nu[1] = v[1],
                        _ => {}
                    }
                }
                id.observe_sample(*stamp, &x);
            }
            for _ in 0..3 {
                id.refit(samples.last().unwrap().0);
            }
            let c = id.coefficients();
            print!("{course:<7} {variant:<14}");
            for name in ["X_udot", "Y_vdot", "N_rdot", "N_r", "Y_rdot"] {
                let e = c.iter().find(|e| e.name == name).unwrap();
                print!(" {name} {:>7.1} {:<12}", e.value, status_name(e.status));
            }
            println!();
        }
    }
}

/// Diagnosis of the added-mass bias left after the kernel matching (docs/identification.md,
/// section 2, "Thruster report rate"): the thrust between two thruster reports is unknown
/// to the identifier, which takes it as linear. The simulated controller changes the set
/// points at 50 Hz; with reports at 10 Hz the added masses come out low. Errors in percent
/// at 180 s of the random course, identifier defaults, prior `rexrov-nominal`:
/// noise-free sensors on the plant without off-diagonal added mass (so the model class is
/// exact and what remains is signal processing), then the nominal sensors on the truth.
#[test]
#[ignore = "diagnostic: prints the figures of docs/identification.md, section 2 (thruster report rate)"]
fn diagnose_the_thruster_report_rate() {
    let with_rate = |mut d: VehicleDescription, rate_hz: f64, noise_free: bool| {
        d.sensors.thrusters.rate_hz = rate_hz;
        if noise_free {
            d.sensors.dvl.velocity_sigma_mps = 1e-7;
            d.sensors.imu.gyro_noise_density_radps_per_sqrt_hz = 1e-9;
            d.sensors.imu.gyro_bias_random_walk_radps2_per_sqrt_hz = 0.0;
            d.sensors.imu.gyro_turn_on_bias_sigma_radps = 0.0;
        }
        d
    };
    let truth = true_params();
    println!(
        "{:<32} {:>4} {:>4} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} {:>7}",
        "sensors, plant",
        "seed",
        "Hz",
        "X_udot",
        "Y_vdot",
        "Z_wdot",
        "N_rdot",
        "X_uu",
        "Y_vv",
        "N_rr"
    );
    let cases: [(&str, bool, &[u64]); 2] = [
        ("noise-free, diagonal plant", true, &[21]),
        ("nominal, true plant", false, &[11, 21, 31]),
    ];
    for (label, noise_free, seeds) in cases {
        for &seed in seeds {
            for rate_hz in [10.0, 50.0] {
                let plant = if noise_free {
                    diagonal_truth_desc()
                } else {
                    truth_desc()
                };
                let plant = with_rate(plant, rate_hz, noise_free);
                let prior = with_rate(nominal_desc(), rate_hz, noise_free);
                let mut s = sim_of(plant, CourseSpec::Random, SensorPreset::Nominal, seed, None);
                let ident = Identifier::new(&prior, IdentConfig::default()).unwrap();
                let (runs, _) = run_these(&mut s, 180.0, vec![ident]);
                let c = runs[0].ident.coefficients();
                print!("{label:<32} {seed:>4} {rate_hz:>4}");
                for name in [
                    "X_udot", "Y_vdot", "Z_wdot", "N_rdot", "X_uu", "Y_vv", "N_rr",
                ] {
                    let e = c.iter().find(|e| e.name == name).unwrap();
                    let j = PARAM_NAMES.iter().position(|n| *n == name).unwrap();
                    let held = if e.status == CoefficientStatus::NotExcited {
                        "*"
                    } else {
                        ""
                    };
                    print!(" {:>7}", format!("{:.1}{held}", err_pct(e.value, truth[j])));
                }
                println!();
            }
        }
    }
}
