//! `tdp bench policy-node`: the deployed `tdp_policy` process over loopback DDS, fed by
//! this process as camera_ingest and the robot would feed it (images of the checkpoint's
//! policy image size from both cameras at 30 Hz, joint states at 1 kHz, gripper at
//! 15 Hz, all stamped at publish). The simulated arm follows the trajectories it gets
//! (it reports the commanded spline as its state), so chunks hand over as on a robot
//! that tracks well.
//!
//! Reported: observation stamp → JointTrajectory received (p50/p99), the node's own
//! newest-frame-arrival → chunk-ready time (ActionChunk.inference_ms), the rest (DDS +
//! scheduling), and the hand-over seam of consecutive chunks. Budgets: DESIGN 5 "policy
//! latency + 20 ms" and the 40 ms arrival → chunk goal.

use super::stats::percentile;
use std::path::PathBuf;
use std::process::{Command, ExitCode, Stdio};
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Args;
use futures::StreamExt;
use tdp_geometry::fr3::READY_POSE_RAD;
use tdp_geometry::Cell;
use tdp_model::checkpoint::{write_hold_run, RunDir};
use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::String as RosString;
use tdp_msgs::tdp_msgs::msg::{ActionChunk, VoxelTrajectory};
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_node::system_time_ns;
use tdp_node::{NodeRuntime, NodeSettings};
use tdp_policy::command::{audit, seam, Sent};
use tdp_policy::synthetic::SyntheticRobot;
use tdp_rosbag::QosProfile;

use super::bench_all::Figure;

#[derive(Debug, Args)]
pub struct PolicyNodeBenchArgs {
    /// A `tdp train` run directory. Default: an untrained run of --config's size that
    /// holds the ready pose (the network runs in full; only its output is pinned).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// The network config for the default run (default: the shipped config/tdp.yaml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seconds of streaming (after the first chunk).
    #[arg(long, default_value_t = 30.0)]
    seconds: f64,
    /// DDS domain of the run.
    #[arg(long, default_value_t = 57)]
    domain: u16,
    #[command(flatten)]
    out: super::bench_all::FiguresOut,
}

pub fn run(a: PolicyNodeBenchArgs) -> anyhow::Result<ExitCode> {
    if std::env::var("TDP_NETNS").as_deref() != Ok("1") {
        bail!(
            "run DDS benchmarks inside ../shared/tools/netns-run (private loopback-only network)"
        );
    }
    let tmp = tempfile::tempdir()?;
    let checkpoint = match &a.checkpoint {
        Some(c) => c.clone(),
        None => {
            let text = match &a.config {
                Some(p) => std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?,
                None => include_str!("../../../../config/tdp.yaml").to_string(),
            };
            let dir = tmp.path().join("hold_run");
            let mut hold = READY_POSE_RAD.to_vec();
            hold.push(0.08);
            write_hold_run(&RunDir::new(&dir), &text, &hold, 0)?;
            dir
        }
    };
    let policy_bin = std::env::current_exe()?.with_file_name("tdp_policy");
    if !policy_bin.exists() {
        bail!(
            "{} not found: build it (cargo build --release -p tdp_policy)",
            policy_bin.display()
        );
    }
    eprintln!(
        "starting {} with {}",
        policy_bin.display(),
        checkpoint.display()
    );
    let _node = super::bench::KillOnDrop(
        Command::new(&policy_bin)
            .arg("--checkpoint")
            .arg(&checkpoint)
            .args(["-p", "enable.at_start:=true", "-p", "node.rosout:=false"])
            .env("ROS_DOMAIN_ID", a.domain.to_string())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting tdp_policy")?,
    );
    let limits = tdp_policy::PolicyNodeConfig::embedded()
        .validate()
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .limits;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let report = runtime.block_on(async {
        let mut settings = NodeSettings::named("tdp_bench_policy_node");
        settings.domain_id = Some(a.domain);
        settings.rosout = false;
        let mut rt = NodeRuntime::start(settings)?;
        let sensor = QosProfile::sensor_data();
        let front = rt.publisher::<Image>("/tdp/front/image", sensor)?;
        let wrist = rt.publisher::<Image>("/tdp/wrist/image", sensor)?;
        let arm = rt.publisher::<JointState>("/franka/joint_states", sensor)?;
        let fingers = rt.publisher::<JointState>("/franka_gripper/joint_states", sensor)?;
        let trajectories = rt.subscription::<JointTrajectory>(
            "/fr3_arm_controller/joint_trajectory",
            QosProfile::ros_default(),
        )?;
        let chunks = rt.subscription::<ActionChunk>("/tdp/action_chunk", QosProfile::ros_default())?;
        let status = rt.subscription::<RosString>("/tdp/policy/status", tdp_node::qos::latched())?;
        // A TDP checkpoint follows a voxel trajectory: a straight line down the grid.
        let voxels = rt.publisher::<VoxelTrajectory>("/tdp/voxel_trajectory", tdp_node::qos::latched())?;
        let trained = tdp_model::policy::Policy::load(&checkpoint, tch::Device::Cpu)
            .map_err(|e| anyhow::anyhow!("{}: {e}", checkpoint.display()))?
            .cfg;
        let dt_ns = (1e9 / trained.dataset.control_rate_hz).round() as i64;
        let grid = trained.dataset.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        let cells: Vec<Cell> = (0..grid.dims()[2]).rev().map(|k| Cell { i: 2, j: 3, k }).collect();
        let mut path = grid.to_message(&cells)?;
        path.plan_id = "bench".into();
        path.source = "bench".into();
        voxels.publish(path).map_err(|e| anyhow::anyhow!("{e:?}"))?;
        // Images at the size the checkpoint was trained on (camera_ingest's output).
        let image = trained.dataset.policy_image;
        if image.width_px != image.height_px {
            bail!(
                "{}: policy images are {}x{}; the synthetic cameras send square ones",
                checkpoint.display(),
                image.width_px,
                image.height_px
            );
        }
        let mut robot = SyntheticRobot::new(image.width_px);
        let mut current: Option<Sent> = None;
        let mut latencies = Vec::new();
        let mut inference = Vec::new();
        let mut overhead = Vec::new();
        let mut seam_p = Vec::new();
        let mut seam_v = Vec::new();
        let mut violations = Vec::new();
        let mut chunk_ms = std::collections::HashMap::new();
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut traj_s = std::pin::pin!(trajectories.async_stream());
        let mut chunk_s = std::pin::pin!(chunks.async_stream());
        let mut status_s = std::pin::pin!(status.async_stream());
        let mut last_status = String::new();
        let start = tokio::time::Instant::now();
        let mut first: Option<tokio::time::Instant> = None;
        let mut n_ms = 0u64;
        let progress = indicatif::ProgressBar::new(a.seconds as u64).with_message("streaming");
        loop {
            if first.is_some_and(|f| f.elapsed().as_secs_f64() > a.seconds) {
                break;
            }
            if first.is_none() && start.elapsed() > Duration::from_secs(120) {
                bail!("no JointTrajectory from tdp_policy within 120 s (see its log above); its status: {last_status}");
            }
            tokio::select! {
                _ = tick.tick() => {
                    let now = system_time_ns();
                    n_ms += 1;
                    // The arm follows the commanded spline (a well-tracking robot).
                    robot.q_rad = current.as_ref().map_or(READY_POSE_RAD, |s| s.sample(now).0);
                    let _ = arm.publish(robot.arm_state(now));
                    if n_ms.is_multiple_of(66) {
                        let _ = fingers.publish(robot.gripper_state(now));
                    }
                    if n_ms.is_multiple_of(33) {
                        let _ = wrist.publish(robot.image(now));
                        let _ = front.publish(robot.image(now));
                    }
                    if let Some(f) = first {
                        progress.set_position(f.elapsed().as_secs());
                    }
                }
                Some(Ok((t, _))) = traj_s.next() => {
                    let now = system_time_ns();
                    let obs = t.header.stamp.to_ns();
                    let measured = current.as_ref().map_or(READY_POSE_RAD, |s| s.sample(now).0);
                    violations.extend(audit(&t, now, Some(&measured), &limits, dt_ns));
                    let Some(sent) = Sent::from_trajectory(&t) else { continue };
                    if first.is_none() {
                        first = Some(tokio::time::Instant::now());
                    } else {
                        latencies.push((now - obs) as f64 * 1e-6);
                        if let Some(ms) = chunk_ms.get(&obs) {
                            inference.push(*ms);
                            overhead.push((now - obs) as f64 * 1e-6 - ms);
                        }
                        if let Some(prev) = &current {
                            let (dp, dv) = seam(prev, &sent);
                            seam_p.push(dp);
                            seam_v.push(dv);
                        }
                    }
                    current = Some(sent);
                }
                Some(Ok((m, _))) = status_s.next() => last_status = m.data,
                Some(Ok((c, _))) = chunk_s.next() => {
                    chunk_ms.insert(c.header.stamp.to_ns(), c.inference_ms);
                }
            }
        }
        progress.finish_and_clear();
        drop((front, wrist, arm, fingers));
        rt.close().await;
        anyhow::Ok((latencies, inference, overhead, seam_p, seam_v, violations, last_status))
    })?;
    let (lat, inf, over, sp, sv, violations, last_status) = report;
    if lat.is_empty() {
        bail!("fewer than two chunks arrived; nothing to report");
    }
    println!(
        "tdp_policy over loopback DDS, {} chunks ({}):",
        lat.len(),
        checkpoint.display()
    );
    println!(
        "  observation stamp -> JointTrajectory received   p50 {:6.1} ms   p99 {:6.1} ms",
        percentile(&lat, 0.5),
        percentile(&lat, 0.99)
    );
    println!(
        "  newest frame arrival -> chunk ready (node)      p50 {:6.1} ms   p99 {:6.1} ms   (target p50 <= 40 ms)",
        percentile(&inf, 0.5),
        percentile(&inf, 0.99)
    );
    println!(
        "  the rest: DDS in and out, queueing              p50 {:6.1} ms   p99 {:6.1} ms   (budget 20 ms)",
        percentile(&over, 0.5),
        percentile(&over, 0.99)
    );
    println!(
        "  seam at hand-over: position max-joint           p50 {:.4} rad  max {:.4} rad",
        percentile(&sp, 0.5),
        percentile(&sp, 1.0)
    );
    println!(
        "  seam at hand-over: velocity max-joint           p50 {:.4} rad/s max {:.4} rad/s",
        percentile(&sv, 0.5),
        percentile(&sv, 1.0)
    );
    println!("  the node's last status: {last_status}");
    println!(
        "  safety audit of every received trajectory: {} violations",
        violations.len()
    );
    for v in violations.iter().take(10) {
        println!("    {v}");
    }
    // The network that ran: the checkpoint when one is given, else --config's size.
    let network = a
        .checkpoint
        .as_ref()
        .or(a.config.as_ref())
        .map_or("config/tdp.yaml".to_string(), |p| p.display().to_string());
    let what = |figure: &str| format!("policy node [{network}]: {figure}");
    let mut figures = Vec::new();
    for (name, ms) in [
        ("stamp -> JointTrajectory", &lat),
        ("frame arrival -> chunk ready", &inf),
    ] {
        for (label, q) in [("p50", 0.5), ("p99", 0.99)] {
            let figure = what(&format!("{name} {label}"));
            figures.push(Figure::alone(figure, "ms", percentile(ms, q), true));
        }
    }
    figures.push(Figure::alone(
        what("chunks received"),
        "chunks",
        lat.len() as f64,
        false,
    ));
    figures.push(Figure::alone(
        what("audit violations"),
        "violations",
        violations.len() as f64,
        true,
    ));
    a.out.write(&figures)?;
    Ok(if violations.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
