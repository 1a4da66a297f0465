//! `tdp bench dds`: 1280x720 rgb8 images at 30 Hz over loopback between two processes —
//! messages lost, latency p50/p99 (stamp → received and decoded), CPU% of each side —
//! for RustDDS↔RustDDS and RustDDS↔Cyclone DDS, reliable and best effort, to one
//! subscriber or several of the same topic (`--subscribers 1,2,4`: the fan-out of a
//! camera that the policy, the planner and a recorder all read).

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
    /// Subscriber processes of the one topic, a row each (comma-separated); latency and
    /// CPU are the worst and the mean subscriber's, lost counts every subscriber's.
    #[arg(long, value_delimiter = ',', default_value = "1")]
    subscribers: Vec<usize>,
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
    /// The publisher starts once this many subscribers have matched.
    #[arg(long, default_value_t = 1)]
    subscribers: usize,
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
                while node.remote_subscriptions(TOPIC) < a.subscribers && Instant::now() < deadline {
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

/// Runs one publisher and its subscribers on `domain`; returns their JSON summaries.
fn run_group(
    mut publisher: Command,
    mut subscribers: Vec<Command>,
    domain: u16,
) -> anyhow::Result<(serde_json::Value, Vec<serde_json::Value>)> {
    for c in std::iter::once(&mut publisher).chain(subscribers.iter_mut()) {
        c.env("ROS_DOMAIN_ID", domain.to_string())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
    }
    let subs = subscribers
        .iter_mut()
        .map(|s| s.spawn().context("starting subscriber"))
        .collect::<anyhow::Result<Vec<_>>>()?;
    std::thread::sleep(Duration::from_secs(2));
    let publ = publisher.spawn().context("starting publisher")?;
    let p = publ.wait_with_output()?;
    let s = subs
        .into_iter()
        .map(|s| s.wait_with_output())
        .collect::<Result<Vec<_>, _>>()?;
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
    let subs = s
        .iter()
        .map(|o| parse(o, "subscriber"))
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((parse(&p, "publisher")?, subs))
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
    let ours = |role: &str, r: Reliability, subscribers: usize| {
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
            "--subscribers",
            &subscribers.to_string(),
        ]);
        c
    };
    let cyclone = |role: &str, r: Reliability, subscribers: usize| {
        let mut c = Command::new(&python);
        c.arg(&script).arg(format!("bench-{role}")).args([
            "--qos",
            r.name(),
            "--rate",
            &a.rate.to_string(),
            "--seconds",
            &a.seconds.to_string(),
            "--subscribers",
            &subscribers.to_string(),
        ]);
        c
    };
    println!("1280x720 rgb8 (2.76 MB) at {} Hz for {} s over loopback; latency = header.stamp -> received and decoded", a.rate, a.seconds);
    if a.subscribers.iter().any(|&n| n > 1) {
        println!("with several subscribers: the worst subscriber's p50/p99, their mean CPU%, every subscriber's losses");
    }
    println!(
        "{:<26} {:<12} {:>6} {:>6} {:>9} {:>9} {:>8} {:>8}",
        "publisher -> sub", "qos", "sent", "lost", "p50 ms", "p99 ms", "pub CPU%", "sub CPU%"
    );
    let mut domain = 60;
    let mut figures = Vec::new();
    for r in [Reliability::Reliable, Reliability::BestEffort] {
        for &n in &a.subscribers {
            let n = n.max(1);
            let subs = |make: &dyn Fn() -> Command| (0..n).map(|_| make()).collect::<Vec<_>>();
            let mut groups: Vec<(&str, Command, Vec<Command>)> = vec![(
                "RustDDS -> RustDDS",
                ours("pub", r, n),
                subs(&|| ours("sub", r, n)),
            )];
            if !a.rustdds_only {
                groups.push((
                    "RustDDS -> Cyclone",
                    ours("pub", r, n),
                    subs(&|| cyclone("sub", r, n)),
                ));
                groups.push((
                    "Cyclone -> RustDDS",
                    cyclone("pub", r, n),
                    subs(&|| ours("sub", r, n)),
                ));
                // The yardstick: what rmw_cyclonedds_cpp users get.
                groups.push((
                    "Cyclone -> Cyclone",
                    cyclone("pub", r, n),
                    subs(&|| cyclone("sub", r, n)),
                ));
            }
            let mut latency = std::collections::BTreeMap::new();
            for (label, p, s) in groups {
                domain += 1;
                let (p, s) = run_group(p, s, domain)?;
                let row = GroupRow::of(&p, &s);
                let shown = if n > 1 {
                    label.replacen("-> ", &format!("-> {n}x "), 1)
                } else {
                    label.to_string()
                };
                println!(
                    "{shown:<26} {:<12} {:>6} {:>6} {:>9.2} {:>9.2} {:>8.0} {:>8.0}",
                    r.name(),
                    row.sent,
                    row.lost,
                    row.p50_ms,
                    row.p99_ms,
                    row.pub_cpu_pct,
                    row.sub_cpu_pct,
                );
                latency.insert(label, row);
            }
            let what = if n > 1 {
                format!("DDS 1280x720 rgb8 {} to {n} subscribers", r.name())
            } else {
                format!("DDS 1280x720 rgb8 {}", r.name())
            };
            if let Some(ours) = latency.get("RustDDS -> RustDDS") {
                figures.push(Figure::alone(
                    format!("{what} lost"),
                    "samples",
                    ours.lost as f64,
                    true,
                ));
                if let Some(yardstick) = latency.get("Cyclone -> Cyclone") {
                    let cyclone = "Cyclone DDS -> Cyclone DDS, same run";
                    for (name, ours, theirs) in [
                        ("p50", ours.p50_ms, yardstick.p50_ms),
                        ("p99", ours.p99_ms, yardstick.p99_ms),
                    ] {
                        figures.push(Figure::against(
                            format!("{what} {name}"),
                            "ms",
                            ours,
                            theirs,
                            cyclone,
                            true,
                        ));
                    }
                }
            }
        }
    }
    a.out.write(&figures)?;
    Ok(ExitCode::SUCCESS)
}

/// One publisher's run to its subscribers, summarised.
struct GroupRow {
    sent: u64,
    /// Samples some subscriber missed, summed over the subscribers.
    lost: u64,
    /// The worst subscriber's.
    p50_ms: f64,
    p99_ms: f64,
    pub_cpu_pct: f64,
    /// The subscribers' mean.
    sub_cpu_pct: f64,
}

impl GroupRow {
    fn of(publisher: &serde_json::Value, subscribers: &[serde_json::Value]) -> Self {
        let sent = publisher["sent"].as_u64().unwrap_or(0);
        let number = |s: &serde_json::Value, key: &str| s[key].as_f64().unwrap_or(f64::NAN);
        let worst = |key: &str| {
            subscribers
                .iter()
                .map(|s| number(s, key))
                .fold(f64::NAN, f64::max)
        };
        Self {
            sent,
            lost: subscribers
                .iter()
                .map(|s| sent.saturating_sub(s["received"].as_u64().unwrap_or(0)))
                .sum(),
            p50_ms: worst("p50_ms"),
            p99_ms: worst("p99_ms"),
            pub_cpu_pct: number(publisher, "cpu_pct"),
            sub_cpu_pct: subscribers
                .iter()
                .map(|s| number(s, "cpu_pct"))
                .sum::<f64>()
                / subscribers.len().max(1) as f64,
        }
    }
}
