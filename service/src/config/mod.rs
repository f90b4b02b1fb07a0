//! The service configuration: one TOML file (`deploy/estimator.toml` is the commented
//! default), every table `deny_unknown_fields` so that a misspelt key is an error that names
//! it, every field defaulted so that an empty file is a valid configuration.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use shoal_estimator::{DynamicConfig, EkfConfig, IdentConfig, KinematicConfig};
use shoal_neural::{NeuralConfig, Precision};
use shoal_protocol::{Id, VehicleDescription};

use crate::pipeline::ModelKind;
use crate::screen::StampSettings;

/// Why a configuration is unusable.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax or an unknown / mistyped key (the message names it).
    #[error("{origin}: {message}")]
    Parse {
        /// File name or `<string>`.
        origin: String,
        /// The TOML error, naming the key and line.
        message: String,
    },
    /// A value out of range.
    #[error("{key}: {reason}")]
    Invalid {
        /// The dotted key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A vehicle description could not be loaded.
    #[error("vehicle description {name:?} (for {key}): {source}")]
    Vehicle {
        /// The dotted key that names it.
        key: String,
        /// The name or path.
        name: String,
        /// Why it failed (boxed: the description error is large).
        #[source]
        source: Box<shoal_protocol::VehicleError>,
    },
}

/// Configuration of the fleet estimator service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceConfig {
    /// The fleet this instance serves (`shoal/<fleet>/...`). Default `demo`.
    pub fleet: String,
    /// This instance's id: its statistics and liveliness keys. Default `estimator`.
    pub instance: String,
    /// Worker threads the vehicles are sharded over; 0 = one per core. Default 0.
    pub workers: usize,
    /// Messages each worker's input queue holds. Default 65536.
    pub queue_capacity: usize,
    /// What a full worker queue does: `block` (default; back-pressure through Zenoh to
    /// publishers that use `Block` congestion control, nothing lost) or `drop` (the message
    /// is dropped and counted in `dropped_overflow`).
    pub overflow: OverflowPolicy,
    /// Seconds without a message after which a vehicle's filters are forgotten. Default 300.
    pub idle_timeout_s: f64,
    /// Most vehicles held at once; a new vehicle beyond it is refused (its messages dropped
    /// and counted in `dropped_refused`) until others leave. 0 = sized for the machine: a
    /// quarter of its memory at [`VEHICLE_MEMORY_BYTES`] per vehicle, at most 100 000.
    /// Default 0.
    pub max_vehicles: u64,
    /// Period of the statistics publications (instance and per vehicle), seconds. Default 1.
    pub stats_period_s: f64,
    /// Zenoh session settings.
    pub zenoh: ZenohSettings,
    /// Which models run and how often estimates are published.
    pub estimates: EstimateSettings,
    /// Which vehicle description each vehicle gets.
    pub vehicles: VehicleSettings,
    /// EKF settings shared by every model.
    pub filter: EkfConfig,
    /// Kinematic models' noise settings.
    pub kinematic: KinematicConfig,
    /// Dynamic models' noise settings.
    pub dynamic: DynamicConfig,
    /// The `neural` model's network.
    pub neural: NeuralSettings,
    /// Online identification of the hydrodynamic coefficients, per vehicle. Off unless
    /// `enabled = true` (the default of this table alone is off).
    pub identification: IdentConfig,
    /// MCAP logging.
    pub log: LogSettings,
    /// Stamp sanity and duplicate screening per vehicle.
    pub stamps: StampSettings,
}

/// The `neural` model's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NeuralSettings {
    /// Weights file written by `shoal train` (safetensors), relative to the config file:
    /// one network or an ensemble (`shoal train --ensemble`, the default), whose members'
    /// mean is the process model. Required when `estimates.models` lists `neural`.
    /// Default: none.
    pub model: Option<PathBuf>,
    /// Arithmetic of the network evaluations: `f32` (default; about half the time of
    /// `f64` for the default size, within about 1e-6 of it) or `f64`.
    pub precision: Precision,
}

impl Default for NeuralSettings {
    fn default() -> Self {
        Self {
            model: None,
            precision: NeuralConfig::default().precision,
        }
    }
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            fleet: "demo".into(),
            instance: "estimator".into(),
            workers: 0,
            queue_capacity: 65_536,
            overflow: OverflowPolicy::Block,
            idle_timeout_s: 300.0,
            max_vehicles: 0,
            stats_period_s: 1.0,
            zenoh: ZenohSettings::default(),
            estimates: EstimateSettings::default(),
            vehicles: VehicleSettings::default(),
            filter: EkfConfig::default(),
            kinematic: KinematicConfig::default(),
            dynamic: DynamicConfig::default(),
            neural: NeuralSettings::default(),
            identification: IdentConfig {
                enabled: false,
                ..IdentConfig::default()
            },
            log: LogSettings::default(),
            stamps: StampSettings::default(),
        }
    }
}

/// What a full worker queue does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OverflowPolicy {
    /// Wait for room (back-pressure); counted in `queue_full_waits`, nothing is lost.
    Block,
    /// Drop the new message; counted in `dropped_overflow`.
    Drop,
}

/// How a process joins the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Talks to other peers directly, and to the routers it connects to (default).
    #[default]
    Peer,
    /// Talks only through the router it connects to.
    Client,
}

impl ZenohMode {
    /// The name in config files and Zenoh's own configuration: `peer` or `client`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
        }
    }
}

impl std::fmt::Display for ZenohMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for ZenohMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "peer" => Ok(Self::Peer),
            "client" => Ok(Self::Client),
            _ => Err(format!("{s:?} is neither \"peer\" nor \"client\"")),
        }
    }
}

/// Zenoh session settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSettings {
    /// `peer` (default) or `client`.
    pub mode: ZenohMode,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Multicast scouting (LAN discovery). Default true.
    pub multicast_scouting: bool,
    /// Key expressions the estimator declares over its life (each takes one of Zenoh's
    /// never-reused u16 expression ids; keys beyond it are used undeclared, slower to route).
    /// Default and maximum 60000.
    pub max_key_declarations: u64,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            mode: ZenohMode::Peer,
            connect: Vec::new(),
            listen: Vec::new(),
            multicast_scouting: true,
            max_key_declarations: crate::routes::MAX_KEY_DECLARATIONS,
        }
    }
}

impl ZenohSettings {
    /// The Zenoh configuration these settings describe.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, ConfigError> {
        let mut config = zenoh::Config::default();
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| ConfigError::Invalid {
                    key: format!("zenoh.{key}"),
                    reason: format!("{value}: {}", readable_zenoh_error(&e.to_string())),
                })
        };
        set("mode", format!("{:?}", self.mode.as_str()))?;
        let json = |v: &Vec<String>| serde_json::to_string(v).expect("strings serialise");
        if !self.connect.is_empty() {
            set("connect/endpoints", json(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set("listen/endpoints", json(&self.listen))?;
        }
        set(
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        Ok(config)
    }
}

/// Which models run and how often their estimates are published.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimateSettings {
    /// Process models run side by side per vehicle. Default `["kinematic", "dynamic"]`.
    pub models: Vec<ModelKind>,
    /// Estimates per second per vehicle and model, on the measurement clock. Default 10.
    pub rate_hz: f64,
}

impl Default for EstimateSettings {
    fn default() -> Self {
        Self {
            models: vec![ModelKind::Kinematic, ModelKind::Dynamic],
            rate_hz: 10.0,
        }
    }
}

/// Which vehicle description each vehicle gets: by exact id, else the first matching
/// pattern, else the default. Values are built-in names (`rexrov`, `rexrov-nominal`) or paths
/// (relative to the config file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleSettings {
    /// The description of any vehicle not matched below. Default `rexrov`.
    pub default: String,
    /// Per vehicle id.
    pub by_id: BTreeMap<String, String>,
    /// `{ pattern = "auv-*", description = "..." }`, tried in order; `*` matches any run of
    /// characters.
    pub patterns: Vec<VehiclePattern>,
}

impl Default for VehicleSettings {
    fn default() -> Self {
        Self {
            default: "rexrov".into(),
            by_id: BTreeMap::new(),
            patterns: Vec::new(),
        }
    }
}

/// One pattern rule of [`VehicleSettings`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehiclePattern {
    /// Glob over the vehicle id (`*` only).
    pub pattern: String,
    /// Built-in name or path.
    pub description: String,
}

/// MCAP logging settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogSettings {
    /// Whether to log at all. Default true.
    pub enabled: bool,
    /// Directory of the log files. Default `runs/estimator`.
    pub dir: PathBuf,
    /// First file's name; rotated files insert `.1`, `.2`, ... before `.mcap`.
    /// Default `fleet.mcap`.
    pub file_name: String,
    /// Start a new file after this many MiB of messages; 0 = never. Default 1024.
    pub rotate_size_mib: u64,
    /// Start a new file after this many seconds; 0 = never. Default 0.
    pub rotate_interval_s: f64,
    /// Longest time between two chunk flushes, seconds (at most 2: crash safety).
    /// Default 1.
    pub flush_interval_s: f64,
    /// Uncompressed chunk size, KiB, at most [`MAX_CHUNK_SIZE_KIB`] (a chunk is built in
    /// memory). Default 1024.
    pub chunk_size_kib: u64,
    /// zstd level 1-19. Default 1 (3 saves 0.2 % of the size for 25 % more CPU).
    pub zstd_level: u32,
    /// Also subscribe to and log ground truth and reference paths when present. Default true.
    pub truth: bool,
    /// Log one `Innovation` per measurement update and model. Default true.
    pub innovations: bool,
    /// Messages the logger's queue holds before producers wait. Default 262144.
    pub queue_capacity: usize,
}

/// Largest `log.chunk_size_kib`: 64 MiB.
pub const MAX_CHUNK_SIZE_KIB: u64 = 64 * 1024;

impl Default for LogSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: PathBuf::from("runs/estimator"),
            file_name: "fleet.mcap".into(),
            rotate_size_mib: 1024,
            rotate_interval_s: 0.0,
            flush_interval_s: 1.0,
            chunk_size_kib: 1024,
            zstd_level: 1,
            truth: true,
            innovations: true,
            queue_capacity: 262_144,
        }
    }
}

impl ServiceConfig {
    /// Parses TOML text; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Parses the configuration a live run logged (its `shoal.config` record), so that a
    /// replay runs what the live run ran. A logged configuration holds every key, except
    /// those added after it was written, which take the behaviour of the build that
    /// wrote it, not the current default:
    /// - `[neural] precision`: absent means f64;
    /// - `[filter] robust_fixes`: absent means false (fixes not weighed);
    /// - `[filter] confirm_initial_fix`: absent means false (no re-anchoring of an
    ///   unconfirmed filter);
    /// - `[filter] fix_hypotheses`: absent means false (an ambiguous fix is not decided by
    ///   the next one).
    pub fn from_logged_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let mut config = Self::from_toml_str(text, origin)?;
        let table = toml::from_str::<toml::Table>(text).ok();
        let logged = |section: &str, key: &str| {
            table.as_ref().is_some_and(|t| {
                t.get(section)
                    .and_then(toml::Value::as_table)
                    .is_some_and(|n| n.contains_key(key))
            })
        };
        if !logged("neural", "precision") {
            config.neural.precision = Precision::F64;
        }
        if !logged("filter", "robust_fixes") {
            config.filter.robust_fixes = false;
        }
        if !logged("filter", "confirm_initial_fix") {
            config.filter.confirm_initial_fix = false;
        }
        if !logged("filter", "fix_hypotheses") {
            config.filter.fix_hypotheses = false;
        }
        Ok(config)
    }

    /// Reads and parses a file; relative description paths are resolved against its
    /// directory.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut config = Self::from_toml_str(&text, &path.display().to_string())?;
        if let Some(dir) = path.parent() {
            config.vehicles.resolve_relative_to(dir);
            if let Some(m) = &mut config.neural.model
                && m.is_relative()
            {
                *m = dir.join(&*m);
            }
        }
        Ok(config)
    }

    /// The configuration as TOML (logged as MCAP metadata).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# not serialisable: {e}"))
    }

    /// Checks ranges and ids: every numeric setting against its documented range (the
    /// error names the key and the range), so that nothing in a configuration can panic,
    /// hang or allocate without bound.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &str, reason: String| ConfigError::Invalid {
            key: key.into(),
            reason,
        };
        Id::new(self.fleet.as_str()).map_err(|e| invalid("fleet", e.to_string()))?;
        Id::new(self.instance.as_str()).map_err(|e| invalid("instance", e.to_string()))?;
        let log = &self.log;
        let f = &self.filter;
        let st = &self.stamps;
        let id = &self.identification;
        for (key, v, lo, hi) in [
            ("idle_timeout_s", self.idle_timeout_s, 0.1, 604_800.0),
            ("stats_period_s", self.stats_period_s, 0.05, 3600.0),
            ("estimates.rate_hz", self.estimates.rate_hz, 0.01, 1000.0),
            ("log.flush_interval_s", log.flush_interval_s, 0.01, 2.0),
            ("filter.max_substep_s", f.max_substep_s, 1e-3, 1.0),
            ("filter.history_s", f.history_s, 0.0, 60.0),
            ("stamps.max_future_s", st.max_future_s, 0.1, 86_400.0),
            ("stamps.max_past_s", st.max_past_s, 0.1, 86_400.0),
            ("stamps.max_clock_rate", st.max_clock_rate, 1.0, 1e6),
            ("identification.window_s", id.window_s, 1.0, 3600.0),
            (
                "identification.refit_period_s",
                id.refit_period_s,
                0.1,
                3600.0,
            ),
            ("identification.row_period_s", id.row_period_s, 0.01, 60.0),
        ] {
            in_range(key, v, lo, hi)?;
        }
        if log.rotate_interval_s != 0.0 {
            in_range(
                "log.rotate_interval_s",
                log.rotate_interval_s,
                1.0,
                31_622_400.0,
            )
            .map_err(|_| {
                invalid(
                    "log.rotate_interval_s",
                    format!(
                        "must be 0 (off) or in 1..=31622400 s, not {}",
                        log.rotate_interval_s
                    ),
                )
            })?;
        }
        for (key, v, lo, hi) in [
            ("workers", self.workers as u64, 0, 256),
            ("queue_capacity", self.queue_capacity as u64, 1, 1 << 20),
            ("max_vehicles", self.max_vehicles, 0, 1_000_000),
            (
                "zenoh.max_key_declarations",
                self.zenoh.max_key_declarations,
                0,
                crate::routes::MAX_KEY_DECLARATIONS,
            ),
            ("log.rotate_size_mib", log.rotate_size_mib, 0, 1 << 20),
            (
                "log.chunk_size_kib",
                log.chunk_size_kib,
                1,
                MAX_CHUNK_SIZE_KIB,
            ),
            ("log.zstd_level", u64::from(log.zstd_level), 1, 19),
            ("log.queue_capacity", log.queue_capacity as u64, 1, 1 << 22),
            (
                "stamps.clock_reset_after",
                u64::from(st.clock_reset_after),
                2,
                10_000,
            ),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(invalid(key, format!("must be in {lo}..={hi}, not {v}")));
            }
        }
        // Each worker preallocates its queue's slots (about 170 bytes each).
        let slots = self.worker_count() as u64 * self.queue_capacity as u64;
        if slots > MAX_QUEUED_SLOTS {
            return Err(invalid(
                "queue_capacity",
                format!(
                    "must be in 1..={MAX_QUEUED_SLOTS} counted over all workers, not {} x {} = {slots} (each slot is preallocated): lower queue_capacity or workers",
                    self.worker_count(),
                    self.queue_capacity
                ),
            ));
        }
        // The log stays inside its directory: a plain file name.
        let name = &log.file_name;
        if !name.ends_with(".mcap")
            || name.len() <= ".mcap".len()
            || name.starts_with('.')
            || name.contains(['/', '\\'])
        {
            return Err(invalid(
                "log.file_name",
                format!("{name:?}: must be a plain file name ending in .mcap (no directories)"),
            ));
        }
        if self.estimates.models.contains(&ModelKind::Neural) && self.neural.model.is_none() {
            return Err(invalid(
                "neural.model",
                "the neural model needs a weights file (`shoal train`)".into(),
            ));
        }
        if self.estimates.models.is_empty() {
            return Err(invalid(
                "estimates.models",
                "name at least one model".into(),
            ));
        }
        let mut seen = self.estimates.models.clone();
        seen.sort();
        seen.dedup();
        if seen.len() != self.estimates.models.len() {
            return Err(invalid(
                "estimates.models",
                "a model is listed twice".into(),
            ));
        }
        self.filter
            .validate()
            .map_err(|e| invalid("filter", e.to_string()))?;
        if self.identification.enabled {
            self.identification
                .validate()
                .map_err(|e| invalid("identification", e.to_string()))?;
        }
        for (i, p) in self.vehicles.patterns.iter().enumerate() {
            if p.pattern.is_empty() {
                return Err(invalid(
                    &format!("vehicles.patterns[{i}].pattern"),
                    "empty".into(),
                ));
            }
        }
        Ok(())
    }

    /// Loads every vehicle description the `[vehicles]` rules name, so that a missing or
    /// invalid file is a startup error naming its key, not a vehicle ignored at run time.
    pub fn check_descriptions(&self) -> Result<(), ConfigError> {
        let v = &self.vehicles;
        let rules = std::iter::once(("vehicles.default".to_string(), &v.default))
            .chain(
                v.by_id
                    .iter()
                    .map(|(id, n)| (format!("vehicles.by_id.{id}"), n)),
            )
            .chain(
                v.patterns
                    .iter()
                    .enumerate()
                    .map(|(i, p)| (format!("vehicles.patterns[{i}]"), &p.description)),
            );
        for (key, name) in rules {
            VehicleDescription::builtin_or_file(name).map_err(|source| ConfigError::Vehicle {
                key,
                name: name.clone(),
                source: Box::new(source),
            })?;
        }
        Ok(())
    }

    /// Most vehicles held at once (resolves `max_vehicles = 0` for this machine).
    pub fn max_vehicles(&self) -> u64 {
        if self.max_vehicles > 0 {
            return self.max_vehicles;
        }
        let quarter = physical_memory_bytes().map_or(10_000, |b| b / 4 / VEHICLE_MEMORY_BYTES);
        quarter.clamp(100, 100_000)
    }

    /// Number of workers to start (resolves 0 to the core count).
    pub fn worker_count(&self) -> usize {
        if self.workers > 0 {
            self.workers
        } else {
            std::thread::available_parallelism().map_or(2, |n| n.get())
        }
    }
}

impl VehicleSettings {
    fn resolve_relative_to(&mut self, dir: &Path) {
        let fix = |name: &mut String| {
            let is_builtin = shoal_protocol::BUILTIN_VEHICLES
                .iter()
                .any(|(b, _)| *b == name.as_str());
            if !is_builtin && Path::new(name.as_str()).is_relative() {
                *name = dir.join(name.as_str()).display().to_string();
            }
        };
        fix(&mut self.default);
        self.by_id.values_mut().for_each(fix);
        self.patterns
            .iter_mut()
            .for_each(|p| fix(&mut p.description));
    }

    /// The description name for `vehicle` and the key that chose it.
    pub fn choose(&self, vehicle: &str) -> (String, &str) {
        if let Some(name) = self.by_id.get(vehicle) {
            return (format!("vehicles.by_id.{vehicle}"), name);
        }
        for (i, p) in self.patterns.iter().enumerate() {
            if glob_match(&p.pattern, vehicle) {
                return (format!("vehicles.patterns[{i}]"), &p.description);
            }
        }
        ("vehicles.default".into(), &self.default)
    }
}

/// Zenoh's error text as one readable line: without the source locations it appends
/// (` at /path/to/registry/.../file.rs:62.`) and, for a configuration value, the message
/// inside its JSON5 error's debug form.
pub fn readable_zenoh_error(text: &str) -> String {
    let mut text = text.to_owned();
    if let Some(start) = text.find("msg: \"") {
        let rest = &text[start + 6..];
        if let Some(end) = rest.find("\", location") {
            text = rest[..end].replace("\\\"", "\"");
        }
    }
    // Drop every " at <path>.rs:<line>." location.
    while let Some(at) = text.find(" at /") {
        let tail = &text[at..];
        let Some(rs) = tail.find(".rs:") else { break };
        let digits = tail[rs + 4..]
            .find(|c: char| !c.is_ascii_digit())
            .unwrap_or(tail.len() - rs - 4);
        let mut end = at + rs + 4 + digits;
        if text[end..].starts_with('.') {
            end += 1;
        }
        text.replace_range(at..end, "");
    }
    text.trim_end_matches('.').trim().to_owned()
}

/// `Err` naming `key` and the range unless `lo <= v <= hi` (NaN is outside every range).
fn in_range(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key: key.into(),
            reason: format!("must be in {lo}..={hi}, not {v}"),
        })
    }
}

/// Most worker queue slots in all (`workers` x `queue_capacity`): each is preallocated.
pub const MAX_QUEUED_SLOTS: u64 = 1 << 22;

/// Memory one vehicle takes with the default models and logging (measured with
/// `shoal bench --vehicles`, docs/performance.md), rounded up: for the default
/// `max_vehicles`.
pub const VEHICLE_MEMORY_BYTES: u64 = 128 * 1024;

/// The machine's memory (`/proc/meminfo`), where the OS says.
fn physical_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Loads each description once and hands out shared copies.
#[derive(Debug, Default)]
pub struct DescriptionCache {
    loaded: BTreeMap<String, Arc<VehicleDescription>>,
}

impl DescriptionCache {
    /// The description `settings` choose for `vehicle`.
    pub fn get(
        &mut self,
        settings: &VehicleSettings,
        vehicle: &str,
    ) -> Result<Arc<VehicleDescription>, ConfigError> {
        let (key, name) = settings.choose(vehicle);
        if let Some(d) = self.loaded.get(name) {
            return Ok(d.clone());
        }
        let desc =
            VehicleDescription::builtin_or_file(name).map_err(|source| ConfigError::Vehicle {
                key,
                name: name.to_owned(),
                source: Box::new(source),
            })?;
        let desc = Arc::new(desc);
        self.loaded.insert(name.to_owned(), desc.clone());
        Ok(desc)
    }
}

/// `*`-only glob: `*` matches any (possibly empty) run of characters.
pub fn glob_match(pattern: &str, text: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return pattern == text;
    }
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if !text.starts_with(first) || !text[first.len()..].ends_with(last) {
        return false;
    }
    let mut rest = &text[first.len()..text.len() - last.len()];
    for part in &parts[1..parts.len() - 1] {
        match rest.find(part) {
            Some(i) => rest = &rest[i + part.len()..],
            None => return false,
        }
    }
    true
}

#[cfg(test)]
mod tests;
