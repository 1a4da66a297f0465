//! A rigid transform as config files write it (ROS's order: translation, then the
//! quaternion x, y, z, w), e.g. `T_base_camera`.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::Deserialize;

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    pub translation_m: [f64; 3],
    /// ROS order: x, y, z, w.
    pub rotation_xyzw: [f64; 4],
}

impl PoseConfig {
    /// The transform, or why the values are not one (a quaternion must have norm 1).
    pub fn to_isometry(&self) -> Result<Isometry3<f64>, String> {
        let [x, y, z, w] = self.rotation_xyzw;
        let norm = (x * x + y * y + z * z + w * w).sqrt();
        if norm.is_nan() || (norm - 1.0).abs() >= 1e-3 {
            return Err(format!("quaternion has norm {norm:.4}, expected 1"));
        }
        if self.translation_m.iter().any(|v| !v.is_finite()) {
            return Err(format!(
                "translation {:?} is not finite",
                self.translation_m
            ));
        }
        let rotation = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        Ok(Isometry3::from_parts(
            Translation3::from(self.translation_m),
            rotation,
        ))
    }
}
