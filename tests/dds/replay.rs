//! `tdp replay` (what launch_scripts/replay.sh runs) on a twin-recorded demo with the
//! cached twin checkpoint: camera_ingest, vlm_planner (oracle, from the episode's
//! sidecar) and tdp_policy in preview, as separate processes over DDS.
//!
//! Checked from outside the code under test: Cyclone DDS lists every writer on the
//! domain while the replay runs (none on the arm controller's topic, none on the
//! gripper's action goals: nothing in the replay could move a robot; the preview topic is
//! there, so the listing saw the policy); an independent MCAP reader (rosbags) counts the
//! preview bag's topics against the summary; the plan's sub-tasks are the twin's own.

mod common;

use std::collections::BTreeSet;
use std::process::Command;
use std::time::Duration;

use common::{bin, python, read_topic, repo_root, Running};
use tdp_msgs::tdp_msgs::msg::SubTask;

const DOMAIN: &str = "73";

#[test]
fn a_replayed_recording_is_previewed_and_commands_nothing() {
    let ckpt = common::twin_checkpoint::twin_checkpoint();
    let bag = ckpt.demos.join("episode_0000");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("replay");

    let mut watcher = Command::new(python());
    watcher
        .arg(repo_root().join("tests/peers/cyclone_peer.py"))
        .args(["writers", "--seconds", "600"])
        .env("ROS_DOMAIN_ID", DOMAIN);
    let watcher = Running::spawn(watcher);
    watcher.wait_for("READY", Duration::from_secs(30));
    let replay = Command::new(bin("tdp"))
        .arg("replay")
        .arg(&bag)
        .arg("--checkpoint")
        .arg(&ckpt.run)
        .arg("--out")
        .arg(&out)
        .args(["--domain", DOMAIN])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&replay.stdout);
    let stderr = String::from_utf8_lossy(&replay.stderr);
    assert!(
        replay.status.success(),
        "tdp replay failed:\n{stdout}\n{stderr}"
    );
    assert!(stdout.contains("## tdp replay:"), "{stdout}");
    watcher.interrupt();
    let (_, listing, _) = watcher.finish(Duration::from_secs(20));
    let writers: BTreeSet<String> = listing
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["topic"].to_string())
        .collect();
    assert!(
        writers.contains("\"rt/tdp/policy/preview/joint_trajectory\""),
        "the listing saw the policy's writers: {writers:?}"
    );
    let moving: Vec<&String> = writers
        .iter()
        // The arm controller's topic; the gripper's action requests (send_goal, cancel).
        .filter(|t| t.contains("fr3_arm_controller/") || t.starts_with("\"rq/franka_gripper/"))
        .collect();
    assert!(
        moving.is_empty(),
        "writers that command a robot: {moving:?}"
    );

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    // 10.6 s of 30 Hz front frames: nearly all answered, a chunk every 0.7 s.
    assert!(summary["images"].as_u64().unwrap() >= 250, "{summary}");
    assert!(
        summary["chunks_computed"].as_u64().unwrap() >= 8,
        "{summary}"
    );
    assert!(summary["would_send"].as_u64().unwrap() >= 1, "{summary}");
    assert!(summary["chunk_ms_p50"].as_f64().unwrap() > 0.0);
    let twin: Vec<String> = read_topic::<SubTask>(&bag.with_extension("sim.mcap"), "/sim/subtask")
        .into_iter()
        .map(|(_, s)| s.description)
        .collect();
    assert_eq!(summary["subtasks"], serde_json::json!(twin));

    let info = Command::new(python())
        .arg(repo_root().join("tests/peers/bag_dump.py"))
        .args(["--reader", "rosbags", "--info"])
        .arg(out.join("preview"))
        .output()
        .unwrap();
    assert!(
        info.status.success(),
        "{}",
        String::from_utf8_lossy(&info.stderr)
    );
    let info: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    for (topic, n) in summary["recorded"].as_object().unwrap() {
        assert_eq!(info["topics"][topic]["count"], *n, "{topic}");
    }
    assert_eq!(
        info["topics"]["/tdp/policy/preview/joint_trajectory"]["count"],
        summary["would_send"]
    );
    assert!(info["topics"]
        .as_object()
        .unwrap()
        .keys()
        .all(|t| !t.contains("fr3_arm_controller")));
}
