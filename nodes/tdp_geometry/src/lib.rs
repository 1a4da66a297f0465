//! Geometry shared by the planner, the dataset builder, camera ingest and visualisation.
//!
//! - [`grid`]: the one mapping between base-frame points, voxel cells (i, j, k), flat
//!   indices, cell ids the VLM reads ("b3"), and top-down image pixels.
//! - [`pose`]: rigid transforms as config files write them.
//! - [`markers`]: RViz/Foxglove markers of voxel paths and polylines.
//! - [`fr3`]: forward kinematics of the Franka FR3 / Panda (modified DH), flange and TCP.
//! - [`joints`]: joint states by configured name (any order, prefixes), the one mapping.
//! - [`tf`]: `/tf_static` edges as a tree and the pose they chain to.

pub mod fr3;
pub mod grid;
pub mod joints;
pub mod markers;
pub mod pose;
pub mod tf;

/// The robot base frame (franka_ros2's `fr3_link0`): the root of every pose we compute.
pub const BASE_FRAME: &str = "fr3_link0";

pub use grid::{Cell, GridError, VoxelGrid, WorkspaceConfig, ENTRY_MARGIN_OF_EDGE, MAX_DIM};
pub use joints::{JointMap, JointMapError};
pub use pose::PoseConfig;
