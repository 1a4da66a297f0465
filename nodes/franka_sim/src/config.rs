//! `config/franka_sim.yaml`: every key, its unit and default.

use std::path::Path;

use serde::{Deserialize, Serialize};
use tdp_geometry::PoseConfig;
use tdp_node::{ConfigError, NodeSettings};

use crate::model::{default_panda_dir, CameraSpec, SceneSpec};
use crate::tasks::{Episode, TaskKind, Variations};

/// A detour beyond a block's width or two would leave the workspace the demos cover [m].
const MAX_DETOUR_M: f64 = 0.1;
/// Beyond this the fingers would hold a 4 cm block by its edge [m].
const MAX_GRASP_OFFSET_M: f64 = 0.02;

/// The embedded defaults (the file in `config/`).
pub const DEFAULT_YAML: &str = include_str!("../../../config/franka_sim.yaml");

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Physics {
    pub timestep_s: f64,
    pub visual_meshes: bool,
    pub real_time_factor: f64,
    pub lockstep: bool,
    pub lockstep_latency_s: f64,
    pub lockstep_timeout_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rates {
    pub joint_states_hz: f64,
    pub gripper_states_hz: f64,
    pub camera_hz: f64,
    pub ground_truth_hz: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrontCamera {
    pub width_px: u32,
    pub height_px: u32,
    pub fovy_deg: f64,
    #[serde(rename = "T_base_camera")]
    pub base_from_camera: PoseConfig,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WristCamera {
    pub width_px: u32,
    pub height_px: u32,
    pub fovy_deg: f64,
    pub mount: crate::model::WristMount,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cameras {
    pub front: FrontCamera,
    pub wrist: WristCamera,
    pub noise_sigma: f32,
    pub noise_seed: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Topics {
    pub joint_states: String,
    pub gripper_joint_states: String,
    pub trajectory: String,
    pub gripper_actions: String,
    pub front_color: String,
    pub front_depth: String,
    pub front_camera_info: String,
    pub wrist_color: String,
    pub wrist_camera_info: String,
    pub policy_step: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub node: NodeSettings,
    pub task: String,
    pub seed: u64,
    pub physics: Physics,
    pub rates: Rates,
    pub cameras: Cameras,
    pub variations: Variations,
    pub joint_prefix: String,
    pub controller: ControllerConfig,
    pub audit: crate::audit::AuditLimits,
    pub topics: Topics,
    pub expert: ExpertConfig,
}

/// The scripted expert of `tdp sim record`.
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ExpertConfig {
    /// Recovery demonstrations: the largest sideways miss of a detour [m]; 0 = none.
    pub detour_m: f64,
    /// The chance that a sub-task's approach takes a detour.
    pub detour_probability: f64,
    /// Off-centre grasps: the largest offset along the fingers' free axis [m]; 0 = every
    /// grasp centred.
    pub grasp_offset_m: f64,
}

/// `fr3_arm_controller`'s settings that change what the arm does.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    pub start_from: crate::controller::StartFrom,
    /// 0 = no path check.
    pub path_tolerance_rad: f64,
}

fn invalid(key: &str, message: String) -> ConfigError {
    ConfigError::Invalid {
        source_name: "franka_sim config".into(),
        key: key.into(),
        message,
    }
}

impl SimConfig {
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        Self::layered(path, &[])
    }

    /// The shipped defaults, `path` layered over them (only what differs), then ROS-style
    /// `overrides` (`physics.lockstep:=true`).
    pub fn layered(path: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        let config: SimConfig = tdp_node::load_layered(
            DEFAULT_YAML,
            "config/franka_sim.yaml (embedded)",
            path,
            overrides,
        )?;
        config.validate()?;
        Ok(config)
    }

    pub fn task_kind(&self) -> Result<TaskKind, ConfigError> {
        self.task.parse().map_err(|m| invalid("task", m))
    }

    /// The checks that depend on the task, for a task given after the config was loaded
    /// (a command line's `--task`).
    pub fn check_for_task(&self, task: TaskKind) -> Result<(), ConfigError> {
        self.variations
            .check_for_task(task)
            .map_err(|m| invalid("variations.distractor_blocks", m))
    }

    fn validate(&self) -> Result<(), ConfigError> {
        self.check_for_task(self.task_kind()?)?;
        let p = &self.physics;
        if !(p.timestep_s > 0.0 && p.timestep_s <= 0.01) {
            return Err(invalid(
                "physics.timestep_s",
                format!("{} s is outside (0, 0.01]", p.timestep_s),
            ));
        }
        if p.real_time_factor.is_nan() || p.real_time_factor <= 0.0 {
            return Err(invalid(
                "physics.real_time_factor",
                format!("{} must be > 0", p.real_time_factor),
            ));
        }
        for (key, hz) in [
            ("rates.joint_states_hz", self.rates.joint_states_hz),
            ("rates.gripper_states_hz", self.rates.gripper_states_hz),
            ("rates.camera_hz", self.rates.camera_hz),
            ("rates.ground_truth_hz", self.rates.ground_truth_hz),
        ] {
            if !(hz > 0.0 && hz.is_finite()) {
                return Err(invalid(key, format!("{hz} Hz must be > 0")));
            }
        }
        for (key, w, h) in [
            (
                "cameras.front",
                self.cameras.front.width_px,
                self.cameras.front.height_px,
            ),
            (
                "cameras.wrist",
                self.cameras.wrist.width_px,
                self.cameras.wrist.height_px,
            ),
        ] {
            if !(8..=4096).contains(&w) || !(8..=4096).contains(&h) {
                return Err(invalid(key, format!("{w}x{h} px is outside 8..4096")));
            }
        }
        self.cameras
            .front
            .base_from_camera
            .to_isometry()
            .map_err(|m| invalid("cameras.front.T_base_camera", m))?;
        let [lo, hi] = self.variations.block_size_m;
        if !(0.02..=0.06).contains(&lo) || hi < lo || hi > 0.06 {
            return Err(invalid(
                "variations.block_size_m",
                format!("[{lo}, {hi}] must lie in [0.02, 0.06] m"),
            ));
        }
        let e = &self.expert;
        if !(0.0..=MAX_DETOUR_M).contains(&e.detour_m) {
            return Err(invalid(
                "expert.detour_m",
                format!("{} m is outside [0, {MAX_DETOUR_M}]", e.detour_m),
            ));
        }
        if !(0.0..=1.0).contains(&e.detour_probability) {
            return Err(invalid(
                "expert.detour_probability",
                format!("{} is outside [0, 1]", e.detour_probability),
            ));
        }
        if !(0.0..=MAX_GRASP_OFFSET_M).contains(&e.grasp_offset_m) {
            return Err(invalid(
                "expert.grasp_offset_m",
                format!(
                    "{} m is outside [0, {MAX_GRASP_OFFSET_M}]",
                    e.grasp_offset_m
                ),
            ));
        }
        Ok(())
    }

    /// The scene for an episode of this config.
    pub fn scene(&self, episode: &Episode) -> SceneSpec {
        SceneSpec {
            panda_dir: default_panda_dir(),
            visual_meshes: self.physics.visual_meshes,
            timestep_s: self.physics.timestep_s,
            front: CameraSpec {
                name: "front".into(),
                width_px: self.cameras.front.width_px,
                height_px: self.cameras.front.height_px,
                fovy_deg: self.cameras.front.fovy_deg,
            },
            base_from_front_optical: self
                .cameras
                .front
                .base_from_camera
                .to_isometry()
                .expect("validated"),
            wrist: CameraSpec {
                name: "wrist".into(),
                width_px: self.cameras.wrist.width_px,
                height_px: self.cameras.wrist.height_px,
                fovy_deg: self.cameras.wrist.fovy_deg,
            },
            wrist_mount: self.cameras.wrist.mount,
            table_rgba: episode.table_rgba,
            objects: episode.objects.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_defaults_load() {
        let c = SimConfig::load(None).unwrap();
        assert_eq!(c.task_kind().unwrap(), TaskKind::Stack(1));
        assert_eq!(c.topics.joint_states, "/franka/joint_states");
    }

    #[test]
    fn bad_values_name_their_key() {
        let bad = DEFAULT_YAML.replace("task: stack1", "task: stack9");
        let e = tdp_node::parse_yaml::<SimConfig>(&bad, "t")
            .unwrap()
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("task") && e.contains("stack1, stack2"), "{e}");
        let bad = DEFAULT_YAML.replace("camera_hz: 30.0", "camera_hz: 0.0");
        let e = tdp_node::parse_yaml::<SimConfig>(&bad, "t")
            .unwrap()
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("rates.camera_hz"), "{e}");
        for (key, layer) in [
            ("expert.detour_m", "expert.detour_m:=0.5"),
            ("expert.detour_m", "expert.detour_m:=-0.01"),
            (
                "expert.detour_probability",
                "expert.detour_probability:=1.5",
            ),
            ("expert.grasp_offset_m", "expert.grasp_offset_m:=0.05"),
            ("expert.grasp_offset_m", "expert.grasp_offset_m:=-0.001"),
        ] {
            let e = SimConfig::layered(None, &[layer.into()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{layer}: {e}");
        }
    }
}
