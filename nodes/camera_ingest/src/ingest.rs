//! The node's logic without DDS: frames in, output messages out.

use fast_image_resize::Resizer;
use image::RgbImage;
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image};
use tdp_msgs::std_msgs::msg::Header;
use tdp_vision::GaussianNoise;

use crate::camera::{CameraError, Intrinsics};
use crate::config::Validated;
use crate::decode::{decode_color, decode_depth, DepthImage, FrameError};
use crate::resize::resize_center_crop;
use crate::topdown::{top_down, TopDownError};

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
    #[error("depth arrived but no camera_info yet; the top-down view waits for it")]
    NoCameraInfo,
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

/// What the node publishes.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    FrontImage(Image),
    WristImage(Image),
    TopDown { image: Image, height: Image },
}

fn stamp_ns(t: &Time) -> i128 {
    i128::from(t.sec) * 1_000_000_000 + i128::from(t.nanosec)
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
    color: Option<(Header, RgbImage)>,
    depth: Option<(Header, DepthImage)>,
    last_topdown_ns: Option<i128>,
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
            color: None,
            depth: None,
            last_topdown_ns: None,
        }
    }

    pub fn on_camera_info(&mut self, info: &CameraInfo) -> Result<(), IngestError> {
        self.intrinsics = Some(Intrinsics::from_camera_info(info)?);
        Ok(())
    }

    fn policy_image(&mut self, header: &Header, img: &RgbImage, wrist: bool) -> Image {
        let size = self.v.config.policy_image;
        let mut out = resize_center_crop(img, size.width_px, size.height_px, &mut self.resizer);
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
        self.color = Some((msg.header.clone(), img));
        out.extend(self.try_top_down()?);
        Ok(out)
    }

    pub fn on_front_depth(&mut self, msg: &Image) -> Result<Vec<Output>, IngestError> {
        let depth = decode_depth(msg).map_err(|source| IngestError::Frame {
            topic: "front depth",
            source,
        })?;
        self.depth = Some((msg.header.clone(), depth));
        self.try_top_down().map(|o| o.into_iter().collect())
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

    /// A top-down view when a colour and a depth frame of the same stamp are here and
    /// one is due.
    fn try_top_down(&mut self) -> Result<Option<Output>, IngestError> {
        let (Some((ch, color)), Some((dh, depth))) = (&self.color, &self.depth) else {
            return Ok(None);
        };
        let t = stamp_ns(&ch.stamp);
        let tolerance_ns = (self.v.config.pairing_tolerance_ms * 1e6) as i128;
        if (t - stamp_ns(&dh.stamp)).abs() > tolerance_ns {
            return Ok(None);
        }
        let rate = self.v.config.topdown.rate_hz;
        let due = match self.last_topdown_ns {
            None => true,
            Some(_) if rate <= 0.0 => false,
            Some(last) => t - last >= (1e9 / rate) as i128 || t < last,
        };
        if !due {
            return Ok(None);
        }
        let intrinsics = self.intrinsics.ok_or(IngestError::NoCameraInfo)?;
        let cfg = self.v.config.topdown;
        let view = top_down(
            color,
            depth,
            &intrinsics,
            &self.v.base_from_camera,
            &self.v.grid,
            cfg.width_px,
            cfg.height_px,
        )?;
        self.last_topdown_ns = Some(t);
        let header = Header {
            stamp: ch.stamp.clone(),
            frame_id: "fr3_link0".into(),
        };
        let height = Image {
            header: header.clone(),
            height: cfg.height_px,
            width: cfg.width_px,
            encoding: "32FC1".into(),
            is_bigendian: 0,
            step: cfg.width_px * 4,
            data: view.height_m.iter().flat_map(|h| h.to_le_bytes()).collect(),
        };
        Ok(Some(Output::TopDown {
            image: rgb_message(header, view.rgb),
            height,
        }))
    }
}
