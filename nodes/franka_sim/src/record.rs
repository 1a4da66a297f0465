//! `tdp sim record`: the expert runs episodes in the twin; each successful one becomes a
//! rosbag2 MCAP with exactly the topics a lab records on the real robot. Ground truth
//! goes to a separate bag beside it (`episode_NNNN.sim.mcap`, topics under `/sim/`).

use std::path::{Path, PathBuf};

use serde::Serialize;
use tdp_msgs::geometry_msgs::msg::PoseArray;
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image, JointState};
use tdp_msgs::std_msgs::msg::String as RosString;
use tdp_msgs::tdp_msgs::msg::SubTask;
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_rosbag::{BagWriter, QosProfile, WriterOptions};
use tdp_vision::GaussianNoise;

use crate::cell::{fr3_joint_names, Cell, CellEvent};
use crate::config::SimConfig;
use crate::demo::run_expert_episode;
use crate::driver::{self, Period, FRONT_OPTICAL_FRAME, WRIST_OPTICAL_FRAME};
use crate::sim::Sim;
use crate::tasks::{Episode, TaskKind};

/// Recorded stamps start here (2026-01-01T00:00:00Z) plus sim time, so bags carry
/// plausible dates and the same seed gives the same bag.
pub const RECORD_EPOCH_NS: u64 = 1_767_225_600_000_000_000;

/// One episode's line in `summary.yaml`.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeSummary {
    pub index: usize,
    pub seed: u64,
    pub success: bool,
    pub kept: bool,
    pub bag: Option<String>,
    pub instruction: String,
    pub subtasks: Vec<String>,
    pub subtask_success: Vec<bool>,
    pub sim_duration_s: f64,
    pub wall_duration_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
}

/// `summary.yaml`.
#[derive(Debug, Clone, Serialize)]
pub struct RecordSummary {
    pub task: String,
    pub seed: u64,
    pub episodes: usize,
    pub kept: usize,
    pub expert_success_rate: f64,
    pub camera_px: [u32; 4],
    /// Where the wrist camera sat on the hand (a policy sees the same mount or nothing
    /// it learnt).
    pub wrist_mount: crate::model::WristMount,
    /// The expert's recovery detours and off-centre grasps (none when 0).
    pub expert: crate::config::ExpertConfig,
    /// The scenes' variations (block sizes, colours, table colour, distractors).
    pub variations: crate::tasks::Variations,
    pub wall_duration_s: f64,
    pub results: Vec<EpisodeSummary>,
}

struct Topics {
    joint_states: u16,
    gripper: u16,
    front_color: u16,
    front_depth: u16,
    front_info: u16,
    wrist_color: u16,
    wrist_info: u16,
    tf_static: u16,
}

fn open_demo_bag(path: &Path, config: &SimConfig) -> anyhow::Result<(BagWriter, Topics)> {
    let mut bag = BagWriter::create(path, &WriterOptions::default())?;
    let t = &config.topics;
    // The QoS the real drivers offer (franka_ros2 / realsense2_camera with Cyclone).
    let reliable = [QosProfile::ros_default()];
    let latched = [tdp_node::qos::latched()];
    let topics = Topics {
        joint_states: bag.add_typed_topic::<JointState>(&t.joint_states, &reliable)?,
        gripper: bag.add_typed_topic::<JointState>(&t.gripper_joint_states, &reliable)?,
        front_color: bag.add_typed_topic::<Image>(&t.front_color, &reliable)?,
        front_depth: bag.add_typed_topic::<Image>(&t.front_depth, &reliable)?,
        front_info: bag.add_typed_topic::<CameraInfo>(&t.front_camera_info, &reliable)?,
        wrist_color: bag.add_typed_topic::<Image>(&t.wrist_color, &reliable)?,
        wrist_info: bag.add_typed_topic::<CameraInfo>(&t.wrist_camera_info, &reliable)?,
        tf_static: bag.add_typed_topic::<TFMessage>("/tf_static", &latched)?,
    };
    Ok((bag, topics))
}

fn ns(t_s: f64) -> u64 {
    RECORD_EPOCH_NS + (t_s * 1e9).round() as u64
}

/// Records one episode; returns the outcome and the wall time it took.
fn record_episode(
    cell: &mut Cell,
    config: &SimConfig,
    demo_path: &Path,
    truth_path: &Path,
    noise: &mut Option<GaussianNoise>,
) -> anyhow::Result<crate::demo::ExpertOutcome> {
    let (mut bag, topics) = open_demo_bag(demo_path, config)?;
    let mut truth = BagWriter::create(truth_path, &WriterOptions::default())?;
    let latched = [tdp_node::qos::latched()];
    let objects_topic =
        truth.add_typed_topic::<TFMessage>("/sim/objects", &[QosProfile::ros_default()])?;
    let subtask_topic = truth.add_typed_topic::<SubTask>("/sim/subtask", &latched)?;
    let path_topic = truth.add_typed_topic::<PoseArray>("/sim/expert/path", &latched)?;
    let result_topic =
        truth.add_typed_topic::<RosString>("/sim/subtask_result", &[QosProfile::ros_default()])?;

    let names = cell.controller.joint_names().to_vec();
    let prefix = config.joint_prefix.clone();
    let front_cfg = config.cameras.front.clone();
    let wrist_cfg = config.cameras.wrist.clone();
    let base_from_front = front_cfg
        .base_from_camera
        .to_isometry()
        .map_err(anyhow::Error::msg)?;
    let mut joints = Period::new(config.rates.joint_states_hz);
    let mut gripper = Period::new(config.rates.gripper_states_hz);
    let mut cameras = Period::new(config.rates.camera_hz);
    let mut ground_truth = Period::new(config.rates.ground_truth_hz);
    let start_s = cell.time_s();
    bag.write_message(
        topics.tf_static,
        ns(start_s),
        &driver::static_transforms(&base_from_front, config.cameras.wrist.mount, ns(start_s)),
    )?;
    let mut announced = usize::MAX;
    let plan_id = format!("sim-{}-{}", cell.episode.task, cell.episode.seed);

    let outcome = run_expert_episode(cell, 0.1, config.expert, |cell, events, expert| {
        let now = cell.time_s();
        let t_ns = ns(now);
        if joints.due(now) {
            bag.write_message(
                topics.joint_states,
                t_ns,
                &driver::arm_joint_state(&cell.sim, &names, t_ns),
            )?;
        }
        if gripper.due(now) {
            bag.write_message(
                topics.gripper,
                t_ns,
                &driver::gripper_joint_state(&cell.sim, &prefix, t_ns),
            )?;
        }
        if cameras.due(now) {
            let mut front = cell.sim.render_front()?;
            let mut wrist = cell.sim.render_wrist()?;
            if let Some(noise) = noise.as_mut() {
                noise.apply(&mut front.rgb);
                noise.apply(&mut wrist.rgb);
            }
            let (color, depth) = driver::images(&front, FRONT_OPTICAL_FRAME, t_ns);
            bag.write_message(topics.front_color, t_ns, &color)?;
            if let Some(depth) = depth {
                bag.write_message(topics.front_depth, t_ns, &depth)?;
            }
            bag.write_message(
                topics.front_info,
                t_ns,
                &driver::camera_info(
                    front_cfg.width_px,
                    front_cfg.height_px,
                    front_cfg.fovy_deg,
                    FRONT_OPTICAL_FRAME,
                    t_ns,
                ),
            )?;
            let (color, _) = driver::images(&wrist, WRIST_OPTICAL_FRAME, t_ns);
            bag.write_message(topics.wrist_color, t_ns, &color)?;
            bag.write_message(
                topics.wrist_info,
                t_ns,
                &driver::camera_info(
                    wrist_cfg.width_px,
                    wrist_cfg.height_px,
                    wrist_cfg.fovy_deg,
                    WRIST_OPTICAL_FRAME,
                    t_ns,
                ),
            )?;
        }
        if ground_truth.due(now) {
            truth.write_message(objects_topic, t_ns, &driver::object_transforms(cell, t_ns))?;
        }
        let current = cell.progress.current;
        if current != announced && current < cell.episode.subtasks.len() {
            announced = current;
            truth.write_message(subtask_topic, t_ns, &driver::subtask(cell, &plan_id, t_ns))?;
            if let Some(expert) = expert {
                truth.write_message(
                    path_topic,
                    t_ns,
                    &driver::pose_array(&expert.planned_path(), t_ns),
                )?;
            }
        }
        for e in events {
            if let CellEvent::SubTaskEnded { index, success } = e {
                truth.write_message(
                    result_topic,
                    t_ns,
                    &driver::subtask_result(*index, *success, t_ns as f64 * 1e-9),
                )?;
            }
        }
        Ok(())
    })?;
    bag.finish()?;
    truth.finish()?;
    Ok(outcome)
}

/// Records `episodes` expert episodes (seeds `seed`, `seed + 1`, …) into `out`; calls
/// `progress` after each with the summary so far.
pub fn record(
    config: &SimConfig,
    task: TaskKind,
    episodes: usize,
    seed: u64,
    out: &Path,
    mut progress: impl FnMut(&EpisodeSummary),
) -> anyhow::Result<RecordSummary> {
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("creating {}: {e}", out.display()))?;
    let started = std::time::Instant::now();
    let mut noise = (config.cameras.noise_sigma > 0.0)
        .then(|| GaussianNoise::new(config.cameras.noise_sigma, config.cameras.noise_seed));
    let mut results = Vec::new();
    let mut cell: Option<Cell> = None;
    let mut scene_key = String::new();
    for index in 0..episodes {
        let episode_seed = seed + index as u64;
        let episode = Episode::generate(task, episode_seed, &config.variations);
        // One model per distinct scene (sizes and colours live in the model).
        let spec = config.scene(&episode);
        let key = format!(
            "{:?}{:?}",
            spec.table_rgba,
            spec.objects
                .iter()
                .map(|o| (o.kind, o.rgba))
                .collect::<Vec<_>>()
        );
        if cell.is_none() || key != scene_key {
            cell = Some(Cell::new(
                Sim::new(&spec)?,
                episode.clone(),
                fr3_joint_names(&config.joint_prefix),
            ));
            scene_key = key;
        }
        let cell = cell.as_mut().expect("built above");
        cell.reset(episode.clone());
        let name = format!("episode_{index:04}");
        let demo_path: PathBuf = out.join(&name);
        let truth_path: PathBuf = out.join(format!("{name}.sim.mcap"));
        for p in [&demo_path, &truth_path] {
            if p.is_dir() {
                std::fs::remove_dir_all(p)?;
            } else if p.exists() {
                std::fs::remove_file(p)?;
            }
        }
        let t = std::time::Instant::now();
        let outcome = record_episode(cell, config, &demo_path, &truth_path, &mut noise)?;
        if !outcome.success {
            // Failed expert episodes are not demonstrations.
            let _ = std::fs::remove_dir_all(&demo_path);
            let _ = std::fs::remove_file(&truth_path);
        }
        let summary = EpisodeSummary {
            index,
            seed: episode_seed,
            success: outcome.success,
            kept: outcome.success,
            bag: outcome.success.then(|| name.clone()),
            instruction: episode.instruction.clone(),
            subtasks: episode
                .subtasks
                .iter()
                .map(|s| format!("{} ({})", s.description, s.ends_with.as_str()))
                .collect(),
            subtask_success: outcome.subtask_results.clone(),
            sim_duration_s: outcome.duration_s,
            wall_duration_s: t.elapsed().as_secs_f64(),
            failure: outcome.failure.clone(),
        };
        progress(&summary);
        results.push(summary);
    }
    let kept = results.iter().filter(|r| r.kept).count();
    let summary = RecordSummary {
        task: task.to_string(),
        seed,
        episodes,
        kept,
        expert_success_rate: if episodes == 0 {
            0.0
        } else {
            kept as f64 / episodes as f64
        },
        camera_px: [
            config.cameras.front.width_px,
            config.cameras.front.height_px,
            config.cameras.wrist.width_px,
            config.cameras.wrist.height_px,
        ],
        wrist_mount: config.cameras.wrist.mount,
        expert: config.expert,
        variations: config.variations,
        wall_duration_s: started.elapsed().as_secs_f64(),
        results,
    };
    std::fs::write(out.join("summary.yaml"), serde_yaml::to_string(&summary)?)?;
    Ok(summary)
}
