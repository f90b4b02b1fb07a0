use super::*;
use crate::{Heading, Imu, MsgHeader};

#[test]
fn writes_readable_channels_per_topic_with_ros2_schemas() {
    let mut bytes = std::io::Cursor::new(Vec::new());
    let mut log = McapLog::new(&mut bytes, LogOptions::default()).unwrap();
    let imu = Imu {
        header: MsgHeader::new(5, 1),
        ..Default::default()
    };
    log.write("shoal/f/vehicles/a/telemetry/imu", 10, 5, &imu)
        .unwrap();
    log.write("shoal/f/vehicles/b/telemetry/imu", 11, 6, &imu)
        .unwrap();
    let heading = Heading::default();
    log.write("shoal/f/vehicles/a/telemetry/heading", 12, 7, &heading)
        .unwrap();
    let err = log
        .write("shoal/f/vehicles/a/telemetry/imu", 13, 8, &heading)
        .unwrap_err();
    assert!(matches!(err, LogError::TopicType { .. }), "{err}");
    // By channel id: the id of a declared topic is its channel's, writes through it
    // land on that channel, and an undeclared id is refused.
    let b = log
        .channel_id("shoal/f/vehicles/b/telemetry/imu", "shoal_msgs/Imu")
        .unwrap();
    assert_eq!(b, 2);
    let payload = crate::encode(&imu).unwrap();
    log.write_to_channel(b, 14, 9, &payload).unwrap();
    for id in [0, 4] {
        let err = log.write_to_channel(id, 15, 9, &payload).unwrap_err();
        assert!(
            matches!(err, LogError::UnknownChannel(i) if i == id),
            "{err}"
        );
    }
    log.write_metadata("shoal.config", BTreeMap::from([("k".into(), "v".into())]))
        .unwrap();
    assert_eq!(log.messages(), 4);
    log.finish().unwrap();

    let data = bytes.into_inner();
    let summary = mcap::Summary::read(&data).unwrap().unwrap();
    assert_eq!(summary.channels.len(), 3);
    assert_eq!(summary.stats.as_ref().unwrap().message_count, 4);
    assert_eq!(
        summary.schemas.len(),
        2,
        "one schema per type, shared by channels"
    );
    let schema = summary
        .schemas
        .values()
        .find(|s| s.name == "shoal_msgs/msg/Imu")
        .unwrap();
    assert_eq!(schema.encoding, "ros2msg");
    assert!(
        std::str::from_utf8(&schema.data)
            .unwrap()
            .contains("MSG: shoal_msgs/MsgHeader")
    );
    let msgs: Vec<_> = mcap::MessageStream::new(&data)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    assert_eq!(msgs.len(), 4);
    assert_eq!(msgs[3].channel.topic, "shoal/f/vehicles/b/telemetry/imu");
    assert_eq!(msgs[0].channel.topic, "shoal/f/vehicles/a/telemetry/imu");
    assert_eq!(msgs[0].log_time, 10);
    assert_eq!(msgs[0].publish_time, 5);
    let back: Imu = crate::decode(&msgs[0].data).unwrap();
    assert_eq!(back, imu);
}

#[test]
fn a_log_dropped_unfinished_keeps_every_message_and_reads_as_cut_short() {
    let mut bytes = std::io::Cursor::new(Vec::new());
    {
        let mut log = McapLog::new(&mut bytes, LogOptions::default()).unwrap();
        for i in 0..50u64 {
            let imu = Imu {
                header: MsgHeader::new(i, 1),
                ..Default::default()
            };
            log.write("shoal/f/vehicles/a/telemetry/imu", i, i, &imu)
                .unwrap();
        }
        // Dropped here, as on an error path, with every message still in the open chunk.
    }
    let data = bytes.into_inner();
    let summary = crate::read_log_bytes(&data, |_| {}).unwrap();
    assert_eq!(summary.records, 50);
    assert!(
        summary.truncated.is_some(),
        "no footer: not a complete file"
    );
}

/// Every record of `data` through the `mcap` crate's sans-io reader with every CRC
/// check on (chunk, data section, summary), chunks decompressed.
fn validated_records(data: &[u8]) -> Vec<mcap::records::Record<'static>> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true),
    );
    let mut rest = data;
    let mut out = Vec::new();
    while let Some(event) = reader.next_event() {
        match event.unwrap() {
            LinearReadEvent::ReadRequest(n) => {
                let n = n.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { data, opcode } => {
                out.push(mcap::parse_record(opcode, data).unwrap().into_owned());
            }
        }
    }
    out
}

#[test]
fn chunks_indexes_summary_and_crcs_read_back_through_the_mcap_crate() {
    // Small chunks, so that there are many, with channels spread over them; a flush and
    // metadata between chunks as the logger writes them.
    let options = LogOptions {
        chunk_size_bytes: 4096,
        zstd_level: 1,
    };
    let mut bytes = std::io::Cursor::new(Vec::new());
    let mut log = McapLog::new(&mut bytes, options).unwrap();
    log.write_metadata("shoal.config", BTreeMap::from([("a".into(), "1".into())]))
        .unwrap();
    let mut written = Vec::new();
    for i in 0..2000u64 {
        let topic = format!("shoal/f/vehicles/v{}/telemetry/imu", i % 37);
        // Log times not monotonic across channels, as from several workers.
        let log_time = 1_000_000 + i * 1000 - (i % 5) * 3000;
        let imu = Imu {
            header: MsgHeader::new(i, 1),
            angular_rate_body_radps: crate::Vector3 {
                x: i as f64,
                y: 0.5,
                z: -1.0,
            },
            ..Default::default()
        };
        log.write(&topic, log_time, i, &imu).unwrap();
        written.push((topic, log_time, i, imu));
        if i == 1234 {
            log.flush().unwrap();
            log.write_metadata("shoal.mark", BTreeMap::new()).unwrap();
        }
    }
    log.finish().unwrap();
    let data = bytes.into_inner();

    // Linear, every CRC checked: every message in order, with its sequence per channel.
    let records = validated_records(&data);
    let mut messages = Vec::new();
    let mut channels = HashMap::new();
    for r in &records {
        match r {
            mcap::records::Record::Channel(c) => {
                channels.insert(c.id, c.topic.clone());
            }
            mcap::records::Record::Message { header, data } => {
                messages.push((header.channel_id, header.sequence, header.log_time, data));
            }
            _ => {}
        }
    }
    assert_eq!(messages.len(), written.len());
    let mut sequences: HashMap<u16, u32> = HashMap::new();
    for ((channel, sequence, log_time, payload), (topic, t, _, imu)) in
        messages.iter().zip(&written)
    {
        assert_eq!(&channels[channel], topic);
        assert_eq!(log_time, t);
        let next = sequences.entry(*channel).or_default();
        assert_eq!(sequence, next);
        *next += 1;
        assert_eq!(&crate::decode::<Imu>(payload).unwrap(), imu);
    }

    // Summary: statistics, chunk indexes covering every chunk, metadata indexes.
    let summary = mcap::Summary::read(&data).unwrap().unwrap();
    let stats = summary.stats.as_ref().unwrap();
    assert_eq!(stats.message_count, 2000);
    assert_eq!(stats.channel_count, 37);
    assert_eq!(stats.schema_count, 1);
    assert_eq!(stats.metadata_count, 2);
    assert_eq!(stats.chunk_count as usize, summary.chunk_indexes.len());
    assert!(
        summary.chunk_indexes.len() > 50,
        "{}",
        summary.chunk_indexes.len()
    );
    let min_t = written.iter().map(|w| w.1).min().unwrap();
    let max_t = written.iter().map(|w| w.1).max().unwrap();
    assert_eq!(
        (stats.message_start_time, stats.message_end_time),
        (min_t, max_t)
    );
    assert_eq!(stats.channel_message_counts.values().sum::<u64>(), 2000);
    let names: Vec<_> = summary.metadata_indexes.iter().map(|m| &m.name).collect();
    assert_eq!(names, ["shoal.config", "shoal.mark"]);

    // Through the indexes: every chunk's message indexes point at its messages, with
    // their log times, and the chunk's time range covers them.
    let mut indexed = 0;
    for chunk in &summary.chunk_indexes {
        let from_chunk: Vec<_> = summary
            .stream_chunk(&data, chunk)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        let indexes = summary.read_message_indexes(&data, chunk).unwrap();
        let n: usize = indexes.values().map(Vec::len).sum();
        assert_eq!(n, from_chunk.len());
        for (channel, entries) in &indexes {
            for entry in entries {
                let m = summary.seek_message(&data, chunk, entry).unwrap();
                assert_eq!(m.channel.id, channel.id);
                assert_eq!(m.log_time, entry.log_time);
                assert!((chunk.message_start_time..=chunk.message_end_time).contains(&m.log_time));
                indexed += 1;
            }
        }
    }
    assert_eq!(indexed, 2000);
}

/// Writes metadata, many chunks over 40 topics, and releases half the topics midway
/// (a released topic that is written again gets a second channel).
fn fill<W: Write>(log: &mut McapLog<W>) {
    log.write_metadata("shoal.config", BTreeMap::from([("a".into(), "1".into())]))
        .unwrap();
    for i in 0..3000u64 {
        let topic = format!("shoal/f/vehicles/v{}/telemetry/imu", i % 40);
        let imu = Imu {
            header: MsgHeader::new(i, 1),
            ..Default::default()
        };
        log.write(&topic, 1_000 + i, i, &imu).unwrap();
        if i == 1500 {
            for v in 0..20 {
                assert!(log.release_topic(&format!("shoal/f/vehicles/v{v}/telemetry/imu")));
            }
            assert!(!log.release_topic("shoal/f/vehicles/none/telemetry/imu"));
        }
    }
}

#[test]
fn a_file_log_spools_its_summary_and_writes_the_same_bytes_as_in_memory() {
    let options = LogOptions {
        chunk_size_bytes: 4096,
        zstd_level: 1,
    };
    let mut bytes = std::io::Cursor::new(Vec::new());
    let mut log = McapLog::new(&mut bytes, options).unwrap();
    fill(&mut log);
    log.finish().unwrap();
    let in_memory = bytes.into_inner();

    let dir = std::env::temp_dir().join(format!("shoal-mcap-spool-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("fleet.mcap");
    let mut log = McapLog::create(&path, options).unwrap();
    fill(&mut log);
    log.finish().unwrap();
    let on_disk = std::fs::read(&path).unwrap();
    assert!(on_disk == in_memory, "the spools change no byte");
    let files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert_eq!(files, ["fleet.mcap"], "no spool left behind");
    let _ = std::fs::remove_dir_all(&dir);

    // 40 channels, then 20 more for the released topics written again; every message
    // read back through the summary's chunk indexes.
    let summary = mcap::Summary::read(&on_disk).unwrap().unwrap();
    assert_eq!(summary.channels.len(), 60);
    let v0: Vec<_> = summary
        .channels
        .values()
        .filter(|c| c.topic == "shoal/f/vehicles/v0/telemetry/imu")
        .collect();
    assert_eq!(v0.len(), 2);
    let mut n = 0;
    for chunk in &summary.chunk_indexes {
        n += summary.stream_chunk(&on_disk, chunk).unwrap().count();
    }
    assert_eq!(n, 3000);
    assert_eq!(
        validated_records(&on_disk).len(),
        validated_records(&in_memory).len()
    );
}
