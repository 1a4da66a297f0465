//! `tdp train`: train the TDP (or DP) policy on a folder of demonstration bags.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::{ArgGroup, Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use tdp_model::checkpoint::RunDir;
use tdp_model::dataset::Dataset;
use tdp_model::train::{train, Event, Length};
use tdp_model::{TdpConfig, Variant};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    Cpu,
    Cuda,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum VariantArg {
    /// Conditioned on the sub-task's voxel trajectory.
    Tdp,
    /// Plain Diffusion Policy: the same network without the trajectory input.
    Dp,
}

/// Trains with the DDPM noise-prediction loss, AdamW, cosine schedule with warm-up and
/// EMA; validates on held-out episodes; writes resumable checkpoints (safetensors weights,
/// normaliser and config) and loss.png to the run directory. Running again on the same
/// run directory resumes it (with the same config and variant, or it refuses). With
/// `train.snapshot_every_steps` in the config it also keeps the EMA network every that
/// many steps in OUT/snapshots/step_NNNNNN/, each a run `tdp eval --run` takes: success
/// against training steps from one training.
#[derive(Debug, Args)]
#[command(group(ArgGroup::new("length").required(true).args(["steps", "epochs"])))]
pub struct TrainArgs {
    /// Recording folder: one rosbag2 directory (or .mcap) per episode, as `tdp sim
    /// record` writes; the decoded dataset is cached in DATA/.tdp_cache/.
    #[arg(long)]
    data: PathBuf,
    /// Config (default: the shipped config/tdp.yaml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run directory (created, or resumed if it holds a checkpoint).
    #[arg(long)]
    out: PathBuf,
    /// Overrides the config's model.variant.
    #[arg(long, value_enum)]
    variant: Option<VariantArg>,
    /// Optimiser steps in total (a resumed run continues up to this).
    #[arg(long)]
    steps: Option<usize>,
    /// Epochs over the training windows instead of --steps.
    #[arg(long)]
    epochs: Option<usize>,
    /// Where to compute; cuda needs a CUDA build of libtorch and a GPU.
    #[arg(long, value_enum, default_value = "cpu")]
    device: DeviceArg,
}

pub fn run(a: TrainArgs) -> anyhow::Result<ExitCode> {
    let (text, source) = match &a.config {
        Some(p) => (
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            p.display().to_string(),
        ),
        None => (
            include_str!("../../../../config/tdp.yaml").to_string(),
            "config/tdp.yaml (embedded)".to_string(),
        ),
    };
    let mut cfg = TdpConfig::parse(&text, &source)?;
    if let Some(v) = a.variant {
        cfg.model.variant = match v {
            VariantArg::Tdp => Variant::Tdp,
            VariantArg::Dp => Variant::Dp,
        };
    }
    cfg.validate()?;
    let device = match a.device {
        DeviceArg::Cpu => tch::Device::Cpu,
        DeviceArg::Cuda => {
            if !tch::Cuda::is_available() {
                bail!("--device cuda: libtorch sees no CUDA device (a CPU-only torch, or no GPU)");
            }
            tch::Device::Cuda(0)
        }
    };
    let length = match (a.steps, a.epochs) {
        (Some(s), _) => Length::Steps(s),
        (None, Some(e)) => Length::Epochs(e),
        (None, None) => bail!("give --steps or --epochs"),
    };

    let t0 = std::time::Instant::now();
    let ds = Dataset::load(&a.data, &cfg.dataset)?;
    for s in &ds.skipped {
        eprintln!("skipped {}: {} ({})", s.bag, s.reason, s.message);
    }
    let samples: usize = ds.episodes.iter().map(|e| e.states.len()).sum();
    let subtasks: usize = ds.episodes.iter().map(|e| e.subtasks.len()).sum();
    println!(
        "dataset {}: {} episodes ({} from the cache), {} skipped, {} sub-tasks, {} samples, {:.1} s",
        a.data.display(),
        ds.episodes.len(),
        ds.cached,
        ds.skipped.len(),
        subtasks,
        samples,
        t0.elapsed().as_secs_f64()
    );

    let run = RunDir::new(&a.out);
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} {pos}/{len} steps  {elapsed_precise} (eta {eta})  {msg}",
        )
        .expect("a valid template"),
    );
    // Without a terminal the bar is hidden; its lines then go to stdout.
    let say = |line: String| {
        if bar.is_hidden() {
            println!("{line}");
        } else {
            bar.println(line);
        }
    };
    const PROGRESS_EVERY: usize = 100;
    let mut last_val = None;
    let summary = train(&cfg, &text, &ds, &run, length, device, &mut |e| match e {
        Event::Start {
            train_episodes,
            val_episodes,
            train_windows,
            start_step,
            total_steps,
            parameters,
        } => {
            say(format!(
                "{} on {:?}: {:.2} M parameters, {train_episodes} train / {val_episodes} validation episodes, {train_windows} windows{}",
                cfg.model.variant.as_str(),
                device,
                *parameters as f64 / 1e6,
                if *start_step > 0 {
                    format!(", resuming at step {start_step}")
                } else {
                    String::new()
                }
            ));
            bar.set_length(*total_steps as u64);
            bar.set_position(*start_step as u64);
        }
        Event::Step {
            step,
            total_steps,
            loss,
            lr,
            samples_per_s,
        } => {
            bar.set_position(*step as u64);
            let val = last_val.map_or(String::new(), |v: f64| format!("  val {v:.4}"));
            let message = format!("loss {loss:.4}{val}  lr {lr:.2e}  {samples_per_s:.1} samples/s");
            // No terminal (a log file): a line every PROGRESS_EVERY steps instead of the bar.
            if bar.is_hidden() && (*step % PROGRESS_EVERY == 0 || step == total_steps) {
                let steps_per_s = samples_per_s / cfg.train.batch_size as f64;
                let eta_s = (total_steps - step) as f64 / steps_per_s.max(1e-9);
                println!(
                    "step {step}/{total_steps}: {message}, eta {}",
                    humantime::format_duration(Duration::from_secs(eta_s as u64))
                );
            }
            bar.set_message(message);
        }
        Event::Validation { step, loss } => {
            last_val = Some(*loss);
            if bar.is_hidden() {
                println!("step {step}: validation loss {loss:.4}");
            }
        }
        Event::Checkpoint { step } => say(format!("checkpoint at step {step}")),
        Event::Snapshot { step, dir } => say(format!("snapshot at step {step}: {}", dir.display())),
    })?;
    bar.finish();
    let h = &summary.history;
    println!(
        "trained to step {} in {:.1} s ({:.1} samples/s); training loss {} -> {}{}",
        summary.steps,
        summary.seconds,
        summary.samples_per_s,
        h.train
            .first()
            .map_or("-".into(), |l| format!("{:.4}", l.1)),
        h.train.last().map_or("-".into(), |l| format!("{:.4}", l.1)),
        h.val
            .last()
            .map_or(String::new(), |l| format!(", validation loss {:.4}", l.1)),
    );
    println!(
        "run directory {}: model.safetensors, ema.safetensors (deploy this), optimizer.safetensors, normalizer.json, config.yaml, run.json, loss.png",
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
