//! Arguments shared by the commands that simulate vehicles (`sim`, `agents`).

use anyhow::{Context, Result};
use shoal_agents::{CourseSpec, CurrentConfig, FleetConfig, SensorPreset, layout_fleet};
use shoal_protocol::{Id, VehicleDescription};

/// How the simulated fleet looks.
#[derive(clap::Args, Debug, Clone)]
pub struct FleetArgs {
    /// Courses, comma separated, assigned to vehicles in turn: be1, be2, be3, random, or a
    /// waypoint file (.csv with x,y,depth,speed or .toml).
    #[arg(long, value_delimiter = ',', default_value = "be1")]
    pub course: Vec<CourseSpec>,

    /// Sensor scenario: nominal, dvl-outage (20 m deep, acoustic fixes, DVL lost 120-210 s),
    /// surface-gps.
    #[arg(long, default_value = "nominal")]
    pub scenario: SensorPreset,

    /// Number of vehicles (laid out on a 250 m grid), at least 1.
    #[arg(long, default_value_t = 1, value_parser = crate::sim_args::vehicle_count)]
    pub vehicles: usize,

    /// Fleet id (key segment); `demo` is also the estimator's default.
    #[arg(long, default_value = "demo")]
    pub fleet: Id,

    /// Vehicle ids are this prefix plus 1, 2, ...
    #[arg(long, default_value = "rov")]
    pub id_prefix: String,

    /// Run seed: same seed, same data.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,

    /// True vehicle: a built-in description (rexrov, rexrov-nominal) or a TOML file.
    #[arg(long, default_value = "rexrov")]
    pub vehicle: String,

    /// Seconds between set-point changes of the `random` course (the thesis' 1 s by
    /// default; longer periods give more near-steady stretches).
    #[arg(long, default_value_t = 1.0)]
    pub random_period: f64,

    /// Mean water current north,east in m/s (default still water).
    #[arg(long, value_delimiter = ',', num_args = 2, value_names = ["NORTH", "EAST"], allow_negative_numbers = true)]
    pub current: Option<Vec<f64>>,
}

impl FleetArgs {
    /// The simulation configuration these arguments describe, for a run of `duration_s`.
    /// The `random` course lasts the whole run (its own default is 300 s, after which a
    /// vehicle holds station): `--duration 600` means 600 s of random set points.
    pub fn fleet_config(&self, duration_s: f64) -> Result<FleetConfig> {
        let description = VehicleDescription::builtin_or_file(&self.vehicle)
            .with_context(|| format!("vehicle description {:?}", self.vehicle))?;
        let vehicles = layout_fleet(&self.id_prefix, self.vehicles, &self.course, self.scenario)?;
        let mut config = FleetConfig::new(vehicles, self.scenario, self.seed, description);
        config.guidance.course.random.duration_s = duration_s;
        config.guidance.course.random.period_s = self.random_period;
        anyhow::ensure!(
            config.guidance.course.random.is_valid(),
            "--random-period must be a positive number of seconds"
        );
        if let Some(c) = &self.current {
            config.current = CurrentConfig {
                mean_ned_mps: [c[0], c[1], 0.0],
                ..CurrentConfig::default()
            };
        }
        Ok(config)
    }

    /// Course names as given.
    pub fn course_names(&self) -> Vec<String> {
        self.course.iter().cloned().map(String::from).collect()
    }
}

/// `--vehicles`: a whole number of at least 1.
pub fn vehicle_count(text: &str) -> Result<usize, String> {
    match text.parse::<usize>() {
        Ok(0) => Err("must be at least 1".into()),
        Ok(n) => Ok(n),
        Err(e) => Err(format!("{text:?} is not a whole number: {e}")),
    }
}
