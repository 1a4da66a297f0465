//! `tdp bench ingest-node`: the camera_ingest process under a RealSense-like load over
//! loopback DDS — front colour 1280x720 rgb8, aligned depth 1280x720 16UC1 and wrist
//! colour 1280x720 rgb8, all at 30 Hz — fed by this process, which also receives the
//! node's policy images.
//!
//! As on the robot (one realsense2_camera process per camera), each camera is its own
//! DDS participant publishing from its own thread: the front one sends camera info,
//! colour and depth with one stamp per frame, the wrist one its colour. The receiver
//! only timestamps, so a publish in progress never delays a reading.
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
    /// When the wrist camera's frames come, as a fraction of the period after the front
    /// camera's: 0 (the worst case, as hardware-synchronised cameras do) sends all three
    /// frames at once; free-running cameras drift through every phase.
    #[arg(long, default_value_t = 0.0, value_parser = parse_phase)]
    wrist_phase: f64,
    /// DDS domain of the run.
    #[arg(long, default_value_t = 58)]
    domain: u16,
    #[command(flatten)]
    out: super::bench_all::FiguresOut,
}

fn parse_phase(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(p) if (0.0..1.0).contains(&p) => Ok(p),
        _ => Err(format!("{s} is not a fraction of a period in [0, 1)")),
    }
}

/// Calls `f` `count` times, the i-th at `start + i * period` (late calls run at once, none
/// is skipped: a camera's frames are all sent).
fn every_period(start: std::time::Instant, period: Duration, count: u64, mut f: impl FnMut()) {
    for i in 0..count {
        let due = start + period * i as u32;
        if let Some(wait) = due.checked_duration_since(std::time::Instant::now()) {
            std::thread::sleep(wait);
        }
        f();
    }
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
    let topics = config.config.topics.clone();
    let participant = |name: &str| {
        let mut settings = NodeSettings::named(name);
        settings.domain_id = Some(a.domain);
        settings.rosout = false;
        NodeRuntime::start(settings)
    };
    let count = (a.seconds * a.rate).round() as u64;
    let period = Duration::from_secs_f64(1.0 / a.rate);
    let (front, wrist, published, cpu_pct) = runtime.block_on(async {
        // realsense-ros publishes reliable by default; camera_ingest reads best effort.
        let qos = QosProfile::ros_default();
        let mut front_cam = participant("tdp_bench_front_camera")?;
        let color_pub = front_cam.publisher::<Image>(&topics.front_color, qos)?;
        let depth_pub = front_cam.publisher::<Image>(&topics.front_depth, qos)?;
        let info_pub = front_cam.publisher::<CameraInfo>(&topics.front_camera_info, qos)?;
        let mut wrist_cam = participant("tdp_bench_wrist_camera")?;
        let wrist_pub = wrist_cam.publisher::<Image>(&topics.wrist_color, qos)?;
        let mut rt = participant("tdp_bench_ingest_node")?;
        let front_sub = rt.subscription::<Image>(&topics.front_image, QosProfile::sensor_data())?;
        let wrist_sub = rt.subscription::<Image>(&topics.wrist_image, QosProfile::sensor_data())?;
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        while [&topics.front_color, &topics.front_depth]
            .iter()
            .any(|t| front_cam.remote_subscriptions(t) == 0)
            || wrist_cam.remote_subscriptions(&topics.wrist_color) == 0
        {
            if tokio::time::Instant::now() > deadline {
                bail!(
                    "camera_ingest did not subscribe to its inputs within 60 s (see its log above)"
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        tokio::time::sleep(Duration::from_secs(1)).await; // the match must be mutual
        let cpu0 = process_cpu_s(pid)?;
        let wall0 = std::time::Instant::now();
        let progress = indicatif::ProgressBar::new(count).with_message("streaming");
        let front_thread = {
            let progress = progress.clone();
            let (color_msg, depth_msg, info) = (color_msg.clone(), depth_msg, info);
            std::thread::spawn(move || {
                every_period(wall0, period, count, || {
                    let stamp = Time::from_ns(system_time_ns());
                    let mut info = info.clone();
                    info.header.stamp = stamp.clone();
                    let mut color = color_msg.clone();
                    color.header.stamp = stamp.clone();
                    let mut depth = depth_msg.clone();
                    depth.header.stamp = stamp;
                    let _ = info_pub.publish(info);
                    let _ = color_pub.publish(color);
                    let _ = depth_pub.publish(depth);
                    progress.inc(1);
                });
                (color_pub, depth_pub, info_pub)
            })
        };
        let wrist_start = wall0 + period.mul_f64(a.wrist_phase);
        let wrist_thread = std::thread::spawn(move || {
            every_period(wrist_start, period, count, || {
                let mut wrist = color_msg.clone();
                wrist.header.stamp = Time::from_ns(system_time_ns());
                wrist.header.frame_id = "wrist_camera_color_optical_frame".into();
                let _ = wrist_pub.publish(wrist);
            });
            wrist_pub
        });
        let (mut front_ms, mut wrist_ms) = (Vec::new(), Vec::new());
        let mut front_s = std::pin::pin!(front_sub.async_stream());
        let mut wrist_s = std::pin::pin!(wrist_sub.async_stream());
        // Everything published arrives within the stream time plus 2 s, or is dropped.
        let drain_until =
            tokio::time::Instant::now() + period * count as u32 + Duration::from_secs(2);
        loop {
            tokio::select! {
                Some(Ok((m, _))) = front_s.next() => {
                    front_ms.push((system_time_ns() - m.header.stamp.to_ns()) as f64 * 1e-6);
                }
                Some(Ok((m, _))) = wrist_s.next() => {
                    wrist_ms.push((system_time_ns() - m.header.stamp.to_ns()) as f64 * 1e-6);
                }
                _ = tokio::time::sleep_until(drain_until) => break,
            }
        }
        progress.finish_and_clear();
        let cpu_pct = 100.0 * (process_cpu_s(pid)? - cpu0) / wall0.elapsed().as_secs_f64();
        let front_pubs = front_thread.join().expect("front camera thread");
        let wrist_pub = wrist_thread.join().expect("wrist camera thread");
        drop((front_pubs, wrist_pub));
        for node in [front_cam, wrist_cam, rt] {
            node.close().await;
        }
        anyhow::Ok((front_ms, wrist_ms, count, cpu_pct))
    })?;
    drop(node);

    println!(
        "camera_ingest over loopback DDS: front colour + aligned depth + wrist colour, 1280x720, {} Hz, {} frames each, the wrist's {:.0} % of a period after the front's; camera_ingest {cpu_pct:.0} % CPU",
        a.rate, published, 100.0 * a.wrist_phase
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
