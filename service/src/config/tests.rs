//! Tests of the config module.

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
        // serde's enum errors point at the line and list the choices.
        ("[zenoh]\nmode = \"router\"", "expected `peer` or `client`"),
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

/// The values that once panicked, hung or allocated without bound are refused at load,
/// each naming its key and range.
#[test]
fn values_that_could_crash_or_hang_are_refused_with_their_range() {
    for (text, key) in [
        ("idle_timeout_s = 1e20", "idle_timeout_s"),
        ("stats_period_s = 1e20", "stats_period_s"),
        ("stats_period_s = 1e-9", "stats_period_s"),
        ("queue_capacity = 1000000000000", "queue_capacity"),
        ("workers = 100000", "workers"),
        ("workers = 256\nqueue_capacity = 1048576", "queue_capacity"),
        ("max_vehicles = 100000000", "max_vehicles"),
        (
            "[log]\nqueue_capacity = 1000000000000",
            "log.queue_capacity",
        ),
        (
            "[log]\nrotate_size_mib = 100000000000000",
            "log.rotate_size_mib",
        ),
        ("[log]\nrotate_interval_s = 1e-6", "log.rotate_interval_s"),
        ("[filter]\nmax_substep_s = 1e-9", "filter.max_substep_s"),
        ("[filter]\nhistory_s = 1e12", "filter.history_s"),
        ("[stamps]\nmax_future_s = -1.0", "stamps.max_future_s"),
        ("[stamps]\nmax_past_s = nan", "stamps.max_past_s"),
        (
            "[stamps]\nclock_reset_after = 1",
            "stamps.clock_reset_after",
        ),
        (
            "[zenoh]\nmax_key_declarations = 70000",
            "zenoh.max_key_declarations",
        ),
        (
            "[identification]\nwindow_s = 1e12",
            "identification.window_s",
        ),
    ] {
        let err = ServiceConfig::from_toml_str(text, "x")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with(&format!("{key}: must be")), "{text}: {err}");
        assert!(err.contains("..="), "{text}: names the range: {err}");
    }
}

#[test]
fn log_file_names_stay_inside_the_log_directory() {
    for name in [
        "../../etc/x.mcap",
        "/tmp/x.mcap",
        "a/b.mcap",
        ".mcap",
        "x.txt",
        "..\\x.mcap",
    ] {
        let text = format!("[log]\nfile_name = {name:?}");
        let err = ServiceConfig::from_toml_str(&text, "x")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("log.file_name:"), "{name}: {err}");
    }
    assert!(ServiceConfig::from_toml_str("[log]\nfile_name = \"night-2.mcap\"", "x").is_ok());
}

#[test]
fn a_missing_description_file_is_a_startup_error_naming_its_key() {
    let c = ServiceConfig::from_toml_str("[vehicles]\ndefault = \"/no/such/vehicle.toml\"", "x")
        .unwrap();
    let err = c.check_descriptions().unwrap_err().to_string();
    assert!(err.contains("vehicles.default"), "{err}");
    let c =
        ServiceConfig::from_toml_str("[vehicles]\nby_id = { \"auv-1\" = \"missing.toml\" }", "x")
            .unwrap();
    let err = c.check_descriptions().unwrap_err().to_string();
    assert!(err.contains("vehicles.by_id.auv-1"), "{err}");
    ServiceConfig::default().check_descriptions().unwrap();
}

#[test]
fn max_vehicles_zero_is_sized_for_the_machine() {
    let auto = ServiceConfig::default().max_vehicles();
    assert!((100..=100_000).contains(&auto), "{auto}");
    let c = ServiceConfig::from_toml_str("max_vehicles = 7", "x").unwrap();
    assert_eq!(c.max_vehicles(), 7);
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
fn zenoh_errors_read_as_one_line() {
    let raw = r#"Json5Err(Message { msg: "Endpoints must be of the form <protocol>/<address>: foo at /root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/zenoh-protocol-1.10.2/src/core/endpoint.rs:615.", location: Some(Location { line: 1, column: 1 }) }) at /root/.cargo/registry/src/x/zenoh-1.10.2/src/api/config.rs:86."#;
    assert_eq!(
        readable_zenoh_error(raw),
        "Endpoints must be of the form <protocol>/<address>: foo"
    );
    let raw = "failed to lookup address information: Name or service not known at /root/.cargo/registry/src/i/zenoh-link-commons-1.10.2/src/lib.rs:62.";
    assert_eq!(
        readable_zenoh_error(raw),
        "failed to lookup address information: Name or service not known"
    );
    let err = ServiceConfig::from_toml_str("[zenoh]\nlisten = [\"foo\"]", "x")
        .unwrap()
        .zenoh
        .zenoh_config()
        .unwrap_err()
        .to_string();
    assert!(
        !err.contains("registry") && !err.contains("Json5Err"),
        "{err}"
    );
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
