//! `tdp topdown BAG --out DIR`: the planner's top-down view of a recorded frame, as PNGs.

use std::path::PathBuf;
use std::process::ExitCode;

use camera_ingest::config::CameraIngestConfig;
use camera_ingest::top_down;
use clap::Args;
use image::{GrayImage, Luma};
use tdp_vision::{decode_color, decode_depth, Intrinsics};

#[derive(Debug, Args)]
pub struct TopDownArgs {
    /// A bag with the front camera's colour, aligned depth and camera_info.
    bag: PathBuf,
    /// Output folder for camera.png, topdown.png and height.png.
    #[arg(long)]
    out: PathBuf,
    /// Use the first frame pair at or after this many seconds from the bag's start.
    #[arg(long, default_value_t = 0.0)]
    at: f64,
    /// camera_ingest config (topics, workspace, T_base_camera); default: the shipped one.
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn run(a: TopDownArgs) -> anyhow::Result<ExitCode> {
    let config = match &a.config {
        Some(p) => CameraIngestConfig::load(p)?,
        None => CameraIngestConfig::embedded(),
    };
    let v = config.validate()?;
    let topics = &v.config.topics;
    let frame = tdp_vision::bag_frame::front_frame(&a.bag, &topics.frame_topics(), a.at)?;
    let (color, depth, info) = (frame.color, frame.depth, frame.info);
    let base_from_camera = match frame.base_from_camera {
        Some(p) => {
            eprintln!("camera pose from /tf_static");
            p
        }
        None => v.base_from_camera,
    };
    let rgb = decode_color(&color)?;
    let view = top_down(
        &rgb,
        &decode_depth(&depth)?,
        &Intrinsics::from_camera_info(&info)?,
        &base_from_camera,
        &v.grid,
        v.config.topdown.width_px,
        v.config.topdown.height_px,
    )?;
    std::fs::create_dir_all(&a.out)?;
    rgb.save(a.out.join("camera.png"))?;
    view.rgb.save(a.out.join("topdown.png"))?;
    // White = the highest point in view (at least 1 cm), so low objects still show.
    let top = view.height_m.iter().copied().fold(0.01f32, f32::max);
    let height = GrayImage::from_fn(view.rgb.width(), view.rgb.height(), |u, h| {
        Luma([(view.height_at(u, h) / top * 255.0).clamp(0.0, 255.0) as u8])
    });
    height.save(a.out.join("height.png"))?;
    println!(
        "wrote camera.png, topdown.png, height.png (white = {top:.2} m above the table) to {}",
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
