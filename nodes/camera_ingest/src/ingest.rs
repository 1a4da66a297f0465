//! The node's logic without DDS: frames in, output messages out.
//!
//! Policy images are made on the caller's thread, at camera rate. A due top-down view is
//! handed out as a [`TopDownJob`] (owned, shared frames) for the caller to compute where
//! it does not delay the next camera frame: the node gives it to a
//! [`crate::worker::TopDownWorker`]; one-shot tools call [`TopDownJob::compute`] inline.

use std::sync::Arc;

use fast_image_resize::Resizer;
use image::RgbImage;
use nalgebra::Isometry3;
use tdp_geometry::tf::StaticTransforms;
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image};
use tdp_msgs::std_msgs::msg::Header;
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_vision::{
    decode_color, decode_depth, CameraError, DepthImage, FrameError, GaussianNoise, Intrinsics,
};

use crate::config::Validated;
use crate::topdown::{top_down, TopDownError};

pub use tdp_geometry::BASE_FRAME;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IngestError {
    #[error("{topic}: {source}")]
    Frame {
        topic: &'static str,
        source: FrameError,
    },
    #[error("camera_info: {0}")]
    Camera(#[from] CameraError),
    #[error("top-down view: {0}")]
    TopDown(#[from] TopDownError),
    #[error("{0}")]
    TfStatic(String),
}

impl IngestError {
    /// A key per cause, for logging each cause once per interval.
    pub fn cause(&self) -> String {
        match self {
            IngestError::Frame { topic, source } => {
                format!("{topic}:{}", std::mem::discriminant(source).hash_key())
            }
            other => format!("{:?}", std::mem::discriminant(other)),
        }
    }
}

trait HashKey {
    fn hash_key(&self) -> u64;
}

impl<T> HashKey for std::mem::Discriminant<T> {
    fn hash_key(&self) -> u64 {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        self.hash(&mut h);
        h.finish()
    }
}

/// What a camera frame gives: policy images to publish now, or a top-down view to compute.
#[derive(Debug, Clone)]
pub enum Output {
    FrontImage(Image),
    WristImage(Image),
    TopDownDue(TopDownJob),
}

/// The planner's view as published: `image` rgb8 and `height` 32FC1 [m above the table],
/// both in [`BASE_FRAME`] with the colour frame's stamp.
#[derive(Debug, Clone, PartialEq)]
pub struct TopDownMessages {
    pub image: Image,
    pub height: Image,
}

/// Everything one top-down view needs, owned (the frames are shared, not copied), so it
/// can be computed on another thread while camera frames keep flowing.
#[derive(Debug, Clone)]
pub struct TopDownJob {
    pub stamp: Time,
    color: Arc<RgbImage>,
    depth: Arc<DepthImage>,
    intrinsics: Intrinsics,
    base_from_camera: Isometry3<f64>,
    grid: tdp_geometry::VoxelGrid,
    width_px: u32,
    height_px: u32,
}

impl TopDownJob {
    pub fn compute(&self) -> Result<TopDownMessages, IngestError> {
        let view = top_down(
            &self.color,
            &self.depth,
            &self.intrinsics,
            &self.base_from_camera,
            &self.grid,
            self.width_px,
            self.height_px,
        )?;
        let header = Header {
            stamp: self.stamp.clone(),
            frame_id: BASE_FRAME.into(),
        };
        let height = Image {
            header: header.clone(),
            height: self.height_px,
            width: self.width_px,
            encoding: "32FC1".into(),
            is_bigendian: 0,
            step: self.width_px * 4,
            data: view.height_m.iter().flat_map(|h| h.to_le_bytes()).collect(),
        };
        Ok(TopDownMessages {
            image: rgb_message(header, view.rgb),
            height,
        })
    }
}

fn rgb_message(header: Header, img: RgbImage) -> Image {
    let (width, height) = img.dimensions();
    Image {
        header,
        height,
        width,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: width * 3,
        data: img.into_raw(),
    }
}

pub struct Ingest {
    v: Validated,
    resizer: Resizer,
    front_noise: GaussianNoise,
    wrist_noise: GaussianNoise,
    intrinsics: Option<Intrinsics>,
    /// The camera_info's frame, for colour images that leave `frame_id` empty.
    info_frame: String,
    static_tf: StaticTransforms,
    /// Where the last top-down view's camera pose came from, to log each change once.
    pose_source: Option<String>,
    notice: Option<String>,
    color: Option<(Header, Arc<RgbImage>)>,
    depth: Option<(Header, Arc<DepthImage>)>,
    last_topdown_ns: Option<i64>,
    /// Whether "waiting for camera_info" was said (once per wait, not per frame).
    waiting_for_info: bool,
}

impl Ingest {
    pub fn new(v: Validated) -> Self {
        let n = v.config.noise;
        // Distinct streams per camera from the one seed.
        let front_noise = GaussianNoise::new(n.front_sigma, n.seed);
        let wrist_noise = GaussianNoise::new(n.wrist_sigma, n.seed.wrapping_add(1));
        Self {
            v,
            resizer: Resizer::new(),
            front_noise,
            wrist_noise,
            intrinsics: None,
            info_frame: String::new(),
            static_tf: StaticTransforms::default(),
            pose_source: None,
            notice: None,
            color: None,
            depth: None,
            last_topdown_ns: None,
            waiting_for_info: false,
        }
    }

    pub fn on_camera_info(&mut self, info: &CameraInfo) -> Result<(), IngestError> {
        self.intrinsics = Some(Intrinsics::from_camera_info(info)?);
        self.info_frame.clone_from(&info.header.frame_id);
        if std::mem::take(&mut self.waiting_for_info) {
            self.notice = Some("camera_info received: top-down views start".into());
        }
        Ok(())
    }

    /// Static transforms; the camera pose comes from them once they reach the colour
    /// image's frame from [`BASE_FRAME`].
    pub fn on_tf_static(&mut self, msg: &TFMessage) -> Result<(), IngestError> {
        self.static_tf.insert(msg).map_err(IngestError::TfStatic)
    }

    /// A line worth logging once: where the camera pose now comes from.
    pub fn take_notice(&mut self) -> Option<String> {
        self.notice.take()
    }

    /// The front camera's pose in the base: from /tf_static when it connects the base to
    /// `frame`, else the configured `T_base_camera`.
    pub fn base_from_camera(&mut self, frame: &str) -> Isometry3<f64> {
        let frame = if frame.is_empty() {
            self.info_frame.as_str()
        } else {
            frame
        };
        let (pose, source) = match self.static_tf.lookup(BASE_FRAME, frame) {
            Some(pose) => (pose, format!("/tf_static ({BASE_FRAME} -> {frame})")),
            None => (
                self.v.base_from_camera,
                format!("config T_base_camera (/tf_static has no {BASE_FRAME} -> {frame:?})"),
            ),
        };
        if self.pose_source.as_ref() != Some(&source) {
            self.notice = Some(format!("front camera pose from {source}"));
            self.pose_source = Some(source);
        }
        pose
    }

    fn policy_image(&mut self, header: &Header, img: &RgbImage, wrist: bool) -> Image {
        let policy_image = self.v.config.policy_image;
        let mut out = if wrist {
            policy_image.wrist(img, &mut self.resizer)
        } else {
            policy_image.front(img, &mut self.resizer)
        };
        // Noise goes on the policy-size image, as the training augmentation applies it.
        if wrist {
            &mut self.wrist_noise
        } else {
            &mut self.front_noise
        }
        .apply(&mut out);
        rgb_message(header.clone(), out)
    }

    pub fn on_front_color(&mut self, msg: &Image) -> Result<Vec<Output>, IngestError> {
        let img = decode_color(msg).map_err(|source| IngestError::Frame {
            topic: "front colour",
            source,
        })?;
        let mut out = vec![Output::FrontImage(self.policy_image(
            &msg.header,
            &img,
            false,
        ))];
        self.color = Some((msg.header.clone(), Arc::new(img)));
        out.extend(self.top_down_due().map(Output::TopDownDue));
        Ok(out)
    }

    pub fn on_front_depth(&mut self, msg: &Image) -> Result<Vec<Output>, IngestError> {
        let depth = decode_depth(msg).map_err(|source| IngestError::Frame {
            topic: "front depth",
            source,
        })?;
        self.depth = Some((msg.header.clone(), Arc::new(depth)));
        Ok(self
            .top_down_due()
            .map(Output::TopDownDue)
            .into_iter()
            .collect())
    }

    pub fn on_wrist_color(&mut self, msg: &Image) -> Result<Output, IngestError> {
        let img = decode_color(msg).map_err(|source| IngestError::Frame {
            topic: "wrist colour",
            source,
        })?;
        Ok(Output::WristImage(self.policy_image(
            &msg.header,
            &img,
            true,
        )))
    }

    /// A top-down view to compute when a colour and a depth frame of the same stamp are
    /// here and one is due. Without camera_info yet it waits (said once, not an error:
    /// the driver publishes camera_info beside the first frames).
    fn top_down_due(&mut self) -> Option<TopDownJob> {
        let (Some((ch, _)), Some((dh, _))) = (&self.color, &self.depth) else {
            return None;
        };
        let t = ch.stamp.to_ns();
        let tolerance_ns = (self.v.config.pairing_tolerance_ms * 1e6) as i64;
        if (t - dh.stamp.to_ns()).abs() > tolerance_ns {
            return None;
        }
        let rate = self.v.config.topdown.rate_hz;
        let due = match self.last_topdown_ns {
            None => true,
            Some(_) if rate <= 0.0 => false,
            Some(last) => t - last >= (1e9 / rate) as i64 || t < last,
        };
        if !due {
            return None;
        }
        let Some(intrinsics) = self.intrinsics else {
            if !self.waiting_for_info {
                self.waiting_for_info = true;
                self.notice = Some(
                    "waiting for camera_info: the top-down view starts when it arrives".into(),
                );
            }
            return None;
        };
        let frame = ch.frame_id.clone();
        let base_from_camera = self.base_from_camera(&frame);
        let (Some((ch, color)), Some((_, depth))) = (&self.color, &self.depth) else {
            return None;
        };
        self.last_topdown_ns = Some(t);
        let cfg = self.v.config.topdown;
        Some(TopDownJob {
            stamp: ch.stamp.clone(),
            color: Arc::clone(color),
            depth: Arc::clone(depth),
            intrinsics,
            base_from_camera,
            grid: self.v.grid.clone(),
            width_px: cfg.width_px,
            height_px: cfg.height_px,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CameraIngestConfig;
    use nalgebra::{Point3, Vector3};
    use tdp_msgs::geometry_msgs::msg::TransformStamped;

    #[test]
    fn camera_pose_comes_from_tf_static_when_it_reaches_the_colour_frame() {
        let mut ingest = Ingest::new(CameraIngestConfig::embedded().validate().unwrap());
        let configured = ingest.v.base_from_camera;
        let p = Point3::new(0.0, 0.0, 1.0);
        let frame = "camera_color_optical_frame";
        assert_eq!(ingest.base_from_camera(frame) * p, configured * p);
        assert!(ingest
            .take_notice()
            .unwrap()
            .contains("config T_base_camera"));
        let mut edge = TransformStamped {
            child_frame_id: frame.into(),
            ..Default::default()
        };
        edge.header.frame_id = BASE_FRAME.into();
        edge.transform.translation.x = 2.0;
        edge.transform.rotation.w = 1.0;
        ingest
            .on_tf_static(&TFMessage {
                transforms: vec![edge],
            })
            .unwrap();
        let got = ingest.base_from_camera(frame) * p;
        assert!((got - Point3::new(2.0, 0.0, 1.0)).norm() < 1e-12, "{got}");
        assert!(ingest.take_notice().unwrap().contains("/tf_static"));
        // Same source again: nothing new to say.
        ingest.base_from_camera(frame);
        assert!(ingest.take_notice().is_none());
        // An image without frame_id falls back to camera_info's frame.
        ingest.info_frame = frame.into();
        let got = ingest.base_from_camera("") * p;
        assert!((got.coords - Vector3::new(2.0, 0.0, 1.0)).norm() < 1e-12);
    }
}
