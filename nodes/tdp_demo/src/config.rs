//! What the episode builder needs to know: topics, joint names, the control rate, the
//! gripper event detector and the policy image size. The `dataset:` section of
//! `config/tdp.yaml` deserialises into [`DemoConfig`]; `DemoConfig::default()` is the
//! same as that section as shipped.

use serde::Deserialize;
use tdp_geometry::{VoxelGrid, WorkspaceConfig};

/// The driver topics a demonstration bag must hold.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoTopics {
    /// sensor_msgs/JointState of the arm (default `/franka/joint_states`).
    pub arm_joint_states: String,
    /// sensor_msgs/JointState of the fingers (default `/franka_gripper/joint_states`).
    pub gripper_joint_states: String,
    /// Front camera colour, the frames samples are aligned to
    /// (default `/camera/camera/color/image_raw`).
    pub front_color: String,
    /// Front camera aligned depth, only for the top-down view
    /// (default `/camera/camera/aligned_depth_to_color/image_raw`).
    pub front_depth: String,
    /// Front camera intrinsics (default `/camera/camera/color/camera_info`).
    pub front_camera_info: String,
    /// Wrist camera colour (default `/wrist_camera/wrist_camera/color/image_raw`).
    pub wrist_color: String,
}

/// Gripper close/open event detection on the summed finger width.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperEvents {
    /// The width must move this far from its running extreme to count as closing or
    /// opening [m] (default 0.005).
    pub event_delta_m: f64,
    /// A close/open must hold this long (no reversal past `event_delta_m`) to count;
    /// shorter twitches are ignored [s] (default 0.3).
    pub debounce_s: f64,
    /// The motion has settled once the width changes less than this per control step;
    /// the sub-task ends there [m] (default 0.001).
    pub settle_m: f64,
}

impl GripperEvents {
    /// The key at fault and why, if the values cannot be used.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        for (key, v) in [
            ("event_delta_m", self.event_delta_m),
            ("settle_m", self.settle_m),
        ] {
            if !(v > 0.0 && v < 1.0) {
                return Err((key, format!("{v} is not a width in (0, 1) m")));
            }
        }
        if !(self.debounce_s >= 0.0 && self.debounce_s < 60.0) {
            return Err((
                "debounce_s",
                format!("{} is not a duration in [0, 60) s", self.debounce_s),
            ));
        }
        Ok(())
    }
}

/// The policy images the dataset builds: camera_ingest's `policy_image`, the same type.
pub use tdp_vision::PolicyImage;

/// The `dataset:` section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoConfig {
    pub topics: DemoTopics,
    /// Arm joint names in the order the policy uses (default fr3_joint1..fr3_joint7).
    pub arm_joints: Vec<String>,
    /// Finger joints; gripper width = their sum (default fr3_finger_joint1/2).
    pub finger_joints: Vec<String>,
    /// Samples per second (default 10).
    pub control_rate_hz: f64,
    /// A sample may be at most this far from the camera frame it is aligned to [ms]
    /// (default 40: one dropped frame at 30 Hz is tolerated).
    pub frame_tolerance_ms: f64,
    /// Episodes with fewer samples than this are refused (default 12, the horizon).
    pub min_samples: usize,
    pub gripper: GripperEvents,
    /// Policy images (default 96x96 of the whole frame, as camera_ingest publishes).
    pub policy_image: PolicyImage,
    /// The voxel grid's box (the same section camera_ingest and the planner read).
    pub workspace: WorkspaceConfig,
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            topics: DemoTopics {
                arm_joint_states: "/franka/joint_states".into(),
                gripper_joint_states: "/franka_gripper/joint_states".into(),
                front_color: "/camera/camera/color/image_raw".into(),
                front_depth: "/camera/camera/aligned_depth_to_color/image_raw".into(),
                front_camera_info: "/camera/camera/color/camera_info".into(),
                wrist_color: "/wrist_camera/wrist_camera/color/image_raw".into(),
            },
            arm_joints: (1..=7).map(|j| format!("fr3_joint{j}")).collect(),
            finger_joints: vec!["fr3_finger_joint1".into(), "fr3_finger_joint2".into()],
            control_rate_hz: 10.0,
            frame_tolerance_ms: 40.0,
            min_samples: 12,
            gripper: GripperEvents {
                event_delta_m: 0.005,
                debounce_s: 0.3,
                settle_m: 0.001,
            },
            policy_image: PolicyImage {
                width_px: 96,
                height_px: 96,
                front_roi: tdp_vision::resize::FULL_FRAME,
            },
            workspace: WorkspaceConfig {
                min_m: [0.2, -0.3, 0.0],
                max_m: [0.8, 0.3, 0.5],
                dims: [6, 6, 6],
            },
        }
    }
}

/// A config value that cannot work; names the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("dataset.{key}: {message}")]
pub struct DemoConfigError {
    pub key: String,
    pub message: String,
}

impl DemoConfig {
    /// Checks every value and returns the grid the voxel paths are built on.
    pub fn validate(&self) -> Result<VoxelGrid, DemoConfigError> {
        let bad = |key: &str, message: String| DemoConfigError {
            key: key.into(),
            message,
        };
        if self.arm_joints.len() != tdp_geometry::fr3::JOINTS {
            return Err(bad(
                "arm_joints",
                format!(
                    "{} names given, the FR3 has {}",
                    self.arm_joints.len(),
                    tdp_geometry::fr3::JOINTS
                ),
            ));
        }
        if self.finger_joints.is_empty() {
            return Err(bad("finger_joints", "at least one finger joint".into()));
        }
        if !(self.control_rate_hz > 0.0 && self.control_rate_hz <= 1000.0) {
            return Err(bad(
                "control_rate_hz",
                format!("{} is not a rate in (0, 1000] Hz", self.control_rate_hz),
            ));
        }
        if !(self.frame_tolerance_ms >= 0.0 && self.frame_tolerance_ms.is_finite()) {
            return Err(bad(
                "frame_tolerance_ms",
                format!("{} is not a duration >= 0", self.frame_tolerance_ms),
            ));
        }
        if self.min_samples < 2 {
            return Err(bad("min_samples", format!("{} < 2", self.min_samples)));
        }
        self.gripper
            .check()
            .map_err(|(key, message)| bad(&format!("gripper.{key}"), message))?;
        self.policy_image
            .check()
            .map_err(|e| bad("policy_image", e))?;
        self.workspace
            .grid()
            .map_err(|e| bad("workspace", e.to_string()))
    }

    /// The control period [ns].
    pub fn dt_ns(&self) -> i64 {
        (1e9 / self.control_rate_hz).round() as i64
    }
}
