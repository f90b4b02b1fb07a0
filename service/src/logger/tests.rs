//! Tests of the logger module.

use super::*;
use shoal_protocol::{Imu, MsgHeader, RunLog, encode};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("shoal-logger-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn imu_item(tx: &LogSender, i: u64) -> LogItem {
    let imu = Imu {
        header: MsgHeader::new(i * 1000, i as u32),
        ..Default::default()
    };
    LogItem {
        topic: tx.register("shoal/f/vehicles/a/telemetry/imu", "shoal_msgs/Imu"),
        log_time_ns: i * 1000 + 5,
        publish_time_ns: i * 1000,
        payload: encode(&imu).unwrap(),
    }
}

/// A full disk (a 512 KiB tmpfs, filled by another file): records are counted as
/// lost, estimation goes on, and logging resumes in a new file once space returns.
/// Needs root to mount the tmpfs (CI runs as root).
#[test]
fn a_full_disk_is_counted_and_logging_resumes_when_space_returns() {
    let dir = temp_dir("full-disk");
    std::fs::create_dir_all(&dir).unwrap();
    let mounted = std::process::Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=512k", "tmpfs"])
        .arg(&dir)
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("skipped: mounting a tmpfs needs root");
        return;
    }
    struct Unmount(PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = std::process::Command::new("umount").arg(&self.0).status();
        }
    }
    let _unmount = Unmount(dir.clone());
    // Leave about 64 KiB free.
    let filler = dir.join("filler");
    std::fs::write(&filler, vec![7u8; 448 * 1024]).unwrap();
    let settings = LogSettings {
        dir: dir.clone(),
        chunk_size_kib: 4,
        flush_interval_s: 0.05,
        ..LogSettings::default()
    };
    let logger = Logger::start(&settings, BTreeMap::new()).unwrap();
    let tx = logger.sender();
    // Valid messages of hardly compressible values, so that the disk fills.
    let item = |i: u64| {
        let x = |k: u64| ((i * 7919 + k * 104_729) % 100_003) as f64 * 1.234_567e-3;
        let imu = Imu {
            header: MsgHeader::new(i * 1000, i as u32),
            specific_force_body_mps2: shoal_protocol::Vector3 {
                x: x(1),
                y: x(2),
                z: x(3),
            },
            angular_rate_body_radps: shoal_protocol::Vector3 {
                x: x(4),
                y: x(5),
                z: x(6),
            },
            ..Default::default()
        };
        LogItem {
            payload: encode(&imu).unwrap(),
            ..imu_item(&tx, i)
        }
    };
    let mut i = 0;
    let deadline = Instant::now() + Duration::from_secs(20);
    while tx.counters().lost.load(Ordering::Relaxed) == 0 {
        assert!(Instant::now() < deadline, "the disk never filled");
        tx.send(item(i));
        i += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
    let written_when_full = tx.counters().written.load(Ordering::Relaxed);
    // Space returns: the logger opens a new file and writes again.
    std::fs::remove_file(&filler).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while tx.counters().written.load(Ordering::Relaxed) < written_when_full + 20 {
        assert!(Instant::now() < deadline, "logging never resumed");
        tx.send(item(i));
        i += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(tx);
    let report = logger.finish().unwrap();
    assert!(report.files.len() >= 2, "{:?}", report.files);
    // The new file is complete and readable.
    let last = report.files.last().unwrap();
    let summary = shoal_protocol::read_log(last, |_| {}).unwrap();
    assert!(summary.truncated.is_none(), "{summary:?}");
    assert!(summary.records >= 20, "{summary:?}");
}

#[test]
fn a_restart_never_overwrites_and_a_second_writer_is_refused() {
    let dir = temp_dir("restart");
    let settings = LogSettings {
        dir: dir.clone(),
        ..LogSettings::default()
    };
    let first = Logger::start(&settings, BTreeMap::new()).unwrap();
    assert_eq!(first.first_file(), dir.join("fleet.mcap"));
    let err = Logger::start(&settings, BTreeMap::new()).expect_err("the directory is locked");
    assert!(matches!(err, LoggerError::Locked { .. }), "{err}");
    assert!(err.to_string().contains("another Shoal process"), "{err}");
    let tx = first.sender();
    tx.send(imu_item(&tx, 1));
    drop(tx);
    let report = first.finish().unwrap();
    assert_eq!(report.messages, 1);
    let before = std::fs::read(dir.join("fleet.mcap")).unwrap();
    // Restarted on the same directory: a new file, the old one untouched.
    for expected in ["fleet-1.mcap", "fleet-2.mcap"] {
        let again = Logger::start(&settings, BTreeMap::new()).unwrap();
        assert_eq!(again.first_file(), dir.join(expected));
        again.finish().unwrap();
    }
    assert_eq!(std::fs::read(dir.join("fleet.mcap")).unwrap(), before);
}

#[test]
fn rotates_by_size_and_every_file_reads_back() {
    let dir = temp_dir("rotate");
    let settings = LogSettings {
        dir: dir.clone(),
        rotate_size_mib: 1,
        chunk_size_kib: 64,
        ..Default::default()
    };
    let logger = Logger::start(&settings, BTreeMap::new()).unwrap();
    let tx = logger.sender();
    let n = 20_000u64; // ~ 160 B each with record overhead: about 3 MiB
    for i in 0..n {
        assert!(tx.send(imu_item(&tx, i)));
    }
    drop(tx);
    let report = logger.finish().unwrap();
    assert_eq!(report.messages, n);
    assert!(report.files.len() >= 3, "{:?}", report.files);
    assert_eq!(report.files[1].file_name().unwrap(), "fleet.1.mcap");
    let mut total = 0;
    let mut next_seq = 0u32;
    for (i, f) in report.files.iter().enumerate() {
        let log = RunLog::read(f).unwrap();
        assert_eq!(log.summary.truncated, None);
        assert_eq!(
            log.summary.metadata["shoal.segment"]["index"],
            i.to_string()
        );
        for r in &log.records {
            assert_eq!(r.publish_time_ns, u64::from(next_seq) * 1000);
            next_seq += 1;
        }
        total += log.records.len() as u64;
    }
    assert_eq!(total, n, "nothing lost across rotation");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn topics_are_registered_once_and_written_by_id() {
    let dir = temp_dir("topics");
    let settings = LogSettings {
        dir: dir.clone(),
        ..Default::default()
    };
    let logger = Logger::start(&settings, BTreeMap::new()).unwrap();
    let tx = logger.sender();
    let imu = "shoal/f/vehicles/a/telemetry/imu";
    let a = tx.register(imu, "shoal_msgs/Imu");
    // The same pair, from a clone and from a batcher: the same id.
    assert_eq!(tx.clone().register(imu, "shoal_msgs/Imu"), a);
    assert_eq!(tx.batcher().register(imu, "shoal_msgs/Imu"), a);
    let b = tx.register("shoal/f/vehicles/b/telemetry/imu", "shoal_msgs/Imu");
    assert_ne!(a, b);
    let items: Vec<LogItem> = (0..10).map(|i| imu_item(&tx, i)).collect();
    for (i, mut item) in items.into_iter().enumerate() {
        if i % 2 == 1 {
            item.topic = b;
        }
        tx.send(item);
    }
    drop(tx);
    let report = logger.finish().unwrap();
    let log = RunLog::read(&report.files[0]).unwrap();
    assert_eq!(log.records.len(), 10);
    for (i, r) in log.records.iter().enumerate() {
        let expected = if i % 2 == 1 { "b" } else { "a" };
        let shoal_protocol::LogEntry::Telemetry { vehicle, .. } = &r.entry else {
            panic!("not telemetry: {:?}", r.entry);
        };
        assert_eq!(vehicle.as_str(), expected);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Vehicles come and go: the registry holds the topics of those present, each retired
/// topic's records are all written under its own key, and a returning key is logged.
#[test]
fn retired_topics_are_freed_and_their_ids_reused_without_mixing_records() {
    let dir = temp_dir("retire");
    let settings = LogSettings {
        dir: dir.clone(),
        ..Default::default()
    };
    let logger = Logger::start(&settings, BTreeMap::new()).unwrap();
    let tx = logger.sender();
    let mut batcher = tx.batcher();
    let key = |v: u32| format!("shoal/f/vehicles/v{v}/telemetry/imu");
    for v in 0..1000u32 {
        let id = batcher.register(&key(v), "shoal_msgs/Imu");
        for i in 0..3u64 {
            batcher.push(LogItem {
                topic: id,
                ..imu_item(&tx, u64::from(v) * 3 + i)
            });
        }
        batcher.retire([id]);
    }
    // The first key again, after its retirement: logged under its own name.
    let again = batcher.register(&key(0), "shoal_msgs/Imu");
    batcher.push(LogItem {
        topic: again,
        ..imu_item(&tx, 9999)
    });
    batcher.flush();
    std::thread::sleep(Duration::from_millis(300));
    let held = tx.topics.lock().unwrap().len();
    // imu_item's own registration, and the returning key.
    assert!(held <= 3, "{held} topics held");
    drop(batcher);
    drop(tx);
    let report = logger.finish().unwrap();
    let log = RunLog::read(&report.files[0]).unwrap();
    assert_eq!(log.records.len(), 3001);
    for r in &log.records {
        let shoal_protocol::LogEntry::Telemetry { vehicle, telemetry } = &r.entry else {
            panic!("not telemetry: {:?}", r.entry);
        };
        let seq = u64::from(telemetry.header().seq);
        let expected = if seq == 9999 { 0 } else { seq / 3 };
        assert_eq!(vehicle.as_str(), format!("v{expected}"), "seq {seq}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Vehicles that come and go add channels to the open file: near MCAP's 16-bit limit
/// the logger starts a new file instead of refusing records.
#[test]
fn a_file_near_the_channel_limit_rotates() {
    let dir = temp_dir("channels");
    let settings = LogSettings {
        dir: dir.clone(),
        ..LogSettings::default()
    };
    let logger = Logger::start(&settings, BTreeMap::new()).unwrap();
    let tx = logger.sender();
    let mut batcher = tx.batcher();
    let n = MAX_CHANNELS_PER_FILE as u64 + 100;
    for i in 0..n {
        let id = batcher.register(
            &format!("shoal/f/vehicles/v{i}/telemetry/imu"),
            "shoal_msgs/Imu",
        );
        batcher.push(LogItem {
            topic: id,
            ..imu_item(&tx, i)
        });
        batcher.retire([id]);
    }
    drop(batcher);
    drop(tx);
    let report = logger.finish().unwrap();
    assert_eq!(report.files.len(), 2, "{:?}", report.files);
    assert_eq!(report.messages, n);
    let read: u64 = report
        .files
        .iter()
        .map(|f| shoal_protocol::read_log(f, |_| {}).unwrap().records)
        .sum();
    assert_eq!(read, n);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_topic_with_two_types_or_a_foreign_id_loses_only_that_record() {
    for case in ["two types", "foreign id"] {
        let dir = temp_dir(if case == "two types" {
            "types"
        } else {
            "foreign"
        });
        let settings = LogSettings {
            dir: dir.clone(),
            ..Default::default()
        };
        let logger = Logger::start(&settings, BTreeMap::new()).unwrap();
        let tx = logger.sender();
        tx.send(imu_item(&tx, 0));
        let mut bad = imu_item(&tx, 1);
        bad.topic = if case == "two types" {
            // A second registration of the key with another type gets its own id; the
            // file refuses the second type on the channel.
            let other = tx.register("shoal/f/vehicles/a/telemetry/imu", "shoal_msgs/Dvl");
            assert_ne!(other, bad.topic);
            other
        } else {
            let other_dir = temp_dir("foreign-other");
            let other = Logger::start(
                &LogSettings {
                    dir: other_dir.clone(),
                    ..Default::default()
                },
                BTreeMap::new(),
            )
            .unwrap();
            let otx = other.sender();
            otx.register("x", "shoal_msgs/Imu");
            let id = otx.register("y", "shoal_msgs/Imu");
            drop(otx);
            other.finish().unwrap();
            std::fs::remove_dir_all(&other_dir).unwrap();
            id
        };
        tx.send(bad);
        tx.send(imu_item(&tx, 2));
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(tx.counters().written.load(Ordering::Relaxed), 2, "{case}");
        assert_eq!(tx.counters().lost.load(Ordering::Relaxed), 1, "{case}");
        drop(tx);
        let report = logger.finish().unwrap();
        assert_eq!(report.messages, 2, "{case}");
        let summary = shoal_protocol::read_log(&report.files[0], |_| {}).unwrap();
        assert_eq!(summary.records, 2, "{case}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn flushes_on_time_so_an_unfinished_file_is_readable() {
    let dir = temp_dir("flush");
    let settings = LogSettings {
        dir: dir.clone(),
        flush_interval_s: 0.1,
        ..Default::default()
    };
    let metadata = BTreeMap::from([(
        "shoal.config".to_string(),
        BTreeMap::from([("k".to_string(), "v".to_string())]),
    )]);
    let logger = Logger::start(&settings, metadata).unwrap();
    let tx = logger.sender();
    for i in 0..500 {
        tx.send(imu_item(&tx, i));
    }
    // Well past one flush period: the chunk is on disk although the file is unfinished.
    let deadline = Instant::now() + Duration::from_secs(10);
    let path = logger.first_file().to_path_buf();
    loop {
        let bytes = std::fs::read(&path).unwrap();
        let summary = shoal_protocol::read_log_bytes(&bytes, |_| {}).unwrap();
        if summary.records == 500 {
            assert!(summary.truncated.is_some(), "no footer yet");
            assert_eq!(summary.metadata["shoal.config"]["k"], "v");
            break;
        }
        assert!(
            Instant::now() < deadline,
            "not flushed: {}",
            summary.records
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(tx);
    let report = logger.finish().unwrap();
    let log = RunLog::read(&report.files[0]).unwrap();
    assert_eq!(log.summary.truncated, None);
    assert_eq!(log.records.len(), 500);
    std::fs::remove_dir_all(&dir).unwrap();
}
