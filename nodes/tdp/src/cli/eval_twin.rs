//! `tdp eval`: closed-loop success in the twin, over DDS, the way the paper reports it.
//!
//! Per episode the deployed binaries run as separate processes: `franka_sim` (task,
//! seed, lockstep), `camera_ingest` (policy images at the run's own size), `vlm_planner`
//! (the chosen mode) and `tdp_policy` (the run). This process watches the ROS graph:
//! the twin's sub-task results and sim clock, the policy's chunks, commands, answers and
//! status. An episode ends when every sub-task is judged, when one fails (later ones
//! cannot count), or at the time limit; then every node is stopped with SIGINT.
//!
//! Determinism: in lockstep (the default) the twin waits for the policy's answer to each
//! camera frame and charges a fixed inference latency, so the same run, task, seeds and
//! flags give the same outcomes on an idle and a loaded machine. `--realtime` runs the
//! world on the wall clock instead (the deployed timing; outcomes then vary with load).

use std::collections::BTreeMap;
use std::hash::Hasher;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use franka_sim::tasks::{
    cube_size, stacked_centre_z, Episode, GripperEvent, ObjectKind, SubTaskGoal, TaskKind,
};
use futures::StreamExt;
use serde::{Deserialize, Serialize};
use tdp_model::checkpoint::{load_json, RunDir, RunInfo};
use tdp_msgs::rosgraph_msgs::msg::Clock;
use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::{Bool, String as RosString};
use tdp_msgs::tdp_msgs::msg::{ActionChunk, PolicyStep, VoxelTrajectory};
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_node::{NodeRuntime, NodeSettings};
use tdp_policy::command::{seam, Sent};
use tdp_rosbag::QosProfile;

use super::eval_report::{self, EpisodeResult, PlaceMiss, SubTaskOutcome};
use super::eval_video::VideoRecorder;
use super::nodes::{parse_prefix, Nodes};
use super::sim::{variation_overrides, VariationArg};

/// What --video shows: the twin's cameras (the RealSense driver's names), the top-down
/// view, the voxel path and the arm's joints.
const FRONT_COLOR: &str = "/camera/camera/color/image_raw";
const WRIST_COLOR: &str = "/wrist_camera/wrist_camera/color/image_raw";
const TOPDOWN: &str = "/tdp/topdown/image";
const VOXEL_TRAJECTORY: &str = "/tdp/voxel_trajectory";
const ARM_JOINT_STATES: &str = "/franka/joint_states";

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlannerArg {
    /// The twin's ground truth (the paper's "TDP"): its sub-task and expert path.
    Oracle,
    /// Answers recorded earlier from a VLM (`--cache DIR`), no server needed.
    Replay,
    /// A live OpenAI-compatible VLM (config/vlm_planner.yaml's vlm: section, the key from
    /// OPENAI_API_KEY): the paper's "VLM-TDP".
    Vlm,
    /// The oracle with every waypoint after the first moved `--perturb-cells` cells: an
    /// imprecise planner's stand-in in the twin. Not a VLM, and never reported as one.
    Perturbed,
}

#[derive(Debug, Args)]
pub struct TwinArgs {
    /// Task: stack1, stack2, stack4, bowl1, bowl2, bowl3.
    #[arg(long)]
    task: Option<String>,
    /// `tdp train` run directories; several are evaluated on the same seeds, side by
    /// side in the results.
    #[arg(long = "run", num_args = 1..)]
    runs: Vec<PathBuf>,
    /// Where the sub-tasks and voxel paths come from.
    #[arg(long, value_enum, default_value = "oracle")]
    planner: PlannerArg,
    /// Replay cache directory (with --planner replay).
    #[arg(long)]
    cache: Option<PathBuf>,
    /// Waypoint error of --planner perturbed [cells]; the directions are drawn per
    /// episode seed and sub-task.
    #[arg(long, default_value_t = 1)]
    perturb_cells: u32,
    /// Episodes per run.
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// First evaluation seed (episode k uses SEED + k). The default is far from the
    /// seeds `tdp sim record` starts at.
    #[arg(long, default_value_t = 100_000)]
    seed: u64,
    /// Output directory: results.json, results.md, success.png, one folder per episode
    /// with every node's log.
    #[arg(long, default_value = "runs/eval")]
    out: PathBuf,
    /// Sim seconds an episode may take (default: 20 s per sub-task of the task).
    #[arg(long)]
    time_limit_s: Option<f64>,
    /// Inference latency charged in lockstep [ms]: a trajectory computed from the frame
    /// at time t takes effect at t + this. `tdp bench policy --config RUN/config.yaml`
    /// measures the real one on this machine.
    #[arg(long, default_value_t = 80.0)]
    latency_ms: f64,
    /// Run the world on the wall clock (deployed timing, real inference latency) instead
    /// of lockstep; outcomes then depend on the machine's load.
    #[arg(long)]
    realtime: bool,
    /// Gaussian noise on the twin's camera images (sigma on [0, 1]).
    #[arg(long, default_value_t = 0.0)]
    noise: f32,
    /// Colosseum-style scene variations (repeatable).
    #[arg(long, value_enum)]
    variation: Vec<VariationArg>,
    /// Scale of the policy's initial diffusion noise (tdp_policy's sampling.noise_scale;
    /// 0 = deterministic DDIM from zeros).
    #[arg(long)]
    noise_scale: Option<f64>,
    /// A tdp_policy parameter for every episode, as on its command line (repeatable),
    /// e.g. `--policy-param safety.ddq_max_rad_s2:=[8,8,8,8,8,8,8]`.
    #[arg(long = "policy-param", value_name = "KEY:=VALUE")]
    policy_params: Vec<String>,
    /// A franka_sim parameter for every episode (repeatable), e.g. `--sim-param
    /// variations.table_color_jitter:=0.2`. The wrist camera is mounted where each run's
    /// demos had it (run.json's `demo_wrist_mount`); `--sim-param
    /// cameras.wrist.mount:=MOUNT` mounts it elsewhere for every run.
    #[arg(long = "sim-param", value_name = "KEY:=VALUE")]
    sim_params: Vec<String>,
    /// Keep each episode's rosbag2 recording (every topic) in its folder.
    #[arg(long)]
    record: bool,
    /// Write each episode as an animated GIF (episode.gif in its folder): front | wrist
    /// camera | top-down view with the voxel path and the TCP path, 4 frames per sim
    /// second, labelled with time and sub-task results.
    #[arg(long)]
    video: bool,
    /// Evaluate seeds the run's demonstrations used (marked in the results) instead of
    /// refusing them.
    #[arg(long)]
    allow_training_seeds: bool,
    /// DDS domain of the evaluation's processes.
    #[arg(long, default_value_t = 71)]
    domain: u16,
    /// Run a node under a command, NODE=COMMAND (repeatable): `taskset -c 1` to pin it,
    /// `nsenter -t PID -n` to put it on another network namespace (a host of its own).
    /// Nodes: franka_sim, camera_ingest, vlm_planner, tdp_policy. The command must exec
    /// the node (signals go to it).
    #[arg(long = "node-prefix", value_name = "NODE=COMMAND")]
    node_prefixes: Vec<String>,
    /// Wall-clock seconds the nodes get to produce sim time; an episode whose nodes did
    /// not is run again once (its first logs kept in not_started/), then the evaluation
    /// stops.
    #[arg(long, default_value_t = 120.0, value_name = "SECONDS")]
    startup_timeout_s: f64,
    /// Go on with an interrupted evaluation in --out: episodes whose result.json is there
    /// are kept, the rest run. Refused when --out holds another evaluation (another
    /// task, planner, latency, noise, parameters, or retrained runs); more or other seeds
    /// are fine (`--episodes 50 --resume` extends a 30-episode evaluation).
    #[arg(long)]
    resume: bool,
}

/// What must match for `--resume` to keep an episode's result: the protocol but its
/// seeds, and each run's name and deployed files (config, normalizer, weights).
fn evaluation_identity(protocol: &Protocol, runs: &[RunSpec]) -> anyhow::Result<serde_json::Value> {
    let mut protocol = serde_json::to_value(protocol)?;
    if let Some(p) = protocol.as_object_mut() {
        p.remove("seeds");
    }
    let mut fingerprints = serde_json::Map::new();
    for run in runs {
        let dir = RunDir::new(&run.dir);
        let mut hash = fnv::FnvHasher::default();
        for file in [dir.config(), dir.normalizer(), dir.model(), dir.ema()] {
            match std::fs::read(&file) {
                Ok(bytes) => hash.write(&bytes),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(e).with_context(|| format!("reading {}", file.display())),
            }
        }
        let digest = format!("{:016x}", hash.finish());
        fingerprints.insert(run.name.clone(), digest.into());
    }
    Ok(serde_json::json!({ "protocol": protocol, "runs": fingerprints }))
}

/// The fields of two identities that differ, as "key: before -> now".
fn identity_differences(before: &serde_json::Value, now: &serde_json::Value) -> Vec<String> {
    let mut out = Vec::new();
    for section in ["protocol", "runs"] {
        let (b, n) = (&before[section], &now[section]);
        let keys: std::collections::BTreeSet<&String> = b
            .as_object()
            .into_iter()
            .chain(n.as_object())
            .flat_map(|o| o.keys())
            .collect();
        for key in keys {
            if b.get(key) != n.get(key) {
                let show = |v: Option<&serde_json::Value>| {
                    v.map_or("(none)".to_string(), |v| v.to_string())
                };
                let what = if section == "runs" {
                    format!("run {key}'s checkpoint")
                } else {
                    key.clone()
                };
                out.push(format!(
                    "{what}: {} -> {}",
                    show(b.get(key)),
                    show(n.get(key))
                ));
            }
        }
    }
    out
}

/// The result an earlier run of this evaluation left for `run` on `seed` in `dir`.
fn kept_result(dir: &Path, run: &str, seed: u64) -> Option<EpisodeResult> {
    let text = std::fs::read_to_string(dir.join("result.json")).ok()?;
    let kept: EpisodeResult = serde_json::from_str(&text).ok()?;
    (kept.run == run && kept.seed == seed).then_some(kept)
}

/// What this evaluation is: everything that decides the outcomes.
#[derive(Debug, Clone, Serialize)]
pub struct Protocol {
    pub task: String,
    pub planner: PlannerArg,
    /// Waypoint error [cells] (planner perturbed only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub perturb_cells: Option<u32>,
    pub seeds: Vec<u64>,
    pub time_limit_s: f64,
    pub lockstep: bool,
    pub latency_ms: f64,
    pub noise_sigma: f32,
    pub variations: Vec<String>,
    pub noise_scale: Option<f64>,
    /// tdp_policy parameters set for the evaluation (--policy-param).
    pub policy_params: Vec<String>,
    /// franka_sim parameters set for the evaluation (--sim-param).
    pub sim_params: Vec<String>,
    /// franka_sim parameters of each run, from its demos (the wrist camera's mount),
    /// applied before --sim-param.
    pub run_sim_params: BTreeMap<String, Vec<String>>,
}

/// One evaluated run.
struct RunSpec {
    dir: PathBuf,
    name: String,
    demo_seeds: Vec<u64>,
    grid: tdp_geometry::VoxelGrid,
    /// franka_sim parameters that set the twin up as the run's demos were recorded.
    sim_params: Vec<String>,
}

const WRIST_MOUNT_PARAM: &str = "cameras.wrist.mount";

/// The franka_sim parameters that mount the twin's wrist camera where run `name`'s
/// demos had it (`demo_wrist_mount`, from their summary.yaml): a policy sees the world
/// through the camera it was trained with. An explicit `--sim-param
/// cameras.wrist.mount:=...` wins, with a warning when it differs.
fn demo_camera_params(
    name: &str,
    demo_wrist_mount: Option<&str>,
    sim_params: &[String],
) -> anyhow::Result<Vec<String>> {
    let explicit = sim_params.iter().rev().find_map(|p| {
        let (key, value) = p.split_once(":=")?;
        (key.trim() == WRIST_MOUNT_PARAM).then(|| value.trim().to_string())
    });
    match (demo_wrist_mount, explicit) {
        (Some(demo), None) => {
            let param = format!("{WRIST_MOUNT_PARAM}:={demo}");
            franka_sim::config::SimConfig::layered(None, std::slice::from_ref(&param))
                .with_context(|| format!("{name}'s run.json: demo_wrist_mount {demo:?}"))?;
            Ok(vec![param])
        }
        (Some(demo), Some(explicit)) => {
            if demo != explicit {
                eprintln!(
                    "warning: {name}'s demos had the wrist camera {demo}; evaluating it with \
                     {explicit} (--sim-param), a camera it was not trained with"
                );
            }
            Ok(Vec::new())
        }
        (None, None) => {
            let default = franka_sim::config::SimConfig::layered(None, &[])?
                .cameras
                .wrist
                .mount;
            eprintln!(
                "note: {name}'s run.json does not say where its demos' wrist camera sat \
                 (demos not from `tdp sim record`, or a run from before it was kept): the \
                 twin's default ({}) is used; pass --sim-param {WRIST_MOUNT_PARAM}:=MOUNT if \
                 its demos had another",
                serde_json::to_value(default)?.as_str().unwrap_or("?")
            );
            Ok(Vec::new())
        }
        (None, Some(_)) => Ok(Vec::new()),
    }
}

fn ordinal(n: usize) -> String {
    match n {
        1 => "1st".into(),
        2 => "2nd".into(),
        3 => "3rd".into(),
        n => format!("{n}th"),
    }
}

/// The paper's column names: "Pick 1st", "Place 1st", "Pick 2nd", ...
pub fn subtask_labels(episode: &Episode) -> Vec<String> {
    let mut picks = 0;
    let mut places = 0;
    episode
        .subtasks
        .iter()
        .map(|s| match s.ends_with {
            GripperEvent::Close => {
                picks += 1;
                format!("Pick {}", ordinal(picks))
            }
            GripperEvent::Open => {
                places += 1;
                format!("Place {}", ordinal(places))
            }
        })
        .collect()
}

pub fn run(a: TwinArgs) -> anyhow::Result<ExitCode> {
    let Some(task_name) = a.task.clone() else {
        bail!("tdp eval needs --task (and --run); `tdp eval offline` is the open-loop check");
    };
    if a.runs.is_empty() {
        bail!("tdp eval needs at least one --run RUN (a `tdp train` run directory)");
    }
    if std::env::var("TDP_NETNS").as_deref() != Ok("1") {
        bail!(
            "tdp eval starts the twin, which publishes the real drivers' topic names: run it \
             inside a private network namespace (here: ../shared/tools/netns-run tdp eval ...)"
        );
    }
    let task: TaskKind = task_name.parse().map_err(anyhow::Error::msg)?;
    if a.planner == PlannerArg::Replay && a.cache.is_none() {
        bail!("--planner replay needs --cache DIR (recorded with the planner's cache.record)");
    }
    if !(a.latency_ms >= 0.0 && a.latency_ms < 1000.0) {
        bail!("--latency-ms {} is not in [0, 1000)", a.latency_ms);
    }
    if !(a.startup_timeout_s > 0.0 && a.startup_timeout_s.is_finite()) {
        bail!(
            "--startup-timeout-s {} must be a positive number of seconds",
            a.startup_timeout_s
        );
    }
    for p in &a.node_prefixes {
        parse_prefix(p, &NODE_NAMES)?;
    }
    let (variations, variation_params) = variation_overrides(&a.variation);
    variations
        .check_for_task(task)
        .map_err(|m| anyhow::anyhow!("--variation distractors: {m}"))?;
    let probe = Episode::generate(task, a.seed, &variations);
    let labels = subtask_labels(&probe);
    let time_limit_s = a.time_limit_s.unwrap_or(20.0 * probe.subtasks.len() as f64);
    let seeds: Vec<u64> = (0..a.episodes as u64).map(|k| a.seed + k).collect();

    let mut runs = Vec::new();
    for dir in &a.runs {
        let run = RunDir::new(dir);
        let cfg = tdp_model::TdpConfig::load(&run.config())
            .with_context(|| format!("{}: not a `tdp train` run", dir.display()))?;
        let info: RunInfo =
            load_json(&run.info()).with_context(|| format!("{}: run.json", dir.display()))?;
        let name = run.name();
        let used: Vec<u64> = seeds
            .iter()
            .copied()
            .filter(|s| info.demo_seeds.contains(s))
            .collect();
        if !used.is_empty() && !a.allow_training_seeds {
            bail!(
                "{name} was trained on demos of seeds {used:?}: evaluate on held-out seeds \
                 (another --seed) or pass --allow-training-seeds to mark them"
            );
        }
        if info.demo_seeds.is_empty() {
            eprintln!(
                "note: {name}'s run.json names no demo seeds (trained before seeds were kept); \
                 held-out seeds cannot be checked"
            );
        }
        let sim_params =
            demo_camera_params(&name, info.demo_wrist_mount.as_deref(), &a.sim_params)?;
        runs.push(RunSpec {
            dir: dir.clone(),
            name,
            sim_params,
            demo_seeds: info.demo_seeds.clone(),
            grid: cfg
                .dataset
                .validate()
                .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?,
        });
    }
    let protocol = Protocol {
        task: task_name.clone(),
        planner: a.planner,
        perturb_cells: (a.planner == PlannerArg::Perturbed).then_some(a.perturb_cells),
        seeds: seeds.clone(),
        time_limit_s,
        lockstep: !a.realtime,
        latency_ms: a.latency_ms,
        noise_sigma: a.noise,
        variations: a.variation.iter().map(|v| format!("{v:?}")).collect(),
        noise_scale: a.noise_scale,
        policy_params: a.policy_params.clone(),
        sim_params: a.sim_params.clone(),
        run_sim_params: runs
            .iter()
            .filter(|r| !r.sim_params.is_empty())
            .map(|r| (r.name.clone(), r.sim_params.clone()))
            .collect(),
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let identity = evaluation_identity(&protocol, &runs)?;
    let identity_path = a.out.join("evaluation.json");
    if a.resume {
        match std::fs::read_to_string(&identity_path) {
            Ok(text) => {
                let before: serde_json::Value = serde_json::from_str(&text).with_context(|| {
                    format!("{}: not an evaluation's identity", identity_path.display())
                })?;
                let differences = identity_differences(&before, &identity);
                if !differences.is_empty() {
                    bail!(
                        "--resume: {} holds another evaluation ({}); give another --out, or leave out --resume to run every episode again",
                        a.out.display(),
                        differences.join("; ")
                    );
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => eprintln!(
                "note: --resume: {} holds no earlier evaluation; running every episode",
                identity_path.display()
            ),
            Err(e) => {
                return Err(e).with_context(|| format!("reading {}", identity_path.display()))
            }
        }
    }
    std::fs::write(&identity_path, serde_json::to_string_pretty(&identity)?)?;
    eprintln!(
        "tdp eval: {task_name}, {} run(s) x {} episodes (seeds {}..={}), planner {:?}, {} s limit per episode (sim time), {}",
        runs.len(),
        a.episodes,
        a.seed,
        a.seed + a.episodes.saturating_sub(1) as u64,
        a.planner,
        time_limit_s,
        if a.realtime {
            "real time".to_string()
        } else {
            format!("lockstep with {:.0} ms charged latency", a.latency_ms)
        }
    );

    let total = runs.len() * seeds.len();
    let bar = indicatif::ProgressBar::new(total as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} episodes, {msg} [{elapsed_precise}, {eta} left]",
        )
        .expect("a valid template"),
    );
    let started = Instant::now();
    let mut results: Vec<EpisodeResult> = Vec::new();
    for run in &runs {
        let mut successes = 0;
        for (k, &seed) in seeds.iter().enumerate() {
            let dir = a.out.join(&run.name).join(format!("episode_{seed}"));
            if let Some(kept) = a
                .resume
                .then(|| kept_result(&dir, &run.name, seed))
                .flatten()
            {
                successes += kept.success as usize;
                bar.suspend(|| {
                    eprintln!(
                        "{} seed {seed}: {} (kept from the earlier run)",
                        run.name,
                        if kept.success { "success" } else { "failure" }
                    )
                });
                bar.inc(1);
                results.push(kept);
                continue;
            }
            std::fs::create_dir_all(&dir)?;
            let episode = Episode::generate(task, seed, &variations);
            let attempt = || {
                run_episode(
                    &a,
                    &protocol,
                    run,
                    &episode,
                    &labels,
                    &variation_params,
                    &dir,
                )
            };
            // Nodes that never started (a start-up hang on a loaded machine) decided
            // nothing about the episode: it is run again, once, from its start.
            let mut result = match attempt() {
                Err(e) if e.downcast_ref::<NotStarted>().is_some() => {
                    let first = dir.join("not_started");
                    let _ = std::fs::remove_dir_all(&first);
                    std::fs::create_dir_all(&first)?;
                    for log in NODE_NAMES.iter().chain(&["recorder"]) {
                        let name = format!("{log}.log");
                        let _ = std::fs::rename(dir.join(&name), first.join(&name));
                    }
                    bar.suspend(|| {
                        eprintln!(
                            "warning: {e:#}; running it again (first logs in {})",
                            first.display()
                        )
                    });
                    attempt()?
                }
                r => r?,
            };
            result.training_seed = run.demo_seeds.contains(&seed);
            successes += result.success as usize;
            std::fs::write(
                dir.join("result.json"),
                serde_json::to_string_pretty(&result)?,
            )?;
            if !bar.is_hidden() {
                bar.set_message(format!("{}: {successes}/{} complete", run.name, k + 1));
            } else {
                eprintln!(
                    "{} seed {seed}: {} ({:.1} s sim, {:.1} s wall){}",
                    run.name,
                    if result.success { "success" } else { "failure" },
                    result.sim_s,
                    result.wall_s,
                    result
                        .cause
                        .as_ref()
                        .map(|c| format!(": {c}"))
                        .unwrap_or_default()
                );
            }
            bar.inc(1);
            results.push(result);
        }
    }
    bar.finish_and_clear();
    let report = eval_report::Report::new(protocol, &labels, results, started.elapsed());
    report.write(&a.out)?;
    print!("{}", report.markdown());
    eprintln!(
        "wrote {}, {}, {}",
        a.out.join("results.json").display(),
        a.out.join("results.md").display(),
        a.out.join("success.png").display()
    );
    Ok(ExitCode::SUCCESS)
}

/// What the watcher saw of one episode.
#[derive(Default)]
struct Seen {
    /// Sub-task -> (success, sim time of the judgement), within the limit.
    results: BTreeMap<usize, (bool, f64)>,
    /// Sim time the episode ended at: the judgement that ended it, or the limit.
    end_s: Option<f64>,
    sim_s: f64,
    /// The stamps of the policy's answers after the first ready one.
    steps: Vec<i64>,
    trajectories: Vec<JointTrajectory>,
    /// Refusals (observation stamp, kind), from the policy's answers after the first
    /// ready one (what happened before, while the nodes were starting, depends on timing).
    refusals: Vec<(i64, String)>,
    /// Chunks: (observation stamp, arrival -> ready ms).
    chunk_latency: Vec<(i64, f64)>,
    ready: bool,
    audit: Option<franka_sim::audit::AuditReport>,
    /// The ground truth (`/sim/objects`) as it came (stamp ns): the one for the end is
    /// chosen once the end is known (it may arrive after later truths).
    truths: Vec<(i64, TFMessage)>,
}

impl Seen {
    /// Drops what is stamped at or after the episode's end (`end_ns`). The nodes run on
    /// until they are stopped, and whether what they sent at the end's own instant (the
    /// answer to that frame) arrived before the watcher stopped depends on the load: only
    /// what came strictly before repeats.
    fn clip_to(&mut self, end_ns: f64) {
        let within = |t_ns: i64| (t_ns as f64) < end_ns;
        self.trajectories.retain(|t| within(t.header.stamp.to_ns()));
        self.steps.retain(|&t| within(t));
        self.refusals.retain(|r| within(r.0));
        self.chunk_latency.retain(|c| within(c.0));
        self.truths.retain(|(t, _)| within(*t));
    }

    /// The newest ground truth kept: the scene as the episode ended.
    fn end_objects(&self) -> Option<&TFMessage> {
        self.truths.iter().max_by_key(|(t, _)| *t).map(|(_, m)| m)
    }
}

/// Where sub-task `goal`'s block is against its target in the ground truth `objects`
/// (None for a grasp, or when a frame is missing).
fn place_miss(episode: &Episode, goal: &SubTaskGoal, objects: &TFMessage) -> Option<PlaceMiss> {
    let at = |i: usize| {
        let name = &episode.objects.get(i)?.name;
        let t = objects
            .transforms
            .iter()
            .find(|t| &t.child_frame_id == name)?;
        let p = &t.transform.translation;
        Some([p.x, p.y, p.z])
    };
    let (object, target, rest_z) = match *goal {
        SubTaskGoal::Grasp { .. } => return None,
        SubTaskGoal::PlaceOn { object, on, level } => {
            (object, at(on)?, stacked_centre_z(episode, object, level))
        }
        SubTaskGoal::PlaceIn { object, bowl } => {
            let b = at(bowl)?;
            (object, b, b[2] + cube_size(episode, object) / 2.0)
        }
    };
    let p = at(object)?;
    Some(PlaceMiss {
        dx_m: p[0] - target[0],
        dy_m: p[1] - target[1],
        above_m: p[2] - rest_z,
    })
}

/// A block counts as moved when it ended this far from where the scene put it
/// (sideways, or lifted) [m]: beyond what a brush of the fingers does.
const MOVED_M: f64 = 0.03;

/// The blocks (colour names) that a failed grasp `goal` moved instead of its own, from
/// the ground truth `objects` against the scene's start; blocks earlier sub-tasks
/// carried are not counted.
fn moved_instead(episode: &Episode, goal: &SubTaskGoal, objects: &TFMessage) -> Vec<String> {
    let SubTaskGoal::Grasp { object } = *goal else {
        return Vec::new();
    };
    let carried: Vec<usize> = episode
        .subtasks
        .iter()
        .filter_map(|s| match s.goal {
            SubTaskGoal::Grasp { object } => Some(object),
            _ => None,
        })
        .take_while(|&o| o != object)
        .collect();
    episode
        .objects
        .iter()
        .enumerate()
        .filter(|(i, o)| {
            *i != object && !carried.contains(i) && matches!(o.kind, ObjectKind::Cube { .. })
        })
        .filter(|(_, o)| {
            objects
                .transforms
                .iter()
                .find(|t| t.child_frame_id == o.name)
                .is_some_and(|t| {
                    let p = &t.transform.translation;
                    let start = o.position_m;
                    let sideways = (p.x - start[0]).hypot(p.y - start[1]);
                    sideways > MOVED_M || p.z - start[2] > MOVED_M
                })
        })
        .map(|(_, o)| o.color_name.clone())
        .collect()
}

/// `/sim/subtask_result`'s JSON: (sub-task, success, sim time [s]).
fn subtask_result(text: &str) -> Option<(usize, bool, f64)> {
    let v: serde_json::Value = serde_json::from_str(text).ok()?;
    Some((
        v["subtask"].as_u64()? as usize,
        v["success"].as_bool()?,
        v["t_s"].as_f64()?,
    ))
}

/// When the watcher enables the policy (lockstep): once the policy's command writer and
/// `subscribers` other subscriptions of its topic (the twin's, the recorder's) are on the
/// graph, and half a second more for the policy to have matched them too; after 30 s
/// regardless, with a warning (a graph seen only in part, as across hosts).
struct EnableGate {
    subscribers: usize,
    since: Instant,
    complete_at: Option<Instant>,
}

impl EnableGate {
    const SETTLE: Duration = Duration::from_millis(500);
    const GIVE_UP: Duration = Duration::from_secs(30);

    fn new(subscribers: usize) -> Self {
        Self {
            subscribers,
            since: Instant::now(),
            complete_at: None,
        }
    }

    /// Whether to enable now, given (policy writer seen, other subscriptions seen).
    fn open(&mut self, (writer, subscriptions): (bool, usize)) -> bool {
        if writer && subscriptions >= self.subscribers {
            let at = *self.complete_at.get_or_insert_with(Instant::now);
            return at.elapsed() >= Self::SETTLE;
        }
        self.complete_at = None;
        if self.since.elapsed() >= Self::GIVE_UP {
            eprintln!(
                "warning: enabling the policy without seeing its command topic's subscribers \
                 ({subscriptions} of {} seen): its first commands may be missing from the results",
                self.subscribers
            );
            return true;
        }
        false
    }
}

/// An episode whose nodes never produced sim time: nothing of it ran.
#[derive(Debug)]
struct NotStarted(String);

impl std::fmt::Display for NotStarted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for NotStarted {}

/// The node processes of an episode, as `--node-prefix` names them.
const NODE_NAMES: [&str; 4] = ["franka_sim", "camera_ingest", "vlm_planner", "tdp_policy"];

#[allow(clippy::too_many_arguments)]
fn run_episode(
    a: &TwinArgs,
    protocol: &Protocol,
    run: &RunSpec,
    episode: &Episode,
    labels: &[String],
    variation_params: &[String],
    dir: &Path,
) -> anyhow::Result<EpisodeResult> {
    let wall = Instant::now();
    let mut nodes = Nodes::with_prefixes(
        a.node_prefixes
            .iter()
            .map(|p| parse_prefix(p, &NODE_NAMES))
            .collect::<anyhow::Result<Vec<_>>>()?,
    );
    let p = |s: &str| ["-p".to_string(), s.to_string()];
    let mut sim_args: Vec<String> = vec![
        "--task".into(),
        protocol.task.clone(),
        "--seed".into(),
        episode.seed.to_string(),
    ];
    if protocol.lockstep {
        sim_args.push("--lockstep".into());
        sim_args.extend(p(&format!(
            "physics.lockstep_latency_s:={}",
            protocol.latency_ms / 1e3
        )));
    }
    sim_args.extend(p(&format!("cameras.noise_sigma:={}", protocol.noise_sigma)));
    for v in variation_params
        .iter()
        .chain(&run.sim_params)
        .chain(&protocol.sim_params)
    {
        sim_args.extend(p(v));
    }
    if a.record {
        // The recorder first: it subscribes to each topic only once it has discovered
        // it, and a command published before then would be missing from the bag.
        let bag = dir.join("episode");
        let _ = std::fs::remove_dir_all(&bag);
        nodes.spawn_recorder(
            "recorder",
            &[bag.display().to_string(), "--all".into()],
            dir,
            a.domain,
        )?;
    }
    nodes.spawn("franka_sim", &sim_args, dir, a.domain)?;
    // The policy images as the run was trained on them (size and front region).
    let ingest_args = vec![
        "--policy-image-from".to_string(),
        run.dir.display().to_string(),
    ];
    nodes.spawn("camera_ingest", &ingest_args, dir, a.domain)?;
    let mut planner_args = Vec::new();
    match protocol.planner {
        PlannerArg::Oracle => planner_args.extend(p("mode:=oracle")),
        PlannerArg::Vlm => planner_args.extend(p("mode:=vlm")),
        PlannerArg::Perturbed => {
            planner_args.extend(p("mode:=perturbed"));
            planner_args.extend(p(&format!(
                "perturb.cells:={}",
                protocol.perturb_cells.expect("set for perturbed")
            )));
            planner_args.extend(p(&format!("perturb.seed:={}", episode.seed)));
        }
        PlannerArg::Replay => {
            planner_args.extend(p("mode:=replay"));
            let cache = a.cache.as_ref().expect("checked");
            planner_args.extend(p(&format!(
                "cache.dir:={}",
                serde_json::to_string(&cache.display().to_string())?
            )));
        }
    }
    nodes.spawn("vlm_planner", &planner_args, dir, a.domain)?;
    let mut policy_args: Vec<String> = vec!["--checkpoint".into(), run.dir.display().to_string()];
    policy_args.extend(p("node.use_sim_time:=true"));
    // Lockstep: enabled by the watcher below once the policy's command writer and the
    // twin's and recorder's subscriptions are on the graph ([`EnableGate`]; the world
    // waits for the policy meanwhile), so that the first command is in the results and
    // the bag however slowly discovery runs.
    policy_args.extend(p(&format!("enable.at_start:={}", !protocol.lockstep)));
    // The twin's controller drops a chunk at its own path tolerance.
    let twin = franka_sim::config::SimConfig::layered(None, &[])?;
    policy_args.extend(p(&format!(
        "command.controller_path_tolerance_rad:={}",
        twin.controller.path_tolerance_rad
    )));
    if protocol.lockstep {
        // The twin applies each command this long after its frame: plan for that instant.
        policy_args.extend(p(&format!(
            "command.min_latency_ms:={}",
            protocol.latency_ms
        )));
    }
    if let Some(s) = protocol.noise_scale {
        policy_args.extend(p(&format!("sampling.noise_scale:={s}")));
    }
    for param in &protocol.policy_params {
        policy_args.extend(p(param));
    }
    nodes.spawn("tdp_policy", &policy_args, dir, a.domain)?;

    let policy_topics = tdp_policy::config::PolicyNodeConfig::layered(None, &[])?.topics;
    let n_subtasks = episode.subtasks.len();
    let limit_s = protocol.time_limit_s;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    // Wall-clock guards: no sim time at all (a node never came up), or sim time that
    // stopped advancing (a node hung).
    let startup = Duration::from_secs_f64(a.startup_timeout_s);
    let stalled = Duration::from_secs(90);
    let mut video = a.video.then(|| VideoRecorder::new(run.grid.clone()));
    let watched: anyhow::Result<(Seen, Option<String>)> = runtime.block_on(async {
        let mut settings = NodeSettings::named("tdp_eval");
        settings.domain_id = Some(a.domain);
        settings.rosout = false;
        let mut rt = NodeRuntime::start(settings)?;
        let reliable = QosProfile::ros_default();
        let results = rt.subscription::<RosString>("/sim/subtask_result", reliable)?;
        let audits =
            rt.subscription::<RosString>("/sim/controller_audit", tdp_node::qos::latched())?;
        let clock = rt.subscription::<Clock>("/clock", QosProfile::sensor_data())?;
        let chunks = rt.subscription::<ActionChunk>("/tdp/action_chunk", reliable)?;
        let truth = rt.subscription::<TFMessage>("/sim/objects", reliable)?;
        let steps = rt.subscription::<PolicyStep>("/tdp/policy/step", reliable)?;
        let commands = rt.subscription::<JointTrajectory>(&policy_topics.joint_trajectory, reliable)?;
        let enable = rt.publisher::<Bool>(&policy_topics.enable, tdp_node::qos::latched())?;
        let mut gate = protocol
            .lockstep
            .then(|| EnableGate::new(1 + usize::from(a.record)));
        let cameras = if video.is_some() {
            let sensor = QosProfile::sensor_data;
            Some((
                rt.subscription::<Image>(FRONT_COLOR, sensor())?,
                rt.subscription::<Image>(WRIST_COLOR, sensor())?,
                rt.subscription::<Image>(TOPDOWN, sensor())?,
                rt.subscription::<VoxelTrajectory>(VOXEL_TRAJECTORY, tdp_node::qos::latched())?,
                rt.subscription::<JointState>(ARM_JOINT_STATES, sensor())?,
            ))
        } else {
            None
        };
        let mut seen = Seen::default();
        let mut problem = None;
        {
            let mut results_s = std::pin::pin!(results.async_stream());
            let mut audits_s = std::pin::pin!(audits.async_stream());
            let mut clock_s = std::pin::pin!(clock.async_stream());
            let mut chunks_s = std::pin::pin!(chunks.async_stream());
            let mut truth_s = std::pin::pin!(truth.async_stream());
            let mut steps_s = std::pin::pin!(steps.async_stream());
            let mut commands_s = std::pin::pin!(commands.async_stream());
            // --video's streams (never ready without it).
            type Stream<'s, T> = std::pin::Pin<Box<dyn futures::Stream<Item = T> + 's>>;
            fn ok<T, I, E>(r: Result<(T, I), E>) -> std::future::Ready<Option<T>> {
                std::future::ready(r.ok().map(|(m, _)| m))
            }
            #[allow(clippy::type_complexity)]
            let (mut front_s, mut wrist_s, mut topdown_s, mut path_s, mut arm_s): (
                Stream<Image>,
                Stream<Image>,
                Stream<Image>,
                Stream<VoxelTrajectory>,
                Stream<JointState>,
            ) = match &cameras {
                Some((f, w, t, p, j)) => (
                    Box::pin(f.async_stream().filter_map(ok)),
                    Box::pin(w.async_stream().filter_map(ok)),
                    Box::pin(t.async_stream().filter_map(ok)),
                    Box::pin(p.async_stream().filter_map(ok)),
                    Box::pin(j.async_stream().filter_map(ok)),
                ),
                None => (
                    Box::pin(futures::stream::pending()),
                    Box::pin(futures::stream::pending()),
                    Box::pin(futures::stream::pending()),
                    Box::pin(futures::stream::pending()),
                    Box::pin(futures::stream::pending()),
                ),
            };
            let mut check = tokio::time::interval(Duration::from_millis(250));
            let mut last_advance = (0.0f64, Instant::now());
            loop {
                tokio::select! {
                    Some(Ok((m, _))) = results_s.next() => {
                        // Judged within the limit only: the world may run on a little
                        // while this loop notices the limit.
                        if let Some((i, ok, t_s)) = subtask_result(&m.data).filter(|r| r.2 < limit_s) {
                            seen.results.insert(i, (ok, t_s));
                            if !ok || seen.results.len() >= n_subtasks {
                                seen.end_s.get_or_insert(t_s);
                            }
                        }
                    }
                    Some(Ok((m, _))) = audits_s.next() => {
                        if let Ok(a) = serde_json::from_str(&m.data) {
                            seen.audit = Some(a);
                        }
                    }
                    Some(Ok((m, _))) = clock_s.next() => {
                        seen.sim_s = seen.sim_s.max(m.clock.to_ns() as f64 * 1e-9);
                    }
                    Some(Ok((m, _))) = chunks_s.next() => {
                        seen.chunk_latency.push((m.header.stamp.to_ns(), m.inference_ms));
                    }
                    Some(Ok((m, _))) = truth_s.next() => {
                        if let Some(stamp_ns) = m.transforms.first().map(|t| t.header.stamp.to_ns()) {
                            seen.truths.push((stamp_ns, m));
                        }
                    }
                    Some(Ok((m, _))) = steps_s.next() => {
                        // From the frame after the first ready one: what the first
                        // ready frame says depends on how the nodes' start-up raced.
                        let counted = seen.ready;
                        seen.ready |= m.ready;
                        if counted {
                            seen.steps.push(m.header.stamp.to_ns());
                            if !m.refusal_kind.is_empty() {
                                seen.refusals.push((m.header.stamp.to_ns(), m.refusal_kind));
                            }
                        }
                    }
                    Some(Ok((m, _))) = commands_s.next() => seen.trajectories.push(m),
                    Some(m) = front_s.next() => {
                        if let Some(v) = video.as_mut() {
                            v.on_front(&m, m.header.stamp.to_ns() as f64 * 1e-9);
                        }
                    }
                    Some(m) = wrist_s.next() => {
                        if let Some(v) = video.as_mut() {
                            v.on_wrist(m);
                        }
                    }
                    Some(m) = topdown_s.next() => {
                        if let Some(v) = video.as_mut() {
                            v.on_topdown(m);
                        }
                    }
                    Some(m) = path_s.next() => {
                        if let (Some(v), Ok((_, cells))) = (video.as_mut(), tdp_geometry::VoxelGrid::from_message(&m)) {
                            v.on_path(cells);
                        }
                    }
                    Some(m) = arm_s.next() => {
                        if let Some(v) = video.as_mut() {
                            v.on_joint_state(&m);
                        }
                    }
                    _ = check.tick() => {
                        let on_graph = || {
                            let topic = &policy_topics.joint_trajectory;
                            let writer = rt.discovered_writers().iter().any(|w| &w.topic == topic);
                            (writer, rt.remote_subscriptions(topic))
                        };
                        if gate.as_mut().is_some_and(|g| g.open(on_graph())) {
                            gate = None;
                            enable.async_publish(Bool { data: true }).await
                                .map_err(|e| anyhow::anyhow!("publishing {}: {e:?}", policy_topics.enable))?;
                        }
                        let judged = seen.results.len();
                        let failed = seen.results.values().any(|(ok, _)| !ok);
                        if judged >= n_subtasks || failed || seen.sim_s >= limit_s {
                            break;
                        }
                        if let Some(d) = nodes.died() {
                            problem = Some(d);
                            break;
                        }
                        if seen.sim_s > last_advance.0 {
                            last_advance = (seen.sim_s, Instant::now());
                        }
                        if seen.sim_s == 0.0 && last_advance.1.elapsed() > startup {
                            problem = Some(format!("no sim time after {startup:?}: the nodes did not come up (logs in {})", dir.display()));
                            break;
                        }
                        if seen.sim_s > 0.0 && last_advance.1.elapsed() > stalled {
                            problem = Some(format!(
                                "sim time stopped at {:.2} s for {stalled:?}: franka_sim waits on tdp_policy's answer (lockstep) or a node hung (logs in {})",
                                seen.sim_s, dir.display()
                            ));
                            break;
                        }
                    }
                }
            }
        }
        // Entities before the node, so the DDS teardown finds each one to remove.
        drop((results, audits, clock, chunks, truth, steps, commands, enable, cameras));
        rt.close().await;
        Ok((seen, problem))
    });
    let (mut seen, problem) = watched?;
    let end_ns = seen.end_s.unwrap_or(limit_s) * 1e9;
    seen.clip_to(end_ns);
    let mut refusals: BTreeMap<String, u64> = BTreeMap::new();
    for (_, kind) in &seen.refusals {
        *refusals.entry(kind.clone()).or_default() += 1;
    }
    let latency_ms: Vec<f64> = seen.chunk_latency.iter().map(|c| c.1).collect();
    let stop_problems = nodes.stop(Duration::from_secs(10));
    if let Some(v) = &video {
        let judged: Vec<(f64, String, bool)> = seen
            .results
            .iter()
            .map(|(i, (ok, t))| (*t, labels[*i].clone(), *ok))
            .collect();
        let title = format!("{} seed {}", run.name, episode.seed);
        let gif = dir.join("episode.gif");
        v.write_gif(&gif, &title, &judged, end_ns * 1e-9)?;
        v.write_plans(dir)?;
        if v.frames() == 0 {
            eprintln!("warning: {}: no camera frame arrived", gif.display());
        }
        if v.undecodable > 0 {
            eprintln!(
                "warning: {}: {} camera frames could not be decoded",
                gif.display(),
                v.undecodable
            );
        }
    }
    if let Some(p) = problem {
        let p = format!("{} seed {}: {p}", run.name, episode.seed);
        if seen.sim_s == 0.0 {
            return Err(NotStarted(p).into());
        }
        bail!(p);
    }
    if !stop_problems.is_empty() {
        eprintln!(
            "warning: {} seed {}: {} (logs in {})",
            run.name,
            episode.seed,
            stop_problems.join("; "),
            dir.display()
        );
    }
    let lockstep_timeouts = std::fs::read_to_string(dir.join("franka_sim.log"))
        .unwrap_or_default()
        .matches("lockstep timeout")
        .count();

    // Sub-tasks in order: one counts only if every earlier one succeeded.
    let mut all_ok = true;
    let subtasks: Vec<SubTaskOutcome> = episode
        .subtasks
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let judged = seen.results.get(&i).map(|(ok, _)| *ok);
            let ok = all_ok && judged == Some(true);
            all_ok = ok;
            SubTaskOutcome {
                label: labels[i].clone(),
                description: s.description.clone(),
                success: ok,
                judged: judged.is_some(),
            }
        })
        .collect();
    let success = all_ok;
    let first_bad = subtasks.iter().position(|s| !s.success);
    let miss =
        first_bad.and_then(|i| place_miss(episode, &episode.subtasks[i].goal, seen.end_objects()?));
    let moved_instead = match (first_bad, seen.end_objects()) {
        (Some(i), Some(objects)) => moved_instead(episode, &episode.subtasks[i].goal, objects),
        _ => Vec::new(),
    };
    let cause = (!success).then(|| {
        let first_bad = first_bad.unwrap_or(0);
        let s = &subtasks[first_bad];
        let refused: u64 = refusals
            .iter()
            .filter(|(k, _)| k.as_str() != "disabled")
            .map(|(_, v)| v)
            .sum();
        let refusal_note = if refused > 0 {
            format!(
                "; commands refused: {}",
                refusals
                    .iter()
                    .map(|(k, v)| format!("{k} {v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        } else {
            String::new()
        };
        let refusal_note = match &miss {
            Some(m) => format!("; {}{refusal_note}", m.describe()),
            None => refusal_note,
        };
        let refusal_note = if moved_instead.is_empty() {
            refusal_note
        } else {
            format!(
                "; moved the {} block instead{refusal_note}",
                moved_instead.join(" and the ")
            )
        };
        if s.judged {
            let what = if s.label.starts_with("Pick") {
                "grasp missed"
            } else {
                "wrong place or dropped"
            };
            format!(
                "{} failed ({what}: \"{}\"){refusal_note}",
                s.label, s.description
            )
        } else {
            format!(
                "timed out at {:.0} s in {} (\"{}\"){refusal_note}",
                limit_s, s.label, s.description
            )
        }
    });
    // Seams between consecutive commands, and one fingerprint of everything commanded.
    let sent: Vec<Sent> = seen
        .trajectories
        .iter()
        .filter_map(Sent::from_trajectory)
        .collect();
    let seams_rad: Vec<f64> = sent.windows(2).map(|w| seam(&w[0], &w[1]).0).collect();
    // FNV-1a over every stamp and position's bits: stable across builds and machines.
    let mut fingerprint = fnv::FnvHasher::default();
    for t in &seen.trajectories {
        fingerprint.write(&(t.header.stamp.to_ns() as u64).to_le_bytes());
        for p in &t.points {
            for x in &p.positions {
                fingerprint.write(&x.to_bits().to_le_bytes());
            }
        }
    }
    let fingerprint = fingerprint.finish();
    Ok(EpisodeResult {
        run: run.name.clone(),
        seed: episode.seed,
        training_seed: false,
        subtasks,
        success,
        cause,
        sim_s: seen.end_s.unwrap_or(seen.sim_s.min(limit_s)),
        wall_s: wall.elapsed().as_secs_f64(),
        chunks: latency_ms.len() as u64,
        commands: seen.trajectories.len() as u64,
        answered_frames: seen.steps.len() as u64,
        latency_ms,
        seams_rad,
        refusals,
        lockstep_timeouts,
        commands_fingerprint: format!("{fingerprint:016x}"),
        controller_audit: seen.audit.take(),
        place_miss: miss,
        moved_instead,
        log_dir: dir.display().to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use franka_sim::tasks::Variations;
    use tdp_msgs::geometry_msgs::msg::{Transform, TransformStamped, Vector3};

    #[test]
    fn the_twin_gets_the_runs_wrist_mount_unless_the_command_line_names_one() {
        let mount = |demo: Option<&str>, cli: &[&str]| {
            let cli: Vec<String> = cli.iter().map(|s| s.to_string()).collect();
            demo_camera_params("run", demo, &cli)
        };
        assert_eq!(
            mount(Some("behind_finger"), &["physics.timestep_s:=0.002"]).unwrap(),
            ["cameras.wrist.mount:=behind_finger"]
        );
        assert!(mount(
            Some("behind_finger"),
            &[" cameras.wrist.mount := between_fingers"]
        )
        .unwrap()
        .is_empty());
        assert!(mount(None, &[]).unwrap().is_empty());
        let err = mount(Some("on_the_elbow"), &[]).unwrap_err();
        assert!(format!("{err:#}").contains("demo_wrist_mount"), "{err:#}");
    }

    fn truth(blocks: &[(&str, [f64; 3])]) -> TFMessage {
        TFMessage {
            transforms: blocks
                .iter()
                .map(|(name, [x, y, z])| TransformStamped {
                    child_frame_id: name.to_string(),
                    transform: Transform {
                        translation: Vector3 {
                            x: *x,
                            y: *y,
                            z: *z,
                        },
                        ..Default::default()
                    },
                    ..Default::default()
                })
                .collect(),
        }
    }

    #[test]
    fn an_episode_keeps_only_what_was_stamped_before_its_end_however_late_it_came() {
        let command = |t_ms: i64| JointTrajectory {
            header: tdp_msgs::std_msgs::msg::Header {
                stamp: tdp_msgs::builtin_interfaces::msg::Time::from_ns(t_ms * 1_000_000),
                ..Default::default()
            },
            ..Default::default()
        };
        let at = |t_ms: i64, x: f64| {
            let mut m = truth(&[("block", [x, 0.0, 0.0])]);
            m.transforms[0].header.stamp =
                tdp_msgs::builtin_interfaces::msg::Time::from_ns(t_ms * 1_000_000);
            (t_ms * 1_000_000, m)
        };
        let mut seen = Seen {
            trajectories: [39_300, 40_000, 40_700].map(command).to_vec(),
            steps: vec![39_967_000_000, 40_000_000_000],
            refusals: vec![
                (39_900_000_000, "too_far".into()),
                (40_000_000_000, "too_far".into()),
            ],
            chunk_latency: vec![(39_300_000_000, 7.0), (40_000_000_000, 9.0)],
            // The end's own truth and a later one came before an earlier one.
            truths: vec![
                at(40_000, 3.0),
                at(40_100, 4.0),
                at(39_900, 2.0),
                at(39_800, 1.0),
            ],
            ..Default::default()
        };
        seen.clip_to(40.0e9);
        let stamps: Vec<i64> = seen
            .trajectories
            .iter()
            .map(|t| t.header.stamp.to_ns())
            .collect();
        assert_eq!(stamps, [39_300_000_000]);
        assert_eq!(seen.steps, [39_967_000_000]);
        assert_eq!(seen.refusals.len(), 1);
        assert_eq!(seen.chunk_latency, [(39_300_000_000, 7.0)]);
        let x = seen.end_objects().unwrap().transforms[0]
            .transform
            .translation
            .x;
        assert_eq!(
            x, 2.0,
            "the newest truth before the end, not the last to arrive"
        );
    }

    #[test]
    fn a_place_miss_is_the_block_against_its_target_in_centimetres_that_add_up() {
        let episode = Episode::generate(TaskKind::Stack(1), 5, &Variations::default());
        let place = &episode.subtasks[1].goal;
        let names: Vec<&str> = episode.objects.iter().map(|o| o.name.as_str()).collect();
        let SubTaskGoal::PlaceOn { object, on, .. } = *place else {
            panic!("stack1's second sub-task places: {place:?}")
        };
        // 4 cm blocks: resting on the other, the centre is 6 cm above the table.
        let objects = truth(&[
            (names[on], [0.5, 0.0, 0.02]),
            (names[object], [0.53, -0.04, 0.13]),
        ]);
        let m = place_miss(&episode, place, &objects).unwrap();
        assert!(
            (m.dx_m - 0.03).abs() < 1e-9 && (m.dy_m + 0.04).abs() < 1e-9,
            "{m:?}"
        );
        assert!((m.above_m - 0.07).abs() < 1e-9, "{m:?}");
        assert!((m.sideways_m() - 0.05).abs() < 1e-9);
        assert!(
            m.describe().contains("5.0 cm from its target"),
            "{}",
            m.describe()
        );
        // A grasp has no place; a frame the twin did not send gives nothing.
        assert_eq!(
            place_miss(&episode, &episode.subtasks[0].goal, &objects),
            None
        );
        assert_eq!(
            place_miss(&episode, place, &truth(&[(names[on], [0.5, 0.0, 0.02])])),
            None
        );
    }

    #[test]
    fn a_failed_grasp_names_the_blocks_it_moved_instead() {
        let variations = Variations {
            distractor_blocks: 2,
            ..Variations::default()
        };
        let episode = Episode::generate(TaskKind::Stack(2), 4, &variations);
        let at_start = |i: usize| -> (&str, [f64; 3]) {
            let o = &episode.objects[i];
            (o.name.as_str(), o.position_m)
        };
        let lifted = |i: usize, dz: f64| {
            let (name, p) = at_start(i);
            (name, [p[0], p[1], p[2] + dz])
        };
        // Objects: base 0, blocks 1 and 2 to stack, distractors 3 and 4.
        let grasp_2nd = &episode.subtasks[2].goal;
        assert_eq!(*grasp_2nd, SubTaskGoal::Grasp { object: 2 });
        let colour = |i: usize| episode.objects[i].color_name.clone();
        // The first block carried onto the base is not "instead"; a lifted distractor
        // is; a brush of 1 cm is not.
        let objects = truth(&[
            at_start(0),
            lifted(1, 0.04),
            at_start(2),
            lifted(3, 0.05),
            lifted(4, 0.01),
        ]);
        assert_eq!(
            moved_instead(&episode, grasp_2nd, &objects),
            vec![colour(3)]
        );
        // In the first grasp, block 2 pushed 4 cm sideways counts too.
        let (name, p) = at_start(2);
        let pushed = truth(&[at_start(0), at_start(1), (name, [p[0] + 0.04, p[1], p[2]])]);
        assert_eq!(
            moved_instead(&episode, &episode.subtasks[0].goal, &pushed),
            vec![colour(2)]
        );
        // A place names nothing; nothing moved names nothing.
        assert!(moved_instead(&episode, &episode.subtasks[1].goal, &objects).is_empty());
        let still = truth(&(0..5).map(at_start).collect::<Vec<_>>());
        assert!(moved_instead(&episode, grasp_2nd, &still).is_empty());
    }
}
