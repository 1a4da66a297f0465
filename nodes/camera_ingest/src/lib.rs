//! Camera frames to what the policy and the planner need, as library functions the node
//! (and tests, and `tdp topdown`) call:
//!
//! - [`decode`]: sensor_msgs/Image → RGB or depth in metres, honouring `step` and
//!   `is_bigendian`, refusing what does not add up.
//! - [`resize`]: aspect-preserving resize + centre crop to the policy's input size.
//! - [`camera`]: pinhole intrinsics from CameraInfo and deprojection.
//! - [`topdown`]: the orthographic top-down view and height map on the voxel grid's box.
//! - [`tf`]: `/tf_static` edges and the camera pose they chain to.
//! - [`worker`]: the top-down view on its own thread, latest frame only.
//! - [`bag_frame`]: one front-camera frame (colour, depth, camera_info, pose) from a bag.

pub mod bag_frame;
pub mod camera;
pub mod config;
pub mod decode;
pub mod ingest;
pub mod node;
pub mod resize;
pub mod synthetic;
pub mod tf;
pub mod topdown;
pub mod worker;

pub use camera::{CameraError, Intrinsics};
pub use decode::{decode_color, decode_depth, DepthImage, FrameError};
pub use resize::resize_center_crop;
pub use topdown::{top_down, TopDown};
