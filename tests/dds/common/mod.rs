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

/// A child process killed (and reaped) when the test ends, however it ends.
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
