//! What the command line says to a person: bad arguments refused by every command with a
//! clear line, each OS error once, no colour codes in redirected output, output paths
//! checked before the work, a damaged log recovered, and a second estimator with a live
//! instance's id refused.

use crate::support;

use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn shoal(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args(args)
        .output()
        .expect("run shoal")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn zero_vehicles_and_negative_durations_are_refused_by_every_command() {
    for cmd in ["sim", "agents", "demo", "bench"] {
        let o = shoal(&[cmd, "--vehicles", "0"]);
        assert!(!o.status.success(), "{cmd} --vehicles 0 exited 0");
        assert!(
            stderr(&o).contains("must be at least 1"),
            "{cmd}: {}",
            stderr(&o)
        );
    }
    for cmd in ["sim", "agents", "demo"] {
        // A negative number is a value, refused as such, not taken for a flag.
        let o = shoal(&[cmd, "--duration", "-5"]);
        assert!(!o.status.success(), "{cmd}");
        let e = stderr(&o);
        assert!(
            e.contains("--duration must be a positive number"),
            "{cmd}: {e}"
        );
    }
}

#[test]
fn errors_are_one_line_each_cause_once_and_without_colour_codes() {
    let o = shoal(&["estimator", "--config", "/no/such/estimator.toml"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert_eq!(e.matches("os error 2").count(), 1, "{e}");
    assert!(
        !e.contains('\u{1b}'),
        "colour codes in redirected output: {e:?}"
    );
    let o = shoal(&["estimator", "--listen", "foo", "--no-log"]);
    let e = stderr(&o);
    assert!(!o.status.success());
    assert!(
        e.contains("Endpoints must be of the form")
            && !e.contains("registry")
            && !e.contains("Json5Err"),
        "{e}"
    );
}

#[test]
fn an_output_path_that_cannot_be_written_is_refused_before_the_work() {
    let dir = support::temp_dir("cli-out");
    let t = Instant::now();
    // A directory as the result file: refused at once, not after a minute of benchmark.
    let o = shoal(&["bench", "--vehicles", "10", "--out", dir.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("is a directory"), "{}", stderr(&o));
    assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
}

#[test]
fn a_log_cut_short_is_recovered_for_every_reader() {
    let dir = support::temp_dir("cli-recover");
    let log = dir.join("sim.mcap");
    let o = shoal(&[
        "sim",
        "--quiet",
        "--duration",
        "30",
        "--vehicles",
        "2",
        "--out",
        log.to_str().unwrap(),
    ]);
    support::assert_success(&o, "shoal sim");
    let bytes = std::fs::read(&log).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let fixed = dir.join("fixed.mcap");
    let o = shoal(&[
        "log",
        "recover",
        cut.to_str().unwrap(),
        fixed.to_str().unwrap(),
    ]);
    support::assert_success(&o, "shoal log recover");
    // An independent reader that reads no message of the cut file reads the recovered one.
    let script = dir.join("count.py");
    std::fs::write(
        &script,
        "import sys\nfrom mcap.reader import make_reader\nn = 0\ntry:\n    with open(sys.argv[1], 'rb') as f:\n        for _ in make_reader(f).iter_messages():\n            n += 1\nexcept Exception as e:\n    print('error', type(e).__name__)\nprint(n)\n",
    )
    .unwrap();
    let count = |path: &std::path::Path| {
        let out = support::run_python(&script, &[path.to_str().unwrap()]);
        out.lines().last().unwrap().trim().parse::<u64>().unwrap()
    };
    assert_eq!(
        count(&cut),
        0,
        "the cut file reads with the standard reader"
    );
    let recovered = count(&fixed);
    let full = count(&log);
    assert!(
        recovered > full / 2 && recovered < full,
        "{recovered} of {full}"
    );
    // Never onto an existing file without --force.
    let o = shoal(&[
        "log",
        "recover",
        cut.to_str().unwrap(),
        fixed.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--force"), "{}", stderr(&o));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_estimator_with_a_live_instance_id_is_refused() {
    let port = support::free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let _first = support::shoal(&[
        "estimator",
        "--fleet",
        "twins",
        "--no-multicast",
        "--listen",
        &endpoint,
        "--no-log",
    ]);
    // Wait for the first instance's liveliness token.
    let session = zenoh::open(support::zenoh_peer(None, Some(&endpoint)))
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let replies = session
            .liveliness()
            .get("shoal/twins/estimators/estimator/alive")
            .await
            .unwrap();
        let mut live = false;
        while let Ok(r) = replies.recv_async().await {
            live |= r.result().is_ok();
        }
        if live {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the first estimator never came up"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    session.close().await.unwrap();
    // The second, connected to the first with the same fleet and instance id, refuses.
    let mut second = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .args([
            "estimator",
            "--fleet",
            "twins",
            "--no-multicast",
            "--connect",
            &endpoint,
            "--no-log",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(status) = second.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = second.kill();
            panic!("the second estimator kept running");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut e = String::new();
    std::io::Read::read_to_string(&mut second.stderr.take().unwrap(), &mut e).unwrap();
    assert!(!status.success());
    assert!(
        e.contains("another estimator instance") && e.contains("--instance"),
        "{e}"
    );
}
