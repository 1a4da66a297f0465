//! Pinhole intrinsics (from sensor_msgs/CameraInfo) and deprojection into the optical
//! frame (x right, y down, z forward), pixel centres at integer coordinates as in OpenCV.

use nalgebra::Point3;
use tdp_msgs::sensor_msgs::msg::CameraInfo;
use tdp_msgs::std_msgs::msg::Header;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("camera_info has unusable intrinsics fx={fx} fy={fy} cx={cx} cy={cy} (must be finite, focal lengths > 0)")]
    BadIntrinsics { fx: f64, fy: f64, cx: f64, cy: f64 },
    #[error("camera_info is {width}x{height}")]
    Empty { width: u32, height: u32 },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width_px: u32,
    pub height_px: u32,
}

impl Intrinsics {
    pub fn new(
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        width_px: u32,
        height_px: u32,
    ) -> Result<Self, CameraError> {
        if ![fx, fy, cx, cy].iter().all(|v| v.is_finite()) || fx <= 0.0 || fy <= 0.0 {
            return Err(CameraError::BadIntrinsics { fx, fy, cx, cy });
        }
        if width_px == 0 || height_px == 0 {
            return Err(CameraError::Empty {
                width: width_px,
                height: height_px,
            });
        }
        Ok(Self {
            fx,
            fy,
            cx,
            cy,
            width_px,
            height_px,
        })
    }

    /// From the K matrix of a CameraInfo (row-major [fx 0 cx; 0 fy cy; 0 0 1]).
    pub fn from_camera_info(info: &CameraInfo) -> Result<Self, CameraError> {
        let k = &info.k;
        Self::new(k[0], k[4], k[2], k[5], info.width, info.height)
    }

    /// The CameraInfo a driver publishes for these intrinsics: no distortion
    /// (`plumb_bob`, all zeros), identity rectification, P = [K | 0].
    pub fn camera_info(&self, header: Header) -> CameraInfo {
        let (fx, fy, cx, cy) = (self.fx, self.fy, self.cx, self.cy);
        CameraInfo {
            header,
            height: self.height_px,
            width: self.width_px,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            ..Default::default()
        }
    }

    /// The point at pixel (u, v) whose depth (distance along the optical axis) is `depth_m`.
    pub fn deproject(&self, u: f64, v: f64, depth_m: f64) -> Point3<f64> {
        Point3::new(
            (u - self.cx) * depth_m / self.fx,
            (v - self.cy) * depth_m / self.fy,
            depth_m,
        )
    }

    /// The pixel a point (optical frame) projects to, if it is in front of the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        (p.z > 0.0).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deprojection_inverts_projection_and_bad_k_is_refused() {
        let k = Intrinsics::new(600.0, 610.0, 640.0, 360.0, 1280, 720).unwrap();
        let p = k.deproject(100.0, 50.0, 1.25);
        let (u, v) = k.project(&p).unwrap();
        assert!((u - 100.0).abs() < 1e-9 && (v - 50.0).abs() < 1e-9 && (p.z - 1.25).abs() < 1e-12);
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
        for (fx, fy) in [(0.0, 1.0), (f64::NAN, 1.0), (1.0, -1.0)] {
            assert!(Intrinsics::new(fx, fy, 1.0, 1.0, 10, 10).is_err());
        }
        let info = CameraInfo {
            width: 0,
            height: 0,
            k: [1.0, 0.0, 0.5, 0.0, 1.0, 0.5, 0.0, 0.0, 1.0],
            ..Default::default()
        };
        assert!(matches!(
            Intrinsics::from_camera_info(&info),
            Err(CameraError::Empty { .. })
        ));
    }
}
