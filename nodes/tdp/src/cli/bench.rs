//! `tdp bench ...`: measurements side by side with a reference implementation, in one run
//! on one machine, reported as medians and ratios.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use tdp_msgs::sensor_msgs::msg::Image;
use tdp_rosbag::{BagWriter, QosProfile, WriterOptions};

use super::bench_all::{Figure, FiguresOut};

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Read throughput (MB/s) and peak memory of `tdp bag echo --json` on a bag of
    /// 1280x720 rgb8 images, next to the Python `mcap` + `mcap-ros2-support` reader doing
    /// the same job on the same file.
    BagEcho(BagEchoArgs),
    /// DDS throughput for camera images: 1280x720 rgb8 at 30 Hz for 20 s between two
    /// processes, RustDDS↔RustDDS and RustDDS↔Cyclone, reliable and best effort (lost
    /// messages, latency p50/p99, CPU%). Run inside netns-run.
    Dds(super::bench_dds::DdsArgs),
    /// camera_ingest's per-frame cost: 1280x720 colour → policy image, colour + depth →
    /// top-down view (median, p99).
    Ingest(super::bench_ingest::IngestArgs),
    /// The camera_ingest process under a RealSense-like load over loopback DDS: front
    /// colour + aligned depth + wrist colour at 1280x720 and 30 Hz, frames dropped and
    /// stamp → policy image latency (p50/p99), its CPU%. Run inside netns-run.
    IngestNode(super::bench_ingest_node::IngestNodeArgs),
    /// The planner's pre-processing per trajectory request: top-down view, grid
    /// annotation, PNG encoding (p50, p99; target <= 50 ms).
    Planner(super::bench_planner::PlannerArgs),
    /// The policy per chunk (newest frames encoded + voxel trajectory + DDIM), p50/p99,
    /// and training samples/s: tch next to the PyTorch implementation of the same network
    /// with the same weights, CPU and thread count.
    Policy(super::bench_policy::PolicyBenchArgs),
    /// The deployed tdp_policy node over loopback DDS: observation stamp → JointTrajectory
    /// latency (p50/p99), the node's frame arrival → chunk time, and the seam between
    /// chunks, with every trajectory audited against the safety rules. Run inside
    /// netns-run.
    PolicyNode(super::bench_policy_node::PolicyNodeBenchArgs),
    /// The digital twin: physics steps/s, render ms per camera frame, real-time factor
    /// with 1 kHz joint states and both cameras at 10 Hz, time to record 40 demos.
    Sim(super::bench_sim::SimBenchArgs),
    /// Every benchmark above that runs without a robot (bag-echo, policy, ingest,
    /// planner; dds, ingest-node and policy-node inside netns-run), one JSON of figures
    /// with their yardsticks, and with --baseline a check that no ratio got worse than a
    /// committed run.
    All(super::bench_all::AllArgs),
    /// One side of a `tdp bench dds` run.
    #[command(hide = true)]
    DdsPeer(super::bench_dds::PeerArgs),
}

#[derive(Debug, Args)]
pub struct BagEchoArgs {
    /// The image bag to read; generated first if it does not exist.
    #[arg(long, default_value = "target/bench/images_1280x720.mcap")]
    bag: PathBuf,
    /// Size of the generated bag in MB (10^6 bytes).
    #[arg(long, default_value_t = 520)]
    size_mb: u64,
    /// Timed runs per reader (after one warm-up run each); the median is reported.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Python with `mcap` and `mcap-ros2-support` (default: $TDP_PYTHON, then python3).
    #[arg(long)]
    python: Option<PathBuf>,
    #[command(flatten)]
    out: FiguresOut,
}

const TOPIC: &str = "/camera/camera/color/image_raw";
const WIDTH_PX: u32 = 1280;
const HEIGHT_PX: u32 = 720;

pub fn run(command: BenchCommand) -> anyhow::Result<ExitCode> {
    match command {
        BenchCommand::BagEcho(a) => bag_echo(a),
        BenchCommand::Dds(a) => super::bench_dds::dds(a),
        BenchCommand::Ingest(a) => super::bench_ingest::run(a),
        BenchCommand::IngestNode(a) => super::bench_ingest_node::run(a),
        BenchCommand::Planner(a) => super::bench_planner::run(a),
        BenchCommand::Policy(a) => super::bench_policy::run(a),
        BenchCommand::Sim(a) => super::bench_sim::run(a),
        BenchCommand::PolicyNode(a) => super::bench_policy_node::run(a),
        BenchCommand::DdsPeer(a) => super::bench_dds::peer(a),
        BenchCommand::All(a) => super::bench_all::all(a),
    }
}

/// A node process a benchmark started: killed and reaped when the benchmark ends,
/// however it ends.
pub(crate) struct KillOnDrop(pub(crate) std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Camera-like frames: a moving gradient with per-pixel noise (xorshift), so chunks
/// don't compress to nothing.
fn generate_image_bag(path: &Path, size_mb: u64) -> anyhow::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let frame_bytes = u64::from(WIDTH_PX * HEIGHT_PX * 3);
    let frames = (size_mb * 1_000_000).div_ceil(frame_bytes);
    // Uncompressed chunks: what `ros2 bag record` writes by default.
    let partial = path.with_extension("partial.mcap");
    let mut bag = BagWriter::create(
        &partial,
        &WriterOptions {
            compress: false,
            // Our own scratch file, left by an interrupted run.
            overwrite: true,
            ..WriterOptions::default()
        },
    )?;
    let channel = bag.add_typed_topic::<Image>(TOPIC, &[QosProfile::sensor_data()])?;
    let progress = ProgressBar::new(frames).with_style(ProgressStyle::with_template(
        "generating {bar:40} {pos}/{len} frames",
    )?);
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut image = Image {
        height: HEIGHT_PX,
        width: WIDTH_PX,
        encoding: "rgb8".into(),
        step: WIDTH_PX * 3,
        ..Image::default()
    };
    image.header.frame_id = "camera_color_optical_frame".into();
    for frame in 0..frames {
        let t_ns = 1_765_000_000_000_000_000 + frame * 33_333_333;
        image.header.stamp = tdp_msgs::builtin_interfaces::msg::Time::from_ns(t_ns as i64);
        image.data.clear();
        for p in 0..WIDTH_PX * HEIGHT_PX {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let base = ((p % WIDTH_PX) as u64 + frame * 4) as u8;
            image.data.extend_from_slice(&[
                base.wrapping_add(state as u8 & 15),
                (p / WIDTH_PX) as u8,
                (state >> 8) as u8,
            ]);
        }
        bag.write_message(channel, t_ns, &image)?;
        progress.inc(1);
    }
    progress.finish_and_clear();
    bag.finish()?;
    std::fs::rename(&partial, path)?;
    Ok(())
}

/// Runs a command with stdout discarded; returns (wall seconds, peak RSS in bytes).
fn measure(mut command: Command) -> anyhow::Result<(f64, u64)> {
    let start = Instant::now();
    let child = command
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {command:?}"))?;
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: plain FFI; `rusage` is a C struct that all-zero bytes initialise.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: waits for our own child; the pointers are valid for the call.
    let reaped = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    let wall_s = start.elapsed().as_secs_f64();
    if reaped != pid {
        bail!("waiting for {command:?} failed");
    }
    if !libc::WIFEXITED(status) || libc::WEXITSTATUS(status) != 0 {
        bail!("{command:?} failed (status {status})");
    }
    Ok((wall_s, usage.ru_maxrss as u64 * 1024))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bag_echo(args: BagEchoArgs) -> anyhow::Result<ExitCode> {
    if !args.bag.exists() {
        eprintln!(
            "generating {} ({} MB of {WIDTH_PX}x{HEIGHT_PX} rgb8)",
            args.bag.display(),
            args.size_mb
        );
        generate_image_bag(&args.bag, args.size_mb)?;
    }
    let size_bytes = std::fs::metadata(&args.bag)?.len();
    let python = args
        .python
        .or_else(|| std::env::var_os("TDP_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("python3"));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/peers/mcap_echo.py");
    let tdp = std::env::current_exe()?;
    let bag = args.bag.to_string_lossy().to_string();
    let echo_args = ["bag", "echo", &bag, "--topic", TOPIC, "--json"].map(String::from);
    let python_args = [
        script.to_string_lossy().to_string(),
        bag.clone(),
        TOPIC.to_string(),
    ];
    let readers = [
        ("tdp bag echo --json", tdp, echo_args.to_vec()),
        (
            "python mcap + mcap-ros2-support",
            python,
            python_args.to_vec(),
        ),
    ];
    println!(
        "bag: {} ({:.1} MB, {WIDTH_PX}x{HEIGHT_PX} rgb8)",
        args.bag.display(),
        size_bytes as f64 / 1e6
    );
    println!(
        "{:<34} {:>12} {:>10} {:>16}",
        "reader", "median s", "MB/s", "peak RSS MB"
    );
    let mut results = Vec::new();
    for (name, program, program_args) in &readers {
        let make = || {
            let mut c = Command::new(program);
            c.args(program_args);
            c
        };
        measure(make())?; // warm-up: page cache, Python imports
        let mut times = Vec::new();
        let mut peak = 0;
        for _ in 0..args.runs.max(1) {
            let (t, rss) = measure(make())?;
            times.push(t);
            peak = peak.max(rss);
        }
        let t = median(times);
        let mb_s = size_bytes as f64 / 1e6 / t;
        println!(
            "{name:<34} {t:>12.3} {mb_s:>10.0} {:>16.1}",
            peak as f64 / 1e6
        );
        results.push((t, peak));
    }
    println!(
        "tdp is {:.1}x the Python reader's throughput; its peak memory is {:.1}% of the file size",
        results[1].0 / results[0].0,
        100.0 * results[0].1 as f64 / size_bytes as f64
    );
    let mb_s = |t: f64| size_bytes as f64 / 1e6 / t;
    let python = "Python mcap + mcap-ros2-support, same bag";
    args.out.write(&[
        Figure::against(
            "bag echo --json read",
            "MB/s",
            mb_s(results[0].0),
            mb_s(results[1].0),
            python,
            false,
        ),
        Figure::against(
            "bag echo --json peak memory",
            "MB",
            results[0].1 as f64 / 1e6,
            results[1].1 as f64 / 1e6,
            python,
            true,
        ),
    ])?;
    Ok(ExitCode::SUCCESS)
}
