//! Shared helpers of the integration tests: the Python virtual environment and free ports.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

/// The run directory `shoal demo --out out` created (`out/<time>/`).
pub fn demo_run_dir(out: &Path) -> PathBuf {
    std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.is_dir())
        .expect("the demo's run directory")
}

/// Root of the repository (where the root Cargo.toml is).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The Python interpreter of the interop virtual environment, created on first use from
/// `tests/python/requirements.txt` and kept in a cache directory (`$SHOAL_PY_CACHE`, else
/// `$XDG_CACHE_HOME/shoal`, else `~/.cache/shoal`) keyed by a hash of that file, so runs and
/// test binaries share it. Creation is serialised with a file lock.
pub fn python() -> PathBuf {
    venv_python("requirements.txt")
}

fn cache_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("SHOAL_PY_CACHE") {
        return PathBuf::from(dir);
    }
    if let Some(dir) = std::env::var_os("XDG_CACHE_HOME") {
        return PathBuf::from(dir).join("shoal");
    }
    let home = std::env::var_os("HOME").expect("HOME is set");
    PathBuf::from(home).join(".cache").join("shoal")
}

/// Creates (once) and returns the interpreter of a venv built from `tests/python/<requirements>`.
pub fn venv_python(requirements: &str) -> PathBuf {
    let req_path = repo_root().join("tests").join("python").join(requirements);
    let req = std::fs::read(&req_path).expect("requirements file exists");
    let stem = requirements.trim_end_matches(".txt");
    let dir = cache_dir();
    std::fs::create_dir_all(&dir).expect("create python cache dir");
    let venv = dir.join(format!(
        "venv-{stem}-{:016x}",
        shoal_protocol::fnv1a(req.iter().copied())
    ));
    let python = venv.join("bin").join("python");
    let ready = venv.join(".shoal-ready");
    if ready.exists() {
        return python;
    }
    let lock = std::fs::File::create(dir.join(format!("{stem}.lock"))).expect("create lock file");
    lock.lock().expect("lock python cache");
    if !ready.exists() {
        let _ = std::fs::remove_dir_all(&venv);
        let base = std::env::var("SHOAL_PYTHON3").unwrap_or_else(|_| "python3".to_owned());
        run(
            Command::new(&base).args(["-m", "venv"]).arg(&venv),
            "create venv",
        );
        run(
            Command::new(&python)
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--quiet",
                    "--disable-pip-version-check",
                    "-r",
                ])
                .arg(&req_path),
            "pip install",
        );
        std::fs::write(&ready, b"ok\n").expect("mark venv ready");
    }
    python
}

fn run(cmd: &mut Command, what: &str) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs a Python script from `tests/python/` (or any path) with the interop venv; returns
/// stdout, panicking with both streams on failure.
pub fn run_python(script: &Path, args: &[&str]) -> String {
    let out = Command::new(python())
        .arg(script)
        .args(args)
        .output()
        .expect("start python");
    assert!(
        out.status.success(),
        "{} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        script.display(),
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("bind an ephemeral port")
}

/// A fresh temporary directory under the target dir, removed by the caller if wanted.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("shoal-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// A Zenoh peer configuration for loopback tests: multicast scouting off, and the given
/// endpoint to listen on or connect to (`tcp/127.0.0.1:<port>`).
pub fn zenoh_peer(listen: Option<&str>, connect: Option<&str>) -> zenoh::Config {
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", r#""peer""#).unwrap();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    if let Some(endpoint) = listen {
        config
            .insert_json5("listen/endpoints", &format!(r#"["{endpoint}"]"#))
            .unwrap();
    }
    if let Some(endpoint) = connect {
        config
            .insert_json5("connect/endpoints", &format!(r#"["{endpoint}"]"#))
            .unwrap();
    }
    config
}

/// A child process killed (SIGKILL) on drop unless it has exited.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts the `shoal` binary under test with `args` (stdout discarded, stderr inherited).
pub fn shoal(args: &[&str]) -> Proc {
    Proc(
        Command::new(env!("CARGO_BIN_EXE_shoal"))
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start shoal"),
    )
}

/// Every estimate of a run log by (vehicle, model, stamp, seq).
pub fn estimates(
    log: &shoal_protocol::RunLog,
) -> std::collections::BTreeMap<(String, String, u64, u32), shoal_protocol::Estimate> {
    let mut out = std::collections::BTreeMap::new();
    for r in &log.records {
        if let shoal_protocol::LogEntry::Estimate {
            vehicle,
            model,
            estimate,
        } = &r.entry
        {
            let key = (
                vehicle.to_string(),
                model.to_string(),
                estimate.header.stamp.as_ns(),
                estimate.header.seq,
            );
            assert!(out.insert(key, estimate.clone()).is_none(), "duplicate");
        }
    }
    out
}

/// Panics with the exit status and stderr of the command `what` unless it succeeded.
#[track_caller]
pub fn assert_success(output: &Output, what: &str) {
    assert!(
        output.status.success(),
        "{what} failed ({}):\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
}
