//! `tdp bench dds`: 1280x720 rgb8 images at 30 Hz over loopback between two processes —
//! messages lost, latency p50/p99 (stamp → received and decoded), CPU% of each side —
//! for RustDDS↔RustDDS and RustDDS↔Cyclone DDS, reliable and best effort.

use std::path::PathBuf;
use std::process::{Command, ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use futures::StreamExt;
use serde_json::json;
use tdp_msgs::sensor_msgs::msg::Image;
use tdp_msgs::RosMessage;
use tdp_node::{raw::RawPayload, system_time_ns, NodeRuntime, NodeSettings};

use super::bench_all::Figure;
use tdp_rosbag::QosProfile;

const TOPIC: &str = "/bench/image";

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Reliability {
    Reliable,
    BestEffort,
}

impl Reliability {
    fn qos(self) -> QosProfile {
        match self {
            Reliability::Reliable => QosProfile::ros_default(),
            Reliability::BestEffort => QosProfile::sensor_data(),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Reliability::Reliable => "reliable",
            Reliability::BestEffort => "best_effort",
        }
    }
}

#[derive(Debug, Args)]
pub struct DdsArgs {
    /// Publishing rate [Hz].
    #[arg(long, default_value_t = 30.0)]
    rate: f64,
    /// Seconds of traffic per run.
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Python with `cyclonedds` for the Cyclone side (default: $TDP_PYTHON).
    #[arg(long)]
    python: Option<PathBuf>,
    /// Skip the runs with a Cyclone DDS peer.
    #[arg(long)]
    rustdds_only: bool,
    #[command(flatten)]
    out: super::bench_all::FiguresOut,
}

#[derive(Debug, Args)]
pub struct PeerArgs {
    #[arg(long, value_enum)]
    role: Role,
    #[arg(long, value_enum)]
    reliability: Reliability,
    #[arg(long)]
    rate: f64,
    #[arg(long)]
    seconds: f64,
    /// Image size [px] (rgb8): 1280x720 is a camera frame, 16x4 the size of a command.
    #[arg(long, default_value_t = 1280)]
    width: u32,
    #[arg(long, default_value_t = 720)]
    height: u32,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Role {
    Pub,
    Sub,
}

/// (user + system CPU seconds) of this process so far.
pub(crate) fn cpu_seconds() -> f64 {
    // SAFETY: getrusage fills the struct we pass; all-zero bytes are a valid rusage.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: as above; RUSAGE_SELF is always valid.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    let t = |tv: libc::timeval| tv.tv_sec as f64 + tv.tv_usec as f64 * 1e-6;
    t(usage.ru_utime) + t(usage.ru_stime)
}

/// One side of a run (hidden subcommand): prints a JSON summary on stdout.
pub fn peer(a: PeerArgs) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let name = format!("tdp_bench_{}", std::process::id());
        let mut node = NodeRuntime::start(NodeSettings { rosout: false, ..NodeSettings::named(&name) })?;
        let (wall0, cpu0) = (Instant::now(), cpu_seconds());
        let summary = match a.role {
            Role::Pub => {
                let writer = node.raw_publisher(TOPIC, &Image::type_name(), a.reliability.qos())?;
                let deadline = Instant::now() + Duration::from_secs(30);
                while node.remote_subscriptions(TOPIC) == 0 && Instant::now() < deadline {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                tokio::time::sleep(Duration::from_secs(1)).await; // the match must be mutual
                let mut image = Image { height: a.height, width: a.width, encoding: "rgb8".into(), step: 3 * a.width, ..Image::default() };
                image.data = (0..a.width * a.height * 3).map(|i: u32| (i % 251) as u8).collect();
                let count = (a.rate * a.seconds).round() as u64;
                let mut ticker = tokio::time::interval(Duration::from_secs_f64(1.0 / a.rate));
                let (wall_pub, cpu_pub) = (Instant::now(), cpu_seconds());
                let mut sent = 0u64;
                let mut payload = Vec::new();
                for seq in 0..count {
                    ticker.tick().await;
                    let t = system_time_ns() as u64;
                    image.header.stamp = tdp_msgs::builtin_interfaces::msg::Time::from_ns(t as i64);
                    image.header.frame_id = seq.to_string();
                    tdp_msgs::cdr::encode_into(&image, &mut payload)?;
                    if writer.write(RawPayload { payload: payload.clone() }, None).is_ok() {
                        sent += 1;
                    }
                }
                let cpu = 100.0 * (cpu_seconds() - cpu_pub) / wall_pub.elapsed().as_secs_f64();
                tokio::time::sleep(Duration::from_secs(2)).await; // repairs
                drop(writer);
                json!({"sent": sent, "cpu_pct": cpu})
            }
            Role::Sub => {
                let reader = node.raw_subscription(TOPIC, &Image::type_name(), QosProfile { depth: 30, ..a.reliability.qos() })?;
                eprintln!("READY");
                let mut stream = std::pin::pin!(reader.as_async_stream());
                let expected = (a.rate * a.seconds).round() as usize;
                let mut latencies_ms = Vec::with_capacity(expected);
                let mut seen = std::collections::HashSet::new();
                let mut first: Option<(Instant, f64)> = None;
                let end = tokio::time::Instant::now() + Duration::from_secs_f64(a.seconds + 40.0);
                while seen.len() < expected {
                    let next = tokio::select! {
                        s = stream.next() => s,
                        _ = tokio::time::sleep_until(end) => break,
                        _ = tokio::time::sleep(Duration::from_secs(5)), if first.is_some() => break,
                    };
                    let Some(Ok(sample)) = next else { continue };
                    first.get_or_insert((Instant::now(), cpu_seconds()));
                    let image: Image = match tdp_msgs::cdr::decode(&sample.into_value().payload) {
                        Ok(i) => i,
                        Err(_) => continue,
                    };
                    let stamp = image.header.stamp.to_ns() as u64;
                    latencies_ms.push(((system_time_ns() as u64).saturating_sub(stamp)) as f64 / 1e6);
                    seen.insert(image.header.frame_id);
                }
                let (wall_first, cpu_first) = first.unwrap_or((wall0, cpu0));
                let cpu = 100.0 * (cpu_seconds() - cpu_first) / wall_first.elapsed().as_secs_f64().max(1e-3);
                latencies_ms.sort_by(f64::total_cmp);
                let pct = |p: f64| latencies_ms.get(((latencies_ms.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(f64::NAN);
                json!({"received": seen.len(), "p50_ms": pct(0.5), "p99_ms": pct(0.99), "max_ms": pct(1.0), "cpu_pct": cpu})
            }
        };
        node.close().await;
        println!("{summary}");
        Ok(ExitCode::SUCCESS)
    })
}

fn run_pair(
    mut publisher: Command,
    mut subscriber: Command,
    domain: u16,
) -> anyhow::Result<(serde_json::Value, serde_json::Value)> {
    for c in [&mut publisher, &mut subscriber] {
        c.env("ROS_DOMAIN_ID", domain.to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
    }
    let sub = subscriber.spawn().context("starting subscriber")?;
    std::thread::sleep(Duration::from_secs(2));
    let publ = publisher.spawn().context("starting publisher")?;
    let p = publ.wait_with_output()?;
    let s = sub.wait_with_output()?;
    let parse = |o: &std::process::Output, what: &str| -> anyhow::Result<serde_json::Value> {
        let text = String::from_utf8_lossy(&o.stdout);
        let Some(line) = text.lines().rev().find(|l| l.starts_with('{')) else {
            let err = String::from_utf8_lossy(&o.stderr);
            let tail: Vec<&str> = err.lines().rev().take(5).collect();
            bail!(
                "{what} printed no summary ({}); its last words:\n{}",
                o.status,
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            );
        };
        Ok(serde_json::from_str(line)?)
    };
    Ok((parse(&p, "publisher")?, parse(&s, "subscriber")?))
}

pub fn dds(a: DdsArgs) -> anyhow::Result<ExitCode> {
    if std::env::var("TDP_NETNS").as_deref() != Ok("1") {
        bail!(
            "run DDS benchmarks inside ../shared/tools/netns-run (private loopback-only network)"
        );
    }
    let tdp = std::env::current_exe()?;
    let python = a
        .python
        .clone()
        .or_else(|| std::env::var_os("TDP_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("python3"));
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/peers/cyclone_peer.py");
    let ours = |role: &str, r: Reliability| {
        let mut c = Command::new(&tdp);
        c.args([
            "bench",
            "dds-peer",
            "--role",
            role,
            "--reliability",
            if r == Reliability::Reliable {
                "reliable"
            } else {
                "best-effort"
            },
        ])
        .args([
            "--rate",
            &a.rate.to_string(),
            "--seconds",
            &a.seconds.to_string(),
        ]);
        c
    };
    let cyclone = |role: &str, r: Reliability| {
        let mut c = Command::new(&python);
        c.arg(&script).arg(format!("bench-{role}")).args([
            "--qos",
            r.name(),
            "--rate",
            &a.rate.to_string(),
            "--seconds",
            &a.seconds.to_string(),
        ]);
        c
    };
    println!("1280x720 rgb8 (2.76 MB) at {} Hz for {} s over loopback; latency = header.stamp -> received and decoded", a.rate, a.seconds);
    println!(
        "{:<22} {:<12} {:>6} {:>6} {:>9} {:>9} {:>8} {:>8}",
        "publisher -> sub", "qos", "sent", "lost", "p50 ms", "p99 ms", "pub CPU%", "sub CPU%"
    );
    let mut domain = 60;
    let mut figures = Vec::new();
    for r in [Reliability::Reliable, Reliability::BestEffort] {
        let mut pairs: Vec<(&str, Command, Command)> =
            vec![("RustDDS -> RustDDS", ours("pub", r), ours("sub", r))];
        if !a.rustdds_only {
            pairs.push(("RustDDS -> Cyclone", ours("pub", r), cyclone("sub", r)));
            pairs.push(("Cyclone -> RustDDS", cyclone("pub", r), ours("sub", r)));
            // The yardstick: what rmw_cyclonedds_cpp users get.
            pairs.push(("Cyclone -> Cyclone", cyclone("pub", r), cyclone("sub", r)));
        }
        let mut latency = std::collections::BTreeMap::new();
        for (label, p, s) in pairs {
            domain += 1;
            let (p, s) = run_pair(p, s, domain)?;
            let sent = p["sent"].as_u64().unwrap_or(0);
            let received = s["received"].as_u64().unwrap_or(0);
            println!(
                "{label:<22} {:<12} {sent:>6} {:>6} {:>9.2} {:>9.2} {:>8.0} {:>8.0}",
                r.name(),
                sent.saturating_sub(received),
                s["p50_ms"].as_f64().unwrap_or(f64::NAN),
                s["p99_ms"].as_f64().unwrap_or(f64::NAN),
                p["cpu_pct"].as_f64().unwrap_or(f64::NAN),
                s["cpu_pct"].as_f64().unwrap_or(f64::NAN),
            );
            latency.insert(
                label,
                (
                    s["p50_ms"].as_f64().unwrap_or(f64::NAN),
                    s["p99_ms"].as_f64().unwrap_or(f64::NAN),
                    sent.saturating_sub(received),
                ),
            );
        }
        let ours = latency.get("RustDDS -> RustDDS").copied();
        let yardstick = latency.get("Cyclone -> Cyclone").copied();
        if let Some((p50, p99, lost)) = ours {
            let what = format!("DDS 1280x720 rgb8 {}", r.name());
            figures.push(Figure::alone(
                format!("{what} lost"),
                "samples",
                lost as f64,
                true,
            ));
            if let Some((y50, y99, _)) = yardstick {
                let cyclone = "Cyclone DDS -> Cyclone DDS, same run";
                figures.push(Figure::against(
                    format!("{what} p50"),
                    "ms",
                    p50,
                    y50,
                    cyclone,
                    true,
                ));
                figures.push(Figure::against(
                    format!("{what} p99"),
                    "ms",
                    p99,
                    y99,
                    cyclone,
                    true,
                ));
            }
        }
    }
    a.out.write(&figures)?;
    Ok(ExitCode::SUCCESS)
}
