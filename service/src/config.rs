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

/// Zenoh session settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSettings {
    /// `peer` (default) or `client`.
    pub mode: String,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Multicast scouting (LAN discovery). Default true.
    pub multicast_scouting: bool,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            mode: "peer".into(),
            connect: Vec::new(),
            listen: Vec::new(),
            multicast_scouting: true,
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
                    reason: format!("{value}: {e}"),
                })
        };
        if !matches!(self.mode.as_str(), "peer" | "client") {
            return Err(ConfigError::Invalid {
                key: "zenoh.mode".into(),
                reason: format!("{:?} is neither \"peer\" nor \"client\"", self.mode),
            });
        }
        set("mode", format!("{:?}", self.mode))?;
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
    /// those added after it was written, which take the behaviour of the time, not
    /// today's default:
    /// - `[neural] precision` (2026-12-21): absent means f64;
    /// - `[filter] robust_fixes` (2026-12-21): absent means false (fixes not weighed);
    /// - `[filter] confirm_initial_fix` (2026-12-21): absent means false (no
    ///   re-anchoring of an unconfirmed filter);
    /// - `[filter] fix_hypotheses` (2026-12-21, later): absent means false (an ambiguous
    ///   fix is not decided by the next one).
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

    /// Checks ranges and ids.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let invalid = |key: &str, reason: String| ConfigError::Invalid {
            key: key.into(),
            reason,
        };
        Id::new(self.fleet.as_str()).map_err(|e| invalid("fleet", e.to_string()))?;
        Id::new(self.instance.as_str()).map_err(|e| invalid("instance", e.to_string()))?;
        if self.queue_capacity == 0 {
            return Err(invalid("queue_capacity", "must be at least 1".into()));
        }
        let positive = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid(key, format!("must be a positive number, not {v}")))
            }
        };
        positive("idle_timeout_s", self.idle_timeout_s)?;
        positive("stats_period_s", self.stats_period_s)?;
        positive("estimates.rate_hz", self.estimates.rate_hz)?;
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
        let log = &self.log;
        positive("log.flush_interval_s", log.flush_interval_s)?;
        if log.flush_interval_s > 2.0 {
            return Err(invalid(
                "log.flush_interval_s",
                format!(
                    "{} s is more than the 2 s a crash may lose",
                    log.flush_interval_s
                ),
            ));
        }
        if !(log.rotate_interval_s.is_finite() && log.rotate_interval_s >= 0.0) {
            return Err(invalid(
                "log.rotate_interval_s",
                "must be 0 (off) or positive".into(),
            ));
        }
        if !(1..=19).contains(&log.zstd_level) {
            return Err(invalid("log.zstd_level", "must be 1..=19".into()));
        }
        if log.queue_capacity == 0 {
            return Err(invalid("log.queue_capacity", "must be at least 1".into()));
        }
        // The open chunk is held in memory until it is compressed and written.
        if !(1..=MAX_CHUNK_SIZE_KIB).contains(&log.chunk_size_kib) {
            return Err(invalid(
                "log.chunk_size_kib",
                format!("must be 1..={MAX_CHUNK_SIZE_KIB} (64 MiB)"),
            ));
        }
        if !log.file_name.ends_with(".mcap") {
            return Err(invalid("log.file_name", "must end in .mcap".into()));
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
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_default() {
        assert_eq!(
            ServiceConfig::from_toml_str("", "t").unwrap(),
            ServiceConfig::default()
        );
    }

    #[test]
    fn deploy_file_parses_and_matches_the_defaults_it_documents() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/estimator.toml");
        let config = ServiceConfig::load(path).unwrap();
        // The shipped file documents the defaults: it must not silently differ from them.
        let mut expected = ServiceConfig::default();
        expected
            .vehicles
            .resolve_relative_to(Path::new(path).parent().unwrap());
        assert_eq!(config, expected);
    }

    #[test]
    fn unknown_keys_are_named() {
        let err = ServiceConfig::from_toml_str("[log]\nrotate_sise_mib = 3\n", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("rotate_sise_mib"), "{err}");
        assert!(err.contains("x.toml"), "{err}");
        let err = ServiceConfig::from_toml_str("[estimates]\nmodels = [\"kalman\"]\n", "x")
            .unwrap_err()
            .to_string();
        assert!(err.contains("kalman"), "{err}");
        let err = ServiceConfig::from_toml_str("[filter.gating]\ndvl_chi3 = 1.0\n", "x")
            .unwrap_err()
            .to_string();
        assert!(err.contains("dvl_chi3"), "{err}");
    }

    #[test]
    fn bad_values_name_their_key() {
        for (text, key) in [
            ("fleet = \"Bad Fleet\"", "fleet"),
            ("[log]\nflush_interval_s = 5.0", "log.flush_interval_s"),
            ("[log]\nchunk_size_kib = 0", "log.chunk_size_kib"),
            ("[log]\nchunk_size_kib = 1048576", "log.chunk_size_kib"),
            ("[log]\nqueue_capacity = 0", "log.queue_capacity"),
            ("[estimates]\nrate_hz = 0", "estimates.rate_hz"),
            (
                "[estimates]\nmodels = [\"dynamic\", \"dynamic\"]",
                "estimates.models",
            ),
            ("[zenoh]\nmode = \"router\"", "zenoh.mode"),
            // serde's enum error points at the line and lists the choices.
            ("[neural]\nprecision = \"f16\"", "expected `f64` or `f32`"),
        ] {
            let result = ServiceConfig::from_toml_str(text, "x").and_then(|c| {
                c.zenoh.zenoh_config()?;
                Ok(c)
            });
            let err = result.unwrap_err().to_string();
            assert!(err.contains(key), "{text}: {err}");
        }
    }

    #[test]
    fn the_identifier_noise_correction_parses_by_name() {
        use shoal_estimator::NoiseCorrection;
        assert_eq!(
            ServiceConfig::default().identification.noise_correction,
            NoiseCorrection::Unconditional
        );
        let c = ServiceConfig::from_toml_str(
            "[identification]\nnoise_correction = \"given-residual\"",
            "x",
        )
        .unwrap();
        assert_eq!(
            c.identification.noise_correction,
            NoiseCorrection::GivenResidual
        );
        let err = ServiceConfig::from_toml_str("[identification]\nnoise_correction = \"x\"", "x")
            .unwrap_err()
            .to_string();
        assert!(err.contains("`unconditional` or `given-residual`"), "{err}");
    }

    #[test]
    fn neural_precision_defaults_to_f32_and_parses() {
        assert_eq!(ServiceConfig::default().neural.precision, Precision::F32);
        let c = ServiceConfig::from_toml_str("[neural]\nprecision = \"f64\"", "x").unwrap();
        assert_eq!(c.neural.precision, Precision::F64);
        // A logged configuration keeps what the run used; one from before the key existed
        // ran in f64.
        let logged = toml::to_string(&ServiceConfig::default()).unwrap();
        assert!(logged.contains("precision = \"f32\""), "{logged}");
        let c = ServiceConfig::from_logged_toml(&logged, "x").unwrap();
        assert_eq!(c.neural.precision, Precision::F32);
        let old = logged.replace("precision = \"f32\"", "");
        for text in [old.as_str(), "fleet = \"demo\""] {
            let c = ServiceConfig::from_logged_toml(text, "x").unwrap();
            assert_eq!(c.neural.precision, Precision::F64, "{text}");
        }
    }

    #[test]
    fn robust_fixes_default_on_and_off_for_logs_from_before_the_key() {
        assert!(ServiceConfig::default().filter.robust_fixes);
        let c = ServiceConfig::from_toml_str("[filter]\nrobust_fixes = false", "x").unwrap();
        assert!(!c.filter.robust_fixes);
        let logged = toml::to_string(&ServiceConfig::default()).unwrap();
        assert!(logged.contains("robust_fixes = true"), "{logged}");
        assert!(
            ServiceConfig::from_logged_toml(&logged, "x")
                .unwrap()
                .filter
                .robust_fixes
        );
        let old = logged.replace("robust_fixes = true", "");
        for text in [old.as_str(), "fleet = \"demo\""] {
            let c = ServiceConfig::from_logged_toml(text, "x").unwrap();
            assert!(!c.filter.robust_fixes, "{text}");
        }
    }

    #[test]
    fn confirm_initial_fix_default_on_and_off_for_logs_from_before_the_key() {
        assert!(ServiceConfig::default().filter.confirm_initial_fix);
        let logged = toml::to_string(&ServiceConfig::default()).unwrap();
        assert!(logged.contains("confirm_initial_fix = true"), "{logged}");
        let c = ServiceConfig::from_logged_toml(&logged, "x").unwrap();
        assert!(c.filter.confirm_initial_fix && c.filter.robust_fixes);
        // A log from between the two keys: weighed fixes, no confirmation.
        let old = logged.replace("confirm_initial_fix = true", "");
        let c = ServiceConfig::from_logged_toml(&old, "x").unwrap();
        assert!(!c.filter.confirm_initial_fix && c.filter.robust_fixes);
    }

    #[test]
    fn fix_hypotheses_default_on_and_off_for_logs_from_before_the_key() {
        assert!(ServiceConfig::default().filter.fix_hypotheses);
        let c = ServiceConfig::from_toml_str("[filter]\nfix_hypotheses = false", "x").unwrap();
        assert!(!c.filter.fix_hypotheses);
        let logged = toml::to_string(&ServiceConfig::default()).unwrap();
        assert!(logged.contains("fix_hypotheses = true"), "{logged}");
        let c = ServiceConfig::from_logged_toml(&logged, "x").unwrap();
        assert!(c.filter.fix_hypotheses && c.filter.confirm_initial_fix);
        // A log from before the key: the other two settings as logged, no hypotheses.
        let old = logged.replace("fix_hypotheses = true", "");
        let c = ServiceConfig::from_logged_toml(&old, "x").unwrap();
        assert!(!c.filter.fix_hypotheses && c.filter.confirm_initial_fix);
    }

    #[test]
    fn vehicle_rules_pick_by_id_then_pattern_then_default() {
        let config = ServiceConfig::from_toml_str(
            r#"
            [vehicles]
            default = "rexrov"
            by_id = { "auv-7" = "special.toml" }
            patterns = [{ pattern = "auv-*", description = "rexrov-nominal" }]
            "#,
            "x",
        )
        .unwrap();
        let v = &config.vehicles;
        assert_eq!(v.choose("auv-7").1, "special.toml");
        assert_eq!(v.choose("auv-3").1, "rexrov-nominal");
        assert_eq!(v.choose("rov-1").1, "rexrov");
        let mut cache = DescriptionCache::default();
        let a = cache.get(v, "auv-3").unwrap();
        let b = cache.get(v, "auv-4").unwrap();
        assert!(Arc::ptr_eq(&a, &b), "loaded once");
        let err = cache.get(v, "auv-7").unwrap_err().to_string();
        assert!(err.contains("vehicles.by_id.auv-7"), "{err}");
    }

    #[test]
    fn glob() {
        assert!(glob_match("*", ""));
        assert!(glob_match("a*", "abc"));
        assert!(glob_match("*c", "abc"));
        assert!(glob_match("a*b*c", "axxbyyc"));
        assert!(!glob_match("a*b*c", "axxc"));
        assert!(!glob_match("abc", "abcd"));
        assert!(glob_match("be1-*", "be1-0"));
        assert!(!glob_match("ab*ba", "aba"), "parts must not overlap");
    }
}
