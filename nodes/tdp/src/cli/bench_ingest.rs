//! `tdp bench ingest`: camera_ingest's per-frame work on a 1280x720 RealSense-sized
//! frame pair (ray-cast scene), timed in-process; then the same work paced as a 30 Hz
//! stream, for the CPU it takes and the frames it would drop.

use super::stats::percentile;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use camera_ingest::config::CameraIngestConfig;
use camera_ingest::ingest::{Ingest, Output};
use clap::Args;
use nalgebra::Point3;
use tdp_msgs::sensor_msgs::msg::CameraInfo;
use tdp_msgs::sensor_msgs::msg::Image;
use tdp_msgs::std_msgs::msg::Header;
use tdp_vision::synthetic::{render, to_messages, SceneBox};
use tdp_vision::Intrinsics;

use super::bench_dds::cpu_seconds;

#[derive(Debug, Args)]
pub struct IngestArgs {
    /// Timed repetitions of each step.
    #[arg(long, default_value_t = 100)]
    runs: usize,
    /// Length of the paced stream (CPU% and dropped frames) [s]; 0 skips it.
    #[arg(long, default_value_t = 5.0)]
    stream_s: f64,
    /// Frame rate of the paced stream [Hz].
    #[arg(long, default_value_t = 30.0)]
    stream_hz: f64,
    #[command(flatten)]
    out: super::bench_all::FiguresOut,
}

/// A RealSense-like front frame set: a D435's 1280x720 colour (fx ~ fy ~ 910 px) and its
/// aligned 16UC1 depth of a red block on the table, ray-cast from the camera pose of
/// `config`, with the matching CameraInfo (unstamped).
pub(crate) fn realsense_frames(
    config: &camera_ingest::config::Validated,
) -> anyhow::Result<(Image, Image, CameraInfo)> {
    let (w, h) = (1280u32, 720u32);
    let k = Intrinsics::new(910.0, 910.0, 639.5, 359.5, w, h)?;
    let blocks = [SceneBox {
        min_in_base: Point3::new(0.47, 0.07, 0.0),
        max_in_base: Point3::new(0.53, 0.13, 0.06),
        color: [200, 30, 30],
    }];
    let (rgb, depth) = render(&k, &config.base_from_camera, &blocks);
    let header = Header {
        frame_id: "camera_color_optical_frame".into(),
        ..Default::default()
    };
    let (color, depth) = to_messages(&rgb, &depth, &header);
    let info = CameraInfo {
        header,
        width: w,
        height: h,
        k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        ..Default::default()
    };
    Ok((color, depth, info))
}

pub fn run(a: IngestArgs) -> anyhow::Result<ExitCode> {
    let mut config = CameraIngestConfig::embedded();
    config.topdown.rate_hz = 1e9; // a top-down view for every pair
    let v = config.validate()?;
    let (color_msg, mut depth_msg, info) = realsense_frames(&v)?;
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
        let [Output::TopDownDue(job)] = out2.as_slice() else {
            anyhow::bail!("the depth frame completed no pair");
        };
        job.compute()?;
        let view = t.elapsed().as_secs_f64() * 1e3;
        anyhow::ensure!(
            matches!(out.as_slice(), [Output::FrontImage(_)]),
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
    use super::bench_all::Figure;
    a.out.write(&[
        Figure::alone(
            "ingest 1280x720 -> policy image p50",
            "ms",
            percentile(&policy_ms, 0.5),
            true,
        ),
        Figure::alone(
            "ingest 1280x720 -> policy image p99",
            "ms",
            percentile(&policy_ms, 0.99),
            true,
        ),
        Figure::alone(
            "ingest 1280x720 -> top-down view p50",
            "ms",
            percentile(&topdown_ms, 0.5),
            true,
        ),
        Figure::alone(
            "ingest 1280x720 -> top-down view p99",
            "ms",
            percentile(&topdown_ms, 0.99),
            true,
        ),
    ])?;
    if a.stream_s > 0.0 {
        stream(&a, &color_msg, &depth_msg, &info)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// The node's work on a paced stream, with the shipped config (one top-down view per
/// second): each pair arrives as CDR bytes at its time, is decoded and ingested. A pair
/// still waiting when the next one arrives is dropped, as a keep-last-1 subscription
/// would (stricter than the node's sensor_data QoS, which keeps 5).
fn stream(a: &IngestArgs, color: &Image, depth: &Image, info: &CameraInfo) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.stream_hz > 0.0 && a.stream_hz.is_finite() && a.stream_s.is_finite(),
        "--stream-hz must be > 0 and --stream-s finite"
    );
    let mut ingest = Ingest::new(CameraIngestConfig::embedded().validate()?);
    ingest.on_camera_info(info)?;
    let (color_cdr, depth_cdr) = (tdp_msgs::cdr::encode(color)?, tdp_msgs::cdr::encode(depth)?);
    let period = Duration::from_secs_f64(1.0 / a.stream_hz);
    let frames = (a.stream_s * a.stream_hz).round().max(1.0) as u32;
    let (mut dropped, mut views, mut pair_ms) = (0u32, 0u32, Vec::new());
    let (start, cpu_start) = (Instant::now(), cpu_seconds());
    let mut k = 0u32;
    while k < frames {
        let arrival = start + period * k;
        if let Some(wait) = arrival.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        // Pairs that arrived while the last one was being processed: all but the newest
        // were overwritten.
        let newest = ((start.elapsed().as_secs_f64() * a.stream_hz) as u32).min(frames - 1);
        dropped += newest.saturating_sub(k);
        k = newest;
        let t = Instant::now();
        let mut c: Image = tdp_msgs::cdr::decode(&color_cdr)?;
        let mut d: Image = tdp_msgs::cdr::decode(&depth_cdr)?;
        // Stamps on the stream's clock, so the top-down view is due once per second.
        let stamp_ns = u64::from(k) * period.as_nanos() as u64;
        c.header.stamp = tdp_msgs::builtin_interfaces::msg::Time::from_ns(stamp_ns as i64);
        d.header.stamp = c.header.stamp.clone();
        ingest.on_front_color(&c)?;
        // Inline here: the stream's CPU cost is what matters, whichever thread pays it.
        for out in ingest.on_front_depth(&d)? {
            if let Output::TopDownDue(job) = out {
                job.compute()?;
                views += 1;
            }
        }
        pair_ms.push(t.elapsed().as_secs_f64() * 1e3);
        k += 1;
    }
    let (wall, cpu) = (start.elapsed().as_secs_f64(), cpu_seconds() - cpu_start);
    pair_ms.sort_by(f64::total_cmp);
    println!(
        "paced stream: {frames} pairs at {:.0} Hz over {wall:.1} s (CDR decode + ingest, shipped \
         config: {views} top-down views):",
        a.stream_hz
    );
    println!(
        "  per pair p50 {:.2} ms, max {:.2} ms; CPU {:.1}% of one core; dropped {dropped} of {frames}",
        percentile(&pair_ms, 0.5),
        pair_ms[pair_ms.len() - 1],
        100.0 * cpu / wall
    );
    Ok(())
}
