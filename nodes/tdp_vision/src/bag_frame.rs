//! One front-camera frame from a recording: the first colour + aligned depth pair with
//! equal stamps at or after a time, its camera_info, and the camera pose from
//! `/tf_static` when the bag has it. What `tdp topdown` and `tdp plan` start from.

use std::path::Path;

use nalgebra::Isometry3;
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image};
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_rosbag::BagReader;

use tdp_geometry::tf::StaticTransforms;
use tdp_geometry::BASE_FRAME;

/// The topics a front-camera frame is read from.
#[derive(Debug, Clone)]
pub struct FrameTopics {
    pub front_color: String,
    pub front_depth: String,
    pub front_camera_info: String,
    pub tf_static: String,
}

#[derive(Debug, thiserror::Error)]
pub enum BagFrameError {
    #[error("{bag}: {message}")]
    Bag { bag: String, message: String },
    #[error("{bag}: no colour + depth pair with equal stamps on {color} / {depth} after {at_s} s")]
    NoPair {
        bag: String,
        color: String,
        depth: String,
        at_s: f64,
    },
    #[error("{bag}: no {topic}")]
    NoCameraInfo { bag: String, topic: String },
}

/// A recorded front-camera frame.
#[derive(Debug, Clone)]
pub struct BagFrame {
    pub color: Image,
    pub depth: Image,
    pub info: CameraInfo,
    /// `fr3_link0` → the colour image's frame from `/tf_static`, if recorded.
    pub base_from_camera: Option<Isometry3<f64>>,
    /// Log time of the depth message [ns since the epoch].
    pub log_time_ns: u64,
}

/// Reads the first colour + depth pair at or after `at_s` seconds from the bag's start.
pub fn front_frame(
    bag_path: &Path,
    topics: &FrameTopics,
    at_s: f64,
) -> Result<BagFrame, BagFrameError> {
    let name = bag_path.display().to_string();
    let err = |message: String| BagFrameError::Bag {
        bag: name.clone(),
        message,
    };
    let bag = BagReader::open(bag_path).map_err(|e| err(e.to_string()))?;
    let (mut info, mut color): (Option<CameraInfo>, Option<Image>) = (None, None);
    let mut static_tf = StaticTransforms::default();
    let mut start_ns = None;
    let mut pair = None;
    for message in bag.messages() {
        let m = message.map_err(|e| err(e.to_string()))?;
        let t0 = *start_ns.get_or_insert(m.log_time_ns);
        let topic = m.topic.name.as_str();
        let decode_err = |e: String| err(format!("{topic}: {e}"));
        if topic == topics.tf_static {
            let tf: TFMessage =
                tdp_msgs::cdr::decode(&m.data).map_err(|e| decode_err(e.to_string()))?;
            // Unusable edges are left out; the fallback is the configured pose.
            let _ = static_tf.insert(&tf);
        } else if topic == topics.front_camera_info {
            info = Some(tdp_msgs::cdr::decode(&m.data).map_err(|e| decode_err(e.to_string()))?);
        } else if (m.log_time_ns.saturating_sub(t0)) as f64 * 1e-9 >= at_s {
            if topic == topics.front_color {
                color =
                    Some(tdp_msgs::cdr::decode(&m.data).map_err(|e| decode_err(e.to_string()))?);
            } else if topic == topics.front_depth {
                let depth: Image =
                    tdp_msgs::cdr::decode(&m.data).map_err(|e| decode_err(e.to_string()))?;
                if let Some(c) = color
                    .as_ref()
                    .filter(|c| c.header.stamp == depth.header.stamp)
                {
                    pair = Some((c.clone(), depth, m.log_time_ns));
                }
            }
        }
        if pair.is_some() && info.is_some() {
            break;
        }
    }
    let Some((color, depth, log_time_ns)) = pair else {
        return Err(BagFrameError::NoPair {
            bag: name,
            color: topics.front_color.clone(),
            depth: topics.front_depth.clone(),
            at_s,
        });
    };
    let info = info.ok_or_else(|| BagFrameError::NoCameraInfo {
        bag: name.clone(),
        topic: topics.front_camera_info.clone(),
    })?;
    let frame = if color.header.frame_id.is_empty() {
        &info.header.frame_id
    } else {
        &color.header.frame_id
    };
    let base_from_camera = static_tf.lookup(BASE_FRAME, frame);
    Ok(BagFrame {
        color,
        depth,
        info,
        base_from_camera,
        log_time_ns,
    })
}
