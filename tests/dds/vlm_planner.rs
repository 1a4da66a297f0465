//! vlm_planner between real processes: a bag with an instruction, a top-down view, arm
//! and gripper joint states is played in; the node asks a local scripted Chat
//! Completions server; its plan, sub-tasks, trajectories and status are recorded and
//! checked. Runs inside netns-run.

use std::path::Path;
use std::process::Command;

use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::{Header, String as RosString};
use tdp_msgs::tdp_msgs::msg::{SubTask, TaskPlan, VoxelTrajectory};
use tdp_rosbag::{BagWriter, QosProfile, WriterOptions};
use vlm_planner::scripted::{planner_script, request_text, Reply, ScriptedServer};

mod common;
use common::{bin, Running};

const READY: [f64; 7] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// When the input bag starts [ns since the epoch].
const BAG_START_NS: i64 = 1_700_000_000_000_000_000;

/// 9 s: instruction at 1 s; the gripper closes at 4 s and opens at 7 s; at 8 s an
/// instruction the server refuses (HTTP 401).
fn write_input_bag(path: &Path) {
    let mut bag = BagWriter::create(path, &WriterOptions::default()).unwrap();
    let latched = QosProfile {
        durability: tdp_rosbag::Durability::TransientLocal,
        depth: 1,
        ..QosProfile::ros_default()
    };
    let sensor = QosProfile::sensor_data();
    let topdown = bag
        .add_typed_topic::<Image>("/tdp/topdown/image", &[latched])
        .unwrap();
    let height = bag
        .add_typed_topic::<Image>("/tdp/topdown/height", &[latched])
        .unwrap();
    let front = bag
        .add_typed_topic::<Image>("/camera/camera/color/image_raw", &[sensor])
        .unwrap();
    let arm = bag
        .add_typed_topic::<JointState>("/franka/joint_states", &[sensor])
        .unwrap();
    let gripper = bag
        .add_typed_topic::<JointState>("/franka_gripper/joint_states", &[sensor])
        .unwrap();
    let instruction = bag
        .add_typed_topic::<RosString>("/tdp/instruction", &[QosProfile::ros_default()])
        .unwrap();
    let t0 = BAG_START_NS as u64;
    let at = |s: f64| t0 + (s * 1e9) as u64;
    let header = |s: f64| Header {
        stamp: tdp_msgs::builtin_interfaces::msg::Time {
            sec: (at(s) / 1_000_000_000) as i32,
            nanosec: (at(s) % 1_000_000_000) as u32,
        },
        frame_id: String::new(),
    };
    let rgb = |w: u32, h: u32, s: f64| Image {
        header: header(s),
        width: w,
        height: h,
        encoding: "rgb8".into(),
        step: w * 3,
        data: (0..w * h * 3).map(|i| (i % 251) as u8).collect(),
        ..Image::default()
    };
    bag.write_message(topdown, at(0.0), &rgb(300, 300, 0.0))
        .unwrap();
    bag.write_message(
        height,
        at(0.0),
        &Image {
            header: header(0.0),
            width: 300,
            height: 300,
            encoding: "32FC1".into(),
            step: 1200,
            data: vec![0; 300 * 300 * 4],
            ..Image::default()
        },
    )
    .unwrap();
    let mut s = 0.0;
    while s < 9.0 {
        if (s * 100.0f64).round() as i64 % 50 == 0 {
            bag.write_message(front, at(s), &rgb(320, 240, s)).unwrap();
        }
        if (s * 100.0f64).round() as i64 % 10 == 0 {
            bag.write_message(
                arm,
                at(s),
                &JointState {
                    header: header(s),
                    name: (1..=7).map(|n| format!("fr3_joint{n}")).collect(),
                    position: READY.to_vec(),
                    ..JointState::default()
                },
            )
            .unwrap();
        }
        let width = match s {
            s if s < 4.0 => 0.08,
            s if s < 4.3 => 0.08 - (s - 4.0) / 0.3 * 0.04,
            s if s < 7.0 => 0.04,
            s if s < 7.3 => 0.04 + (s - 7.0) / 0.3 * 0.04,
            _ => 0.08,
        };
        bag.write_message(
            gripper,
            at(s),
            &JointState {
                header: header(s),
                name: vec!["fr3_finger_joint1".into(), "fr3_finger_joint2".into()],
                position: vec![width / 2.0, width / 2.0],
                ..JointState::default()
            },
        )
        .unwrap();
        for (when, text) in [
            (1.0, "put the red block on the target"),
            (8.0, "please fail"),
        ] {
            if (s - when).abs() < 1e-9 {
                bag.write_message(instruction, at(s), &RosString { data: text.into() })
                    .unwrap();
            }
        }
        s = ((s + 0.02) * 100.0f64).round() / 100.0;
    }
    bag.finish().unwrap();
}

fn read<T: tdp_msgs::RosMessage>(bag: &Path, topic: &str) -> Vec<T> {
    common::read_topic(bag, topic)
        .into_iter()
        .map(|(_, m)| m)
        .collect()
}

#[test]
fn the_node_plans_and_advances_through_sub_tasks_on_gripper_events() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "run inside ../shared/tools/netns-run"
    );
    let domain = "37";
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input.mcap");
    write_input_bag(&input);
    let server = ScriptedServer::start(|n, r| {
        if request_text(r).contains("please fail") {
            Reply::error(401, "invalid_api_key", "Incorrect API key provided")
        } else {
            planner_script(n, r)
        }
    })
    .unwrap();
    let config = dir.path().join("vlm_planner.yaml");
    let text = include_str!("../../config/vlm_planner.yaml")
        .replace("http://localhost:8000/v1", &server.base_url())
        .replace("timeout_s: 60.0", "timeout_s: 5.0");
    std::fs::write(&config, text).unwrap();
    let out = dir.path().join("planner.mcap");

    let mut planner = Command::new(bin("vlm_planner"));
    planner
        .env("ROS_DOMAIN_ID", domain)
        .env_remove("OPENAI_API_KEY")
        .arg("--config")
        .arg(&config)
        // The bag's time, as the twin's: the plan is stamped on the node's ROS clock.
        .args(["-p", "node.use_sim_time:=true"]);
    let planner = Running::spawn(planner);
    let recorder = common::record(
        domain,
        &out,
        &[
            "/tdp/plan",
            "/tdp/subtask",
            "/tdp/voxel_trajectory",
            "/tdp/planner/status",
        ],
        40,
    );
    let err = common::play_through(
        planner,
        recorder,
        domain,
        &input,
        &[
            "--wait-for-subscribers",
            "10",
            "--delay",
            "1",
            "--clock",
            "100",
        ],
    );

    assert_eq!(
        server.received().len(),
        4,
        "decomposition + 2 trajectories, then one refused request (401 is not retried)\n{err}"
    );
    let plans: Vec<TaskPlan> = read(&out, "/tdp/plan");
    assert_eq!(
        plans.len(),
        1,
        "the refused instruction publishes no plan\n{err}"
    );
    assert_eq!(plans[0].subtasks.len(), 2);
    // Under use_sim_time the plan carries /clock's time (the bag's, 2023), not the system
    // clock's.
    let stamp_ns = plans[0].header.stamp.to_ns();
    assert!(
        (BAG_START_NS..BAG_START_NS + 10_000_000_000).contains(&stamp_ns),
        "plan stamped {stamp_ns}, the bag's time is {BAG_START_NS} + 9 s\n{err}"
    );
    assert_eq!(plans[0].source, "vlm");
    let subtasks: Vec<SubTask> = read(&out, "/tdp/subtask");
    let indices: Vec<u32> = subtasks.iter().map(|s| s.index).collect();
    assert_eq!(indices, [0, 1], "{err}");
    assert_eq!(subtasks[1].ends_with_gripper, "open");
    let trajectories: Vec<VoxelTrajectory> = read(&out, "/tdp/voxel_trajectory");
    assert_eq!(trajectories.len(), 2);
    for (k, t) in trajectories.iter().enumerate() {
        assert_eq!(t.subtask_index as usize, k);
        assert_eq!(t.plan_id, plans[0].plan_id);
        assert_eq!(t.header.frame_id, "fr3_link0");
        assert_eq!(t.voxels.len(), 216);
        assert!(!t.waypoints.is_empty());
    }
    // The arm never moves in this bag: both paths start at its voxel, from the newest
    // joint states; the first ends at the grasp goal the script walks to.
    assert_eq!(
        trajectories[1].waypoints.first(),
        trajectories[0].waypoints.first()
    );
    assert_ne!(trajectories[0].waypoints, trajectories[1].waypoints);
    let states: Vec<String> = read::<RosString>(&out, "/tdp/planner/status")
        .into_iter()
        .map(|s| {
            let v: serde_json::Value = serde_json::from_str(&s.data).unwrap();
            v["state"].as_str().unwrap().to_string()
        })
        .collect();
    // The plan completed; the next instruction failed visibly, and the node stayed up
    // (it exited cleanly on SIGINT above).
    let complete = states.iter().position(|s| s == "complete");
    assert!(complete.is_some(), "{states:?}\n{err}");
    assert_eq!(
        states.last().map(String::as_str),
        Some("failed"),
        "{states:?}"
    );
    assert!(states[..complete.unwrap()].contains(&"executing".to_string()));
    assert!(
        err.contains("401"),
        "the failure is logged with its cause: {err}"
    );
}
