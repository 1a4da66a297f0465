//! rosbag2-compatible MCAP files: what `ros2 bag record -s mcap` writes and `ros2 bag
//! play`, Foxglove, `rosbags` and `mcap-ros2-support` read.
//!
//! - [`BagReader`]: streams messages from a bare `.mcap` or a rosbag2 directory with
//!   bounded memory (one chunk at a time), reporting faults with bag, topic and index.
//! - [`Topic::decode`]: decodes any payload from the schema stored in the bag.
//! - [`BagWriter`]: profile `ros2`, `ros2msg` schemas, `cdr` channels with
//!   `offered_qos_profiles`, the `rosbag2` metadata record, zstd chunks with indexes.
//! - [`BagInfo`]: what `ros2 bag info` shows.
//! - [`format`]: `ros2 topic echo`-style YAML and JSON lines.

pub mod format;
mod info;
mod metadata;
mod qos;
mod reader;
mod summary;
mod writer;

pub use info::{BagInfo, TopicInfo};
pub use metadata::{BagLayout, BagMetadata};
pub use qos::{Durability, History, Liveliness, QosDuration, QosProfile, Reliability};
pub use reader::{merged, BagMessage, BagReader, Merged, Topic};
pub use writer::{BagWriter, WriterOptions};

use std::path::PathBuf;

/// Anything that goes wrong reading or writing a bag; always names the bag.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable MCAP file: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path}: writing failed: {source}")]
    McapWrite {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path}: stopped after {messages_read} messages: {source}")]
    Stream {
        path: PathBuf,
        messages_read: u64,
        source: mcap::McapError,
    },
    #[error("{path}: stopped after {messages_read} messages: a damaged record: {message}")]
    DamagedRecord {
        path: PathBuf,
        messages_read: u64,
        message: String,
    },
    #[error("{path}: message {index} on {topic} refers to unknown channel {channel}")]
    UnknownChannel {
        path: PathBuf,
        topic: String,
        index: u64,
        channel: u16,
    },
    #[error("{path}: {topic} (message {index}): {message}")]
    Decode {
        path: PathBuf,
        topic: String,
        index: u64,
        message: String,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}
