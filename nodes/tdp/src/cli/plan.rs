//! `tdp plan`: one planning pass without DDS. A recorded frame (or image files) becomes
//! the top-down view; the planner decomposes the instruction and sketches a voxel path
//! for every sub-task (each starting where the previous one ended); the plan, the
//! trajectories and the prompt images are written to a folder.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, ensure, Context};
use camera_ingest::config::CameraIngestConfig;
use camera_ingest::top_down;
use clap::{Args, ValueEnum};
use image::RgbImage;
use nalgebra::{Isometry3, Point3};
use serde::Deserialize;
use serde_json::{json, Value};
use tdp_geometry::{fr3, JointMap};
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::sensor_msgs::msg::JointState;
use tdp_msgs::std_msgs::msg::Header;
use tdp_rosbag::BagReader;
use tdp_vision::{decode_color, decode_depth, DepthImage, Intrinsics};
use vlm_planner::annotate::{draw_path, encode_png};
use vlm_planner::config::{Mode, PlannerConfig};
use vlm_planner::{Backend, Plan, Planner, Trajectory, View};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PlanMode {
    /// Ask the VLM at --base-url (answers recorded under --cache).
    Vlm,
    /// Serve the answers recorded under --cache; fail on anything not recorded.
    Replay,
    /// The demonstration itself: sub-tasks and paths from the bag's gripper events and
    /// end-effector motion (needs --bag).
    Oracle,
}

#[derive(Debug, Args)]
pub struct PlanArgs {
    /// A bag with the front camera's colour, aligned depth and camera_info (and
    /// /franka/joint_states for where the gripper starts).
    #[arg(long, required_unless_present = "image", conflicts_with = "image")]
    bag: Option<PathBuf>,
    /// Front colour image file (PNG/JPEG), instead of --bag.
    #[arg(long, requires_all = ["depth", "camera_info"])]
    image: Option<PathBuf>,
    /// Aligned depth as a 16-bit PNG in millimetres (0 = no reading), same size as --image.
    #[arg(long)]
    depth: Option<PathBuf>,
    /// Camera intrinsics as a ROS calibration YAML (image_width, image_height,
    /// camera_matrix.data).
    #[arg(long)]
    camera_info: Option<PathBuf>,
    /// The instruction to plan (not needed with --mode oracle).
    #[arg(long, required_unless_present = "mode")]
    instruction: Option<String>,
    /// Chat Completions base URL (overrides vlm.base_url).
    #[arg(long)]
    base_url: Option<String>,
    /// Model name (overrides vlm.model).
    #[arg(long)]
    model: Option<String>,
    /// Where answers come from (default: the config's mode).
    #[arg(long, value_enum)]
    mode: Option<PlanMode>,
    /// Recorded answers: written in vlm mode, read in replay mode [default: OUT/vlm_cache].
    #[arg(long)]
    cache: Option<PathBuf>,
    /// Use the first frame at or after this many seconds from the bag's start.
    #[arg(long, default_value_t = 0.0)]
    at: f64,
    /// Output folder: plan.json, trajectory_N.json, front.png, topdown.png, prompt_N.png,
    /// path_N.png.
    #[arg(long)]
    out: PathBuf,
    /// Print the plan as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// vlm_planner config (default: the shipped config/vlm_planner.yaml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// camera_ingest config for topics, T_base_camera and the top-down size (default:
    /// the shipped one).
    #[arg(long)]
    ingest_config: Option<PathBuf>,
}

/// A ROS camera calibration file (what camera_calibration writes), the fields we need.
#[derive(Debug, Deserialize)]
struct CalibrationYaml {
    image_width: u32,
    image_height: u32,
    camera_matrix: Matrix,
}

#[derive(Debug, Deserialize)]
struct Matrix {
    data: Vec<f64>,
}

/// The observation a pass plans from.
struct Observation {
    front: RgbImage,
    view: View,
    ee_in_base: Point3<f64>,
    stamp: Time,
}

pub fn run(a: PlanArgs) -> anyhow::Result<ExitCode> {
    let mut config = match &a.config {
        Some(p) => PlannerConfig::load(p)?,
        None => PlannerConfig::embedded(),
    };
    if let Some(url) = &a.base_url {
        config.vlm.base_url = url.clone();
    }
    if let Some(model) = &a.model {
        config.vlm.model = model.clone();
    }
    config.mode = match a.mode {
        Some(PlanMode::Vlm) => Mode::Vlm,
        Some(PlanMode::Replay) => Mode::Replay,
        Some(PlanMode::Oracle) => Mode::Oracle,
        None => config.mode,
    };
    config.cache.dir = a.cache.clone().unwrap_or_else(|| a.out.join("vlm_cache"));
    // One pass is cheap to keep: always record in vlm mode, so it can be replayed.
    config.cache.record = true;
    ensure!(
        config.mode != Mode::Perturbed,
        "mode perturbed moves the twin's live expert waypoints: run it with `tdp eval --planner perturbed`"
    );
    let v = config.validate()?;
    let ingest = match &a.ingest_config {
        Some(p) => CameraIngestConfig::load(p)?,
        None => CameraIngestConfig::embedded(),
    }
    .validate()?;
    ensure!(
        ingest.grid == v.grid,
        "the workspace boxes of the vlm_planner and camera_ingest configs differ; the top-down view must cover the planner's grid"
    );
    let obs = observe(&a, &ingest, &v.config)?;
    let mode = v.config.mode;
    let base_frame = v.config.base_frame.clone();
    let grid = v.grid.clone();
    let annotation = v.config.annotation;
    let size_px = annotation.size_px;
    let (plan, trajectories) = if mode == Mode::Oracle {
        let bag = a
            .bag
            .as_deref()
            .context("--mode oracle reads the demonstration from --bag")?;
        oracle(bag, &v)?
    } else {
        let instruction = a
            .instruction
            .as_deref()
            .context("--instruction is needed in vlm and replay mode")?;
        let backend = Backend::from_config(&v)?;
        let planner = Planner::new(v, backend);
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        runtime.block_on(async {
            let plan = planner.decompose(instruction, &obs.front).await?;
            let mut ee = obs.ee_in_base;
            let mut trajectories = Vec::new();
            for k in 0..plan.subtasks.len() {
                let t = planner
                    .trajectory(&plan, k, &obs.view, &ee)
                    .await
                    .with_context(|| {
                        format!("sub-task {} \"{}\"", k + 1, plan.subtasks[k].description)
                    })?;
                // The next sub-task starts where this one ends.
                if let Some(last) = t.cells.last() {
                    ee = planner.grid().center_of(*last);
                }
                trajectories.push(t);
            }
            anyhow::Ok((plan, trajectories))
        })?
    };

    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let write = |name: &str, bytes: &[u8]| {
        let path = a.out.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))
    };
    write("front.png", &encode_png(&obs.front))?;
    write("topdown.png", &encode_png(&obs.view.rgb))?;
    let header = Header {
        stamp: obs.stamp,
        frame_id: base_frame,
    };
    let mut summary = Vec::new();
    for t in &trajectories {
        let k = t.subtask_index;
        let msg = vlm_planner::publish::voxel_trajectory(&grid, &plan.plan_id, t, &header)?;
        write(
            &format!("trajectory_{k}.json"),
            serde_json::to_string_pretty(&msg)?.as_bytes(),
        )?;
        if let Some(p) = &t.prompt {
            write(&format!("prompt_{k}.png"), &encode_png(&p.annotated))?;
        }
        let mut with_path = match &t.prompt {
            Some(p) => p.annotated.clone(),
            None => {
                vlm_planner::annotate::prompt_images(&obs.view.rgb, &grid, &annotation, None)
                    .annotated
            }
        };
        draw_path(&mut with_path, &grid, size_px, &t.cells);
        write(&format!("path_{k}.png"), &encode_png(&with_path))?;
        summary.push(trajectory_json(&grid, t, &msg.waypoints));
    }
    let plan_json = json!({
        "plan": vlm_planner::publish::task_plan(&plan, &header),
        "subtasks": plan.subtasks,
        "reasoning": plan.reasoning,
        "start_in_base_m": [obs.ee_in_base.x, obs.ee_in_base.y, obs.ee_in_base.z],
        "trajectories": summary,
    });
    let text = serde_json::to_string_pretty(&plan_json)?;
    write("plan.json", text.as_bytes())?;
    if a.json {
        println!("{text}");
    } else {
        println!(
            "plan {} ({}, {} sub-tasks) for \"{}\":",
            plan.plan_id,
            plan.source,
            plan.subtasks.len(),
            plan.instruction
        );
        for (s, t) in plan.subtasks.iter().zip(&trajectories) {
            let ids: Vec<String> = t
                .cells
                .iter()
                .map(|c| format!("{}/{}", grid.cell_id(c.i, c.j), c.k))
                .collect();
            println!(
                "  {}. {} [{}]: {}",
                t.subtask_index + 1,
                s.description,
                s.ends_with_gripper.as_str(),
                ids.join(" ")
            );
        }
        println!(
            "wrote plan.json, trajectory_N.json, prompt_N.png, path_N.png to {}",
            a.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn trajectory_json(grid: &tdp_geometry::VoxelGrid, t: &Trajectory, waypoints: &[u32]) -> Value {
    json!({
        "subtask_index": t.subtask_index,
        "source": t.source,
        "voxels": t.cells.iter().map(|c| json!({"cell": grid.cell_id(c.i, c.j), "level": c.k})).collect::<Vec<_>>(),
        "waypoints": waypoints,
        "answered": t.answered.iter().map(|c| json!({"cell": grid.cell_id(c.i, c.j), "level": c.k})).collect::<Vec<_>>(),
        "reasoning": t.reasoning,
    })
}

fn observe(
    a: &PlanArgs,
    ingest: &camera_ingest::config::Validated,
    planner: &vlm_planner::config::PlannerConfig,
) -> anyhow::Result<Observation> {
    let (rgb, depth, k, base_from_camera, ee, stamp) = if let Some(bag) = &a.bag {
        let frame =
            tdp_vision::bag_frame::front_frame(bag, &ingest.config.topics.frame_topics(), a.at)?;
        let base_from_camera: Isometry3<f64> =
            frame.base_from_camera.unwrap_or(ingest.base_from_camera);
        let ee = ee_from_bag(bag, frame.log_time_ns, planner)?;
        (
            decode_color(&frame.color)?,
            decode_depth(&frame.depth)?,
            Intrinsics::from_camera_info(&frame.info)?,
            base_from_camera,
            ee,
            frame.color.header.stamp,
        )
    } else {
        let (image, depth, info) = match (&a.image, &a.depth, &a.camera_info) {
            (Some(i), Some(d), Some(c)) => (i, d, c),
            _ => bail!("--image needs --depth and --camera-info"),
        };
        let rgb = image::open(image)
            .with_context(|| format!("reading {}", image.display()))?
            .to_rgb8();
        let depth = read_depth_png(depth)?;
        let calib: CalibrationYaml = tdp_node::load_yaml(info)?;
        ensure!(
            calib.camera_matrix.data.len() == 9,
            "{}: camera_matrix.data has {} values, expected 9",
            info.display(),
            calib.camera_matrix.data.len()
        );
        let m = &calib.camera_matrix.data;
        let k = Intrinsics::new(
            m[0],
            m[4],
            m[2],
            m[5],
            calib.image_width,
            calib.image_height,
        )?;
        eprintln!("gripper start: the FR3 ready pose (no joint states with --image)");
        (
            rgb,
            depth,
            k,
            ingest.base_from_camera,
            fr3::base_from_tcp(&fr3::READY_POSE_RAD) * Point3::origin(),
            Time::default(),
        )
    };
    let td = top_down(
        &rgb,
        &depth,
        &k,
        &base_from_camera,
        &ingest.grid,
        ingest.config.topdown.width_px,
        ingest.config.topdown.height_px,
    )?;
    Ok(Observation {
        front: rgb,
        view: View {
            rgb: td.rgb,
            height_m: td.height_m,
        },
        ee_in_base: ee,
        stamp,
    })
}

fn read_depth_png(path: &Path) -> anyhow::Result<DepthImage> {
    let img = image::open(path).with_context(|| format!("reading {}", path.display()))?;
    let img = match img {
        image::DynamicImage::ImageLuma16(i) => i,
        other => bail!(
            "{}: depth must be a 16-bit greyscale PNG in millimetres, got {:?}",
            path.display(),
            other.color()
        ),
    };
    Ok(DepthImage {
        width: img.width(),
        height: img.height(),
        depth_m: img
            .as_raw()
            .iter()
            .map(|mm| {
                if *mm == 0 {
                    f32::NAN
                } else {
                    f32::from(*mm) * 1e-3
                }
            })
            .collect(),
    })
}

/// The TCP at the last arm joint state logged at or before `at_ns` (the first one if
/// none is earlier); the ready pose if the bag has none.
/// The end effector at the frame: forward kinematics of the last arm joint state at or
/// before it, joints found by the planner config's names.
fn ee_from_bag(
    bag: &Path,
    at_ns: u64,
    planner: &vlm_planner::config::PlannerConfig,
) -> anyhow::Result<Point3<f64>> {
    let reader = BagReader::open(bag)?;
    let topic = &planner.topics.joint_states;
    let mut map = JointMap::new(&planner.joints.arm);
    let mut best: Option<[f64; fr3::JOINTS]> = None;
    let mut last_error = None;
    for m in reader.messages() {
        let m = m?;
        if m.topic.name != *topic {
            continue;
        }
        if best.is_some() && m.log_time_ns > at_ns {
            break;
        }
        let js: JointState = tdp_msgs::cdr::decode(&m.data)?;
        match map.positions(&js) {
            Ok(q) => best = Some(std::array::from_fn(|j| q[j])),
            Err(e) => last_error = Some(e),
        }
    }
    Ok(match best {
        Some(q) => fr3::base_from_tcp(&q) * Point3::origin(),
        None => {
            let why = last_error.map_or_else(
                || format!("no {topic} in the bag"),
                |e| format!("{topic}: {e} (set joints.arm)"),
            );
            eprintln!("gripper start: {why}; using the FR3 ready pose");
            fr3::base_from_tcp(&fr3::READY_POSE_RAD) * Point3::origin()
        }
    })
}

/// Oracle: the plan and paths the demonstration itself followed, by the demo loader's
/// segmentation (gripper events) and voxelisation (the one grid mapping).
fn oracle(
    bag: &Path,
    v: &vlm_planner::config::Validated,
) -> anyhow::Result<(Plan, Vec<Trajectory>)> {
    // Split as the planner would live: its joints, topics and gripper-event settings.
    let defaults = tdp_demo::DemoConfig::default();
    let c = &v.config;
    let cfg = tdp_demo::DemoConfig {
        workspace: c.workspace.clone(),
        arm_joints: c.joints.arm.clone(),
        finger_joints: c.joints.fingers.clone(),
        gripper: c.gripper.events(),
        control_rate_hz: c.gripper.sample_rate_hz,
        topics: tdp_demo::DemoTopics {
            arm_joint_states: c.topics.joint_states.clone(),
            gripper_joint_states: c.topics.gripper_joint_states.clone(),
            ..defaults.topics.clone()
        },
        ..defaults
    };
    let grid = cfg.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let episode = tdp_demo::load_episode(bag, &cfg, &grid, tdp_demo::LoadOptions::default())
        .with_context(|| format!("{}: not a usable demonstration", bag.display()))?;
    ensure!(
        !episode.subtasks.is_empty(),
        "{}: the demonstration has no gripper-delimited sub-task",
        bag.display()
    );
    let subtasks = episode
        .subtasks
        .iter()
        .map(|st| vlm_planner::SubTaskSpec {
            description: format!(
                "demonstrated sub-task {} (ends with gripper {})",
                st.index + 1,
                st.ends_with.as_str()
            ),
            ends_with_gripper: st.ends_with,
        })
        .collect();
    let stem = bag
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let plan = Plan {
        plan_id: format!("oracle-{stem}"),
        instruction: String::new(),
        subtasks,
        reasoning: String::new(),
        source: "oracle".into(),
    };
    let trajectories = episode
        .subtasks
        .iter()
        .enumerate()
        .map(|(k, st)| Trajectory {
            subtask_index: k,
            cells: st.voxels.clone(),
            answered: st.voxels.clone(),
            reasoning: String::new(),
            prompt: None,
            source: "oracle".into(),
        })
        .collect();
    Ok((plan, trajectories))
}
