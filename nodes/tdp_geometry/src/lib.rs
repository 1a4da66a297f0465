//! Geometry shared by the planner, the dataset builder, camera ingest and visualisation.
//!
//! - [`grid`]: the one mapping between base-frame points, voxel cells (i, j, k), flat
//!   indices, cell ids the VLM reads ("b3"), and top-down image pixels.
//! - [`fr3`]: forward kinematics of the Franka FR3 / Panda (modified DH), flange and TCP.

pub mod fr3;
pub mod grid;

pub use grid::{Cell, GridError, VoxelGrid, WorkspaceConfig};
