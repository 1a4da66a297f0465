//! Fuzzing the parsers that read bytes from outside: the schema-driven CDR decoder (what
//! `tdp bag echo` and `tdp topic echo` run on a peer's or a bag's bytes) and the MCAP
//! reader. Inputs are valid payloads and bags with bytes overwritten, counts made
//! hostile, truncated, or random; every one must give a value or an error, never a
//! panic, and never allocate far beyond its own size (a counting allocator measures it;
//! a 915-byte bag once made the decoder ask for 3.5 GB).
//!
//! Bounded for CI by proptest's case count (`PROPTEST_CASES`, default below); a long
//! local run: `PROPTEST_CASES=100000 cargo test --release -p tdp_rosbag --test fuzz`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use proptest::prelude::*;
use ros2msg::{dynamic, TypeName};
use tdp_msgs::builtin_interfaces::msg::Duration as RosDuration;
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image, JointState};
use tdp_msgs::std_msgs::msg::String as RosString;
use tdp_msgs::tdp_msgs::msg::{TaskPlan, VoxelTrajectory};
use tdp_msgs::trajectory_msgs::msg::{JointTrajectory, JointTrajectoryPoint};
use tdp_msgs::{cdr, RosMessage};
use tdp_rosbag::{BagReader, BagWriter, QosProfile, WriterOptions};

// --- a per-thread peak of live heap bytes ------------------------------------------------

struct Counting;

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = LIVE.try_with(|live| {
            let now = live.get() + layout.size();
            live.set(now);
            let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
        });
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        let _ = LIVE.try_with(|live| live.set(live.get().saturating_sub(layout.size())));
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f`; returns its result and the most heap it held at once beyond what was live.
fn peak_heap<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    let r = f();
    (r, PEAK.with(Cell::get) - base)
}

/// What decoding `n` input bytes may hold at once: a decoded value is a tree of enums, a
/// few dozen bytes per input byte at worst, plus a fixed allowance.
fn heap_budget(n: usize) -> usize {
    64 * n + (1 << 20)
}

// --- inputs ----------------------------------------------------------------------------

/// Valid payloads of types with every kind of field: strings, fixed arrays, sequences of
/// primitives, of strings and of structs, nested sequences.
fn samples() -> Vec<(&'static str, Vec<u8>)> {
    let mut js = JointState::default();
    js.header.frame_id = "base".into();
    js.name = (1..=7).map(|j| format!("fr3_joint{j}")).collect();
    js.position = (0..7).map(f64::from).collect();
    let image = Image {
        height: 2,
        width: 3,
        encoding: "rgb8".into(),
        step: 9,
        data: (0..18).collect(),
        ..Image::default()
    };
    let mut info = CameraInfo {
        distortion_model: "plumb_bob".into(),
        d: vec![0.1, 0.0, 0.0, 0.0, 0.0],
        ..CameraInfo::default()
    };
    info.k[0] = 600.0;
    let trajectory = JointTrajectory {
        joint_names: vec!["a".into(), "b".into()],
        points: (0..3)
            .map(|i| JointTrajectoryPoint {
                positions: vec![f64::from(i); 2],
                velocities: vec![0.5; 2],
                time_from_start: RosDuration { sec: i, nanosec: 0 },
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    };
    let plan = TaskPlan {
        instruction: "stack the red block".into(),
        ..TaskPlan::default()
    };
    vec![
        (JointState::ROS_NAME, cdr::encode(&js).unwrap()),
        (Image::ROS_NAME, cdr::encode(&image).unwrap()),
        (CameraInfo::ROS_NAME, cdr::encode(&info).unwrap()),
        (JointTrajectory::ROS_NAME, cdr::encode(&trajectory).unwrap()),
        (TaskPlan::ROS_NAME, cdr::encode(&plan).unwrap()),
        (
            VoxelTrajectory::ROS_NAME,
            cdr::encode(&VoxelTrajectory::default()).unwrap(),
        ),
        (
            RosString::ROS_NAME,
            cdr::encode(&RosString { data: "hi".into() }).unwrap(),
        ),
    ]
}

/// Ways to damage bytes: overwrite one, plant a hostile 32-bit count at an aligned
/// offset, truncate, or append.
#[derive(Debug, Clone)]
enum Damage {
    Byte { at: usize, value: u8 },
    Count { at: usize, value: u32 },
    Truncate { keep: usize },
    Append { bytes: Vec<u8> },
}

fn damage() -> impl Strategy<Value = Damage> {
    let count = prop_oneof![
        Just(0u32),
        Just(1),
        Just(0x7FFF_FFFF),
        Just(0xFFFF_FFFF),
        Just(0x0100_0000),
        any::<u32>()
    ];
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(at, value)| Damage::Byte { at, value }),
        (any::<usize>(), count).prop_map(|(at, value)| Damage::Count { at, value }),
        any::<usize>().prop_map(|keep| Damage::Truncate { keep }),
        prop::collection::vec(any::<u8>(), 1..16).prop_map(|bytes| Damage::Append { bytes }),
    ]
}

/// Applies the damages; offsets are taken modulo the length (so every case lands).
/// `skip` bytes at the start stay intact (the CDR encapsulation header).
fn apply(bytes: &mut Vec<u8>, damages: &[Damage], skip: usize) {
    for d in damages {
        let span = bytes.len().saturating_sub(skip).max(1);
        match d {
            Damage::Byte { at, value } => {
                if let Some(b) = bytes.get_mut(skip + at % span) {
                    *b = *value;
                }
            }
            Damage::Count { at, value } => {
                let at = skip + (at % span) / 4 * 4;
                if at + 4 <= bytes.len() {
                    bytes[at..at + 4].copy_from_slice(&value.to_le_bytes());
                }
            }
            Damage::Truncate { keep } => bytes.truncate(skip + keep % span),
            Damage::Append { bytes: extra } => bytes.extend_from_slice(extra),
        }
    }
}

fn decode_within_budget(type_name: &str, payload: &[u8]) -> Result<(), TestCaseError> {
    let t = TypeName::parse(type_name).unwrap();
    let (_, heap) = peak_heap(|| dynamic::decode(tdp_msgs::registry(), &t, payload).map(drop));
    prop_assert!(
        heap <= heap_budget(payload.len()),
        "{type_name}: {} payload bytes held {heap} heap bytes",
        payload.len()
    );
    Ok(())
}

/// A small bag of the sample types, one chunk per few messages.
fn sample_bag(path: &Path, compress: bool) -> Vec<u8> {
    let options = WriterOptions {
        compress,
        chunk_size: 512,
        ..WriterOptions::default()
    };
    let mut w = BagWriter::create(path, &options).unwrap();
    let js = w
        .add_typed_topic::<JointState>("/joint_states", &[QosProfile::ros_default()])
        .unwrap();
    let traj = w
        .add_typed_topic::<JointTrajectory>("/trajectory", &[QosProfile::ros_default()])
        .unwrap();
    let text = w.add_typed_topic::<RosString>("/text", &[]).unwrap();
    let m = JointState {
        name: vec!["j1".into(), "j2".into()],
        position: vec![0.1, 0.2],
        ..JointState::default()
    };
    for i in 0..6u64 {
        let t = 1_000_000_000 + i * 1_000_000;
        w.write_message(js, t, &m).unwrap();
        w.write_message(traj, t + 1, &JointTrajectory::default())
            .unwrap();
        w.write_message(
            text,
            t + 2,
            &RosString {
                data: "x".repeat(i as usize),
            },
        )
        .unwrap();
    }
    let path = w.finish().unwrap();
    std::fs::read(path).unwrap()
}

/// Opens a (damaged) bag and reads and decodes everything it yields.
fn read_everything(path: &Path) -> usize {
    let Ok(bag) = BagReader::open(path) else {
        return 0;
    };
    let _ = bag.topics();
    let mut n = 0;
    for m in bag.messages().take(1000) {
        match m {
            Ok(m) => {
                let _ = m.decode();
                n += 1;
            }
            Err(_) => break,
        }
    }
    n
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 512,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn damaged_payloads_decode_or_fail_within_a_heap_budget(
        which in 0usize..7,
        damages in prop::collection::vec(damage(), 1..4),
    ) {
        let (type_name, mut payload) = samples().swap_remove(which);
        apply(&mut payload, &damages, 4);
        decode_within_budget(type_name, &payload)?;
    }

    #[test]
    fn random_bytes_decode_or_fail_within_a_heap_budget(
        which in 0usize..7,
        body in prop::collection::vec(any::<u8>(), 0..256),
    ) {
        let (type_name, _) = samples().swap_remove(which);
        let mut payload = vec![0, 1, 0, 0];
        payload.extend(body);
        decode_within_budget(type_name, &payload)?;
    }

    #[test]
    fn damaged_schemas_parse_or_fail(
        which in 0usize..7,
        damages in prop::collection::vec(damage(), 1..4),
    ) {
        let (type_name, _) = samples().swap_remove(which);
        let t = TypeName::parse(type_name).unwrap();
        let text = tdp_msgs::registry().schema_text(&t).unwrap();
        let mut bytes = text.into_bytes();
        apply(&mut bytes, &damages, 0);
        let text = String::from_utf8_lossy(&bytes);
        if let Ok(registry) = ros2msg::Registry::from_schema(&t, &text) {
            // A schema that parses must also decode hostile payloads within the budget.
            let payload = [0u8, 1, 0, 0, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF];
            let (_, heap) = peak_heap(|| dynamic::decode(&registry, &t, &payload).map(drop));
            prop_assert!(heap <= heap_budget(payload.len()), "{heap} bytes:\n{text}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 256,
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn damaged_bags_read_or_fail_within_a_heap_budget(
        compress in any::<bool>(),
        damages in prop::collection::vec(damage(), 1..6),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = sample_bag(&dir.path().join("sample.mcap"), compress);
        apply(&mut bytes, &damages, 0);
        let damaged = dir.path().join("damaged.mcap");
        std::fs::write(&damaged, &bytes).unwrap();
        // Any count of messages may come out: a damaged opcode outside a chunk (which has
        // no CRC) can turn an index record into a message; what matters is how it ends.
        let (_, heap) = peak_heap(|| read_everything(&damaged));
        // The reader may allocate what a (damaged) chunk header declares before it finds
        // the damage: 16 MB at most for a file this small, not the 512 MB it once did.
        prop_assert!(
            heap <= heap_budget(bytes.len()) + (16 << 20),
            "{} bag bytes held {heap} heap bytes",
            bytes.len()
        );
    }
}
