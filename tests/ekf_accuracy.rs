//! The filters on simulator data: every process model runs on the same simulated telemetry,
//! and its horizontal position error against ground truth is measured. Prints a table (run
//! with `--nocapture`); the figures go into docs/accuracy.md.

use nalgebra::{Matrix2, SVector, Vector2};
use shoal_agents::{CourseSpec, FleetConfig, FleetSim, SensorPreset, SimEvent, layout_fleet};
use shoal_estimator::{
    DynamicConfig, DynamicModel, Ekf, EkfConfig, IX_EAST, IX_NORTH, KinematicBiasModel,
    KinematicConfig, KinematicModel, ProcessModel, generalized_thrust,
};
use shoal_protocol::{Telemetry, VehicleDescription};

/// Horizontal errors of one filter over one run.
#[derive(Default)]
struct Errors {
    all: Vec<f64>,
    outage: Vec<f64>,
    /// Horizontal-position NEES at each truth sample (10 Hz) once initialised.
    nees: Vec<f64>,
}

fn rmse(v: &[f64]) -> f64 {
    (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

trait Filter {
    fn apply(&mut self, msg: &Telemetry);
    fn position(&self) -> Option<Vector2<f64>>;
    /// Horizontal position covariance (north, east).
    fn position_cov(&self) -> Matrix2<f64>;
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
        let p = self.covariance();
        Matrix2::new(
            p[(IX_NORTH, IX_NORTH)],
            p[(IX_NORTH, IX_EAST)],
            p[(IX_EAST, IX_NORTH)],
            p[(IX_EAST, IX_EAST)],
        )
    }
}

fn filters(truth_desc: &VehicleDescription) -> Vec<(&'static str, Box<dyn Filter>)> {
    let imu = &truth_desc.sensors.imu;
    let kin = Ekf::new(
        KinematicModel::new(imu, &KinematicConfig::default()).unwrap(),
        EkfConfig::default(),
    )
    .unwrap();
    let kin_bias = Ekf::new(
        KinematicBiasModel::new(imu, &KinematicConfig::default()).unwrap(),
        EkfConfig::default(),
    )
    .unwrap();
    let mut dynamic = Ekf::new(
        DynamicModel::new(truth_desc, &DynamicConfig::default()).unwrap(),
        EkfConfig::default(),
    )
    .unwrap();
    let desc = truth_desc.clone();
    dynamic.set_thrust_fn(Box::new(move |cmds| generalized_thrust(&desc, cmds)));
    vec![
        ("kinematic", Box::new(kin)),
        ("kinematic-bias", Box::new(kin_bias)),
        ("dynamic", Box::new(dynamic)),
    ]
}

/// How position fixes reach the filters.
#[derive(Clone, Copy, PartialEq)]
enum Fixes {
    /// At their measurement stamp (the late path of the filter).
    AtStamp,
    /// Re-stamped with their arrival time, as a naive filter would apply them.
    AtArrival,
}

fn run(
    course: CourseSpec,
    scenario: SensorPreset,
    seed: u64,
    seconds: u64,
) -> Vec<(&'static str, Errors)> {
    run_with(course, scenario, seed, seconds, Fixes::AtStamp)
}

fn run_with(
    course: CourseSpec,
    scenario: SensorPreset,
    seed: u64,
    seconds: u64,
    fixes: Fixes,
) -> Vec<(&'static str, Errors)> {
    let desc = VehicleDescription::builtin_or_file("rexrov").unwrap();
    let vehicles = layout_fleet("rov", 1, &[course], scenario).unwrap();
    let mut sim = FleetSim::new(&FleetConfig::new(vehicles, scenario, seed, desc.clone())).unwrap();
    let mut filters = filters(&desc);
    let mut errors: Vec<Errors> = filters.iter().map(|_| Errors::default()).collect();
    let mut out = Vec::new();
    let end_ns = seconds * 1_000_000_000;
    while sim.now_ns() < end_ns {
        out.clear();
        sim.step(&mut out);
        let mut truth = None;
        for e in &out {
            match &e.event {
                SimEvent::Telemetry(Telemetry::Fix(fix)) if fixes == Fixes::AtArrival => {
                    let mut fix = *fix;
                    fix.header.stamp = shoal_protocol::Time::from_ns(e.arrival_ns);
                    filters
                        .iter_mut()
                        .for_each(|(_, f)| f.apply(&Telemetry::Fix(fix)));
                }
                SimEvent::Telemetry(msg) => filters.iter_mut().for_each(|(_, f)| f.apply(msg)),
                SimEvent::Truth(t) => truth = Some(*t),
            }
        }
        // Compare after the step's telemetry (the IMU at the same stamp) is applied.
        if let Some(t) = truth {
            let stamp_s = t.header.stamp.as_secs_f64();
            let p = Vector2::new(t.position_ned_m.x, t.position_ned_m.y);
            for ((_, f), errs) in filters.iter().zip(errors.iter_mut()) {
                if let Some(est) = f.position() {
                    let d = est - p;
                    let e = d.norm();
                    errs.all.push(e);
                    let nees = f.position_cov().cholesky().map(|c| d.dot(&c.solve(&d)));
                    errs.nees.push(nees.unwrap_or(f64::INFINITY));
                    if scenario == SensorPreset::DvlOutage && (120.0..210.0).contains(&stamp_s) {
                        errs.outage.push(e);
                    }
                }
            }
        }
    }
    filters.iter().map(|(n, _)| *n).zip(errors).collect()
}

#[test]
fn filters_on_simulated_courses() {
    let mut outage: std::collections::BTreeMap<(String, &str), (f64, f64)> = Default::default();
    println!(
        "{:<6} {:<11} {:<15} {:>8} {:>11} {:>8}",
        "course", "scenario", "model", "rmse_m", "outage_m", "max_m"
    );
    for course in [CourseSpec::Be1, CourseSpec::Be2, CourseSpec::Be3] {
        for scenario in [SensorPreset::Nominal, SensorPreset::DvlOutage] {
            let results = run(course.clone(), scenario, 7, 300);
            for (name, e) in &results {
                let max = e.all.iter().cloned().fold(0.0, f64::max);
                println!(
                    "{:<6} {:<11} {:<15} {:>8.3} {:>11} {:>8.3}",
                    String::from(course.clone()),
                    scenario.to_string(),
                    name,
                    rmse(&e.all),
                    if e.outage.is_empty() {
                        "-".into()
                    } else {
                        format!("{:.3}", rmse(&e.outage))
                    },
                    max
                );
                // Initialised from the first fix and never reset (the plain kinematic filter
                // diverges in outages and is reset by the lock-out guard: not asserted).
                if *name != "kinematic" {
                    assert!(
                        e.all.len() > 2900,
                        "{name}: not tracking all run ({} samples)",
                        e.all.len()
                    );
                }
                assert!(e.all.iter().all(|x| x.is_finite()));
                if scenario == SensorPreset::DvlOutage {
                    outage.insert(
                        (String::from(course.clone()), name),
                        (rmse(&e.outage), rmse(&e.all)),
                    );
                }
                // All sensors on: every model tracks the vehicle (the design's 1 m target).
                if scenario == SensorPreset::Nominal {
                    assert!(
                        rmse(&e.all) < 1.0,
                        "{name} on {course:?} nominal: {}",
                        rmse(&e.all)
                    );
                }
            }
        }
    }
    // The design's targets against the fair (bias-estimating) kinematic filter: during the
    // 90 s DVL outage at most 0.6 x its RMSE, over the whole run no worse than it + 5 %.
    for course in ["be1", "be2", "be3"] {
        let (dyn_out, dyn_all) = outage[&(course.to_owned(), "dynamic")];
        let (kin_out, kin_all) = outage[&(course.to_owned(), "kinematic-bias")];
        assert!(
            dyn_out <= 0.6 * kin_out,
            "{course}: outage {dyn_out} vs {kin_out}"
        );
        assert!(
            dyn_all <= 1.05 * kin_all,
            "{course}: run {dyn_all} vs {kin_all}"
        );
    }
}

/// Wilson-Hilferty approximation of the chi-square quantile (good to about 1 % here).
fn chi2_quantile(p: f64, dof: f64) -> f64 {
    // z for the two quantiles used here.
    let z = if p > 0.5 { 1.959_964 } else { -1.959_964 };
    let a = 2.0 / (9.0 * dof);
    dof * (1.0 - a + z * a.sqrt()).powi(3)
}

#[test]
fn delayed_fixes_are_better_applied_at_their_stamp() {
    // dvl-outage: fixes about 1 s late are what keeps the position during the outage.
    println!(
        "{:<6} {:<15} {:>14} {:>14}",
        "course", "model", "at_stamp_m", "at_arrival_m"
    );
    for course in [CourseSpec::Be1, CourseSpec::Be2, CourseSpec::Be3] {
        let stamp = run_with(
            course.clone(),
            SensorPreset::DvlOutage,
            7,
            300,
            Fixes::AtStamp,
        );
        let arrival = run_with(
            course.clone(),
            SensorPreset::DvlOutage,
            7,
            300,
            Fixes::AtArrival,
        );
        for ((name, a), (_, b)) in stamp.iter().zip(&arrival) {
            if *name == "kinematic" {
                continue; // diverges either way without bias states
            }
            let (ra, rb) = (rmse(&a.all), rmse(&b.all));
            println!(
                "{:<6} {:<15} {:>14.3} {:>14.3}",
                String::from(course.clone()),
                name,
                ra,
                rb
            );
            // The dynamic filter, whose prediction is good enough for 1 s to matter, gains
            // clearly; the kinematic one is dominated by its own drift (reported, not asserted).
            if *name == "dynamic" {
                assert!(
                    ra < 0.8 * rb,
                    "{name} on {course:?}: at stamp {ra} m, at arrival {rb} m"
                );
            }
        }
    }
}

#[test]
fn nees_of_the_horizontal_position_on_nominal_runs() {
    // Monte Carlo over seeds: at each instant, the NEES averaged over M runs should fall in
    // the 95 % band [chi2(0.025, 2M), chi2(0.975, 2M)] / M about 95 % of the time.
    const M: u64 = 5;
    let runs: Vec<_> = (0..M)
        .map(|seed| run(CourseSpec::Be2, SensorPreset::Nominal, 100 + seed, 300))
        .collect();
    let (lo, hi) = (
        chi2_quantile(0.025, 2.0 * M as f64) / M as f64,
        chi2_quantile(0.975, 2.0 * M as f64) / M as f64,
    );
    println!("95 % band of the {M}-run average: [{lo:.3}, {hi:.3}], expected mean 2");
    for (seed, r) in runs.iter().enumerate() {
        for (name, e) in r {
            let mut sorted = e.nees[300..].to_vec();
            sorted.sort_by(f64::total_cmp);
            println!(
                "seed {}: {name:<15} median NEES {:.2}, max {:.1}, RMSE {:.3} m",
                100 + seed,
                sorted[sorted.len() / 2],
                sorted[sorted.len() - 1],
                rmse(&e.all)
            );
        }
    }
    for (k, (name, _)) in runs[0].iter().enumerate() {
        let len = runs.iter().map(|r| r[k].1.nees.len()).min().unwrap();
        // Skip the first 30 s: initialisation from the first fix is not what is measured.
        let avg: Vec<f64> = (300..len)
            .map(|t| runs.iter().map(|r| r[k].1.nees[t]).sum::<f64>() / M as f64)
            .collect();
        let mean = avg.iter().sum::<f64>() / avg.len() as f64;
        let inside =
            avg.iter().filter(|v| (lo..=hi).contains(*v)).count() as f64 / avg.len() as f64;
        let mut sorted = avg.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        println!(
            "{name:<15} mean NEES {mean:.3}, median {median:.3}, inside band {:.1} %",
            100.0 * inside
        );
        assert!(
            (lo..=hi).contains(&mean),
            "{name}: mean NEES {mean} outside [{lo}, {hi}]"
        );
        assert!(
            inside >= 0.9,
            "{name}: only {:.1} % inside the band",
            100.0 * inside
        );
    }
}
