//! `tdp sim record` as a user runs it: expert demos in the MuJoCo twin become bags whose
//! topics, types, encodings and rates are the real drivers' (checked with `tdp bag info`
//! and `tdp bag echo`, the commands a user would check them with).

mod common;

use common::*;
use serde_json::Value;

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
