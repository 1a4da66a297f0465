//! A synthetic RGB-D camera for tests and sample data: a textured table plane (z = 0 in
//! the base frame) with axis-aligned boxes, seen through a pinhole camera, by ray casting.
//! Depth is the optical-axis distance, as an aligned RealSense depth image reports it.

use image::{Rgb, RgbImage};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::camera::Intrinsics;
use crate::decode::DepthImage;
use tdp_msgs::sensor_msgs::msg::Image;
use tdp_msgs::std_msgs::msg::Header;

/// An axis-aligned box standing on (or above) the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneBox {
    pub min_in_base: Point3<f64>,
    pub max_in_base: Point3<f64>,
    pub color: [u8; 3],
}

/// The table's colour at a point: a faint 5 cm checker, so "table texture" is visible.
pub fn table_color(x: f64, y: f64) -> [u8; 3] {
    if ((x / 0.05).floor() + (y / 0.05).floor()) as i64 % 2 == 0 {
        [184, 152, 112]
    } else {
        [172, 140, 100]
    }
}

/// Renders colour and depth; rays that hit nothing have no depth and a black pixel.
pub fn render(
    k: &Intrinsics,
    base_from_camera: &Isometry3<f64>,
    boxes: &[SceneBox],
) -> (RgbImage, DepthImage) {
    let (w, h) = (k.width_px, k.height_px);
    let eye = base_from_camera * Point3::origin();
    let mut color = RgbImage::new(w, h);
    let mut depth = vec![f32::NAN; (w * h) as usize];
    for v in 0..h {
        for u in 0..w {
            let dir_cam = Vector3::new(
                (f64::from(u) - k.cx) / k.fx,
                (f64::from(v) - k.cy) / k.fy,
                1.0,
            );
            let dir = base_from_camera.rotation * dir_cam;
            let mut best: Option<(f64, [u8; 3])> = None;
            if dir.z < 0.0 {
                let t = -eye.z / dir.z;
                let p = eye + dir * t;
                best = Some((t, table_color(p.x, p.y)));
            }
            for b in boxes {
                let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
                for a in 0..3 {
                    let (ta, tb) = (
                        (b.min_in_base[a] - eye[a]) / dir[a],
                        (b.max_in_base[a] - eye[a]) / dir[a],
                    );
                    t0 = t0.max(ta.min(tb));
                    t1 = t1.min(ta.max(tb));
                }
                if t0 <= t1 && best.is_none_or(|(t, _)| t0 < t) {
                    best = Some((t0, b.color));
                }
            }
            if let Some((t, c)) = best {
                // dir_cam has z = 1, so the ray parameter is the optical depth.
                depth[(v * w + u) as usize] = t as f32;
                color.put_pixel(u, v, Rgb(c));
            }
        }
    }
    (
        color,
        DepthImage {
            width: w,
            height: h,
            depth_m: depth,
        },
    )
}

/// The frames as a RealSense driver publishes them: rgb8 colour and 16UC1 aligned depth
/// (millimetres, 0 = no reading), both with `header`.
pub fn to_messages(color: &RgbImage, depth: &DepthImage, header: &Header) -> (Image, Image) {
    let (w, h) = color.dimensions();
    let color_msg = Image {
        header: header.clone(),
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: w * 3,
        data: color.as_raw().clone(),
    };
    let depth_mm = depth
        .depth_m
        .iter()
        .flat_map(|d| {
            (if d.is_finite() {
                (d * 1000.0).round() as u16
            } else {
                0
            })
            .to_le_bytes()
        })
        .collect();
    let depth_msg = Image {
        header: header.clone(),
        height: depth.height,
        width: depth.width,
        encoding: "16UC1".into(),
        is_bigendian: 0,
        step: depth.width * 2,
        data: depth_mm,
    };
    (color_msg, depth_msg)
}
