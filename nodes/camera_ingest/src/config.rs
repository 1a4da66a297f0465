//! `config/camera_ingest.yaml`: every key, its unit and default.

use std::path::Path;

use nalgebra::Isometry3;
use serde::Deserialize;
use tdp_geometry::{VoxelGrid, WorkspaceConfig};
use tdp_node::{ConfigError, NodeSettings};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Topics {
    pub front_color: String,
    pub front_depth: String,
    pub front_camera_info: String,
    pub wrist_color: String,
    pub tf_static: String,
    pub front_image: String,
    pub wrist_image: String,
    pub topdown_image: String,
    pub topdown_height: String,
}

impl Topics {
    /// The inputs a single front-camera frame is read from (`tdp topdown`, `tdp plan`).
    pub fn frame_topics(&self) -> tdp_vision::bag_frame::FrameTopics {
        tdp_vision::bag_frame::FrameTopics {
            front_color: self.front_color.clone(),
            front_depth: self.front_depth.clone(),
            front_camera_info: self.front_camera_info.clone(),
            tf_static: self.tf_static.clone(),
        }
    }
}

pub use tdp_vision::PolicyImage;

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopDownConfig {
    pub width_px: u32,
    pub height_px: u32,
    pub rate_hz: f64,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    pub front_sigma: f32,
    pub wrist_sigma: f32,
    pub seed: u64,
}

/// `T_base_camera`: the one pose-config type.
pub use tdp_geometry::PoseConfig as Pose;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIngestConfig {
    pub node: NodeSettings,
    pub topics: Topics,
    pub policy_image: PolicyImage,
    pub noise: NoiseConfig,
    pub pairing_tolerance_ms: f64,
    pub topdown: TopDownConfig,
    pub workspace: WorkspaceConfig,
    #[serde(rename = "T_base_camera")]
    pub base_from_camera: Pose,
}

/// The validated form the node runs on.
#[derive(Debug, Clone)]
pub struct Validated {
    pub config: CameraIngestConfig,
    pub grid: VoxelGrid,
    pub base_from_camera: Isometry3<f64>,
}

fn invalid(key: &str, message: String) -> ConfigError {
    ConfigError::Invalid {
        source_name: "camera_ingest config".into(),
        key: key.into(),
        message,
    }
}

impl CameraIngestConfig {
    /// The defaults: `config/camera_ingest.yaml` as shipped (embedded, so the node runs
    /// with no file at all).
    pub fn embedded() -> Self {
        tdp_node::parse_yaml(
            include_str!("../../../config/camera_ingest.yaml"),
            "config/camera_ingest.yaml (embedded)",
        )
        .expect("the shipped config parses (a test checks it)")
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::layered(Some(path), &[])
    }

    /// The shipped defaults, `path` layered over them (only what differs), then ROS-style
    /// `overrides` (`policy_image.width_px:=48`).
    pub fn layered(path: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        tdp_node::load_layered(
            include_str!("../../../config/camera_ingest.yaml"),
            "config/camera_ingest.yaml (embedded)",
            path,
            overrides,
        )
    }

    /// Publishes the policy images a trained run expects: its `dataset.policy_image`
    /// (size and front region) from `run_dir/config.yaml`, the file `tdp train` writes.
    pub fn with_policy_image_of(mut self, run_dir: &Path) -> Result<Self, ConfigError> {
        #[derive(Deserialize)]
        struct Run {
            dataset: RunDataset,
        }
        #[derive(Deserialize)]
        struct RunDataset {
            policy_image: PolicyImage,
        }
        let path = run_dir.join("config.yaml");
        let text = std::fs::read_to_string(&path).map_err(|source| ConfigError::Read {
            path: path.clone(),
            source,
        })?;
        let run: Run = tdp_node::config::parse_yaml(&text, &path.display().to_string())?;
        self.policy_image = run.dataset.policy_image;
        Ok(self)
    }

    pub fn validate(self) -> Result<Validated, ConfigError> {
        let grid = self
            .workspace
            .grid()
            .map_err(|e| invalid("workspace", e.to_string()))?;
        self.policy_image
            .check()
            .map_err(|e| invalid("policy_image", e))?;
        let (w, h) = (self.topdown.width_px, self.topdown.height_px);
        if w == 0 || h == 0 || w > 4096 || h > 4096 {
            return Err(invalid(
                "topdown",
                format!("{w}x{h} px is not a usable image size (1..=4096)"),
            ));
        }
        if !(self.topdown.rate_hz >= 0.0 && self.topdown.rate_hz.is_finite()) {
            return Err(invalid(
                "topdown.rate_hz",
                format!("{} is not a rate >= 0", self.topdown.rate_hz),
            ));
        }
        for (key, sigma) in [
            ("noise.front_sigma", self.noise.front_sigma),
            ("noise.wrist_sigma", self.noise.wrist_sigma),
        ] {
            if !(0.0..=10.0).contains(&sigma) {
                return Err(invalid(
                    key,
                    format!("{sigma} is not a noise sigma in [0, 10]"),
                ));
            }
        }
        if self.pairing_tolerance_ms.is_nan() || self.pairing_tolerance_ms < 0.0 {
            return Err(invalid(
                "pairing_tolerance_ms",
                format!("{} is negative", self.pairing_tolerance_ms),
            ));
        }
        let base_from_camera = self
            .base_from_camera
            .to_isometry()
            .map_err(|m| invalid("T_base_camera.rotation_xyzw", m))?;
        Ok(Validated {
            config: self,
            grid,
            base_from_camera,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};

    #[test]
    fn shipped_config_is_valid_and_looks_at_the_table() {
        let v = CameraIngestConfig::embedded().validate().unwrap();
        assert_eq!(v.config.node.name, "camera_ingest");
        // The optical axis from the camera hits the table near the workspace centre.
        let eye = v.base_from_camera * Point3::origin();
        let axis = v.base_from_camera.rotation * Vector3::z();
        let t = -eye.z / axis.z;
        let hit = eye + axis * t;
        assert!((hit.x - 0.5).abs() < 1e-3 && hit.y.abs() < 1e-3, "{hit}");
    }

    #[test]
    fn a_runs_policy_image_replaces_the_configs() {
        let run = tempfile::tempdir().unwrap();
        // What `tdp train` writes (the rest of the file does not matter here).
        std::fs::write(
            run.path().join("config.yaml"),
            "dataset:\n  arm_joints: [a]\n  policy_image:\n    width_px: 64\n    height_px: 48\n    front_roi: [0.25, 0.125, 0.75, 0.75]\nmodel:\n  variant: tdp\n",
        )
        .unwrap();
        let c = CameraIngestConfig::embedded()
            .with_policy_image_of(run.path())
            .unwrap();
        assert_eq!(
            c.policy_image,
            PolicyImage {
                width_px: 64,
                height_px: 48,
                front_roi: [0.25, 0.125, 0.75, 0.75]
            }
        );
        // A folder without a run names the file it looked for.
        let empty = tempfile::tempdir().unwrap();
        let e = CameraIngestConfig::embedded()
            .with_policy_image_of(empty.path())
            .unwrap_err();
        assert!(e.to_string().contains("config.yaml"), "{e}");
    }

    #[test]
    fn bad_values_name_their_key() {
        let text = include_str!("../../../config/camera_ingest.yaml");
        for (from, to, key) in [
            ("rate_hz: 1.0", "rate_hz: -1.0", "topdown.rate_hz"),
            (
                "rotation_xyzw: [-0.660948",
                "rotation_xyzw: [-0.9",
                "T_base_camera.rotation_xyzw",
            ),
            ("dims: [6, 6, 6]", "dims: [6, 0, 6]", "workspace"),
            ("  width_px: 96", "  width_px: 0", "policy_image"),
            (
                "front_roi: [0.0, 0.0, 1.0, 1.0]",
                "front_roi: [0.5, 0.0, 0.4, 1.0]",
                "front_roi",
            ),
        ] {
            let changed = text.replace(from, to);
            assert_ne!(changed, text, "{from}");
            let err = tdp_node::parse_yaml::<CameraIngestConfig>(&changed, "t")
                .unwrap()
                .validate()
                .unwrap_err()
                .to_string();
            assert!(err.contains(key), "{key}: {err}");
        }
        let err = tdp_node::parse_yaml::<CameraIngestConfig>(
            &text.replace("pairing_tolerance_ms", "pairing_tolerance"),
            "t",
        )
        .unwrap_err();
        assert!(err.to_string().contains("pairing_tolerance"), "{err}");
    }
}
