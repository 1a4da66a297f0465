//! `tdp sim record` as a user runs it: expert demos in the MuJoCo twin become bags whose
//! topics, types, encodings and rates are the real drivers' (checked with `tdp bag info`
//! and `tdp bag echo`, the commands a user would check them with).

mod common;

use std::path::{Path, PathBuf};

use common::*;
use serde_json::Value;
use tdp_msgs::tf2_msgs::msg::TFMessage;

#[test]
fn recorded_demos_look_like_the_real_drivers() {
    let out = tempfile::tempdir().unwrap();
    let dir = out.path().join("stack1");
    let log = tdp_ok(&[
        "sim",
        "record",
        "--task",
        "stack1",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--camera-size",
        "64x48",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(log.contains("2/2 episodes kept"), "{log}");
    let summary: serde_yaml::Value =
        serde_yaml::from_str(&std::fs::read_to_string(dir.join("summary.yaml")).unwrap()).unwrap();
    assert_eq!(summary["kept"].as_u64(), Some(2));
    assert_eq!(
        summary["results"][0]["subtask_success"]
            .as_sequence()
            .unwrap()
            .len(),
        2
    );

    let bag = dir.join("episode_0000");
    let info: Value =
        serde_json::from_str(&tdp_ok(&["bag", "info", bag.to_str().unwrap(), "--json"])).unwrap();
    let duration_s =
        (info["end_ns"].as_u64().unwrap() - info["start_ns"].as_u64().unwrap()) as f64 * 1e-9;
    assert!(
        duration_s > 4.0,
        "an expert stack1 episode lasts several seconds, got {duration_s}"
    );
    let topics: Vec<(String, String, f64)> = info["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (
                t["name"].as_str().unwrap().to_string(),
                t["type"].as_str().unwrap().to_string(),
                t["count"].as_u64().unwrap() as f64,
            )
        })
        .collect();
    let rate = |name: &str| {
        topics
            .iter()
            .find(|t| t.0 == name)
            .map(|t| t.2 / duration_s)
            .unwrap_or_else(|| panic!("{name} missing: {topics:?}"))
    };
    let want = [
        ("/franka/joint_states", "sensor_msgs/msg/JointState", 1000.0),
        (
            "/franka_gripper/joint_states",
            "sensor_msgs/msg/JointState",
            15.0,
        ),
        (
            "/camera/camera/color/image_raw",
            "sensor_msgs/msg/Image",
            30.0,
        ),
        (
            "/camera/camera/aligned_depth_to_color/image_raw",
            "sensor_msgs/msg/Image",
            30.0,
        ),
        (
            "/camera/camera/color/camera_info",
            "sensor_msgs/msg/CameraInfo",
            30.0,
        ),
        (
            "/wrist_camera/wrist_camera/color/image_raw",
            "sensor_msgs/msg/Image",
            30.0,
        ),
        (
            "/wrist_camera/wrist_camera/color/camera_info",
            "sensor_msgs/msg/CameraInfo",
            30.0,
        ),
    ];
    for (name, type_name, hz) in want {
        let t = topics
            .iter()
            .find(|t| t.0 == name)
            .unwrap_or_else(|| panic!("{name} missing: {topics:?}"));
        assert_eq!(t.1, type_name);
        let r = rate(name);
        assert!(
            (r - hz).abs() / hz < 0.05,
            "{name}: {r:.1} Hz, the real driver publishes {hz} Hz"
        );
    }
    assert!(topics.iter().any(|t| t.0 == "/tf_static"));
    // A lab's bag holds no ground truth: that lives beside it.
    assert!(
        topics.iter().all(|t| !t.0.starts_with("/sim")),
        "{topics:?}"
    );
    let truth: Value = serde_json::from_str(&tdp_ok(&[
        "bag",
        "info",
        dir.join("episode_0000.sim.mcap").to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    let truth_topics: Vec<&str> = truth["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    for t in [
        "/sim/objects",
        "/sim/subtask",
        "/sim/expert/path",
        "/sim/subtask_result",
    ] {
        assert!(
            truth_topics.contains(&t),
            "{t} missing from ground truth: {truth_topics:?}"
        );
    }

    // Encodings and sizes as realsense2_camera sends them.
    let echo = |topic: &str| -> Value {
        let out = tdp_ok(&[
            "bag",
            "echo",
            bag.to_str().unwrap(),
            "--topic",
            topic,
            "--limit",
            "1",
            "--json",
        ]);
        serde_json::from_str(out.lines().next().unwrap()).unwrap()
    };
    let color = echo("/camera/camera/color/image_raw");
    let v = if color.get("value").is_some() {
        &color["value"]
    } else {
        &color
    };
    assert_eq!(
        (
            v["encoding"].as_str(),
            v["width"].as_u64(),
            v["height"].as_u64(),
            v["step"].as_u64()
        ),
        (Some("rgb8"), Some(64), Some(48), Some(192))
    );
    assert_eq!(
        v["header"]["frame_id"].as_str(),
        Some("camera_color_optical_frame")
    );
    let depth = echo("/camera/camera/aligned_depth_to_color/image_raw");
    let d = if depth.get("value").is_some() {
        &depth["value"]
    } else {
        &depth
    };
    assert_eq!(
        (d["encoding"].as_str(), d["step"].as_u64()),
        (Some("16UC1"), Some(128))
    );
    assert_eq!(
        d["header"]["stamp"], v["header"]["stamp"],
        "colour and aligned depth share a stamp"
    );
    let joints = echo("/franka/joint_states");
    let j = if joints.get("value").is_some() {
        &joints["value"]
    } else {
        &joints
    };
    let names: Vec<&str> = j["name"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        (1..=7)
            .map(|i| format!("fr3_joint{i}"))
            .collect::<Vec<_>>()
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>()
    );
}

#[test]
fn unknown_tasks_are_refused_with_the_list() {
    let out = tdp(&[
        "sim",
        "record",
        "--task",
        "stack3",
        "--episodes",
        "1",
        "--out",
        "/tmp/never",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("stack1, stack2, stack4, bowl1, bowl2, bowl3"),
        "{err}"
    );
}

/// `tdp sim record --task TASK --seed SEED --episodes N ARGS...` into `dir/name`.
fn record(
    dir: &Path,
    name: &str,
    task: &str,
    seed: u64,
    episodes: usize,
    args: &[&str],
) -> PathBuf {
    let out = dir.join(name);
    let (seed, episodes) = (seed.to_string(), episodes.to_string());
    let mut all = vec![
        "sim",
        "record",
        "--task",
        task,
        "--seed",
        &seed,
        "--episodes",
        &episodes,
    ];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--camera-size", "64x48", "--out", out.to_str().unwrap()]);
    tdp_ok(&all);
    out
}

/// Every block's position in each `/sim/objects` message of a recording's ground truth
/// (`episode_NNNN.sim.mcap`), read with the bag reader, not the recorder's own state.
fn block_positions(truth: &Path) -> Vec<Vec<[f64; 3]>> {
    let reader = tdp_rosbag::BagReader::open(truth).unwrap();
    reader
        .messages()
        .map(|m| m.unwrap())
        .filter(|m| m.topic.name == "/sim/objects")
        .map(|m| {
            let tf: TFMessage = tdp_msgs::cdr::decode(&m.data).unwrap();
            tf.transforms
                .iter()
                .map(|t| {
                    let p = &t.transform.translation;
                    [p.x, p.y, p.z]
                })
                .collect()
        })
        .collect()
}

/// Recovery demonstrations: with `--detour-m` the carried block leaves the exact
/// demonstration's path by centimetres, and still ends stacked on the other block
/// (the twin's ground truth, not the expert's plan).
#[test]
fn detour_demonstrations_leave_the_exact_path_and_still_stack() {
    let dir = tempfile::tempdir().unwrap();
    let exact = record(dir.path(), "exact", "stack1", 7, 2, &[]);
    let detour = record(
        dir.path(),
        "detour",
        "stack1",
        7,
        2,
        &["--detour-m", "0.06", "--detour-probability", "1"],
    );
    let summary = std::fs::read_to_string(detour.join("summary.yaml")).unwrap();
    assert!(summary.contains("detour_m: 0.06"), "{summary}");
    for e in ["episode_0000", "episode_0001"] {
        let truth = |d: &Path| block_positions(&d.join(format!("{e}.sim.mcap")));
        // The carried block's positions while it is clear of the table (centre > 8 cm).
        let lifted = |frames: &[Vec<[f64; 3]>]| -> Vec<[f64; 3]> {
            frames
                .iter()
                .flatten()
                .copied()
                .filter(|p| p[2] > 0.08)
                .collect()
        };
        let (frames_exact, frames_detour) = (truth(&exact), truth(&detour));
        let (a, b) = (lifted(&frames_exact), lifted(&frames_detour));
        assert!(!a.is_empty() && !b.is_empty(), "{e}: no block was lifted");
        // How far the detour's carried block gets from anywhere the exact one went.
        let apart = b
            .iter()
            .map(|p| {
                a.iter()
                    .map(|q| (p[0] - q[0]).hypot(p[1] - q[1]))
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max);
        // A miss of 3-6 cm at the carry point; the block follows the hand.
        assert!(
            (0.02..0.08).contains(&apart),
            "{e}: the detour's block came {apart:.3} m from the exact path"
        );
        assert_tower(&frames_detour, e);
    }
}

/// Off-centre grasps: with `--grasp-offset-m` the lifted block sits off the TCP along the
/// fingers' free axis (the TCP's x) by up to 35 % of its edge and stays centred across
/// their closing axis (the TCP's y), and the expert still stacks it. Checked on the twin's
/// ground truth against the hand's pose from the recorded joint states, not on the
/// expert's plan.
#[test]
fn off_centre_grasps_hold_the_block_off_centre_and_still_stack() {
    let dir = tempfile::tempdir().unwrap();
    let exact = record(dir.path(), "exact", "stack1", 20, 3, &[]);
    let offset = record(
        dir.path(),
        "offset",
        "stack1",
        20,
        3,
        &["--grasp-offset-m", "0.015"],
    );
    let summary = std::fs::read_to_string(offset.join("summary.yaml")).unwrap();
    assert!(summary.contains("grasp_offset_m: 0.015"), "{summary}");
    let mut largest_m: f64 = 0.0;
    for e in ["episode_0000", "episode_0001", "episode_0002"] {
        let [free, across] = in_hand_offset_m(&exact, e);
        assert!(
            free.abs() < 0.004 && across.abs() < 0.003,
            "{e}: exact demos grasp centred, got {free:.4} m along, {across:.4} m across"
        );
        let [free, across] = in_hand_offset_m(&offset, e);
        assert!(
            free.abs() <= 0.35 * 0.04 + 0.003,
            "{e}: the grasp is {free:.4} m off-centre, more than 35 % of the 4 cm edge"
        );
        assert!(
            across.abs() < 0.003,
            "{e}: the fingers centre the block across their closing axis, got {across:.4} m"
        );
        largest_m = largest_m.max(free.abs());
        assert_tower(&block_positions(&offset.join(format!("{e}.sim.mcap"))), e);
    }
    assert!(
        largest_m > 0.005,
        "no grasp of the three was more than 5 mm off-centre ({largest_m:.4} m)"
    );
}

/// The carried block's median offset from the TCP while lifted (centre > 8 cm), in the
/// TCP frame: [along the fingers' free axis (x), across it (y)] [m]. The TCP comes from
/// the bag's /franka/joint_states through the FR3's kinematics, the block from the
/// ground truth at the nearest time.
fn in_hand_offset_m(recording: &Path, episode: &str) -> [f64; 2] {
    use tdp_msgs::sensor_msgs::msg::JointState;
    let reader = tdp_rosbag::BagReader::open(recording.join(episode)).unwrap();
    let arm: Vec<(u64, [f64; 7])> = reader
        .messages()
        .map(|m| m.unwrap())
        .filter(|m| m.topic.name == "/franka/joint_states")
        .map(|m| {
            let js: JointState = tdp_msgs::cdr::decode(&m.data).unwrap();
            (m.log_time_ns, std::array::from_fn(|j| js.position[j]))
        })
        .collect();
    let truth = tdp_rosbag::BagReader::open(recording.join(format!("{episode}.sim.mcap"))).unwrap();
    let mut free = Vec::new();
    let mut across = Vec::new();
    for m in truth.messages().map(|m| m.unwrap()) {
        if m.topic.name != "/sim/objects" {
            continue;
        }
        let tf: TFMessage = tdp_msgs::cdr::decode(&m.data).unwrap();
        let Some(block) = tf.transforms.iter().find(|t| t.child_frame_id == "block1") else {
            continue;
        };
        let p = &block.transform.translation;
        if p.z < 0.08 {
            continue;
        }
        let k = arm
            .partition_point(|(t, _)| *t < m.log_time_ns)
            .min(arm.len() - 1);
        let tcp = tdp_geometry::fr3::base_from_tcp(&arm[k].1);
        let d = tcp.rotation.inverse()
            * (nalgebra::Vector3::new(p.x, p.y, p.z) - tcp.translation.vector);
        free.push(d.x);
        across.push(d.y);
    }
    assert!(!free.is_empty(), "{episode}: the block was never lifted");
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    [median(&mut free), median(&mut across)]
}

/// The wrist camera's mount: behind a finger (every dataset before session 17), that
/// finger's light-grey side fills a fifth of the first wrist frame (the hand at the ready
/// pose, fingers open); between the fingers (the default now), only their dark tips show
/// at the edges. Checked on the rendered images and on the camera's pose in
/// `/tf_static`: 6 cm off the approach axis, on the hand's y (the fingers' closing axis)
/// or on its x.
#[test]
fn the_wrist_camera_sees_between_the_fingers_when_mounted_there() {
    use tdp_msgs::sensor_msgs::msg::Image;
    let dir = tempfile::tempdir().unwrap();
    for (mount, finger_in_view, axis) in [("behind_finger", true, 1), ("between_fingers", false, 0)]
    {
        let out = record(dir.path(), mount, "stack1", 3, 1, &["--wrist-mount", mount]);
        let summary = std::fs::read_to_string(out.join("summary.yaml")).unwrap();
        assert!(
            summary.contains(&format!("wrist_mount: {mount}")),
            "{summary}"
        );
        let reader = tdp_rosbag::BagReader::open(out.join("episode_0000")).unwrap();
        let mut first: Option<Image> = None;
        let mut tf: Option<TFMessage> = None;
        for m in reader.messages().map(|m| m.unwrap()) {
            match m.topic.name.as_str() {
                "/wrist_camera/wrist_camera/color/image_raw" if first.is_none() => {
                    first = Some(tdp_msgs::cdr::decode(&m.data).unwrap())
                }
                "/tf_static" => tf = Some(tdp_msgs::cdr::decode(&m.data).unwrap()),
                _ => {}
            }
        }
        let img = first.expect("a wrist frame");
        // The share of light, neutral grey pixels (the finger's side; the table is tan,
        // the blocks coloured, the fingertips and the housing dark grey).
        let grey = img
            .data
            .chunks_exact(3)
            .filter(|p| {
                let [r, g, b] = [p[0], p[1], p[2]].map(i32::from);
                (r - g).abs() < 12 && (g - b).abs() < 12 && r + g + b > 3 * 130
            })
            .count();
        let share = grey as f64 / (img.width * img.height) as f64;
        assert!(
            if finger_in_view {
                share > 0.1
            } else {
                share < 0.02
            },
            "{mount}: {share:.3} of the wrist view is the finger's light grey"
        );
        let tf = tf.expect("/tf_static");
        let wrist = tf
            .transforms
            .iter()
            .find(|t| t.child_frame_id == "wrist_camera_color_optical_frame")
            .expect("the wrist camera's frame");
        let p = &wrist.transform.translation;
        let xy = [p.x, p.y];
        assert!(
            (xy[axis].abs() - 0.06).abs() < 1e-6 && xy[1 - axis].abs() < 1e-6,
            "{mount}: the wrist camera at {xy:?} in {}",
            wrist.header.frame_id
        );
    }
}

/// The blocks' last positions form one tower of 4 cm blocks: each a block above the
/// one below, within 3 cm of the base sideways.
fn assert_tower(frames: &[Vec<[f64; 3]>], what: &str) {
    let mut blocks = frames
        .last()
        .expect("ground truth has /sim/objects")
        .clone();
    blocks.sort_by(|a, b| a[2].total_cmp(&b[2]));
    for (level, b) in blocks.iter().enumerate() {
        let expected_z = 0.02 + 0.04 * level as f64;
        assert!(
            (b[2] - expected_z).abs() < 0.01
                && (b[0] - blocks[0][0]).hypot(b[1] - blocks[0][1]) < 0.03,
            "{what}: level {level} block at {b:?}, the base at {:?}",
            blocks[0]
        );
    }
}

/// The stack4 expert builds its tower on seeds where it used to knock it over (seed 12:
/// the hand's housing, 11 cm along the fingers' axis, swept the three-block tower while
/// it grasped a block beside it; seed 16 likewise). Checked on the twin's ground truth:
/// five blocks one above the other, not on the expert's own success test.
#[test]
fn the_stack4_expert_builds_a_five_block_tower_beside_which_it_grasps() {
    let dir = tempfile::tempdir().unwrap();
    for seed in [12, 16] {
        let out = record(dir.path(), &seed.to_string(), "stack4", seed, 1, &[]);
        let truth = out.join("episode_0000.sim.mcap");
        assert!(truth.exists(), "seed {seed}: the expert failed (not kept)");
        let frames = block_positions(&truth);
        assert_eq!(frames.last().map(Vec::len), Some(5), "seed {seed}");
        assert_tower(&frames, &format!("stack4 seed {seed}"));
    }
}

/// The ground truth's `/sim/expert/path` is each sub-task's own path, written when the
/// sub-task starts: it starts where the gripper is (next to the block just grasped or
/// placed, as the executed paths the policy trains on do) and ends where a block lies
/// when that sub-task is over (the grasped block under the hand, the placed one on its
/// target), both against the twin's `/sim/objects`, not the expert's plan. (It used to be
/// the previous sub-task's path, written before the expert had planned the new one, and
/// started at the lift above the gripper.)
#[test]
fn each_recorded_expert_path_is_its_own_subtasks_from_the_gripper() {
    use tdp_msgs::geometry_msgs::msg::PoseArray;
    use tdp_msgs::std_msgs::msg::String as RosString;
    let dir = tempfile::tempdir().unwrap();
    let out = record(dir.path(), "bowl2", "bowl2", 0, 1, &[]);
    let reader = tdp_rosbag::BagReader::open(out.join("episode_0000.sim.mcap")).unwrap();
    let (mut paths, mut ends_s, mut objects) = (Vec::new(), Vec::new(), Vec::new());
    let seconds = |ns: u64| ns as f64 * 1e-9;
    for m in reader.messages().map(|m| m.unwrap()) {
        match m.topic.name.as_str() {
            "/sim/expert/path" => {
                let p: PoseArray = tdp_msgs::cdr::decode(&m.data).unwrap();
                let points: Vec<[f64; 3]> = p
                    .poses
                    .iter()
                    .map(|q| [q.position.x, q.position.y, q.position.z])
                    .collect();
                assert!(!points.is_empty(), "a path has waypoints");
                paths.push((seconds(m.log_time_ns), points));
            }
            "/sim/subtask_result" => {
                let r: RosString = tdp_msgs::cdr::decode(&m.data).unwrap();
                let v: Value = serde_json::from_str(&r.data).unwrap();
                assert_eq!(v["success"], true, "{v}");
                ends_s.push(seconds(m.log_time_ns));
            }
            "/sim/objects" => {
                let tf: TFMessage = tdp_msgs::cdr::decode(&m.data).unwrap();
                let xyz = tf.transforms.iter().map(|t| {
                    let p = &t.transform.translation;
                    [p.x, p.y, p.z]
                });
                objects.push((seconds(m.log_time_ns), xyz.collect::<Vec<_>>()));
            }
            _ => {}
        }
    }
    assert_eq!(paths.len(), 4, "one path per sub-task of bowl2");
    assert_eq!(ends_s.len(), 4);
    let objects_at = |t_s: f64| {
        &objects
            .iter()
            .find(|(t, _)| *t >= t_s)
            .unwrap_or_else(|| objects.last().unwrap())
            .1
    };
    let nearest_m = |p: &[f64; 3], at_s: f64, axes: usize| {
        objects_at(at_s)
            .iter()
            .map(|o| (0..axes).map(|a| (o[a] - p[a]).powi(2)).sum::<f64>().sqrt())
            .fold(f64::INFINITY, f64::min)
    };
    for (k, ((start_s, path), end_s)) in paths.iter().zip(&ends_s).enumerate() {
        let (first, last) = (path[0], path[path.len() - 1]);
        let end_m = nearest_m(&last, *end_s, 2);
        assert!(
            end_m < 0.03,
            "sub-task {k}: its path ends at {last:?}, {:.1} cm (sideways) from every object \
             when it is over ({:?})",
            end_m * 100.0,
            objects_at(*end_s)
        );
        if k > 0 {
            let start_m = nearest_m(&first, *start_s, 3);
            assert!(
                start_m < 0.05,
                "sub-task {k}: its path starts at {first:?}, {:.1} cm from every object, not \
                 at the gripper beside the block it just grasped or placed ({:?})",
                start_m * 100.0,
                objects_at(*start_s)
            );
        }
    }
}

/// `--variation distractors`: two more blocks stand in the scene, the expert stacks
/// around them without moving them (the twin's ground truth), and summary.yaml says so.
#[test]
fn distractor_blocks_stand_where_they_were_while_the_expert_stacks() {
    let dir = tempfile::tempdir().unwrap();
    let plain = record(dir.path(), "plain", "stack1", 11, 1, &[]);
    let distract = record(
        dir.path(),
        "distract",
        "stack1",
        11,
        1,
        &["--variation", "block-colour", "--variation", "distractors"],
    );
    let summary = std::fs::read_to_string(distract.join("summary.yaml")).unwrap();
    assert!(
        summary.contains("distractor_blocks: 2") && summary.contains("kept: 1"),
        "{summary}"
    );
    let without = block_positions(&plain.join("episode_0000.sim.mcap"));
    let with = block_positions(&distract.join("episode_0000.sim.mcap"));
    assert_eq!(without[0].len() + 2, with[0].len(), "two more blocks");
    let first = &with[0];
    for frame in &with {
        for (k, (p, q)) in frame.iter().zip(first).enumerate().skip(without[0].len()) {
            let moved =
                ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
            assert!(moved < 0.01, "distractor {k} moved {moved} m");
        }
    }
}

#[test]
fn more_distractors_than_free_colours_are_refused() {
    // stack4's five blocks leave one of the six palette colours.
    let out = tdp(&[
        "sim",
        "record",
        "--task",
        "stack4",
        "--variation",
        "distractors",
        "--episodes",
        "1",
        "--out",
        "/tmp/never",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("variations.distractor_blocks"), "{err}");
    assert!(!Path::new("/tmp/never").exists());
}
