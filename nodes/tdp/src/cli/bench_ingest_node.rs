//! `tdp bench ingest-node`: the camera_ingest process under a RealSense-like load over
//! loopback DDS — front colour 1280x720 rgb8, aligned depth 1280x720 16UC1 and wrist
//! colour 1280x720 rgb8, all at 30 Hz with one stamp per tick — fed by this process,
//! which also receives the node's policy images.
//!
//! Reported per output: frames published → policy images received (the rest are
//! dropped), latency from the input's stamp to the policy image received (p50/p99;
//! the node keeps the stamp), and camera_ingest's CPU%. Goal (issue 19): 0 dropped,
//! p99 <= 15 ms.

use super::stats::percentile;
use std::process::{Command, ExitCode, Stdio};
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Args;
use futures::StreamExt;
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image};
use tdp_node::{system_time_ns, NodeRuntime, NodeSettings};
use tdp_rosbag::QosProfile;

use super::bench_all::Figure;

#[derive(Debug, Args)]
pub struct IngestNodeArgs {
    /// Seconds of streaming.
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Frame rate of all three streams [Hz].
    #[arg(long, default_value_t = 30.0)]
    rate: f64,
    /// DDS domain of the run.
    #[arg(long, default_value_t = 58)]
    domain: u16,
    #[command(flatten)]
    out: super::bench_all::FiguresOut,
}

/// CPU seconds (user + system) of process `pid` so far, from /proc.
fn process_cpu_s(pid: u32) -> anyhow::Result<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // Fields after the command name (which may hold spaces) start at state (field 3).
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .context("unreadable /proc stat")?
        .1
        .split_whitespace()
        .collect();
    let ticks: f64 = fields[11].parse::<f64>()? + fields[12].parse::<f64>()?;
    // SAFETY: sysconf is a plain query.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Ok(ticks / hz)
}

pub fn run(a: IngestNodeArgs) -> anyhow::Result<ExitCode> {
    if std::env::var("TDP_NETNS").as_deref() != Ok("1") {
        bail!(
            "run DDS benchmarks inside ../shared/tools/netns-run (private loopback-only network)"
        );
    }
    let ingest_bin = std::env::current_exe()?.with_file_name("camera_ingest");
    if !ingest_bin.exists() {
        bail!(
            "{} not found: build it (cargo build --release -p camera_ingest)",
            ingest_bin.display()
        );
    }
    let node = super::bench::KillOnDrop(
        Command::new(&ingest_bin)
            .args(["-p", "node.rosout:=false"])
            .env("ROS_DOMAIN_ID", a.domain.to_string())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .context("starting camera_ingest")?,
    );
    let pid = node.0.id();

    let config = camera_ingest::config::CameraIngestConfig::embedded().validate()?;
    let (color_msg, depth_msg, info) = super::bench_ingest::realsense_frames(&config)?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let topics = &config.config.topics;
    let (front, wrist, published, cpu_pct) = runtime.block_on(async {
        let mut settings = NodeSettings::named("tdp_bench_ingest_node");
        settings.domain_id = Some(a.domain);
        settings.rosout = false;
        let mut rt = NodeRuntime::start(settings)?;
        // realsense-ros publishes reliable by default; camera_ingest reads best effort.
        let qos = QosProfile::ros_default();
        let color_pub = rt.publisher::<Image>(&topics.front_color, qos)?;
        let depth_pub = rt.publisher::<Image>(&topics.front_depth, qos)?;
        let info_pub = rt.publisher::<CameraInfo>(&topics.front_camera_info, qos)?;
        let wrist_pub = rt.publisher::<Image>(&topics.wrist_color, qos)?;
        let front_sub = rt.subscription::<Image>(&topics.front_image, QosProfile::sensor_data())?;
        let wrist_sub = rt.subscription::<Image>(&topics.wrist_image, QosProfile::sensor_data())?;
        let inputs = [&topics.front_color, &topics.front_depth, &topics.wrist_color];
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        while inputs.iter().any(|t| rt.remote_subscriptions(t) == 0) {
            if tokio::time::Instant::now() > deadline {
                bail!("camera_ingest did not subscribe to its inputs within 60 s (see its log above)");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        tokio::time::sleep(Duration::from_secs(1)).await; // the match must be mutual
        let (mut front_ms, mut wrist_ms) = (Vec::new(), Vec::new());
        let mut front_s = std::pin::pin!(front_sub.async_stream());
        let mut wrist_s = std::pin::pin!(wrist_sub.async_stream());
        let count = (a.seconds * a.rate).round() as u64;
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / a.rate));
        let mut published = 0u64;
        let cpu0 = process_cpu_s(pid)?;
        let wall0 = tokio::time::Instant::now();
        let mut drain_until: Option<tokio::time::Instant> = None;
        let progress = indicatif::ProgressBar::new(count).with_message("streaming");
        loop {
            tokio::select! {
                _ = tick.tick(), if published < count => {
                    let stamp = Time::from_ns(system_time_ns());
                    let mut color = color_msg.clone();
                    color.header.stamp = stamp.clone();
                    let mut depth = depth_msg.clone();
                    depth.header.stamp = stamp.clone();
                    let mut wrist = color_msg.clone();
                    wrist.header.stamp = stamp.clone();
                    wrist.header.frame_id = "wrist_camera_color_optical_frame".into();
                    let mut info = info.clone();
                    info.header.stamp = stamp;
                    let _ = info_pub.publish(info);
                    let _ = color_pub.publish(color);
                    let _ = depth_pub.publish(depth);
                    let _ = wrist_pub.publish(wrist);
                    published += 1;
                    progress.set_position(published);
                    if published == count {
                        drain_until = Some(tokio::time::Instant::now() + Duration::from_secs(2));
                    }
                }
                Some(Ok((m, _))) = front_s.next() => {
                    front_ms.push((system_time_ns() - m.header.stamp.to_ns()) as f64 * 1e-6);
                }
                Some(Ok((m, _))) = wrist_s.next() => {
                    wrist_ms.push((system_time_ns() - m.header.stamp.to_ns()) as f64 * 1e-6);
                }
                _ = tokio::time::sleep_until(drain_until.unwrap_or(wall0 + Duration::from_secs(3600))), if drain_until.is_some() => break,
            }
        }
        progress.finish_and_clear();
        let cpu_pct = 100.0 * (process_cpu_s(pid)? - cpu0) / wall0.elapsed().as_secs_f64();
        drop((color_pub, depth_pub, info_pub, wrist_pub));
        rt.close().await;
        anyhow::Ok((front_ms, wrist_ms, published, cpu_pct))
    })?;
    drop(node);

    println!(
        "camera_ingest over loopback DDS: front colour + aligned depth + wrist colour, 1280x720, {} Hz, {} frames each; camera_ingest {cpu_pct:.0} % CPU",
        a.rate, published
    );
    println!(
        "{:<22} {:>9} {:>8} {:>9} {:>9}",
        "output", "received", "dropped", "p50 ms", "p99 ms"
    );
    let mut figures = Vec::new();
    for (name, ms) in [
        ("front policy image", &front),
        ("wrist policy image", &wrist),
    ] {
        let dropped = published.saturating_sub(ms.len() as u64);
        let (p50, p99) = (percentile(ms, 0.5), percentile(ms, 0.99));
        println!(
            "{name:<22} {:>9} {dropped:>8} {p50:>9.2} {p99:>9.2}",
            ms.len()
        );
        let what = format!("camera_ingest 3 x 720p 30 Hz -> {name}");
        figures.push(Figure::alone(
            format!("{what} dropped"),
            "frames",
            dropped as f64,
            true,
        ));
        figures.push(Figure::alone(format!("{what} p50"), "ms", p50, true));
        figures.push(Figure::alone(format!("{what} p99"), "ms", p99, true));
    }
    println!("goal: 0 dropped, p99 <= 15 ms");
    a.out.write(&figures)?;
    Ok(ExitCode::SUCCESS)
}
