//! The whole loop on real DDS: franka_sim (the twin) → camera_ingest → tdp_policy, with
//! vlm_planner in oracle mode relaying the twin's sub-task and voxel trajectory, and a
//! checkpoint trained on twin demos ([`common::twin_checkpoint`]). `tdp bag record`
//! records what the controller got; the test then reads the bag: the arm went to the
//! cube, the gripper closed there, and no command broke a safety rule.
//!
//! The checkpoint memorises its few demos, so the episode uses a seed it was trained on
//! and chunks are sampled deterministically (`sampling.noise_scale: 0`): this tests the
//! deployed pipeline end to end, not generalisation.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{bin, read_topic, read_topic_at, repo_root, KillOnDrop};
use franka_sim::config::SimConfig;
use franka_sim::tasks::Episode;
use nalgebra::Point3;
use tdp_msgs::sensor_msgs::msg::JointState;
use tdp_msgs::std_msgs::msg::String as RosString;
use tdp_msgs::tdp_msgs::msg::ActionChunk;
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_policy::command::{audit, seam, Sent};
use tdp_policy::inputs::{arm_positions, stamp_ns, JointMap};

const DOMAIN: &str = "65";
/// Sim seconds of the episode (the demos pick within ~8 s of the start).
const EPISODE_S: u64 = 40;

const TOPICS: [&str; 7] = [
    "/fr3_arm_controller/joint_trajectory",
    "/franka/joint_states",
    "/franka_gripper/joint_states",
    "/tdp/action_chunk",
    "/tdp/policy/status",
    "/tdp/voxel_trajectory",
    "/sim/subtask_result",
];

fn spawn(name: &str, args: &[&str], log_dir: &Path) -> KillOnDrop {
    let log = std::fs::File::create(log_dir.join(format!("{name}.log"))).unwrap();
    KillOnDrop(
        Command::new(bin(name))
            .args(args)
            .env("ROS_DOMAIN_ID", DOMAIN)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap(),
    )
}

fn logs(dir: &Path) -> String {
    ["franka_sim", "camera_ingest", "vlm_planner", "tdp_policy"]
        .iter()
        .map(|n| {
            let text = std::fs::read_to_string(dir.join(format!("{n}.log"))).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(15).collect();
            format!(
                "--- {n} (last lines) ---\n{}",
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn the_policy_drives_the_twin_to_the_cube_and_grasps_it_safely() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "run inside ../shared/tools/netns-run (test.sh does)"
    );
    let ckpt = common::twin_checkpoint::twin_checkpoint();
    let seed = ckpt.seeds[0];
    let root = repo_root();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let planner_cfg = dir.join("vlm_planner_oracle.yaml");
    let text = std::fs::read_to_string(root.join("config/vlm_planner.yaml")).unwrap();
    assert!(text.contains("\nmode: vlm"));
    std::fs::write(&planner_cfg, text.replace("\nmode: vlm", "\nmode: oracle")).unwrap();
    // camera_ingest makes the policy images at the size the checkpoint was trained on.
    let trained = tdp_model::TdpConfig::load(&ckpt.run.join("config.yaml")).unwrap();
    let size = trained.dataset.policy_image;
    let ingest_cfg = dir.join("camera_ingest.yaml");
    let text = std::fs::read_to_string(root.join("config/camera_ingest.yaml")).unwrap();
    let shipped = "policy_image:\n  width_px: 96\n  height_px: 96\n";
    assert!(
        text.contains(shipped),
        "config/camera_ingest.yaml's policy_image moved"
    );
    let patched = format!(
        "policy_image:\n  width_px: {}\n  height_px: {}\n",
        size.width_px, size.height_px
    );
    std::fs::write(&ingest_cfg, text.replace(shipped, &patched)).unwrap();
    let bag = dir.join("closed_loop");

    let seed_arg = seed.to_string();
    let _sim = spawn(
        "franka_sim",
        &["--task", ckpt.task, "--seed", &seed_arg],
        dir,
    );
    let _ingest = spawn(
        "camera_ingest",
        &["--config", ingest_cfg.to_str().unwrap()],
        dir,
    );
    let _planner = spawn(
        "vlm_planner",
        &["--config", planner_cfg.to_str().unwrap()],
        dir,
    );
    let recorder = {
        let mut args = vec!["bag", "record", bag.to_str().unwrap(), "--duration"];
        let d = EPISODE_S.to_string();
        args.push(&d);
        args.push("--topics");
        args.extend(TOPICS);
        let out = std::fs::File::create(dir.join("record.log")).unwrap();
        KillOnDrop(
            Command::new(bin("tdp"))
                .args(&args)
                .env("ROS_DOMAIN_ID", DOMAIN)
                .stdout(Stdio::null())
                .stderr(out)
                .spawn()
                .unwrap(),
        )
    };
    let sim_cfg = root.join("config/tdp_policy_sim.yaml");
    // Deterministic DDIM (every chunk from zero noise): the few-demo checkpoint has
    // memorised its demos, and sampling its noisy distribution makes it switch modes.
    let noise = "sampling.noise_scale:=0".to_string();
    let _policy = spawn(
        "tdp_policy",
        &[
            "--config",
            sim_cfg.to_str().unwrap(),
            "--checkpoint",
            ckpt.run.to_str().unwrap(),
            "-p",
            &noise,
        ],
        dir,
    );
    let mut recorder = recorder;
    let deadline = std::time::Instant::now() + Duration::from_secs(EPISODE_S + 60);
    while recorder.0.try_wait().unwrap().is_none() {
        assert!(
            std::time::Instant::now() < deadline,
            "the recorder did not stop\n{}",
            logs(dir)
        );
        std::thread::sleep(Duration::from_millis(200));
    }

    // What the controller got, and the arm and hand as the drivers reported them.
    // Commands and arm states by their publishers' clocks (the recorder may fall behind
    // for a moment, its log times with it).
    let published = |m: &tdp_rosbag::BagMessage| m.publish_time_ns;
    let trajectories: Vec<(u64, JointTrajectory)> = read_topic_at(&bag, TOPICS[0], published);
    let arm: Vec<(u64, JointState)> = read_topic_at(&bag, TOPICS[1], published);
    let hand: Vec<(u64, JointState)> = read_topic(&bag, TOPICS[2]);
    let chunks: Vec<(u64, ActionChunk)> = read_topic(&bag, TOPICS[3]);
    let status: Vec<(u64, RosString)> = read_topic(&bag, TOPICS[4]);
    let last_status = status.last().map(|s| s.1.data.clone()).unwrap_or_default();
    let context = format!("last status: {last_status}\n{}", logs(dir));
    assert!(
        trajectories.len() >= 5,
        "{} trajectories\n{context}",
        trajectories.len()
    );
    assert!(
        chunks.iter().all(|(_, c)| c.conditioned_on != "none"),
        "TDP chunks name their trajectory"
    );

    // Safety, from the outside: each command against the arm as it was when it was sent
    // (publish times are wall clock, stamps sim time: map through the joint state
    // published nearest in wall time).
    let limits = tdp_policy::PolicyNodeConfig::embedded()
        .validate()
        .unwrap()
        .limits;
    let names: Vec<String> = (1..=7).map(|j| format!("fr3_joint{j}")).collect();
    let mut map = JointMap::new(&names);
    let arm_q: Vec<(u64, i64, [f64; 7])> = arm
        .iter()
        .map(|(log, m)| {
            (
                *log,
                stamp_ns(&m.header.stamp),
                arm_positions(&mut map, m, 0.05).unwrap(),
            )
        })
        .collect();
    let at_log = |log: u64| {
        let i = arm_q
            .partition_point(|(l, _, _)| *l < log)
            .min(arm_q.len() - 1);
        arm_q[i]
    };
    for (log, t) in &trajectories {
        let (_, sim_ns, q) = at_log(*log);
        let bad = audit(t, sim_ns, Some(&q), &limits, 100_000_000);
        assert!(
            bad.is_empty(),
            "command at {sim_ns} ns broke the rules: {bad:?}\n{context}"
        );
    }

    // The hand-over seams: each chunk's first point against the running one's spline.
    let sent: Vec<Sent> = trajectories
        .iter()
        .filter_map(|(_, t)| Sent::from_trajectory(t))
        .collect();
    let mut seams: Vec<(f64, f64)> = sent.windows(2).map(|w| seam(&w[0], &w[1])).collect();
    seams.sort_by(|a, b| a.0.total_cmp(&b.0));
    if let (Some(median), Some(max)) = (seams.get(seams.len() / 2), seams.last()) {
        println!(
            "seams over {} hand-overs: position median {:.4} rad, max {:.4} rad; velocity at the max {:.3} rad/s",
            seams.len(),
            median.0,
            max.0,
            max.1
        );
    }

    // The task: the cube to pick, and the TCP's distance to it over the episode.
    let sim = SimConfig::load(None).unwrap();
    let episode = Episode::generate(sim.task_kind().unwrap(), seed, &sim.variations);
    let cube = Point3::from(episode.objects[1].position_m);
    let tcp = |q: &[f64; 7]| Point3::from(tdp_geometry::fr3::base_from_tcp(q).translation.vector);
    let distance: Vec<(i64, f64)> = arm_q
        .iter()
        .step_by(20)
        .map(|(_, t, q)| (*t, (tcp(q) - cube).norm()))
        .collect();
    let start = distance[0].1;
    let (closest_t, closest) = distance
        .iter()
        .copied()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    println!(
        "TCP to cube: {start:.3} m at the start, {closest:.3} m closest; {} chunks sent",
        trajectories.len()
    );
    assert!(
        start - closest > 0.1,
        "the arm did not approach the cube ({start:.3} -> {closest:.3} m)\n{context}"
    );
    assert!(
        closest < 0.05,
        "the TCP came no closer than {closest:.3} m to the cube\n{context}"
    );

    // What the policy predicted for the hand: the narrowest width of any chunk.
    let narrowest = chunks
        .iter()
        .flat_map(|(_, c)| c.positions.chunks(8).map(|row| row[7]).collect::<Vec<_>>())
        .fold(f64::INFINITY, f64::min);
    println!("narrowest predicted gripper width: {narrowest:.4} m");

    // The hand closed while the TCP was at the cube.
    let width = |m: &JointState| m.position.iter().sum::<f64>();
    let closed = hand
        .iter()
        .find(|(_, m)| width(m) < 0.07 && stamp_ns(&m.header.stamp) >= distance[0].0);
    let (_, closed) = closed.unwrap_or_else(|| panic!("the gripper never closed\n{context}"));
    let t_closed = stamp_ns(&closed.header.stamp);
    let near = distance
        .iter()
        .min_by_key(|(t, _)| (t - t_closed).abs())
        .unwrap()
        .1;
    println!(
        "gripper closing at sim {:.2} s with the TCP {near:.3} m from the cube (closest at {:.2} s)",
        t_closed as f64 * 1e-9,
        closest_t as f64 * 1e-9
    );
    assert!(
        near < 0.05,
        "the gripper closed {near:.3} m away from the cube\n{context}"
    );
    let results: Vec<(u64, RosString)> = read_topic(&bag, TOPICS[6]);
    for (_, r) in &results {
        println!("sub-task result: {}", r.data);
    }
}
