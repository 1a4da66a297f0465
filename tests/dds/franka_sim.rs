//! franka_sim between real processes: the twin publishes the drivers' topics over DDS,
//! a JointTrajectory published by another process moves the arm there, and a bad one is
//! rejected with the arm holding. Runs inside netns-run.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().and_then(Path::parent).unwrap().join(name);
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --workspace` first",
        path.display()
    );
    path
}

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
    let mut sim = Command::new(bin("franka_sim"))
        .env("ROS_DOMAIN_ID", DOMAIN)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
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
        .args(["-INT", &sim.id().to_string()])
        .status();
    let status = sim.wait().unwrap();
    let mut log = String::new();
    use std::io::Read;
    sim.stderr.take().unwrap().read_to_string(&mut log).unwrap();
    assert!(
        log.contains("rejected trajectory") && log.contains("joint_names"),
        "the rejection is logged: {log}"
    );
    assert!(
        status.success() || status.code().is_none(),
        "clean shutdown: {status:?}\n{log}"
    );
}
