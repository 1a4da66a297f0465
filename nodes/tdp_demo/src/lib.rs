//! Demonstration bags → episodes, for training (`tdp train`), dataset inspection and the
//! planner's oracle. No libtorch here.
//!
//! A demonstration is a rosbag2 MCAP recorded from the real drivers' topics (or the
//! digital twin's, which are the same): `/franka/joint_states`,
//! `/franka_gripper/joint_states`, the front RealSense colour (+ aligned depth and
//! camera_info) and the wrist camera colour. [`load_episode`] turns one into an
//! [`Episode`]:
//!
//! - **Samples** at the control rate (`control_rate_hz`, 10 Hz): a fixed time grid from
//!   the first moment every stream has data, each point moved to the nearest front
//!   camera frame (within `frame_tolerance_ms`), with the arm joints (by name, in
//!   `arm_joints` order) and the gripper width (sum of `finger_joints`) interpolated to
//!   that frame's stamp, and the TCP by [`tdp_geometry::fr3::base_from_tcp`].
//! - **Sub-tasks** split at gripper close/open events ([`segment`]): each ends with
//!   "close" or "open" once the gripper has settled. Samples after the last event belong
//!   to no sub-task.
//! - Each sub-task's **TCP path** and its **voxel trajectory** by
//!   [`tdp_geometry::VoxelGrid::voxelise_path`] (each newly entered cell once, in order);
//!   `grid.to_message(&subtask.voxels)` gives the `tdp_msgs/VoxelTrajectory`.
//! - Optionally ([`LoadOptions::images`]) the **policy images** of every sample, by
//!   camera_ingest's decode + resize + centre crop, exactly what the node publishes.
//!
//! Bad demonstrations are errors with the reason ([`DemoError`], `reason()` gives a
//! short tag): missing topic, too short, gripper never closes, joint names not matching,
//! NaN in a state, gaps in the camera streams. [`load_episodes`] loads a recording
//! folder (`DIR/episode_NNNN/`) and returns every bag's result so callers can report and
//! skip.
//!
//! ```no_run
//! use tdp_demo::{load_episode, DemoConfig, LoadOptions};
//! let cfg = DemoConfig::default();
//! let grid = cfg.validate()?;
//! let ep = load_episode("demos/episode_0000".as_ref(), &cfg, &grid, LoadOptions::default())?;
//! for st in &ep.subtasks {
//!     println!("{} samples, ends with {}, cells {:?}", st.len(), st.ends_with.as_str(), st.voxels);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`synthetic`] writes demonstration bags with those topics (tests, pipeline checks);
//! [`first_rgbd_frame`] reads the first RGB-D frame for the top-down view.

pub mod config;
mod episode;
mod error;
mod frame;
pub mod segment;
pub mod synthetic;

pub use config::{DemoConfig, DemoConfigError, DemoTopics, GripperEvents, PolicyImage};
pub use episode::{
    episode_bags, load_episode, load_episodes, Episode, LoadOptions, PolicyImages, Sample, SubTask,
};
pub use error::DemoError;
pub use frame::{first_rgbd_frame, RgbdFrame};
pub use segment::{DetectedEvent, GripperEvent};
