//! Why an episode cannot be used. One variant per reason a dataset report lists.

use std::path::PathBuf;

/// A demonstration that is skipped, with the reason.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("{0}")]
    Bag(#[from] tdp_rosbag::BagError),
    #[error("{bag}: no messages on required topic {topic}")]
    MissingTopic { bag: PathBuf, topic: String },
    #[error("{bag}: {topic} message {index}: {message}")]
    Decode {
        bag: PathBuf,
        topic: String,
        index: u64,
        message: String,
    },
    #[error("{bag}: {topic} message {index} has no joint '{missing}' (names: {names:?})")]
    JointNames {
        bag: PathBuf,
        topic: String,
        index: u64,
        missing: String,
        names: Vec<String>,
    },
    #[error("{bag}: {topic} message {index}: joint '{joint}' is {value}")]
    NonFinite {
        bag: PathBuf,
        topic: String,
        index: u64,
        joint: String,
        value: f64,
    },
    #[error("{bag}: no {topic} frame within {tolerance_ms} ms of t = {at_s:.3} s (a gap in the recording)")]
    FrameGap {
        bag: PathBuf,
        topic: String,
        at_s: f64,
        tolerance_ms: f64,
    },
    #[error("{bag}: {samples} samples at the control rate, at least {needed} needed")]
    TooShort {
        bag: PathBuf,
        samples: usize,
        needed: usize,
    },
    #[error(
        "{bag}: the gripper never closes (width {min_m:.4}..{max_m:.4} m), so there is no sub-task"
    )]
    GripperNeverCloses {
        bag: PathBuf,
        min_m: f64,
        max_m: f64,
    },
    #[error("{}: no usable RGB-D frame: {message}", bag.display())]
    NoRgbdFrame { bag: PathBuf, message: String },
    #[error("{bag}: {topic} frame {index}: {message}")]
    Image {
        bag: PathBuf,
        topic: String,
        index: u64,
        message: String,
    },
}

impl DemoError {
    /// A short machine-friendly reason ("missing_topic", "too_short", ...), for tables.
    pub fn reason(&self) -> &'static str {
        match self {
            Self::Bag(_) => "unreadable_bag",
            Self::MissingTopic { .. } => "missing_topic",
            Self::Decode { .. } => "undecodable_message",
            Self::JointNames { .. } => "joint_names_mismatch",
            Self::NonFinite { .. } => "non_finite_state",
            Self::FrameGap { .. } => "frame_gap",
            Self::TooShort { .. } => "too_short",
            Self::GripperNeverCloses { .. } => "gripper_never_closes",
            Self::NoRgbdFrame { .. } => "no_rgbd_frame",
            Self::Image { .. } => "bad_image",
        }
    }
}
