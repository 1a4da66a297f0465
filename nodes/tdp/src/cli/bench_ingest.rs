//! `tdp bench ingest`: camera_ingest's per-frame work on a 1280x720 RealSense-sized
//! frame pair (ray-cast scene), timed in-process.

use std::process::ExitCode;
use std::time::Instant;

use camera_ingest::config::CameraIngestConfig;
use camera_ingest::ingest::{Ingest, Output};
use camera_ingest::synthetic::{render, to_messages, SceneBox};
use camera_ingest::Intrinsics;
use clap::Args;
use nalgebra::Point3;
use tdp_msgs::sensor_msgs::msg::CameraInfo;
use tdp_msgs::std_msgs::msg::Header;

#[derive(Debug, Args)]
pub struct IngestArgs {
    /// Timed repetitions of each step.
    #[arg(long, default_value_t = 100)]
    runs: usize,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

pub fn run(a: IngestArgs) -> anyhow::Result<ExitCode> {
    let mut config = CameraIngestConfig::embedded();
    config.topdown.rate_hz = 1e9; // a top-down view for every pair
    let v = config.validate()?;
    let (w, h) = (1280u32, 720u32);
    // D435 colour at 1280x720: fx ~ fy ~ 910 px.
    let k = Intrinsics::new(910.0, 910.0, 639.5, 359.5, w, h)?;
    let blocks = [SceneBox {
        min_in_base: Point3::new(0.47, 0.07, 0.0),
        max_in_base: Point3::new(0.53, 0.13, 0.06),
        color: [200, 30, 30],
    }];
    let (rgb, depth) = render(&k, &v.base_from_camera, &blocks);
    let header = Header {
        frame_id: "camera_color_optical_frame".into(),
        ..Default::default()
    };
    let (color_msg, mut depth_msg) = to_messages(&rgb, &depth, &header);
    let info = CameraInfo {
        width: w,
        height: h,
        k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        ..Default::default()
    };
    let mut ingest = Ingest::new(v);
    ingest.on_camera_info(&info)?;

    let (mut policy_ms, mut topdown_ms) = (Vec::new(), Vec::new());
    for run in 0..a.runs + 5 {
        // A new stamp per pair, so each depth frame completes a pair and makes a view.
        let mut color = color_msg.clone();
        color.header.stamp.sec = run as i32 + 1;
        depth_msg.header.stamp.sec = run as i32 + 1;
        let t = Instant::now();
        let out = ingest.on_front_color(&color)?;
        let policy = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let out2 = ingest.on_front_depth(&depth_msg)?;
        let view = t.elapsed().as_secs_f64() * 1e3;
        anyhow::ensure!(
            matches!(out.as_slice(), [Output::FrontImage(_)])
                && matches!(out2.as_slice(), [Output::TopDown { .. }]),
            "unexpected outputs"
        );
        if run >= 5 {
            policy_ms.push(policy);
            topdown_ms.push(view);
        }
    }
    policy_ms.sort_by(f64::total_cmp);
    topdown_ms.sort_by(f64::total_cmp);
    println!(
        "camera_ingest on one core, 1280x720 rgb8 + 16UC1 aligned depth, {} runs:",
        a.runs
    );
    println!("{:<44} {:>9} {:>9}", "step", "p50 ms", "p99 ms");
    println!(
        "{:<44} {:>9.2} {:>9.2}",
        "colour frame -> 96x96 policy image",
        percentile(&policy_ms, 0.5),
        percentile(&policy_ms, 0.99)
    );
    println!(
        "{:<44} {:>9.2} {:>9.2}",
        "depth frame + pair -> 300x300 top-down + height",
        percentile(&topdown_ms, 0.5),
        percentile(&topdown_ms, 0.99)
    );
    let busy = percentile(&policy_ms, 0.5) * 30.0 / 10.0;
    println!("policy images at 30 Hz keep {busy:.1}% of one core busy");
    Ok(ExitCode::SUCCESS)
}
