//! franka_sim between real processes: the twin publishes the drivers' topics over DDS,
//! a JointTrajectory published by another process moves the arm there, and a bad one is
//! rejected with the arm holding. Runs inside netns-run.

use std::process::{Command, Output, Stdio};
use std::time::Duration;

mod common;
use common::{bin, KillOnDrop};

const DOMAIN: &str = "61";

fn tdp(args: &[&str]) -> Output {
    Command::new(bin("tdp"))
        .args(args)
        .env("ROS_DOMAIN_ID", DOMAIN)
        .output()
        .unwrap()
}

/// The newest arm joint positions, via `tdp topic echo` (a separate process).
fn joint_positions() -> Vec<f64> {
    let out = tdp(&[
        "topic",
        "echo",
        "/franka/joint_states",
        "--count",
        "1",
        "--json",
        "--wait",
        "20",
    ]);
    assert!(
        out.status.success(),
        "echo failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8_lossy(&out.stdout)
        .lines()
        .next()
        .unwrap_or_default()
        .to_string();
    let v: serde_json::Value =
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}"));
    let v = v.get("value").unwrap_or(&v);
    assert_eq!(v["name"][0].as_str(), Some("fr3_joint1"));
    v["position"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn trajectory(names: &str, q: &[f64; 7]) -> String {
    let q: Vec<String> = q.iter().map(|v| format!("{v}")).collect();
    format!(
        "{{joint_names: {names}, points: [{{positions: [{}], velocities: [0, 0, 0, 0, 0, 0, 0], time_from_start: {{sec: 1, nanosec: 0}}}}]}}",
        q.join(", ")
    )
}

#[test]
fn a_trajectory_from_another_process_moves_the_arm() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "run inside ../shared/tools/netns-run (test.sh does)"
    );
    let mut sim = KillOnDrop(
        Command::new(bin("franka_sim"))
            .env("ROS_DOMAIN_ID", DOMAIN)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let start = joint_positions();
    let ready = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
    for (a, b) in start.iter().zip(ready) {
        assert!((a - b).abs() < 0.02, "starts at the ready pose: {start:?}");
    }
    let names =
        "[fr3_joint1, fr3_joint2, fr3_joint3, fr3_joint4, fr3_joint5, fr3_joint6, fr3_joint7]";
    let target = [0.3, -0.5, 0.1, -2.0, 0.1, 1.6, 0.6];
    let out = tdp(&[
        "topic",
        "pub",
        "/fr3_arm_controller/joint_trajectory",
        "trajectory_msgs/msg/JointTrajectory",
        &trajectory(names, &target),
        "--once",
        "--wait",
        "20",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::thread::sleep(Duration::from_secs(3));
    let reached = joint_positions();
    for (j, (a, b)) in reached.iter().zip(target).enumerate() {
        assert!(
            (a - b).abs() < 0.01,
            "joint {j}: {a} vs target {b} ({reached:?})"
        );
    }
    // Wrong joint names: rejected like ros2_controllers does; the arm holds.
    let wrong = "[panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]";
    let out = tdp(&[
        "topic",
        "pub",
        "/fr3_arm_controller/joint_trajectory",
        "trajectory_msgs/msg/JointTrajectory",
        &trajectory(wrong, &ready),
        "--once",
        "--wait",
        "20",
    ]);
    assert!(out.status.success());
    std::thread::sleep(Duration::from_secs(2));
    let held = joint_positions();
    for (a, b) in held.iter().zip(target) {
        assert!(
            (a - b).abs() < 0.01,
            "the arm holds after a rejected trajectory: {held:?}"
        );
    }
    let _ = Command::new("kill")
        .args(["-INT", &sim.0.id().to_string()])
        .status();
    let status = sim.0.wait().unwrap();
    let mut log = String::new();
    use std::io::Read;
    sim.0
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut log)
        .unwrap();
    assert!(
        log.contains("rejected trajectory") && log.contains("joint_names"),
        "the rejection is logged: {log}"
    );
    assert!(
        status.success() || status.code().is_none(),
        "clean shutdown: {status:?}\n{log}"
    );
}

/// The arm driven over DDS above a cube and down to it, a `grasp` goal sent to
/// `/franka_gripper/grasp` as franka_ros2 users send it, then lifted: the result is
/// success and the cube comes up with the hand (ground truth on `/sim/objects`).
#[test]
fn a_grasp_action_over_dds_holds_a_cube() {
    use franka_sim::expert::{solve_ik, top_down_pose};
    use franka_sim::tasks::{Episode, TaskKind, Variations};
    use ros2_client::ActionTypeName;
    use tdp_msgs::franka_msgs::action::{
        GraspFeedback, GraspGoal, GraspResult, MoveGoal, MoveResult,
    };
    use tdp_msgs::franka_msgs::msg::GraspEpsilon;
    use tdp_msgs::tf2_msgs::msg::TFMessage;
    use tdp_msgs::trajectory_msgs::msg::{JointTrajectory, JointTrajectoryPoint};

    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "run inside ../shared/tools/netns-run (test.sh does)"
    );
    let domain = "62";
    let _sim = KillOnDrop(
        Command::new(bin("franka_sim"))
            .args(["--task", "stack1", "--seed", "5"])
            .env("ROS_DOMAIN_ID", domain)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // The scene is the seed's: the cube to pick is block1.
    let episode = Episode::generate(TaskKind::Stack(1), 5, &Variations::default());
    let cube = episode.objects[1].position_m;
    let yaw = {
        let quarter = std::f64::consts::FRAC_PI_2;
        let y = episode.objects[1].yaw_rad;
        y - (y / quarter).round() * quarter
    };
    let ready = tdp_geometry::fr3::READY_POSE_RAD;
    let (above, _) = solve_ik(
        &top_down_pose(nalgebra::Vector3::new(cube[0], cube[1], cube[2] + 0.1), yaw),
        &ready,
    );
    let (at, _) = solve_ik(
        &top_down_pose(
            nalgebra::Vector3::new(cube[0], cube[1], cube[2] - 0.005),
            yaw,
        ),
        &above,
    );

    let runtime = common::runtime();
    runtime.block_on(async {
        let settings = common::node_settings("grasp_test", domain.parse().unwrap());
        let mut rt = tdp_node::NodeRuntime::start(settings).unwrap();
        let reliable = tdp_rosbag::QosProfile::ros_default();
        let trajectories = rt
            .publisher::<JointTrajectory>("/fr3_arm_controller/joint_trajectory", reliable)
            .unwrap();
        let objects = rt
            .subscription::<TFMessage>("/sim/objects", reliable)
            .unwrap();
        let grasp = rt
            .action_client::<GraspGoal, GraspResult, GraspFeedback>(
                "/franka_gripper/grasp",
                &ActionTypeName::new("franka_msgs", "Grasp"),
            )
            .unwrap();
        let moves = rt
            .action_client::<MoveGoal, MoveResult, GraspFeedback>(
                "/franka_gripper/move",
                &ActionTypeName::new("franka_msgs", "Move"),
            )
            .unwrap();
        let names: Vec<String> = (1..=7).map(|j| format!("fr3_joint{j}")).collect();
        let point = |q: &[f64; 7], t: i32| JointTrajectoryPoint {
            positions: q.to_vec(),
            velocities: vec![0.0; 7],
            time_from_start: tdp_msgs::builtin_interfaces::msg::Duration { sec: t, nanosec: 0 },
            ..Default::default()
        };
        // Wait for the twin to subscribe, then go above the cube and down to it.
        rt.wait_for_writers("/sim/objects", Duration::from_secs(30))
            .await;
        tokio::time::sleep(Duration::from_secs(1)).await;
        let down = JointTrajectory {
            joint_names: names.clone(),
            points: vec![point(&above, 2), point(&at, 4)],
            ..Default::default()
        };
        trajectories.async_publish(down).await.unwrap();
        tokio::time::sleep(Duration::from_millis(4500)).await;

        // A goal outside the hand's range is aborted with an error result.
        let (id, response) = tokio::time::timeout(
            Duration::from_secs(20),
            moves.async_send_goal(MoveGoal {
                width: 0.1,
                speed: 0.1,
            }),
        )
        .await
        .expect("move goal answered")
        .unwrap();
        assert!(response.accepted);
        let (_, result) =
            tokio::time::timeout(Duration::from_secs(20), moves.async_request_result(id))
                .await
                .unwrap()
                .unwrap();
        assert!(
            !result.success && result.error.contains("outside"),
            "{result:?}"
        );

        let goal = GraspGoal {
            width: 0.04,
            epsilon: GraspEpsilon {
                inner: 0.01,
                outer: 0.01,
            },
            speed: 0.1,
            force: 20.0,
        };
        let (id, response) =
            tokio::time::timeout(Duration::from_secs(20), grasp.async_send_goal(goal))
                .await
                .expect("grasp answered")
                .unwrap();
        assert!(response.accepted);
        let (_, result) =
            tokio::time::timeout(Duration::from_secs(20), grasp.async_request_result(id))
                .await
                .unwrap()
                .unwrap();
        assert!(result.success, "grasp failed: {}", result.error);

        // Lift: the cube must come up with the hand.
        let up = JointTrajectory {
            joint_names: names.clone(),
            points: vec![point(&above, 2)],
            ..Default::default()
        };
        trajectories.async_publish(up).await.unwrap();
        tokio::time::sleep(Duration::from_millis(2500)).await;
        // The reader queues from the start: read for a second and keep the newest pose.
        let mut z = None;
        let until = tokio::time::Instant::now() + Duration::from_secs(1);
        while let Ok(Ok((msg, _))) = tokio::time::timeout_at(until, objects.async_take()).await {
            z = msg
                .transforms
                .iter()
                .find(|t| t.child_frame_id == "block1")
                .map(|t| t.transform.translation.z);
        }
        let z = z.expect("/sim/objects arrives");
        assert!(
            z > cube[2] + 0.07,
            "the cube stays in the hand when lifting: z = {z}"
        );
        drop((trajectories, objects, grasp, moves));
        rt.close().await;
    });
}
