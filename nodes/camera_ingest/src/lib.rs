//! Camera frames to what the policy and the planner need, as library functions the node
//! (and tests, and `tdp topdown`) call:
//!
//! - [`ingest`]: decode (tdp_vision), policy images, noise, pairing colour with depth.
//! - [`topdown`]: the orthographic top-down view and height map on the voxel grid's box.
//! - [`worker`]: the top-down view on its own thread, latest frame only.
//! - [`config`]: the node's config.
//!
//! The image maths (decoding, resizing, intrinsics, the synthetic renderer) are
//! `tdp_vision`'s; the `/tf_static` tree is `tdp_geometry`'s.

pub mod config;
pub mod ingest;
pub mod node;
pub mod topdown;
pub mod worker;

pub use topdown::{top_down, TopDown};
