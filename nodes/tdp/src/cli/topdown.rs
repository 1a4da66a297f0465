//! `tdp topdown BAG --out DIR`: the planner's top-down view of a recorded frame, as PNGs.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use camera_ingest::config::CameraIngestConfig;
use camera_ingest::{decode_color, decode_depth, top_down, Intrinsics};
use clap::Args;
use image::{GrayImage, Luma};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image};
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_rosbag::BagReader;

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
    let bag = BagReader::open(&a.bag).with_context(|| format!("opening {}", a.bag.display()))?;
    let (mut info, mut color, mut tf_pose): (
        Option<CameraInfo>,
        Option<Image>,
        Option<Isometry3<f64>>,
    ) = (None, None, None);
    let mut start_ns = None;
    let mut pair = None;
    for message in bag.messages() {
        let m = message?;
        let t0 = *start_ns.get_or_insert(m.log_time_ns);
        let topic = m.topic.name.as_str();
        if topic == "/tf_static" {
            let tf: TFMessage = tdp_msgs::cdr::decode(&m.data)?;
            for t in tf.transforms {
                if t.header.frame_id == "fr3_link0" && t.child_frame_id.contains("color_optical") {
                    let (tr, q) = (t.transform.translation, t.transform.rotation);
                    tf_pose = Some(Isometry3::from_parts(
                        Translation3::new(tr.x, tr.y, tr.z),
                        UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
                    ));
                }
            }
        } else if topic == topics.front_camera_info {
            info = Some(tdp_msgs::cdr::decode(&m.data)?);
        } else if (m.log_time_ns - t0) as f64 * 1e-9 >= a.at {
            if topic == topics.front_color {
                color = Some(tdp_msgs::cdr::decode(&m.data)?);
            } else if topic == topics.front_depth {
                let depth: Image = tdp_msgs::cdr::decode(&m.data)?;
                if let Some(c) = color
                    .as_ref()
                    .filter(|c| c.header.stamp == depth.header.stamp)
                {
                    pair = Some((c.clone(), depth));
                }
            }
        }
        if pair.is_some() && info.is_some() {
            break;
        }
    }
    let Some((color, depth)) = pair else {
        bail!(
            "{}: no colour + depth pair with equal stamps on {} / {} after {} s",
            a.bag.display(),
            topics.front_color,
            topics.front_depth,
            a.at
        )
    };
    let info =
        info.with_context(|| format!("{}: no {}", a.bag.display(), topics.front_camera_info))?;
    let base_from_camera = match tf_pose {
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
