//! `tdp sim`: the MuJoCo twin without DDS — record expert demonstrations, and a montage
//! of a recorded episode's camera images for people to look at.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Subcommand, ValueEnum};
use franka_sim::config::SimConfig;
use franka_sim::tasks::{TaskKind, Variations};
use image::{imageops, RgbImage};
use indicatif::{ProgressBar, ProgressStyle};
use tdp_msgs::sensor_msgs::msg::Image;
use tdp_rosbag::BagReader;

#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Run the scripted expert in the twin and write one rosbag2 MCAP per successful
    /// episode (the real drivers' topics only), ground truth beside it
    /// (`episode_NNNN.sim.mcap`), and `summary.yaml` with the expert's success rate.
    Record(RecordArgs),
    /// A PNG montage of a recorded episode: front colour, front depth and wrist colour at
    /// a few moments.
    Montage(MontageArgs),
}

/// The twin's scene variations, by name: `tdp sim record` draws demos under them, `tdp
/// eval` evaluates under them (Colosseum's four, and RLBench's distractors).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum VariationArg {
    /// Blocks of 3 cm instead of 4 cm.
    SmallBlocks,
    /// Blocks of 5 cm.
    LargeBlocks,
    /// Block colours drawn at random (object texture).
    BlockColour,
    /// The table's colour jittered (background).
    TableColour,
    /// Two more blocks that no sub-task touches, of colours no task block has: only the
    /// instruction (or the voxel path) says which block to pick.
    Distractors,
}

/// Distractor blocks of `--variation distractors`.
const DISTRACTOR_BLOCKS: usize = 2;

/// The variations `vars` name and the franka_sim parameters that set all of them (those
/// not named to their defaults), so that the twin draws exactly the scene `Variations`
/// describes.
pub fn variation_overrides(vars: &[VariationArg]) -> (Variations, Vec<String>) {
    let mut v = Variations::default();
    for var in vars {
        match var {
            VariationArg::SmallBlocks => v.block_size_m = [0.03, 0.03],
            VariationArg::LargeBlocks => v.block_size_m = [0.05, 0.05],
            VariationArg::BlockColour => v.random_block_colors = true,
            VariationArg::TableColour => v.table_color_jitter = 0.3,
            VariationArg::Distractors => v.distractor_blocks = DISTRACTOR_BLOCKS,
        }
    }
    let params = vec![
        format!(
            "variations.block_size_m:=[{}, {}]",
            v.block_size_m[0], v.block_size_m[1]
        ),
        format!("variations.random_block_colors:={}", v.random_block_colors),
        format!("variations.table_color_jitter:={}", v.table_color_jitter),
        format!("variations.distractor_blocks:={}", v.distractor_blocks),
    ];
    (v, params)
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    /// stack1, stack2, stack4, bowl1, bowl2 or bowl3.
    #[arg(long)]
    task: String,
    /// Episodes to run (seeds seed, seed+1, …); failed ones are not kept.
    #[arg(long, default_value_t = 40)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// franka_sim config (cameras, rates, variations); default: config/franka_sim.yaml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Both cameras' size, e.g. 640x480 (realistic) or 128x128 (the policy's; default).
    #[arg(long, value_parser = parse_size)]
    camera_size: Option<(u32, u32)>,
    /// Recovery demonstrations: miss the point above the block (or the place) sideways by
    /// up to this much [m], then correct to the exact pose before descending, so that the
    /// demos show a policy the way back from a drift (config: expert.detour_m; 0 = off).
    #[arg(long)]
    detour_m: Option<f64>,
    /// The chance that a sub-task takes such a detour (config: expert.detour_probability).
    #[arg(long)]
    detour_probability: Option<f64>,
    /// Off-centre grasps: grasp each block up to this far from its centre along the
    /// fingers' free axis (at most 35 % of its edge), then place the block, not the hand,
    /// on the target, so that demos show how to place what a policy grasped off-centre
    /// (config: expert.grasp_offset_m; 0 = centred).
    #[arg(long)]
    grasp_offset_m: Option<f64>,
    /// Where the wrist camera sits on the hand: between_fingers (the default: it sees the
    /// held block and what is below it) or behind_finger (one finger fills the middle of
    /// the view). summary.yaml records it; a run trained on the demos keeps it and `tdp
    /// eval` mounts the twin's camera the same way (config: cameras.wrist.mount).
    #[arg(long)]
    wrist_mount: Option<String>,
    /// Record under a scene variation (repeatable), as `tdp eval --variation`; given, the
    /// flags replace the config's `variations`.
    #[arg(long, value_enum)]
    variation: Vec<VariationArg>,
}

#[derive(Debug, Args)]
pub struct MontageArgs {
    /// A recorded episode (rosbag2 directory or .mcap).
    bag: PathBuf,
    /// PNG to write.
    #[arg(long)]
    out: PathBuf,
    /// Moments across the episode.
    #[arg(long, default_value_t = 4)]
    frames: usize,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("{s:?}: expected WIDTHxHEIGHT, e.g. 640x480"))?;
    let w = w
        .parse()
        .map_err(|_| format!("{s:?}: width is not a number"))?;
    let h = h
        .parse()
        .map_err(|_| format!("{s:?}: height is not a number"))?;
    Ok((w, h))
}

pub fn run(c: SimCommand) -> anyhow::Result<ExitCode> {
    match c {
        SimCommand::Record(a) => record(a),
        SimCommand::Montage(a) => montage(a),
    }
}

fn record(a: RecordArgs) -> anyhow::Result<ExitCode> {
    let mut overrides = Vec::new();
    if !a.variation.is_empty() {
        overrides.extend(variation_overrides(&a.variation).1);
    }
    if let Some(m) = a.detour_m {
        overrides.push(format!("expert.detour_m:={m}"));
    }
    if let Some(p) = a.detour_probability {
        overrides.push(format!("expert.detour_probability:={p}"));
    }
    if let Some(m) = a.grasp_offset_m {
        overrides.push(format!("expert.grasp_offset_m:={m}"));
    }
    if let Some(m) = &a.wrist_mount {
        overrides.push(format!("cameras.wrist.mount:={m}"));
    }
    // Layered like a node's parameters, so the config's checks apply to the flags too.
    let mut config = SimConfig::layered(a.config.as_deref(), &overrides)?;
    if let Some((w, h)) = a.camera_size {
        config.cameras.front.width_px = w;
        config.cameras.front.height_px = h;
        config.cameras.wrist.width_px = w;
        config.cameras.wrist.height_px = h;
    }
    let task: TaskKind = a.task.parse().map_err(anyhow::Error::msg)?;
    config.check_for_task(task)?;
    let bar = ProgressBar::new(a.episodes as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} episodes, {msg} ({elapsed}, eta {eta})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_prefix(format!("recording {task}"));
    let mut kept = 0;
    let summary = franka_sim::record::record(&config, task, a.episodes, a.seed, &a.out, |e| {
        kept += usize::from(e.kept);
        if let Some(why) = &e.failure {
            bar.println(format!(
                "episode {} (seed {}): expert failed: {why}",
                e.index, e.seed
            ));
        }
        bar.set_message(format!("{kept} kept"));
        bar.inc(1);
    })?;
    bar.finish();
    println!(
        "{}: {}/{} episodes kept (expert success {:.0} %), {:.1} s; summary in {}",
        summary.task,
        summary.kept,
        summary.episodes,
        100.0 * summary.expert_success_rate,
        summary.wall_duration_s,
        a.out.join("summary.yaml").display()
    );
    Ok(ExitCode::SUCCESS)
}

fn to_rgb(img: &Image) -> anyhow::Result<RgbImage> {
    if matches!(img.encoding.as_str(), "16UC1" | "mono16" | "32FC1") {
        // Depth as grey: near = bright, 0.5 m to 2 m, black where there is no reading.
        let depth = tdp_vision::decode_depth(img)?;
        let grey = |m: f32| {
            if m.is_nan() {
                0
            } else {
                (255.0 * (1.0 - ((m - 0.5) / 1.5).clamp(0.0, 1.0))) as u8
            }
        };
        return Ok(RgbImage::from_fn(depth.width, depth.height, |x, y| {
            let v = grey(depth.at(x, y));
            image::Rgb([v, v, v])
        }));
    }
    Ok(tdp_vision::decode_color(img)?)
}

fn montage(a: MontageArgs) -> anyhow::Result<ExitCode> {
    let topics = SimConfig::load(None)?.topics;
    let wanted = [
        topics.front_color.clone(),
        topics.front_depth.clone(),
        topics.wrist_color.clone(),
    ];
    let mut frames: Vec<Vec<(u64, Image)>> = vec![Vec::new(); 3];
    let reader = BagReader::open(&a.bag)?;
    for m in reader.messages() {
        let m = m?;
        if let Some(row) = wanted.iter().position(|t| *t == m.topic.name) {
            frames[row].push((m.log_time_ns, tdp_msgs::cdr::decode::<Image>(&m.data)?));
        }
    }
    if frames.iter().any(Vec::is_empty) {
        anyhow::bail!(
            "{}: needs {} with images",
            a.bag.display(),
            wanted.join(", ")
        );
    }
    let n = a.frames.max(1);
    let tile = 192u32;
    let mut canvas = RgbImage::from_pixel(tile * n as u32, tile * 3, image::Rgb([255, 255, 255]));
    for (row, list) in frames.iter().enumerate() {
        for k in 0..n {
            let idx = if n == 1 {
                0
            } else {
                k * (list.len() - 1) / (n - 1)
            };
            let img = to_rgb(&list[idx].1)?;
            let img = imageops::resize(&img, tile, tile, imageops::FilterType::Triangle);
            imageops::replace(
                &mut canvas,
                &img,
                (k as u32 * tile) as i64,
                (row as u32 * tile) as i64,
            );
        }
    }
    write_png(&canvas, &a.out)?;
    println!(
        "wrote {} (rows: front colour, front depth, wrist colour; {n} moments)",
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn write_png(img: &RgbImage, path: &Path) -> anyhow::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    img.save(path)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
}
