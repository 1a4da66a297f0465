//! Helpers every cross-process test uses: where the built binaries and the repo are;
//! [`twin_checkpoint`]: a policy trained on twin demos (cached) for closed-loop tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

pub mod netns;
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

/// The Python with the independent peers' packages (tests/peers): TDP_PYTHON, else the
/// setup's .venv.
pub fn python() -> PathBuf {
    std::env::var_os("TDP_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".venv/bin/python"))
}

/// A tokio runtime like the nodes' own (two workers), for a test's own DDS node.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// The settings of a test's own node: `name` on `domain`, nothing on /rosout.
pub fn node_settings(name: &str, domain: u16) -> tdp_node::NodeSettings {
    let mut settings = tdp_node::NodeSettings::named(name);
    settings.domain_id = Some(domain);
    settings.rosout = false;
    settings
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

/// A node (or tool) process, killed and reaped when the test ends any other way (a failed
/// assert leaks no process). stdout and stderr are drained on threads, so a chatty child
/// never blocks on a full pipe; stderr arrives line by line for [`Self::wait_for`].
pub struct Running {
    pub child: std::process::Child,
    stderr: std::sync::mpsc::Receiver<String>,
    stdout: Option<std::thread::JoinHandle<String>>,
}

impl Running {
    pub fn spawn(mut command: std::process::Command) -> Self {
        use std::io::BufRead;
        let mut child = command
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("process starts");
        let stderr = child.stderr.take().unwrap();
        let mut out = child.stdout.take().unwrap();
        let stdout = std::thread::spawn(move || {
            let mut text = String::new();
            let _ = std::io::Read::read_to_string(&mut out, &mut text);
            text
        });
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                let _ = tx.send(line);
            }
        });
        Self {
            child,
            stderr: rx,
            stdout: Some(stdout),
        }
    }

    /// Waits for a stderr line containing `marker`; returns the lines seen so far.
    pub fn wait_for(&self, marker: &str, timeout: std::time::Duration) -> Vec<String> {
        let mut seen = Vec::new();
        let deadline = std::time::Instant::now() + timeout;
        while let Some(left) = deadline.checked_duration_since(std::time::Instant::now()) {
            match self.stderr.recv_timeout(left) {
                Ok(line) => {
                    let hit = line.contains(marker);
                    seen.push(line);
                    if hit {
                        return seen;
                    }
                }
                Err(_) => break,
            }
        }
        panic!(
            "no '{marker}' within {timeout:?}; stderr so far:\n{}",
            seen.join("\n")
        );
    }

    /// Sends SIGINT, as Ctrl-C does.
    pub fn interrupt(&self) {
        let status = std::process::Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
    }

    /// Waits for exit; returns (success, stdout, stderr). Killed, and a panic, after
    /// `timeout`.
    pub fn finish(mut self, timeout: std::time::Duration) -> (bool, String, String) {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                let out = self.stdout.take().unwrap().join().unwrap();
                // The exit closes the pipe: the reader thread delivers every line.
                let err: Vec<String> = self.stderr.iter().collect();
                return (status.success(), out, err.join("\n"));
            }
            if std::time::Instant::now() > deadline {
                let _ = self.child.kill();
                let err: Vec<String> = self.stderr.try_iter().collect();
                panic!(
                    "process did not finish within {timeout:?}; stderr:\n{}",
                    err.join("\n")
                );
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// SIGINT, a clean exit within 20 s asserted; returns what it logged.
    pub fn stop_ok(self) -> String {
        self.interrupt();
        let (ok, _, log) = self.finish(std::time::Duration::from_secs(20));
        assert!(ok, "did not exit cleanly on SIGINT: {log}");
        log
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `tdp bag record` of `topics` into `out` on `domain` for at most `duration_s`.
pub fn record(domain: &str, out: &Path, topics: &[&str], duration_s: u32) -> Running {
    let mut c = std::process::Command::new(bin("tdp"));
    c.env("ROS_DOMAIN_ID", domain)
        .args(["bag", "record"])
        .arg(out)
        .arg("--topics")
        .args(topics)
        .args(["--duration", &duration_s.to_string()]);
    Running::spawn(c)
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
