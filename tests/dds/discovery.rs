//! `ROS_LOCALHOST_ONLY=1` and `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, honoured as ROS 2
//! does: a peer on another host does not discover our nodes, a peer on this host still
//! does. "Another host" is a second network namespace behind a veth link (10.77.0.2,
//! made here with `unshare` and `ip`; the test runs as root inside netns-run, as CI
//! does); the peer is Cyclone DDS (tests/peers/cyclone_peer.py), not our DDS stack. The
//! control: without the setting, the same peer hears us over the link.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::netns::{ip, Host};
use common::{bin, python, repo_root, Running};

/// A second namespace with a veth link to ours: 10.77.0.1 here, 10.77.0.2 there.
struct RemoteHost {
    host: Host,
}

impl RemoteHost {
    fn new() -> Self {
        let host = Host::new();
        host.link("tdpa", "tdpb", "10.77.0.2/24");
        ip(&["addr", "add", "10.77.0.1/24", "dev", "tdpa"]);
        ip(&["link", "set", "tdpa", "up", "multicast", "on"]);
        Self { host }
    }

    /// A command run in the remote namespace.
    fn command(&self, program: &std::path::Path) -> Command {
        self.host.command(program)
    }
}

impl Drop for RemoteHost {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["link", "del", "tdpa"]).output();
    }
}

/// What rmw_cyclonedds_cpp configures for `ROS_LOCALHOST_ONLY=1`: loopback only.
const CYCLONE_LOCALHOST_ONLY: &str = "<CycloneDDS><Domain><General><Interfaces>\
    <NetworkInterface address=\"127.0.0.1\"/></Interfaces></General></Domain></CycloneDDS>";

/// Whether a Cyclone subscriber (remote, or on this host; localhost-only itself when
/// `peer_localhost_only`) receives what `tdp topic pub` publishes with `env` set, within
/// `timeout_s`.
fn heard(
    remote: Option<&RemoteHost>,
    peer_localhost_only: bool,
    env: &[(&str, &str)],
    domain: u16,
    timeout_s: u32,
) -> bool {
    let script = repo_root().join("tests/peers/cyclone_peer.py");
    let mut peer = match remote {
        Some(r) => r.command(&python()),
        None => Command::new(python()),
    };
    peer.arg(script)
        .args([
            "sub",
            "--topic",
            "/chatter",
            "--type",
            "std_msgs/msg/String",
        ])
        .args(["--count", "1", "--timeout", &timeout_s.to_string()])
        .env("ROS_DOMAIN_ID", domain.to_string());
    if peer_localhost_only {
        peer.env("CYCLONEDDS_URI", CYCLONE_LOCALHOST_ONLY);
    }
    let peer = Running::spawn(peer);
    peer.wait_for("READY", Duration::from_secs(30));
    let mut talker = Command::new(bin("tdp"));
    talker
        .args([
            "topic",
            "pub",
            "/chatter",
            "std_msgs/msg/String",
            "{data: hello}",
        ])
        .args(["--rate", "10"])
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env_remove("ROS_LOCALHOST_ONLY")
        .env_remove("ROS_AUTOMATIC_DISCOVERY_RANGE")
        .envs(env.iter().copied())
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    let talker = Running::spawn(talker);
    let (ok, out, _) = peer.finish(Duration::from_secs(u64::from(timeout_s) + 30));
    drop(talker);
    ok && out.contains("hello")
}

#[test]
fn localhost_only_keeps_discovery_on_this_host() {
    let remote = RemoteHost::new();
    assert!(
        heard(Some(&remote), false, &[], 31, 20),
        "control: a peer behind the link hears a node with the default range"
    );
    assert!(
        !heard(Some(&remote), false, &[("ROS_LOCALHOST_ONLY", "1")], 32, 8),
        "ROS_LOCALHOST_ONLY=1: the remote peer must not discover us"
    );
    assert!(
        !heard(
            Some(&remote),
            false,
            &[("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")],
            33,
            8
        ),
        "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: the remote peer must not discover us"
    );
    // As in ROS 2, localhost-only nodes talk to localhost-only nodes (with another
    // interface up, a default Cyclone participant uses that one, not loopback).
    assert!(
        heard(None, true, &[("ROS_LOCALHOST_ONLY", "1")], 34, 20),
        "a localhost-only peer on this host hears a localhost-only node"
    );
}

#[test]
fn a_discovery_range_ros_does_not_know_is_an_error_naming_it() {
    let out = Command::new(bin("tdp"))
        .args([
            "topic",
            "pub",
            "/chatter",
            "std_msgs/msg/String",
            "--count",
            "1",
        ])
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LAN")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("ROS_AUTOMATIC_DISCOVERY_RANGE") && err.contains("LOCALHOST"),
        "{err}"
    );
}
