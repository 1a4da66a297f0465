//! Across hosts (a lab's layout: the robot PC, a vision PC, a GPU PC for the policy):
//! the twin, camera_ingest + vlm_planner and tdp_policy each in a network namespace of
//! its own ("host"), joined by a bridge in the test's namespace, every link into a host
//! shaped to 1 Gbit/s (a lab's switch) and, where said, dropping packets at random.
//!
//! Loss without `tc netem` (this kernel has none): an htb root on each link sends a
//! random share of packets (classic BPF's random load, `tc ... bpf bytecode`) to a class
//! whose queue holds nothing. No delay is added: on a switched LAN it is ~0.1 ms.
//!
//! 1. One lockstep episode across the three hosts gives the same outcome and exactly the
//!    same commands (fingerprint) as over loopback. Lossless links: the lockstep waits
//!    for every camera frame, and best-effort camera streams (as deployed) do not repair
//!    a lost fragment, so with loss the twin would wait for frames that never come.
//! 2. What loss costs: `tdp bench dds-peer` from the robot's host to the policy's,
//!    1280x720 rgb8 images (~1900 packets each) and command-sized messages (one packet),
//!    reliable and best effort, on the lossless link and with 1 % loss: lost samples and
//!    latency p50 / p99 / max, printed as a table. Reliable commands must all arrive,
//!    also with loss; raw 720p frames across a lossy link do not (measured: none of 240
//!    arrived), which is why camera_ingest belongs on the cameras' host.
//!
//! Runs as root inside netns-run (the test command does), so every namespace and link
//! here lives inside that private network namespace.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::bin;
use common::netns::{ip, run, Host};

/// Classic BPF for cls_bpf: `ld rand; jge #T, pass, drop; ret #1:2; ret #0`, i.e. a
/// packet goes to class 1:2 (which drops it) with probability `loss`.
fn random_drop_bytecode(loss: f64) -> String {
    // SKF_AD_OFF (-0x1000) + SKF_AD_RANDOM (56), as the u32 the kernel reads.
    let random = (-0x1000i64 + 56) as u32;
    let threshold = (loss * f64::from(u32::MAX)).round() as u32;
    format!("4,32 0 0 {random},53 1 0 {threshold},6 0 0 65538,6 0 0 0")
}

/// One [`Lan`] at a time: the tests of this file share its device names and addresses,
/// and a benchmark beside an episode would measure the episode.
static ONE_LAN: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Three hosts on one bridge: 10.78.0.1 here (the test and its recorder), 10.78.0.11,
/// .12 and .13 there.
struct Lan {
    hosts: Vec<Host>,
}

impl Lan {
    fn new(n: usize) -> Self {
        let _ = Command::new("ip").args(["link", "del", "tdpbr"]).output();
        ip(&[
            "link",
            "add",
            "tdpbr",
            "type",
            "bridge",
            "mcast_snooping",
            "0",
        ]);
        ip(&["addr", "add", "10.78.0.1/24", "dev", "tdpbr"]);
        ip(&["link", "set", "tdpbr", "up", "multicast", "on"]);
        let hosts = (1..=n)
            .map(|h| {
                let host = Host::new();
                let here = format!("tdph{h}");
                host.link(&here, &format!("tdpx{h}"), &format!("10.78.0.1{h}/24"));
                ip(&["link", "set", &here, "master", "tdpbr"]);
                ip(&["link", "set", &here, "up"]);
                host
            })
            .collect();
        Self { hosts }
    }

    /// Every packet into host `h` is dropped with probability `loss`, and the link runs
    /// at 1 Gbit/s.
    fn degrade(&self, h: usize, loss: f64) {
        let dev = format!("tdph{h}");
        let _ = Command::new("tc")
            .args(["qdisc", "del", "dev", &dev, "root"])
            .output();
        let tc = |args: &[&str]| run("tc", args);
        tc(&[
            "qdisc", "add", "dev", &dev, "root", "handle", "1:", "htb", "default", "1", "r2q",
            "1000",
        ]);
        for class in ["1:1", "1:2"] {
            tc(&[
                "class", "add", "dev", &dev, "parent", "1:", "classid", class, "htb", "rate",
                "1gbit",
            ]);
        }
        tc(&[
            "qdisc", "add", "dev", &dev, "parent", "1:2", "handle", "20:", "pfifo", "limit", "0",
        ]);
        // A switch's buffer: a 2.8 MB image is ~1900 packets queued at once.
        tc(&[
            "qdisc", "add", "dev", &dev, "parent", "1:1", "handle", "10:", "pfifo", "limit",
            "20000",
        ]);
        tc(&[
            "filter",
            "add",
            "dev",
            &dev,
            "parent",
            "1:",
            "bpf",
            "bytecode",
            &random_drop_bytecode(loss),
            "classid",
            "1:2",
        ]);
    }

    /// Packets dropped on the link into host `h` so far.
    fn dropped(&self, h: usize) -> u64 {
        let out = Command::new("tc")
            .args(["-s", "qdisc", "show", "dev", &format!("tdph{h}")])
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        // The pfifo's line: "Sent 0 bytes 0 pkt (dropped N, ...".
        text.split("qdisc pfifo 20:")
            .nth(1)
            .and_then(|s| s.split("dropped ").nth(1))
            .and_then(|s| s.split(',').next())
            .and_then(|n| n.trim().parse().ok())
            .unwrap_or(0)
    }

    /// `nsenter` into host `h`'s network, as a command prefix.
    fn prefix(&self, h: usize) -> String {
        self.hosts[h - 1].prefix()
    }

    fn command(&self, h: usize, program: &Path) -> Command {
        self.hosts[h - 1].command(program)
    }
}

impl Drop for Lan {
    fn drop(&mut self) {
        self.hosts.clear();
        let _ = Command::new("ip").args(["link", "del", "tdpbr"]).output();
    }
}

fn require_netns() {
    assert_eq!(
        std::env::var("TDP_NETNS").as_deref(),
        Ok("1"),
        "run inside ../shared/tools/netns-run (test.sh does)"
    );
}

/// One lockstep episode of the twin checkpoint; `prefixes` place nodes on hosts.
fn episode(out: &Path, domain: u16, prefixes: &[(&str, String)]) -> serde_json::Value {
    let seed = common::twin_checkpoint::twin_checkpoint().seeds[0].to_string();
    let mut args: Vec<String> = ["--episodes", "1", "--seed", &seed, "--time-limit-s", "8"]
        .map(String::from)
        .to_vec();
    for (node, prefix) in prefixes {
        args.push("--node-prefix".into());
        args.push(format!("{node}={prefix}"));
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    common::twin_checkpoint::eval(&args, out, domain)["episodes"][0].clone()
}

#[test]
fn an_episode_across_three_hosts_commands_exactly_what_it_does_over_loopback() {
    require_netns();
    let _lan = ONE_LAN
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let here = episode(&tmp.path().join("loopback"), 81, &[]);

    let lan = Lan::new(3);
    for h in 1..=3 {
        lan.degrade(h, 0.0);
    }
    let (robot, vision, policy) = (lan.prefix(1), lan.prefix(2), lan.prefix(3));
    let across = episode(
        &tmp.path().join("across"),
        82,
        &[
            ("franka_sim", robot),
            ("camera_ingest", vision.clone()),
            ("vlm_planner", vision),
            ("tdp_policy", policy),
        ],
    );
    println!(
        "loopback: {} commands in {:.1} s wall; across three hosts: {} commands in {:.1} s wall",
        here["commands"], here["wall_s"], across["commands"], across["wall_s"]
    );
    for e in [&here, &across] {
        assert_eq!(e["lockstep_timeouts"], 0, "{e}");
        assert_eq!(e["controller_audit"]["violations"], 0, "{e}");
        assert!(e["commands"].as_u64().unwrap() >= 5, "{e}");
    }
    for key in ["success", "commands", "commands_fingerprint"] {
        assert_eq!(
            here[key], across[key],
            "{key} differs across hosts (logs: {})",
            across["log_dir"]
        );
    }
}

/// One `tdp bench dds-peer` pair: publisher on host 1, subscriber on host 3.
fn bench_pair(lan: &Lan, domain: u16, reliability: &str, size: (u32, u32)) -> [f64; 5] {
    let peer = |h: usize, role: &str| {
        let mut c = lan.command(h, &bin("tdp"));
        c.args([
            "bench",
            "dds-peer",
            "--role",
            role,
            "--reliability",
            reliability,
            "--rate",
            "30",
            "--seconds",
            "5",
            "--width",
            &size.0.to_string(),
            "--height",
            &size.1.to_string(),
        ])
        .env("ROS_DOMAIN_ID", domain.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
        c
    };
    let sub = peer(3, "sub").spawn().unwrap();
    std::thread::sleep(Duration::from_secs(2));
    let publisher = peer(1, "pub").output().unwrap();
    let sub = sub.wait_with_output().unwrap();
    let summary = |o: &std::process::Output| -> serde_json::Value {
        let text = String::from_utf8_lossy(&o.stdout);
        let line = text
            .lines()
            .rev()
            .find(|l| l.starts_with('{'))
            .unwrap_or_else(|| panic!("no summary from a bench peer ({})", o.status));
        serde_json::from_str(line).unwrap()
    };
    let (p, s) = (summary(&publisher), summary(&sub));
    let sent = p["sent"].as_f64().unwrap();
    let received = s["received"].as_f64().unwrap();
    [
        sent,
        sent - received,
        s["p50_ms"].as_f64().unwrap_or(f64::NAN),
        s["p99_ms"].as_f64().unwrap_or(f64::NAN),
        s["max_ms"].as_f64().unwrap_or(f64::NAN),
    ]
}

#[test]
fn what_one_percent_loss_costs_images_and_commands_between_hosts() {
    require_netns();
    let _lan = ONE_LAN
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let lan = Lan::new(3);
    println!(
        "{:<10} {:<22} {:<12} {:>5} {:>5} {:>8} {:>8} {:>8}",
        "link", "message", "qos", "sent", "lost", "p50 ms", "p99 ms", "max ms"
    );
    let mut domain = 83;
    let mut rows = Vec::new();
    for (link, loss) in [("lossless", 0.0), ("1 % loss", 0.01)] {
        for h in 1..=3 {
            lan.degrade(h, loss);
        }
        for (message, size) in [
            ("1280x720 rgb8 (2.8 MB)", (1280, 720)),
            ("16x4 rgb8 (a command)", (16, 4)),
        ] {
            for reliability in ["reliable", "best-effort"] {
                domain += 1;
                let r = bench_pair(&lan, domain, reliability, size);
                println!(
                    "{link:<10} {message:<22} {reliability:<12} {:>5} {:>5} {:>8.1} {:>8.1} {:>8.1}",
                    r[0], r[1], r[2], r[3], r[4]
                );
                rows.push((link, message, reliability, r));
            }
        }
    }
    let dropped: Vec<u64> = (1..=3).map(|h| lan.dropped(h)).collect();
    println!("packets dropped into the three hosts: {dropped:?}");
    assert!(dropped[2] > 0, "the lossy link dropped nothing");
    for (link, message, reliability, r) in &rows {
        assert!(r[0] >= 120.0, "{link} {message}: sent only {}", r[0]);
        // Reliable commands arrive, whatever the link; so do reliable images on a clean
        // one. A 720p frame is ~1900 packets: with 1 % loss hardly one arrives whole, and
        // RustDDS does not repair it before newer frames replace it (the table shows it).
        let must_arrive =
            *reliability == "reliable" && (message.contains("command") || *link == "lossless");
        if must_arrive {
            assert_eq!(r[1], 0.0, "{link} {message}: a reliable sample was lost");
        }
    }
}
