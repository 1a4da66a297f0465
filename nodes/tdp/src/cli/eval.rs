//! `tdp eval offline`: open-loop action error of a trained policy on recorded
//! demonstrations, without DDS or the twin.
//!
//! For every sample of every sub-task the policy sees what training saw (the two newest
//! policy images and states, the sub-task's voxel path) and predicts a chunk; its executed
//! rows are compared with the states the demonstration actually reached at those times
//! (row r of the chunk is the target for `r - n_obs_steps + 2` samples after the
//! observation, clamped to the sub-task as in training). Per sub-task that ends with a
//! gripper close, it also says when a chunk first has a gripper width below halfway
//! between open and closed (where tdp_policy would send its grasp), next to when the
//! demonstration's does, and how many chunks before that already would have.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use serde::Serialize;
use tdp_demo::GripperEvent;
use tdp_geometry::Cell;
use tdp_model::checkpoint::{load_json, RunDir, RunInfo};
use tdp_model::dataset::{shift_path_along_one_axis, Dataset, EpisodeData};
use tdp_model::policy::{Camera, ObsFeatures, Policy};

use super::train::DeviceArg;

#[derive(Debug, Subcommand)]
pub enum EvalCommand {
    /// Open-loop action error on recorded demonstrations (no DDS, no twin): per episode,
    /// the mean and max |predicted - demonstrated| joint position over the executed rows
    /// of every chunk [rad], the gripper width error [m], and when the predicted gripper
    /// closes (and opens) next to when the demonstration's does. Episodes the run
    /// trained on are marked `train`, held-out ones `val`, others `unseen`.
    Offline(OfflineArgs),
    /// One outcome across several evaluations of the same runs, relative to the first:
    /// the robustness curve (clean, camera noise, variations), counted again on the seeds
    /// every evaluation has; a markdown table on stdout and, with --plot, bars with
    /// intervals and k/N, e.g.
    /// `tdp eval compare clean=runs/eval/a "sigma 0.32"=runs/eval/b --plot noise.png`.
    Compare(super::eval_compare::CompareArgs),
    /// The run of one evaluation with the most successes (ties: the one listed first):
    /// a training's snapshots evaluated on validation seeds, the checkpoint then
    /// reported on other seeds. Prints the ranking on stderr and the chosen run's name
    /// alone on stdout, e.g. `best=$(tdp eval select runs/eval/validation)`
    Select(super::eval_compare::SelectArgs),
}

#[derive(Debug, Args)]
pub struct OfflineArgs {
    /// Run directory of `tdp train` (its EMA weights, config and normaliser).
    #[arg(long)]
    run: PathBuf,
    /// Recording folder (one rosbag2 directory or .mcap per episode), decoded with the
    /// run's dataset config (shares DATA/.tdp_cache/ with training).
    #[arg(long)]
    data: PathBuf,
    /// Only these episodes (bag names, e.g. episode_0003); default: all.
    #[arg(long, num_args = 1..)]
    episodes: Vec<String>,
    /// Predict a chunk every STRIDE samples of a sub-task.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// Seed of the initial diffusion noise (chunk k of an episode uses SEED + k).
    #[arg(long, default_value_t = 0)]
    seed: i64,
    /// Scale of that noise: 1 = what the policy node does; 0 starts every chunk from
    /// zeros (DDIM is deterministic, so this gives one central sample: the error that
    /// is not due to the noise draw).
    #[arg(long, default_value_t = 1.0)]
    noise_scale: f64,
    /// Gripper width below which a chunk counts as closing [m] (tdp_policy's
    /// gripper.close_below_m); default: halfway between the sub-task's open and closed
    /// demonstrated widths.
    #[arg(long)]
    close_below: Option<f64>,
    /// Gripper width above which a chunk counts as opening [m] (tdp_policy's
    /// gripper.open_above_m); default: halfway between the sub-task's closed and open
    /// demonstrated widths.
    #[arg(long)]
    open_above: Option<f64>,
    /// The voxel path each sub-task is given (TDP only), to measure how much the network
    /// follows it: `demonstrated` (what it trained on), `shifted` (the whole path moved
    /// --path-shift-cells cells along one axis, as a planner that is off would give it),
    /// `swapped` (the same sub-task's path of the next episode in DATA: another scene's).
    #[arg(long, value_enum, default_value = "demonstrated")]
    path: PathArg,
    /// Cells the `shifted` path moves (along an axis drawn per sub-task from --seed; a
    /// move that would leave the grid goes the other way, or along another axis).
    #[arg(long, default_value_t = 1)]
    path_shift_cells: u32,
    /// Print the result as JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Where to compute.
    #[arg(long, value_enum, default_value = "cpu")]
    device: DeviceArg,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
enum PathArg {
    Demonstrated,
    Shifted,
    Swapped,
}

/// Closed loop in the twin (`tdp eval --task T --run RUN`): every episode runs the
/// deployed nodes (franka_sim, camera_ingest, vlm_planner, tdp_policy) as separate
/// processes over DDS and is judged by the twin, per sub-task and per episode.
///
/// The results (DIR/results.md, results.json, success.png): success per sub-task in order
/// ("Pick 1st", "Place 1st", ...; a sub-task counts only if every earlier one succeeded)
/// and per complete episode, each as k/N with a 95 % Wilson interval; a cause for every
/// failed episode; chunk latency p50/p99 (newest frame -> chunk ready in tdp_policy) and
/// hand-over seams. In lockstep (the default) the same arguments give the same outcomes
/// on any machine load; run it inside ../shared/tools/netns-run here.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct EvalArgs {
    #[command(subcommand)]
    command: Option<EvalCommand>,
    #[command(flatten)]
    twin: super::eval_twin::TwinArgs,
}

pub fn run(a: EvalArgs) -> anyhow::Result<ExitCode> {
    match a.command {
        Some(EvalCommand::Offline(o)) => offline(o),
        Some(EvalCommand::Compare(c)) => super::eval_compare::run(c).map(|()| ExitCode::SUCCESS),
        Some(EvalCommand::Select(s)) => super::eval_compare::select(s).map(|()| ExitCode::SUCCESS),
        None => super::eval_twin::run(a.twin),
    }
}

/// The gripper timing of one sub-task that ends with a close (a grasp) or an open (a
/// release): when the executed targets cross a width threshold, demonstrated and
/// predicted.
#[derive(Debug, Clone, Serialize)]
struct GripperTiming {
    subtask: usize,
    /// Width halfway between the sub-task's first and last demonstrated widths [m].
    threshold_m: f64,
    /// First observation (sample index in the episode) with an executed target past the
    /// threshold (a policy node sends its gripper goal on such a chunk): in the
    /// demonstration, and as predicted (None = never: a policy that never opens hovers).
    demo_sample: Option<usize>,
    policy_sample: Option<usize>,
    /// Chunks predicted past the threshold before the demonstration's first one (a
    /// policy node acting on them would close too early, or drop the block).
    policy_early_chunks: usize,
    /// Share of the chunks from the demonstration's first crossing one on in which the
    /// policy crosses too (1 = it always agrees once the demonstration acts).
    policy_agrees_after: f64,
    /// Narrowest (grasp) or widest (release) executed target over the sub-task:
    /// demonstrated, predicted [m].
    demo_width_m: f64,
    policy_width_m: f64,
}

/// Sub-task `subtask`'s gripper timing from its per-observation widths (sample,
/// demonstrated, predicted): when each first goes past `threshold_m`, downwards for a
/// grasp (`closes`), upwards for a release.
fn gripper_timing(
    subtask: usize,
    widths: &[(usize, f64, f64)],
    threshold_m: f64,
    closes: bool,
) -> GripperTiming {
    let past = |w: f64| {
        if closes {
            w < threshold_m
        } else {
            w > threshold_m
        }
    };
    let demo_sample = widths.iter().find(|w| past(w.1)).map(|w| w.0);
    let after: Vec<_> = widths
        .iter()
        .filter(|w| demo_sample.is_some_and(|d| w.0 >= d))
        .collect();
    let extreme = |v: &mut dyn Iterator<Item = f64>| {
        if closes {
            v.fold(f64::INFINITY, f64::min)
        } else {
            v.fold(f64::NEG_INFINITY, f64::max)
        }
    };
    GripperTiming {
        subtask,
        threshold_m,
        demo_sample,
        policy_sample: widths.iter().find(|w| past(w.2)).map(|w| w.0),
        policy_early_chunks: widths
            .iter()
            .filter(|w| past(w.2) && demo_sample.is_none_or(|d| w.0 < d))
            .count(),
        policy_agrees_after: after.iter().filter(|w| past(w.2)).count() as f64
            / after.len().max(1) as f64,
        demo_width_m: extreme(&mut widths.iter().map(|w| w.1)),
        policy_width_m: extreme(&mut widths.iter().map(|w| w.2)),
    }
}

#[derive(Debug, Clone, Serialize)]
struct EpisodeResult {
    episode: String,
    /// train | val | unseen (from the run's run.json).
    split: &'static str,
    chunks: usize,
    joint_mean_abs_rad: f64,
    joint_max_abs_rad: f64,
    /// Mean |error| of the first and the last executed row [rad].
    joint_first_row_mean_abs_rad: f64,
    joint_last_row_mean_abs_rad: f64,
    gripper_mean_abs_m: f64,
    gripper_max_abs_m: f64,
    grasps: Vec<GripperTiming>,
    releases: Vec<GripperTiming>,
}

#[derive(Debug, Default)]
struct Acc {
    sum: f64,
    n: usize,
    max: f64,
}

impl Acc {
    fn add(&mut self, v: f64) {
        self.sum += v;
        self.n += 1;
        self.max = self.max.max(v);
    }
    fn mean(&self) -> f64 {
        self.sum / self.n.max(1) as f64
    }
}

fn offline(a: OfflineArgs) -> anyhow::Result<ExitCode> {
    let device = match a.device {
        DeviceArg::Cpu => tch::Device::Cpu,
        DeviceArg::Cuda => {
            if !tch::Cuda::is_available() {
                anyhow::bail!(
                    "--device cuda: libtorch sees no CUDA device (a CPU-only torch, or no GPU)"
                );
            }
            tch::Device::Cuda(0)
        }
    };
    let mut policy =
        Policy::load(&a.run, device).with_context(|| format!("loading {}", a.run.display()))?;
    let info: RunInfo = load_json(&RunDir::new(&a.run).info())?;
    let ds = Dataset::load(&a.data, &policy.cfg.dataset)?;
    for s in &ds.skipped {
        eprintln!("skipped {}: {} ({})", s.bag, s.reason, s.message);
    }
    for name in &a.episodes {
        if !ds.episodes.iter().any(|e| &e.name == name) {
            anyhow::bail!("{name} is not a usable episode of {}", a.data.display());
        }
    }
    if info.train_content.is_empty() {
        eprintln!(
            "note: {} predates content ids; train/val/unseen go by bag name",
            a.run.display()
        );
    }
    if a.path != PathArg::Demonstrated && !policy.needs_trajectory() {
        anyhow::bail!(
            "--path {:?}: {} is a DP run (no voxel-path input), its error does not depend on \
             the path; evaluate it with the default --path demonstrated as the yardstick",
            a.path,
            a.run.display()
        );
    }
    if a.path == PathArg::Swapped && ds.episodes.len() < 2 {
        anyhow::bail!(
            "--path swapped gives each episode the next episode's paths, and {} holds only \
             one episode: point --data at a folder with at least two",
            a.data.display()
        );
    }
    let grid = policy.cfg.dataset.validate()?;
    let mut results = Vec::new();
    let (mut shifted, mut unshiftable) = (0usize, 0usize);
    for (e, ep) in ds.episodes.iter().enumerate() {
        if !a.episodes.is_empty() && !a.episodes.contains(&ep.name) {
            continue;
        }
        let split = split_of(&info, ep);
        let paths: Vec<Vec<Cell>> = match a.path {
            PathArg::Demonstrated => ep.subtasks.iter().map(|st| st.voxels.clone()).collect(),
            PathArg::Swapped => {
                let other = &ds.episodes[(e + 1) % ds.episodes.len()];
                (0..ep.subtasks.len())
                    .map(|s| {
                        let from = other.subtasks.get(s).or(other.subtasks.last());
                        from.map_or_else(Vec::new, |st| st.voxels.clone())
                    })
                    .collect()
            }
            PathArg::Shifted => ep
                .subtasks
                .iter()
                .enumerate()
                .map(|(s, st)| {
                    let mut h = fnv::FnvHasher::default();
                    std::hash::Hasher::write(&mut h, ep.name.as_bytes());
                    let key = std::hash::Hasher::finish(&h) ^ (a.seed as u64) ^ s as u64;
                    match shift_path_along_one_axis(&grid, &st.voxels, a.path_shift_cells, key) {
                        Some(moved) => {
                            shifted += 1;
                            moved
                        }
                        None => {
                            unshiftable += 1;
                            st.voxels.clone()
                        }
                    }
                })
                .collect(),
        };
        let r = evaluate_episode(&mut policy, ep, &paths, split, &a)?;
        if !a.json {
            print_episode(&r);
        }
        results.push(r);
    }
    if results.is_empty() {
        anyhow::bail!("no episodes to evaluate in {}", a.data.display());
    }
    // Over all chunks of all episodes (episodes weighted by their chunks).
    let chunks: usize = results.iter().map(|r| r.chunks).sum();
    let weighted = |f: fn(&EpisodeResult) -> f64| {
        results.iter().map(|r| f(r) * r.chunks as f64).sum::<f64>() / chunks.max(1) as f64
    };
    let max = |f: fn(&EpisodeResult) -> f64| results.iter().map(f).fold(0.0, f64::max);
    let joint_mean = weighted(|r| r.joint_mean_abs_rad);
    let joint_max = max(|r| r.joint_max_abs_rad);
    let gripper_mean = weighted(|r| r.gripper_mean_abs_m);
    if a.json {
        let out = serde_json::json!({
            "run": a.run.display().to_string(),
            "data": a.data.display().to_string(),
            "path": a.path,
            "path_shift_cells": (a.path == PathArg::Shifted).then_some(a.path_shift_cells),
            "subtasks_left_unshifted": unshiftable,
            "chunks": chunks,
            "joint_mean_abs_rad": joint_mean,
            "joint_max_abs_rad": joint_max,
            "gripper_mean_abs_m": gripper_mean,
            "episodes": results,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        let path = match a.path {
            PathArg::Demonstrated => "the demonstrated paths".to_string(),
            PathArg::Swapped => "each sub-task given the next episode's path".to_string(),
            PathArg::Shifted => format!(
                "paths shifted {} cell(s) ({shifted} sub-tasks; {unshiftable} could not move and kept theirs)",
                a.path_shift_cells
            ),
        };
        println!(
            "all {} episodes, {chunks} chunks, {path}: joints |err| mean {joint_mean:.4} rad, max {joint_max:.4} rad; gripper |err| mean {:.4} m",
            results.len(),
            gripper_mean
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn evaluate_episode(
    policy: &mut Policy,
    ep: &EpisodeData,
    paths: &[Vec<Cell>],
    split: &'static str,
    a: &OfflineArgs,
) -> anyhow::Result<EpisodeResult> {
    let (stride, seed, noise_scale) = (a.stride.max(1), a.seed, a.noise_scale);
    let (w, h) = (
        policy.cfg.dataset.policy_image.width_px,
        policy.cfg.dataset.policy_image.height_px,
    );
    let to = policy.cfg.model.n_obs_steps;
    // Every frame encoded once; chunks share them.
    let features = ep
        .front
        .iter()
        .zip(&ep.wrist)
        .map(|(f, r)| {
            Ok(ObsFeatures {
                front: policy.encode_camera(Camera::Front, f, w, h)?,
                wrist: policy.encode_camera(Camera::Wrist, r, w, h)?,
            })
        })
        .collect::<Result<Vec<_>, tdp_model::policy::PolicyError>>()?;
    let joints = policy.cfg.dataset.arm_joints.len();
    let (mut all, mut first, mut last, mut grip) = (
        Acc::default(),
        Acc::default(),
        Acc::default(),
        Acc::default(),
    );
    let (mut grasps, mut releases) = (Vec::new(), Vec::new());
    let mut chunks = 0usize;
    for (s, st) in ep.subtasks.iter().enumerate() {
        if st.end <= st.start {
            continue;
        }
        policy.set_trajectory(&paths[s])?;
        let len = (st.end - st.start) as i64;
        let at = |rel: i64| st.start + rel.clamp(0, len - 1) as usize;
        // Per observation: (sample, narrowest demonstrated and predicted width of the
        // executed rows), and the widest.
        let mut widths: Vec<(usize, f64, f64)> = Vec::new();
        let mut widest: Vec<(usize, f64, f64)> = Vec::new();
        for t in (0..len).step_by(stride) {
            let idx: Vec<usize> = (0..to as i64)
                .map(|k| at(t - (to as i64 - 1) + k))
                .collect();
            let obs: Vec<ObsFeatures> = idx
                .iter()
                .map(|&i| ObsFeatures {
                    front: features[i].front.shallow_clone(),
                    wrist: features[i].wrist.shallow_clone(),
                })
                .collect();
            let states: Vec<&[f64]> = idx.iter().map(|&i| ep.states[i].as_slice()).collect();
            let noise = policy.noise(seed + chunks as i64) * noise_scale;
            let chunk = policy.sample(&obs, &states, &noise)?;
            chunks += 1;
            let rows = chunk.first_executed..chunk.first_executed + chunk.n_executed;
            let mut narrowest = (f64::INFINITY, f64::INFINITY);
            let mut wide = (f64::NEG_INFINITY, f64::NEG_INFINITY);
            for r in rows.clone() {
                let demo = &ep.states[at(t + r as i64 + 2 - to as i64)];
                let pred = &chunk.actions[r];
                let row_err: Vec<f64> = (0..joints).map(|j| (pred[j] - demo[j]).abs()).collect();
                for e in &row_err {
                    all.add(*e);
                    if r == rows.start {
                        first.add(*e);
                    }
                    if r + 1 == rows.end {
                        last.add(*e);
                    }
                }
                grip.add((pred[joints] - demo[joints]).abs());
                narrowest = (narrowest.0.min(demo[joints]), narrowest.1.min(pred[joints]));
                wide = (wide.0.max(demo[joints]), wide.1.max(pred[joints]));
            }
            widths.push((at(t), narrowest.0, narrowest.1));
            widest.push((at(t), wide.0, wide.1));
        }
        let (start_width, end_width) = (ep.states[st.start][joints], ep.states[st.end - 1][joints]);
        let halfway = 0.5 * (start_width + end_width);
        match st.ends_with {
            GripperEvent::Close => {
                grasps.push(gripper_timing(
                    s,
                    &widths,
                    a.close_below.unwrap_or(halfway),
                    true,
                ));
            }
            GripperEvent::Open => {
                releases.push(gripper_timing(
                    s,
                    &widest,
                    a.open_above.unwrap_or(halfway),
                    false,
                ));
            }
        }
    }
    Ok(EpisodeResult {
        episode: ep.name.clone(),
        split,
        chunks,
        joint_mean_abs_rad: all.mean(),
        joint_max_abs_rad: all.max,
        joint_first_row_mean_abs_rad: first.mean(),
        joint_last_row_mean_abs_rad: last.mean(),
        gripper_mean_abs_m: grip.mean(),
        gripper_max_abs_m: grip.max,
        grasps,
        releases,
    })
}

fn print_episode(r: &EpisodeResult) {
    println!(
        "{} [{}]: {} chunks, joints |err| mean {:.4} rad, max {:.4} rad (first row {:.4}, last row {:.4}); gripper |err| mean {:.4} m, max {:.4} m",
        r.episode,
        r.split,
        r.chunks,
        r.joint_mean_abs_rad,
        r.joint_max_abs_rad,
        r.joint_first_row_mean_abs_rad,
        r.joint_last_row_mean_abs_rad,
        r.gripper_mean_abs_m,
        r.gripper_max_abs_m
    );
    let at = |s: Option<usize>| s.map_or("never".to_string(), |s| format!("sample {s}"));
    let events = r
        .grasps
        .iter()
        .map(|g| (g, "grasp", "<", "min"))
        .chain(r.releases.iter().map(|g| (g, "release", ">", "max")));
    for (g, event, past, extreme) in events {
        println!(
            "    sub-task {} {event} (width {past} {:.3} m): demo at {}, policy at {} ({} chunks early, agrees on {:.0} % after); {extreme} width demo {:.4} m, policy {:.4} m",
            g.subtask,
            g.threshold_m,
            at(g.demo_sample),
            at(g.policy_sample),
            g.policy_early_chunks,
            100.0 * g.policy_agrees_after,
            g.demo_width_m,
            g.policy_width_m
        );
    }
}

/// Whether the run trained on `ep`, held it out, or never saw it: by what the recording
/// holds (its content id), so renaming a bag or reusing a name cannot mislabel it. Runs
/// from before content ids go by bag name.
fn split_of(
    info: &tdp_model::checkpoint::RunInfo,
    ep: &tdp_model::dataset::EpisodeData,
) -> &'static str {
    let (train, val, key) = if info.train_content.is_empty() {
        (&info.train_episodes, &info.val_episodes, ep.name.clone())
    } else {
        (&info.train_content, &info.val_content, ep.content_id())
    };
    if train.contains(&key) {
        "train"
    } else if val.contains(&key) {
        "val"
    } else {
        "unseen"
    }
}
