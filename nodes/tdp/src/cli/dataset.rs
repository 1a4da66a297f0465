//! `tdp dataset inspect DIR`: what training would see in a recording folder.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use camera_ingest::config::CameraIngestConfig;
use camera_ingest::top_down;
use clap::{Args, Subcommand};
use image::Rgb;
use tdp_model::dataset::Dataset;
use tdp_model::TdpConfig;

#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Episodes, sub-tasks, lengths and voxel paths of a recording folder (building or
    /// reusing its cache, DIR/.tdp_cache/), the skipped bags with their reasons, and a PNG
    /// of one sub-task's voxel trajectory over the top-down view of its first frame.
    Inspect(InspectArgs),
    /// Write synthetic pick-and-place demonstration bags (the drivers' topics, ray-cast
    /// cameras) to try the dataset and training before real or twin recordings exist.
    Synthetic(SyntheticArgs),
}

#[derive(Debug, Args)]
pub struct SyntheticArgs {
    /// Output folder; episode_NNNN/ rosbag2 directories are written into it.
    out: PathBuf,
    /// How many episodes (each with a different pick/place yaw).
    #[arg(long, default_value_t = 8)]
    episodes: usize,
    /// Seconds per episode.
    #[arg(long, default_value_t = 5.0)]
    duration_s: f64,
}

#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Recording folder (one rosbag2 directory or .mcap per episode).
    dir: PathBuf,
    /// Config (default: the shipped config/tdp.yaml); its dataset section is used.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Episode (index among the usable ones) for the PNG.
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// Sub-task of that episode for the PNG.
    #[arg(long, default_value_t = 0)]
    subtask: usize,
    /// Where to write the PNG (default: DIR/voxel_path.png).
    #[arg(long)]
    png: Option<PathBuf>,
}

pub fn run(c: DatasetCommand) -> anyhow::Result<ExitCode> {
    match c {
        DatasetCommand::Inspect(a) => inspect(a),
        DatasetCommand::Synthetic(a) => synthetic(a),
    }
}

fn synthetic(a: SyntheticArgs) -> anyhow::Result<ExitCode> {
    use tdp_demo::synthetic::{write_demo_bag, SyntheticDemo};
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    for e in 0..a.episodes {
        let demo = SyntheticDemo {
            duration_s: a.duration_s,
            close_at_s: Some(0.3 * a.duration_s),
            open_at_s: Some(0.64 * a.duration_s),
            // Spread over +-0.15 rad so episodes differ.
            yaw_offset_rad: 0.3 * (e as f64 / a.episodes.max(2).saturating_sub(1) as f64 - 0.5),
            start_ns: SyntheticDemo::default().start_ns + e as u64 * 1_000_000_000_000,
            ..Default::default()
        };
        let path = write_demo_bag(&a.out.join(format!("episode_{e:04}")), &demo)?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn inspect(a: InspectArgs) -> anyhow::Result<ExitCode> {
    let cfg = match &a.config {
        Some(p) => TdpConfig::load(p)?,
        None => TdpConfig::embedded(),
    };
    let grid = cfg.dataset.validate()?;
    let ds = Dataset::load(&a.dir, &cfg.dataset)?;
    let dt = 1.0 / cfg.dataset.control_rate_hz;
    println!(
        "{}: {} usable episodes ({} from the cache), {} skipped",
        a.dir.display(),
        ds.episodes.len(),
        ds.cached,
        ds.skipped.len()
    );
    for (e, ep) in ds.episodes.iter().enumerate() {
        println!(
            "[{e}] {}: {} samples ({:.1} s), {} sub-tasks",
            ep.name,
            ep.states.len(),
            ep.states.len() as f64 * dt,
            ep.subtasks.len()
        );
        for (s, st) in ep.subtasks.iter().enumerate() {
            let cells: Vec<String> = st
                .voxels
                .iter()
                .map(|c| format!("{}/{}", grid.cell_id(c.i, c.j), c.k))
                .collect();
            println!(
                "    sub-task {s}: samples {}..{} ({}), ends with {}, {} voxels: {}",
                st.start,
                st.end,
                st.end - st.start,
                st.ends_with.as_str(),
                st.voxels.len(),
                cells.join(" ")
            );
        }
    }
    for s in &ds.skipped {
        println!("skipped {}: {} ({})", s.bag, s.reason, s.message);
    }
    let Some(ep) = ds.episodes.get(a.episode) else {
        println!("no PNG: episode {} does not exist", a.episode);
        return Ok(ExitCode::SUCCESS);
    };
    let Some(st) = ep.subtasks.get(a.subtask) else {
        println!(
            "no PNG: episode {} has no sub-task {}",
            a.episode, a.subtask
        );
        return Ok(ExitCode::SUCCESS);
    };
    let bags = tdp_demo::episode_bags(&a.dir)?;
    let bag = bags
        .iter()
        .find(|b| {
            b.file_name()
                .is_some_and(|n| n.to_string_lossy() == ep.name)
        })
        .with_context(|| format!("{} is no longer in {}", ep.name, a.dir.display()))?;
    let frame = tdp_demo::first_rgbd_frame(bag, &cfg.dataset)?;
    let ingest = CameraIngestConfig::embedded().validate()?;
    let base_from_camera = frame.base_from_camera.unwrap_or(ingest.base_from_camera);
    let (w, h) = (
        ingest.config.topdown.width_px,
        ingest.config.topdown.height_px,
    );
    let view = top_down(
        &frame.color,
        &frame.depth,
        &frame.intrinsics,
        &base_from_camera,
        &grid,
        w,
        h,
    )?;
    let mut img = view.rgb;
    // The grid's cell borders, then the path: cell centres joined in visiting order,
    // from green (first) to red (last), the dot larger the higher the level.
    let [m, n, levels] = grid.dims();
    for i in 1..m {
        let v = (f64::from(m - i) / f64::from(m) * f64::from(h)) as u32;
        for u in 0..w {
            img.put_pixel(u, v.min(h - 1), Rgb([90, 90, 90]));
        }
    }
    for j in 1..n {
        let u = (f64::from(j) / f64::from(n) * f64::from(w)) as u32;
        for v in 0..h {
            img.put_pixel(u.min(w - 1), v, Rgb([90, 90, 90]));
        }
    }
    let pts: Vec<(f64, f64, u32)> = st
        .voxels
        .iter()
        .map(|c| {
            let (u, v) = grid.pixel_of(&grid.center_of(*c), w, h);
            (u, v, c.k)
        })
        .collect();
    let colour = |f: f64| Rgb([(255.0 * f) as u8, (255.0 * (1.0 - f)) as u8, 40]);
    let count = pts.len().max(2) - 1;
    for (k, p) in pts.windows(2).enumerate() {
        let f = k as f64 / count as f64;
        let steps = ((p[1].0 - p[0].0).abs().max((p[1].1 - p[0].1).abs()) as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (u, v) = (
                p[0].0 + (p[1].0 - p[0].0) * t,
                p[0].1 + (p[1].1 - p[0].1) * t,
            );
            if u >= 0.0 && v >= 0.0 && (u as u32) < w && (v as u32) < h {
                img.put_pixel(u as u32, v as u32, colour(f));
            }
        }
    }
    for (k, (u, v, level)) in pts.iter().enumerate() {
        let r = 2 + (4 * level / levels.max(1)) as i64;
        let c = colour(k as f64 / count as f64);
        for dy in -r..=r {
            for dx in -r..=r {
                let (x, y) = (*u as i64 + dx, *v as i64 + dy);
                if dx * dx + dy * dy <= r * r
                    && x >= 0
                    && y >= 0
                    && (x as u32) < w
                    && (y as u32) < h
                {
                    img.put_pixel(x as u32, y as u32, c);
                }
            }
        }
    }
    let out = a.png.unwrap_or_else(|| a.dir.join("voxel_path.png"));
    img.save(&out)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "wrote {}: episode {} sub-task {} ({} voxels) over the top-down view of its first frame",
        out.display(),
        a.episode,
        a.subtask,
        st.voxels.len()
    );
    Ok(ExitCode::SUCCESS)
}
