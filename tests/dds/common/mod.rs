//! Helpers every cross-process test uses: where the built binaries and the repo are;
//! [`twin_checkpoint`]: a policy trained on twin demos (cached) for closed-loop tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

pub mod twin_checkpoint;

/// A workspace binary next to the test executable (`target/<profile>/<name>`).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().and_then(Path::parent).unwrap().join(name);
    assert!(
        path.exists(),
        "{} is missing: run `cargo build --workspace` first",
        path.display()
    );
    path
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .canonicalize()
        .unwrap()
}

/// Every message of `topic` in a bag, decoded: (log time ns, message).
pub fn read_topic<T: serde::de::DeserializeOwned>(bag: &Path, topic: &str) -> Vec<(u64, T)> {
    read_topic_at(bag, topic, |m| m.log_time_ns)
}

/// [`read_topic`] with another of the message's times, e.g. the publisher's
/// (`publish_time_ns`, the DDS source timestamp), which a busy recorder does not delay.
pub fn read_topic_at<T: serde::de::DeserializeOwned>(
    bag: &Path,
    topic: &str,
    time: fn(&tdp_rosbag::BagMessage) -> u64,
) -> Vec<(u64, T)> {
    let reader = tdp_rosbag::BagReader::open(bag).unwrap();
    reader
        .messages()
        .map(|m| m.unwrap())
        .filter(|m| m.topic.name == topic)
        .map(|m| (time(&m), tdp_msgs::cdr::decode(&m.data).unwrap()))
        .collect()
}

/// A node (or tool) process: stopped with SIGINT as an operator would, and killed and
/// reaped when the test ends any other way (a failed assert leaks no process). Its
/// stderr is drained on a thread, so a chatty node never blocks on a full pipe.
pub struct Running {
    name: String,
    child: Option<std::process::Child>,
    stderr: Option<std::thread::JoinHandle<String>>,
}

impl Running {
    /// Starts `command` (stdout discarded, stderr kept) as `name`.
    pub fn spawn(name: &str, command: &mut std::process::Command) -> Self {
        let mut child = command
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut pipe = child.stderr.take().expect("piped");
        let stderr = std::thread::spawn(move || {
            let mut text = String::new();
            let _ = std::io::Read::read_to_string(&mut pipe, &mut text);
            text
        });
        Self {
            name: name.into(),
            child: Some(child),
            stderr: Some(stderr),
        }
    }

    pub fn id(&self) -> u32 {
        self.child.as_ref().expect("running").id()
    }

    /// SIGINT, then the exit (killed after 20 s): its status and everything it logged.
    pub fn stop(mut self) -> (std::process::ExitStatus, String) {
        let mut child = self.child.take().expect("running");
        let _ = std::process::Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if std::time::Instant::now() > deadline {
                let _ = child.kill();
                break child.wait().unwrap();
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        };
        let log = self.stderr.take().expect("once").join().unwrap_or_default();
        (status, log)
    }

    /// [`Self::stop`], asserting a clean exit; returns the log.
    pub fn stop_ok(self) -> String {
        let name = self.name.clone();
        let (status, log) = self.stop();
        assert!(status.success(), "{name} exited with {status}: {log}");
        log
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// `tdp bag record` of `topics` into `out` on `domain` for at most `duration_s`.
pub fn record(domain: &str, out: &Path, topics: &[&str], duration_s: u32) -> Running {
    Running::spawn(
        "tdp bag record",
        std::process::Command::new(bin("tdp"))
            .env("ROS_DOMAIN_ID", domain)
            .args(["bag", "record"])
            .arg(out)
            .arg("--topics")
            .args(topics)
            .args(["--duration", &duration_s.to_string()]),
    )
}

/// `tdp bag play bag` on `domain` with `args` (e.g. `--topics ...`), waiting for
/// subscribers first; panics with its log if it fails.
pub fn play(domain: &str, bag: &Path, args: &[&str]) {
    let out = std::process::Command::new(bin("tdp"))
        .env("ROS_DOMAIN_ID", domain)
        .args(["bag", "play"])
        .arg(bag)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "tdp bag play {}: {}",
        bag.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The usual shape of a node test: with `node` running and `recorder` recording, play
/// `bag` into them; then stop the recorder, then the node. Returns the node's log.
pub fn play_through(
    node: Running,
    recorder: Running,
    domain: &str,
    bag: &Path,
    args: &[&str],
) -> String {
    // Discovery and the recorder's subscriptions before the first message.
    std::thread::sleep(std::time::Duration::from_secs(3));
    play(domain, bag, args);
    // The node's last outputs reach the recorder.
    std::thread::sleep(std::time::Duration::from_secs(3));
    recorder.stop_ok();
    node.stop_ok()
}

/// A child process killed (and reaped) when the test ends, however it ends.
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
