//! `tdp replay`: a recording of the robot and cameras, played through the deployed node
//! set with the policy in preview mode, and what it would have commanded.
//!
//! `tdp bag play` plays the recording's lab topics (and the twin's sidecar
//! `BAG.sim.mcap` when there is one) with /clock; `camera_ingest` makes the policy images
//! at the checkpoint's own size; the plan comes from the recording or from `vlm_planner`;
//! `tdp_policy` runs with `preview: true`: the same gate, limits and retiming, but it has
//! no publisher on the controller's topic and sends no gripper goal, so a replay next to
//! a robot cannot move it. `tdp bag record` keeps the policy's outputs (its would-be
//! JointTrajectory on the preview topic, chunks, markers, answers, status) and the plan;
//! the summary is read back from that bag.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use serde::Serialize;
use tdp_msgs::std_msgs::msg::String as RosString;
use tdp_msgs::tdp_msgs::msg::{ActionChunk, PolicyStep, SubTask};
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_node::{NodeRuntime, NodeSettings};
use tdp_rosbag::BagReader;

use super::bag_dds::commands_the_robot;
use super::nodes::Nodes;
use super::stats::percentile;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (rosbag2 directory or .mcap) of the robot's and cameras' topics, as
    /// franka_ros2 and realsense2_camera publish them (`tdp bag record`, `ros2 bag
    /// record`, `tdp sim record`, `tdp eval --record`). A twin episode's BAG.sim.mcap
    /// next to it is played too.
    bag: PathBuf,
    /// The policy to check: a `tdp train` run or a `tdp export` folder.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Output folder: preview/ (rosbag2: what the policy would have commanded, and the
    /// plan), summary.json, summary.md and each process's log.
    #[arg(long, default_value = "runs/replay")]
    out: PathBuf,
    /// Where the sub-tasks and voxel paths come from.
    #[arg(long, value_enum, default_value_t = ReplayPlanner::Auto)]
    planner: ReplayPlanner,
    /// --planner replay: the folder of recorded VLM answers (vlm_planner's cache.dir).
    #[arg(long, required_if_eq("planner", "replay"))]
    cache: Option<PathBuf>,
    /// --planner vlm|replay: the instruction, when the recording has none on
    /// /tdp/instruction.
    #[arg(long)]
    instruction: Option<String>,
    /// Playback speed (1 = as recorded; faster leaves the policy less time per chunk).
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// A tdp_policy parameter, as on its command line (repeatable).
    #[arg(long = "policy-param", value_name = "KEY:=VALUE")]
    policy_params: Vec<String>,
    /// Replace OUT/preview if it exists.
    #[arg(long)]
    overwrite: bool,
    /// DDS domain of the replay's processes.
    #[arg(long, default_value_t = 72)]
    domain: u16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplayPlanner {
    /// `bag` when the recording has the session's voxel paths, else `oracle` when it has
    /// the twin's ground truth; otherwise an error that names the choices.
    Auto,
    /// The plan recorded with the session (/tdp/plan, /tdp/subtask,
    /// /tdp/voxel_trajectory), played as it was: no planner runs.
    Bag,
    /// vlm_planner's oracle mode on the twin's ground truth in the recording
    /// (/sim/subtask, /sim/expert/path, in the bag or its BAG.sim.mcap).
    Oracle,
    /// vlm_planner asking the VLM of config/vlm_planner.yaml (key from OPENAI_API_KEY).
    Vlm,
    /// vlm_planner with answers recorded earlier (--cache), no server needed.
    Replay,
}

/// What the preview recording says, as summary.json has it.
#[derive(Debug, Default, Serialize)]
pub struct Summary {
    pub bag: String,
    pub checkpoint: String,
    pub planner: String,
    /// Sim (recording) time covered by the policy's answers [s].
    pub duration_s: f64,
    /// Front images the policy answered.
    pub images: u64,
    pub chunks_computed: u64,
    /// Trajectories the policy would have sent (on the preview topic).
    pub would_send: u64,
    /// Of those, slowed down to stay inside the velocity/acceleration limits.
    pub retimed: u64,
    /// Refusals by kind, with the first reason given for each.
    pub refusals: BTreeMap<String, Refusals>,
    pub chunk_ms_p50: Option<f64>,
    pub chunk_ms_p99: Option<f64>,
    /// The sub-tasks the plan conditioned on, in order.
    pub subtasks: Vec<String>,
    /// Messages per topic in the preview bag.
    pub recorded: BTreeMap<String, u64>,
}

#[derive(Debug, Default, Serialize)]
pub struct Refusals {
    pub count: u64,
    pub first_reason: String,
}

/// The node configs' topic names (one place: the shipped defaults).
pub struct Names {
    ingest: camera_ingest::config::Topics,
    planner: vlm_planner::config::Topics,
    policy: tdp_policy::config::Topics,
}

fn names() -> anyhow::Result<Names> {
    Ok(Names {
        ingest: camera_ingest::config::CameraIngestConfig::layered(None, &[])?.topics,
        planner: vlm_planner::config::PlannerConfig::layered(None, &[])?.topics,
        policy: tdp_policy::config::PolicyNodeConfig::layered(None, &[])?.topics,
    })
}

/// A twin episode's ground-truth sidecar: `episode_0003` -> `episode_0003.sim.mcap`.
fn sidecar(bag: &Path) -> Option<PathBuf> {
    let name = bag.file_name()?.to_str()?;
    let stem = name.strip_suffix(".mcap").unwrap_or(name);
    let path = bag.with_file_name(format!("{stem}.sim.mcap"));
    path.is_file().then_some(path)
}

pub fn run(a: ReplayArgs) -> anyhow::Result<ExitCode> {
    if !(a.rate > 0.0 && a.rate.is_finite()) {
        bail!("--rate must be a positive number, got {}", a.rate);
    }
    let names = names()?;
    let lab = BagReader::open(&a.bag).with_context(|| format!("opening {}", a.bag.display()))?;
    let side = sidecar(&a.bag);
    let mut inputs = vec![a.bag.clone()];
    let mut recorded: Vec<String> = lab.topics()?.iter().map(|t| t.name.clone()).collect();
    if let Some(s) = &side {
        let reader = BagReader::open(s).with_context(|| format!("opening {}", s.display()))?;
        recorded.extend(reader.topics()?.iter().map(|t| t.name.clone()));
        inputs.push(s.clone());
    }
    let has = |t: &str| recorded.iter().any(|r| r == t);
    let (c, p, q) = (&names.ingest, &names.planner, &names.policy);
    let planner = match a.planner {
        ReplayPlanner::Auto if has(&p.voxel_trajectory) => ReplayPlanner::Bag,
        ReplayPlanner::Auto if has(&p.sim_subtask) && has(&p.sim_expert_path) => {
            ReplayPlanner::Oracle
        }
        ReplayPlanner::Auto => bail!(
            "{} has no plan ({}) and no twin ground truth ({}): choose --planner vlm (with \
             --instruction unless it recorded {}) or --planner replay --cache DIR",
            a.bag.display(),
            p.voxel_trajectory,
            p.sim_subtask,
            p.instruction
        ),
        ReplayPlanner::Bag if !has(&p.voxel_trajectory) => {
            bail!("{} has no {}", a.bag.display(), p.voxel_trajectory)
        }
        ReplayPlanner::Oracle if !(has(&p.sim_subtask) && has(&p.sim_expert_path)) => bail!(
            "{} has no twin ground truth ({} and {}; a twin episode keeps it in BAG.sim.mcap)",
            a.bag.display(),
            p.sim_subtask,
            p.sim_expert_path
        ),
        ReplayPlanner::Vlm | ReplayPlanner::Replay
            if a.instruction.is_none() && !has(&p.instruction) =>
        {
            bail!(
                "{} has no {}: give the instruction with --instruction",
                a.bag.display(),
                p.instruction
            )
        }
        other => other,
    };
    // The policy's inputs; a planner that looks at the scene also needs depth.
    let mut needed = vec![
        &c.front_color,
        &c.wrist_color,
        &q.arm_joint_states,
        &q.gripper_joint_states,
    ];
    if matches!(planner, ReplayPlanner::Vlm | ReplayPlanner::Replay) {
        needed.extend([&c.front_depth, &c.front_camera_info]);
    }
    let missing: Vec<&str> = needed
        .into_iter()
        .filter(|t| !has(t))
        .map(String::as_str)
        .collect();
    if !missing.is_empty() {
        bail!(
            "{} has no {}: record the robot's and both cameras' topics (README, \"Replay a robot recording\")",
            a.bag.display(),
            missing.join(", ")
        );
    }
    // Played: the lab's topics, never what the replayed nodes make themselves nor what
    // commands a robot; the recorded plan only when it is the plan.
    let plan_topics = [&p.plan, &p.subtask, &p.voxel_trajectory];
    let play: Vec<String> = recorded
        .iter()
        .filter(|t| {
            let ours = t.starts_with("/tdp/");
            let plan = plan_topics.contains(t);
            let keep = if plan {
                planner == ReplayPlanner::Bag
            } else if *t == &p.instruction {
                planner != ReplayPlanner::Bag && a.instruction.is_none()
            } else {
                !ours
            };
            keep && !commands_the_robot(t)
                && !matches!(t.as_str(), "/clock" | "/rosout" | "/parameter_events")
        })
        .cloned()
        .collect();

    let out = &a.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let preview = out.join("preview");
    if preview.exists() {
        if !a.overwrite {
            bail!(
                "{} exists: pass --overwrite or another --out",
                preview.display()
            );
        }
        std::fs::remove_dir_all(&preview)
            .with_context(|| format!("removing {}", preview.display()))?;
    }
    let checkpoint = a.checkpoint.display().to_string();
    let param = |s: String| ["-p".to_string(), s];
    let mut nodes = Nodes::default();
    let mut ingest = vec!["--policy-image-from".to_string(), checkpoint.clone()];
    ingest.extend(param("node.use_sim_time:=true".into()));
    nodes.spawn("camera_ingest", &ingest, out, a.domain)?;
    if planner != ReplayPlanner::Bag {
        let mut args = param("node.use_sim_time:=true".into()).to_vec();
        let mode = match planner {
            ReplayPlanner::Oracle => "oracle",
            ReplayPlanner::Vlm => "vlm",
            _ => "replay",
        };
        args.extend(param(format!("mode:={mode}")));
        if let Some(cache) = &a.cache {
            let dir = serde_json::to_string(&cache.display().to_string())?;
            args.extend(param(format!("cache.dir:={dir}")));
        }
        nodes.spawn("vlm_planner", &args, out, a.domain)?;
    }
    let mut policy = vec!["--checkpoint".to_string(), checkpoint.clone()];
    policy.extend(param("node.use_sim_time:=true".into()));
    policy.extend(param("preview:=true".into()));
    for p in &a.policy_params {
        policy.extend(param(p.clone()));
    }
    nodes.spawn("tdp_policy", &policy, out, a.domain)?;
    let mut keep: Vec<String> = vec![
        q.preview_trajectory.clone(),
        q.action_chunk.clone(),
        q.markers.clone(),
        q.step.clone(),
        q.status.clone(),
    ];
    keep.extend(plan_topics.iter().map(|t| t.to_string()));
    let mut record = vec![preview.display().to_string(), "--topics".to_string()];
    record.extend(keep);
    nodes.spawn_recorder("recorder", &record, out, a.domain)?;

    let wall = Instant::now();
    eprintln!(
        "tdp replay: {} ({:.0} s) through camera_ingest, {}tdp_policy in preview (it commands nothing)",
        inputs
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" + "),
        tdp_rosbag::BagInfo::read(&lab)?.duration_ns() as f64 * 1e-9,
        if planner == ReplayPlanner::Bag {
            "the recorded plan, ".to_string()
        } else {
            format!("vlm_planner ({planner:?}), ").to_lowercase()
        }
    );
    let played = play_through(&a, &inputs, &play, &names, &mut nodes, out)?;
    // The last chunk's answers and the recorder's last flush.
    std::thread::sleep(Duration::from_millis(1500));
    let bad = nodes.stop(Duration::from_secs(10));
    if !played.success() {
        bail!(
            "tdp bag play failed ({played}); its log: {}",
            out.join("player.log").display()
        );
    }

    let mut summary = summarise(&preview, &names)?;
    summary.bag = a.bag.display().to_string();
    summary.checkpoint = checkpoint;
    summary.planner = format!("{planner:?}").to_lowercase();
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )?;
    let text = render(&summary, out);
    std::fs::write(out.join("summary.md"), &text)?;
    println!("{text}");
    eprintln!("(replayed in {:.0} s)", wall.elapsed().as_secs_f64());
    for b in &bad {
        eprintln!("warning: {b}");
    }
    if summary.images == 0 {
        eprintln!(
            "tdp_policy answered no image: see {}/tdp_policy.log and camera_ingest.log",
            out.display()
        );
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

/// Waits until the nodes listen, publishes the instruction when given, plays the bag.
fn play_through(
    a: &ReplayArgs,
    inputs: &[PathBuf],
    play: &[String],
    names: &Names,
    nodes: &mut Nodes,
    out: &Path,
) -> anyhow::Result<std::process::ExitStatus> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let mut settings = NodeSettings::named("tdp_replay");
        settings.domain_id = Some(a.domain);
        settings.rosout = false;
        let mut rt = NodeRuntime::start(settings)?;
        let instruction = match &a.instruction {
            Some(text) => {
                let publisher = rt
                    .publisher::<RosString>(&names.planner.instruction, tdp_node::qos::latched())?;
                publisher
                    .publish(RosString { data: text.clone() })
                    .map_err(|e| anyhow::anyhow!("publishing the instruction: {e:?}"))?;
                Some(publisher)
            }
            None => None,
        };
        // Every node listens (the policy loads its checkpoint meanwhile; what comes
        // before it is ready queues).
        let listening = [
            &names.ingest.front_color,
            &names.policy.arm_joint_states,
            &names.policy.front_image,
        ];
        let deadline = Instant::now() + Duration::from_secs(60);
        while listening.iter().any(|t| rt.remote_subscriptions(t) == 0) {
            if let Some(died) = nodes.died() {
                bail!("{died}");
            }
            if Instant::now() > deadline {
                bail!(
                    "the nodes did not subscribe within 60 s: see the logs in {}",
                    out.display()
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let log = std::fs::File::create(out.join("player.log"))?;
        let mut player = Command::new(std::env::current_exe()?)
            .args(["bag", "play"])
            .args(inputs)
            .arg("--clock")
            .args(["--rate", &a.rate.to_string(), "--delay", "1.0", "--topics"])
            .args(play)
            .env("ROS_DOMAIN_ID", a.domain.to_string())
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .context("starting tdp bag play")?;
        let status = loop {
            if let Some(s) = player.try_wait()? {
                break s;
            }
            if let Some(died) = nodes.died() {
                let _ = player.kill();
                let _ = player.wait();
                bail!("{died}");
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        drop(instruction);
        rt.close().await;
        Ok(status)
    })
}

/// Reads the preview bag back.
pub fn summarise(preview: &Path, names: &Names) -> anyhow::Result<Summary> {
    let bag = BagReader::open(preview).with_context(|| format!("opening {}", preview.display()))?;
    let q = &names.policy;
    let mut s = Summary::default();
    let mut latency = Vec::new();
    let mut first_last: Option<(i64, i64)> = None;
    for m in bag.messages() {
        let m = m?;
        *s.recorded.entry(m.topic.name.clone()).or_default() += 1;
        let topic = m.topic.name.as_str();
        if topic == q.action_chunk {
            latency.push(tdp_msgs::cdr::decode::<ActionChunk>(&m.data)?.inference_ms);
        } else if topic == q.preview_trajectory {
            let _: JointTrajectory = tdp_msgs::cdr::decode(&m.data)?;
            s.would_send += 1;
        } else if topic == q.step {
            let step: PolicyStep = tdp_msgs::cdr::decode(&m.data)?;
            let t = step.header.stamp.to_ns();
            first_last = Some(first_last.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
            s.images += 1;
            s.chunks_computed += u64::from(step.chunk_computed);
            if !step.refusal_kind.is_empty() {
                let r = s.refusals.entry(step.refusal_kind.clone()).or_default();
                r.count += 1;
                if r.first_reason.is_empty() {
                    r.first_reason = step.refusal;
                }
            }
        } else if topic == names.planner.subtask {
            let sub: SubTask = tdp_msgs::cdr::decode(&m.data)?;
            if s.subtasks.last() != Some(&sub.description) {
                s.subtasks.push(sub.description);
            }
        } else if topic == q.status {
            let status: RosString = tdp_msgs::cdr::decode(&m.data)?;
            if let Some(n) = serde_json::from_str::<serde_json::Value>(&status.data)
                .ok()
                .and_then(|v| v["retimed"].as_u64())
            {
                s.retimed = s.retimed.max(n);
            }
        }
    }
    s.duration_s = first_last.map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9);
    let quantile = |q| (!latency.is_empty()).then(|| percentile(&latency, q));
    s.chunk_ms_p50 = quantile(0.5);
    s.chunk_ms_p99 = quantile(0.99);
    Ok(s)
}

fn render(s: &Summary, out: &Path) -> String {
    let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1} ms"));
    let mut text = format!(
        "## tdp replay: {}\n\n\
         - policy: {} (preview: it commanded nothing)\n\
         - plan: {}; sub-tasks: {}\n\
         - {} front images in {:.1} s of the recording; {} chunks computed; {} trajectories would have been sent ({} retimed to stay inside the limits)\n\
         - chunk latency: p50 {}, p99 {}\n",
        s.bag,
        s.checkpoint,
        s.planner,
        if s.subtasks.is_empty() {
            "none".to_string()
        } else {
            s.subtasks
                .iter()
                .map(|d| format!("\"{d}\""))
                .collect::<Vec<_>>()
                .join(", ")
        },
        s.images,
        s.duration_s,
        s.chunks_computed,
        s.would_send,
        s.retimed,
        ms(s.chunk_ms_p50),
        ms(s.chunk_ms_p99),
    );
    if s.refusals.is_empty() {
        text.push_str("- refusals: none\n");
    } else {
        text.push_str("- refusals (nothing would have been sent for these images):\n");
        for (kind, r) in &s.refusals {
            text.push_str(&format!(
                "  - {kind}: {} (first: {})\n",
                r.count, r.first_reason
            ));
        }
    }
    text.push_str(&format!(
        "\nWrote {}/preview (rosbag2 MCAP: {}), summary.json, summary.md, and each process's log.",
        out.display(),
        s.recorded
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    text
}
