//! The first aligned RGB-D frame of a bag, for the planner's top-down view of a
//! demonstration: tdp_vision's `bag_frame` reads it, decoded with its decoders.

use std::path::Path;

use image::RgbImage;
use nalgebra::Isometry3;
use tdp_vision::bag_frame::{front_frame, FrameTopics};
use tdp_vision::{decode_color, decode_depth, DepthImage, Intrinsics};

use crate::config::DemoConfig;
use crate::error::DemoError;

/// Colour, aligned depth and intrinsics of one front camera frame.
#[derive(Debug, Clone)]
pub struct RgbdFrame {
    pub color: RgbImage,
    pub depth: DepthImage,
    pub intrinsics: Intrinsics,
    /// `fr3_link0` → colour optical frame from `/tf_static`, when the bag has it.
    pub base_from_camera: Option<Isometry3<f64>>,
}

/// Reads the first colour + depth pair with equal stamps (plus camera_info).
pub fn first_rgbd_frame(bag_path: &Path, cfg: &DemoConfig) -> Result<RgbdFrame, DemoError> {
    let t = &cfg.topics;
    let topics = FrameTopics {
        front_color: t.front_color.clone(),
        front_depth: t.front_depth.clone(),
        front_camera_info: t.front_camera_info.clone(),
        // Static transforms are always on ROS's /tf_static.
        tf_static: "/tf_static".into(),
    };
    let frame = front_frame(bag_path, &topics, 0.0).map_err(|e| DemoError::NoRgbdFrame {
        bag: bag_path.into(),
        message: e.to_string(),
    })?;
    let image_err = |topic: &str, e: String| DemoError::Image {
        bag: bag_path.into(),
        topic: topic.into(),
        index: 0,
        message: e,
    };
    Ok(RgbdFrame {
        color: decode_color(&frame.color).map_err(|e| image_err(&t.front_color, e.to_string()))?,
        depth: decode_depth(&frame.depth).map_err(|e| image_err(&t.front_depth, e.to_string()))?,
        intrinsics: Intrinsics::from_camera_info(&frame.info)
            .map_err(|e| image_err(&t.front_camera_info, e.to_string()))?,
        base_from_camera: frame.base_from_camera,
    })
}
