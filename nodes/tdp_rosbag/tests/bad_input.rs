//! Round trips, and every kind of damaged bag: a clear error naming bag, topic and
//! message index; everything before the fault still readable; never a panic.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::String as RosString;
use tdp_msgs::{cdr, RosMessage};
use tdp_rosbag::{BagError, BagInfo, BagReader, BagWriter, QosProfile, WriterOptions};

fn joint_state(i: u32) -> JointState {
    let mut m = JointState::default();
    m.header.stamp.sec = i as i32;
    m.header.frame_id = "base".into();
    m.name = (1..=7).map(|j| format!("fr3_joint{j}")).collect();
    m.position = (0..7).map(|j| f64::from(i) * 0.01 + f64::from(j)).collect();
    m
}

fn image(i: u32) -> Image {
    Image {
        height: 4,
        width: 5,
        encoding: "rgb8".into(),
        step: 15,
        data: (0..60).map(|b| (b as u32 + i) as u8).collect(),
        ..Image::default()
    }
}

/// 60 messages on three topics, small uncompressed chunks so a file has many.
fn write_sample(path: &Path, compress: bool) -> PathBuf {
    let options = WriterOptions {
        compress,
        chunk_size: 2048,
        ..WriterOptions::default()
    };
    let mut w = BagWriter::create(path, &options).unwrap();
    let js = w
        .add_typed_topic::<JointState>("/franka/joint_states", &[QosProfile::ros_default()])
        .unwrap();
    let img = w
        .add_typed_topic::<Image>(
            "/camera/camera/color/image_raw",
            &[QosProfile::sensor_data()],
        )
        .unwrap();
    let text = w
        .add_typed_topic::<RosString>("/tdp/instruction", &[])
        .unwrap();
    for i in 0..20u32 {
        let t = 1_000_000_000 + u64::from(i) * 10_000_000;
        w.write_message(js, t, &joint_state(i)).unwrap();
        w.write_message(img, t + 1, &image(i)).unwrap();
        w.write_message(
            text,
            t + 2,
            &RosString {
                data: format!("stack the blöcks {i}"),
            },
        )
        .unwrap();
    }
    w.finish().unwrap()
}

fn read_all(path: &Path) -> (Vec<tdp_rosbag::BagMessage>, Option<BagError>) {
    let bag = BagReader::open(path).unwrap();
    let mut out = Vec::new();
    for m in bag.messages() {
        match m {
            Ok(m) => out.push(m),
            Err(e) => return (out, Some(e)),
        }
    }
    (out, None)
}

#[test]
fn round_trip_bare_file_and_directory() {
    let dir = tempfile::tempdir().unwrap();
    for (name, compress) in [("a.mcap", true), ("b.mcap", false), ("bag_dir", true)] {
        let path = write_sample(&dir.path().join(name), compress);
        let (messages, err) = read_all(&path);
        assert!(err.is_none(), "{err:?}");
        assert_eq!(messages.len(), 60);
        let js: Vec<_> = messages
            .iter()
            .filter(|m| m.topic.name == "/franka/joint_states")
            .collect();
        assert_eq!(js.len(), 20);
        assert_eq!(js[7].index, 7);
        assert_eq!(
            cdr::decode::<JointState>(&js[7].data).unwrap(),
            joint_state(7)
        );
        assert_eq!(js[0].topic.type_name, JointState::ROS_NAME);
        assert_eq!(js[0].topic.schema, JointState::DEFINITION);
        assert_eq!(js[0].topic.qos, vec![QosProfile::ros_default()]);
        // Dynamic decoding from the bag's own schema agrees with the typed struct.
        let decoded = js[7].decode().unwrap();
        assert_eq!(
            decoded.value.field("position").unwrap().to_json(None),
            serde_json::json!(joint_state(7).position)
        );

        let info = BagInfo::read(&BagReader::open(&path).unwrap()).unwrap();
        assert!(info.from_summary);
        assert_eq!(info.message_count, 60);
        let counts: BTreeMap<&str, u64> = info
            .topics
            .iter()
            .map(|t| (t.name.as_str(), t.count))
            .collect();
        assert_eq!(counts["/tdp/instruction"], 20);
        assert_eq!(info.start_ns, Some(1_000_000_000));
        assert_eq!(info.end_ns, Some(1_000_000_000 + 19 * 10_000_000 + 2));
        assert_eq!(info.topics[0].qos, ["best_effort, volatile, keep_last(5)"]);
    }
    assert!(dir.path().join("bag_dir/metadata.yaml").exists());
    assert!(dir.path().join("bag_dir/bag_dir_0.mcap").exists());
}

#[test]
fn truncated_bags_yield_a_prefix_then_an_error() {
    let dir = tempfile::tempdir().unwrap();
    for compress in [false, true] {
        let full = write_sample(&dir.path().join(format!("full_{compress}.mcap")), compress);
        let bytes = std::fs::read(&full).unwrap();
        let (all, _) = read_all(&full);
        let cut_path = dir.path().join("cut.mcap");
        let mut best = 0;
        for cut in (0..bytes.len()).step_by(97) {
            std::fs::write(&cut_path, &bytes[..cut]).unwrap();
            let (prefix, err) = read_all(&cut_path);
            let err =
                err.unwrap_or_else(|| panic!("cut at {cut} of {} read without error", bytes.len()));
            assert!(
                err.to_string().contains("cut.mcap"),
                "error names the bag: {err}"
            );
            for (a, b) in prefix.iter().zip(&all) {
                assert_eq!(
                    (a.log_time_ns, &a.data),
                    (b.log_time_ns, &b.data),
                    "prefix of the real messages"
                );
            }
            assert!(
                prefix.len() >= best || cut < 100,
                "later cuts never yield less"
            );
            best = best.max(prefix.len());
            let info = BagInfo::read(&BagReader::open(&cut_path).unwrap()).unwrap();
            assert_eq!(
                info.message_count as usize,
                prefix.len(),
                "info counts what is readable"
            );
            assert!(info.error.is_some() && !info.from_summary);
        }
        // A file cut in its summary section (a crashed writer) still gives every message.
        assert_eq!(best, 60, "compress={compress}");
    }
}

#[test]
fn corrupt_chunk_is_reported_with_messages_before_it_intact() {
    let dir = tempfile::tempdir().unwrap();
    let full = write_sample(&dir.path().join("good.mcap"), false);
    let mut bytes = std::fs::read(&full).unwrap();
    // Corrupt a byte of an image payload in the middle of the file.
    let needle = image(10).data;
    let at = bytes
        .windows(needle.len())
        .position(|w| w == needle.as_slice())
        .expect("payload is in the file");
    bytes[at + 3] ^= 0xff;
    let bad = dir.path().join("bad_crc.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let (prefix, err) = read_all(&bad);
    let err = err.expect("a CRC error");
    let text = err.to_string();
    assert!(
        text.contains("bad_crc.mcap") && text.to_lowercase().contains("crc"),
        "{text}"
    );
    assert!(
        prefix.len() >= 20 && prefix.len() < 60,
        "messages before the bad chunk: {}",
        prefix.len()
    );
}

/// A bag whose payloads and schemas we control byte for byte.
fn raw_bag(path: &Path, schema_encoding: &str, payloads: &[(u64, Vec<u8>)]) {
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(std::io::BufWriter::new(
            std::fs::File::create(path).unwrap(),
        ))
        .unwrap();
    let schema = w
        .add_schema(
            Image::ROS_NAME,
            schema_encoding,
            Image::DEFINITION.as_bytes(),
        )
        .unwrap();
    let channel = w
        .add_channel(schema, "/image", "cdr", &BTreeMap::new())
        .unwrap();
    for (t, p) in payloads {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: 0,
            log_time: *t,
            publish_time: *t,
        };
        w.write_to_known_channel(&header, p).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn bad_payloads_are_errors_naming_topic_and_index_and_the_rest_reads() {
    let dir = tempfile::tempdir().unwrap();
    let good = cdr::encode(&image(1)).unwrap();
    let mut trailing = good.clone();
    trailing.extend_from_slice(&[0xde, 0xad, 0xbe]);
    // frame_id "" (length 1: just the NUL) at body offset 12 leaves 3 padding bytes
    // before `height`; ROS does not promise they are zero.
    let mut padded = good.clone();
    assert_eq!(&padded[4 + 8..4 + 13], &[1, 0, 0, 0, 0]);
    padded[4 + 13..4 + 16].copy_from_slice(&[0xaa, 0xbb, 0xcc]);
    let short = good[..good.len() - 7].to_vec();
    let path = dir.path().join("payloads.mcap");
    raw_bag(
        &path,
        "ros2msg",
        &[
            (30, good.clone()),
            (10, short),
            (20, trailing),
            (40, padded),
            (50, vec![0, 7, 0, 0, 1]),
        ],
    );

    let (messages, err) = read_all(&path);
    assert!(err.is_none());
    assert_eq!(
        messages.iter().map(|m| m.log_time_ns).collect::<Vec<_>>(),
        [30, 10, 20, 40, 50],
        "file order kept"
    );
    let results: Vec<_> = messages.iter().map(|m| m.decode()).collect();
    let expected = results[0].as_ref().unwrap().value.clone();
    let e = results[1].as_ref().unwrap_err().to_string();
    assert!(
        e.contains("payloads.mcap") && e.contains("/image (message 1)") && e.contains("field data"),
        "{e}"
    );
    let t = results[2].as_ref().unwrap();
    assert_eq!(
        (t.value.clone(), t.body_len - t.consumed),
        (expected.clone(), 3),
        "trailing bytes tolerated"
    );
    assert_eq!(
        results[3].as_ref().unwrap().value,
        expected,
        "padding contents ignored"
    );
    let e = results[4].as_ref().unwrap_err().to_string();
    assert!(e.contains("XCDR2") && e.contains("message 4"), "{e}");

    let info = BagInfo::scan(&BagReader::open(&path).unwrap());
    assert_eq!(info.out_of_order, 1, "unsorted log times are counted");
}

#[test]
fn unknown_schema_encoding_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("proto.mcap");
    raw_bag(&path, "protobuf", &[(1, cdr::encode(&image(0)).unwrap())]);
    let (messages, _) = read_all(&path);
    let e = messages[0].decode().unwrap_err().to_string();
    assert!(
        e.contains("unsupported schema encoding 'protobuf'") && e.contains("/image (message 0)"),
        "{e}"
    );
}

#[test]
fn not_a_bag_is_an_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("junk.mcap");
    std::fs::write(&path, b"this is not an mcap file at all").unwrap();
    let (messages, err) = read_all(&path);
    assert!(messages.is_empty());
    assert!(err.unwrap().to_string().contains("junk.mcap"));
    assert!(BagReader::open(dir.path().join("missing.mcap")).is_err());
    let empty_dir = dir.path().join("empty");
    std::fs::create_dir(&empty_dir).unwrap();
    assert!(BagReader::open(&empty_dir)
        .unwrap_err()
        .to_string()
        .contains("no .mcap"));
}

#[test]
fn random_corruption_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    for compress in [false, true] {
        let full = write_sample(&dir.path().join(format!("src_{compress}.mcap")), compress);
        let bytes = std::fs::read(&full).unwrap();
        let path = dir.path().join("fuzzed.mcap");
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for _ in 0..300 {
            let mut corrupt = bytes.clone();
            for _ in 0..1 + next() % 4 {
                let at = (next() % corrupt.len() as u64) as usize;
                corrupt[at] = next() as u8;
            }
            std::fs::write(&path, &corrupt).unwrap();
            let bag = BagReader::open(&path).unwrap();
            for message in bag.messages().flatten() {
                let _ = message.decode();
            }
            let _ = BagInfo::read(&bag);
        }
    }
}

#[test]
fn newer_metadata_layouts_are_read_and_file_compression_is_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let bag = write_sample(&dir.path().join("jazzy_like"), true);
    // A later distro's metadata: more fields, structured QoS, a type hash.
    let metadata = "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  duration: {nanoseconds: 1}\n  starting_time: {nanoseconds_since_epoch: 1}\n  message_count: 60\n  topics_with_message_count:\n    - topic_metadata: {name: /x, type: a/msg/B, serialization_format: cdr, offered_qos_profiles: [{history: keep_last}], type_description_hash: RIHS01_00}\n      message_count: 60\n  compression_format: ''\n  compression_mode: ''\n  relative_file_paths: [jazzy_like_0.mcap]\n  files: []\n  custom_data: {a: b}\n  ros_distro: jazzy\n";
    std::fs::write(bag.join("metadata.yaml"), metadata).unwrap();
    let (messages, err) = read_all(&bag);
    assert!(err.is_none() && messages.len() == 60);
    let compressed = metadata
        .replace("compression_mode: ''", "compression_mode: FILE")
        .replace("compression_format: ''", "compression_format: zstd");
    std::fs::write(bag.join("metadata.yaml"), compressed).unwrap();
    let e = BagReader::open(&bag).unwrap_err().to_string();
    assert!(e.contains("ros2 bag decompress"), "{e}");
}

#[test]
fn replacing_a_bag_leaves_an_open_reader_intact() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_sample(&dir.path().join("replaced.mcap"), false);
    let reader = BagReader::open(&path).unwrap();
    // Mid-read: the file is mapped.
    let mut stream = reader.messages();
    let first = stream.next().unwrap().unwrap();
    // Refused by default: nothing is truncated under anyone.
    let err = BagWriter::create(&path, &WriterOptions::default())
        .err()
        .expect("an existing bag is refused");
    assert!(err.to_string().contains("already exists"), "{err}");
    // Replaced on request: the old file is unlinked, the open (memory-mapped) one reads on.
    let mut w = BagWriter::create(
        &path,
        &WriterOptions {
            overwrite: true,
            ..WriterOptions::default()
        },
    )
    .unwrap();
    let topic = w
        .add_typed_topic::<JointState>("/other", &[tdp_rosbag::QosProfile::ros_default()])
        .unwrap();
    w.write_message(topic, 1, &joint_state(0)).unwrap();
    w.finish().unwrap();
    let rest: Vec<_> = stream.map(|m| m.unwrap()).collect();
    assert_eq!(rest.len() + 1, 60, "the old bag reads to its end");
    assert!(std::iter::once(&first)
        .chain(&rest)
        .all(|m| m.topic.name != "/other"));
    let (new, _) = read_all(&path);
    assert_eq!(new.len(), 1);
}

#[test]
fn several_bags_merge_in_time_order_and_a_damaged_one_ends_the_stream() {
    let dir = tempfile::tempdir().unwrap();
    let lab = write_sample(&dir.path().join("lab.mcap"), true);
    // A sidecar whose messages fall between and on the lab bag's stamps.
    let side_path = dir.path().join("side.mcap");
    let mut w = BagWriter::create(&side_path, &WriterOptions::default()).unwrap();
    let ch = w.add_typed_topic::<RosString>("/sim/subtask", &[]).unwrap();
    let side_times: Vec<u64> = (0..10u64)
        .map(|i| 1_000_000_000 + i * 20_000_000 + if i % 2 == 0 { 5_000_000 } else { 0 })
        .collect();
    for (i, t) in side_times.iter().enumerate() {
        let m = RosString {
            data: format!("sub-task {i}"),
        };
        w.write_message(ch, *t, &m).unwrap();
    }
    let side = w.finish().unwrap();
    let bags = [
        BagReader::open(&lab).unwrap(),
        BagReader::open(&side).unwrap(),
    ];
    let all: Vec<_> = tdp_rosbag::merged(&bags).map(Result::unwrap).collect();
    assert_eq!(all.len(), 70);
    for pair in all.windows(2) {
        assert!(pair[0].log_time_ns <= pair[1].log_time_ns);
        if pair[0].log_time_ns == pair[1].log_time_ns {
            assert!(
                pair[0].topic.name != "/sim/subtask",
                "a tie plays the first bag's message first"
            );
        }
    }
    let sidecar: Vec<u64> = all
        .iter()
        .filter(|m| m.topic.name == "/sim/subtask")
        .map(|m| m.log_time_ns)
        .collect();
    assert_eq!(
        sidecar, side_times,
        "every message of each bag, in its order"
    );

    // The sidecar cut short: an error naming it, after which nothing more comes.
    let bytes = std::fs::read(&side).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let bags = [
        BagReader::open(&lab).unwrap(),
        BagReader::open(&cut).unwrap(),
    ];
    let stream: Vec<_> = tdp_rosbag::merged(&bags).collect();
    let (last, before) = stream.split_last().unwrap();
    let err = last.as_ref().expect_err("the stream ends with the error");
    assert!(err.to_string().contains("cut.mcap"), "{err}");
    assert!(before.iter().all(Result::is_ok));
}
