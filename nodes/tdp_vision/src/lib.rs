//! Image maths shared by the robot-side nodes, training and the tools, so that what the
//! policy is trained on is what it sees on the robot. No DDS here: the network crate and
//! the dataset builder depend on this crate, not on the camera_ingest node.
//!
//! - [`decode`]: sensor_msgs/Image → RGB or depth in metres, honouring `step` and
//!   `is_bigendian`, refusing what does not add up.
//! - [`resize`]: the policy image (region of interest, aspect-preserving resize, centre crop).
//! - [`camera`]: pinhole intrinsics from CameraInfo and deprojection.
//! - [`synthetic`]: a ray-cast RGB-D view of boxes on a table (tests and benchmarks).
//! - [`bag_frame`]: one front-camera frame (colour, depth, camera_info, pose) from a bag.
//! - [`draw`]: bitmap text and blended rectangles (annotated images, plots).
//! - [`noise`]: Gaussian image noise (robustness experiments) and colour jitter (training).

pub mod bag_frame;
pub mod camera;
pub mod decode;
pub mod draw;
pub mod noise;
pub mod resize;
pub mod synthetic;

pub use camera::{CameraError, Intrinsics};
pub use decode::{decode_color, decode_depth, DepthImage, FrameError};
pub use noise::{ColorJitter, GaussianNoise, Jitter};
pub use resize::{resize_center_crop, PolicyImage};
