//! `config/tdp_policy.yaml`: every key, its unit and default. A file given with
//! `--config` (and `-p key:=value` overrides) only needs the keys it changes: it is
//! layered over the shipped defaults.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use tdp_geometry::fr3::JOINTS;
use tdp_node::{ConfigError, NodeSettings};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Topics {
    pub front_image: String,
    pub wrist_image: String,
    pub arm_joint_states: String,
    pub gripper_joint_states: String,
    pub voxel_trajectory: String,
    pub subtask: String,
    pub enable: String,
    pub joint_trajectory: String,
    pub preview_trajectory: String,
    pub action_chunk: String,
    pub markers: String,
    pub status: String,
    pub step: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperActions {
    pub grasp: String,
    #[serde(rename = "move")]
    pub move_: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Joints {
    pub arm: Vec<String>,
    pub fingers: Vec<String>,
    pub base_frame: String,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationConfig {
    pub image_tolerance_ms: f64,
    pub joint_tolerance_ms: f64,
    pub gripper_tolerance_ms: f64,
    pub history_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    pub watchdog_ms: f64,
    pub joint_state_watchdog_ms: f64,
    pub gripper_state_watchdog_ms: f64,
    pub max_future_ms: f64,
    pub q_min_rad: Vec<f64>,
    pub q_max_rad: Vec<f64>,
    pub dq_max_rad_s: Vec<f64>,
    pub ddq_max_rad_s2: Vec<f64>,
    pub max_step_rad: f64,
    pub max_clamp_rad: f64,
    pub measured_margin_rad: f64,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnableConfig {
    pub at_start: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EndVelocity {
    Zero,
    Continue,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandConfig {
    pub replan_after_steps: usize,
    pub min_lead_ms: f64,
    pub end_velocity: EndVelocity,
    pub blend_overlap: bool,
    pub max_time_stretch: f64,
    pub controller_starts_from: ControllerStart,
    pub controller_path_tolerance_rad: f64,
    pub min_latency_ms: f64,
}

/// Where the JointTrajectoryController starts the spline to a new trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerStart {
    /// The running trajectory's desired state (franka_ros2's FR3 config:
    /// `interpolate_from_desired_state` / `open_loop_control`).
    Desired,
    /// The measured state.
    Measured,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspConfig {
    pub width_m: f64,
    pub epsilon_inner_m: f64,
    pub epsilon_outer_m: f64,
    pub speed_m_s: f64,
    pub force_n: f64,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpenConfig {
    pub width_m: f64,
    pub speed_m_s: f64,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperConfig {
    pub close_below_m: f64,
    pub open_above_m: f64,
    pub min_hold_s: f64,
    pub grasp: GraspConfig,
    pub open: OpenConfig,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplingConfig {
    pub seed: i64,
    pub noise_scale: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyNodeConfig {
    pub node: NodeSettings,
    pub checkpoint: PathBuf,
    pub topics: Topics,
    pub gripper_actions: GripperActions,
    pub joints: Joints,
    pub observation: ObservationConfig,
    pub safety: SafetyConfig,
    pub enable: EnableConfig,
    /// Never command: trajectories go to `topics.preview_trajectory`, no gripper goals.
    pub preview: bool,
    pub command: CommandConfig,
    pub gripper: GripperConfig,
    pub sampling: SamplingConfig,
}

/// Joint limits as fixed-size arrays (validated lengths).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub q_min_rad: [f64; JOINTS],
    pub q_max_rad: [f64; JOINTS],
    pub dq_max_rad_s: [f64; JOINTS],
    pub ddq_max_rad_s2: [f64; JOINTS],
    /// No point may be farther than this from the one before it (the first: from where
    /// the controller starts).
    pub max_step_rad: f64,
    /// Targets at most this far outside q_min/q_max are clamped; farther is refused.
    pub max_clamp_rad: f64,
}

/// The validated config the node runs on.
#[derive(Debug, Clone)]
pub struct Validated {
    pub config: PolicyNodeConfig,
    pub arm_joints: [String; JOINTS],
    pub limits: Limits,
}

const DEFAULTS: &str = include_str!("../../../config/tdp_policy.yaml");

/// The FR3's hardware limits (Franka's datasheet, shared/reference/franka_realsense.md):
/// configured safety limits must lie inside them.
pub mod fr3_hardware {
    pub const Q_MIN_RAD: [f64; 7] = [-2.9007, -1.8361, -2.9007, -3.0770, -2.8763, 0.4398, -3.0508];
    pub const Q_MAX_RAD: [f64; 7] = [2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508];
    pub const DQ_MAX_RAD_S: [f64; 7] = [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26];
    pub const DDQ_MAX_RAD_S2: [f64; 7] = [10.0; 7];
    /// The Franka Hand's continuous grasp force [N].
    pub const GRASP_FORCE_MAX_N: f64 = 70.0;
}

fn invalid(key: &str, message: String) -> ConfigError {
    ConfigError::Invalid {
        source_name: "tdp_policy config".into(),
        key: key.into(),
        message,
    }
}

fn joint_array(key: &str, v: &[f64]) -> Result<[f64; JOINTS], ConfigError> {
    if v.iter().any(|x| !x.is_finite()) {
        return Err(invalid(key, format!("{v:?} has a non-finite value")));
    }
    v.try_into().map_err(|_| {
        invalid(
            key,
            format!("{} values given, one per arm joint (7) needed", v.len()),
        )
    })
}

impl PolicyNodeConfig {
    /// The shipped defaults (`config/tdp_policy.yaml`, embedded).
    pub fn embedded() -> Self {
        Self::layered(None, &[]).expect("the shipped config parses (a test checks it)")
    }

    /// The defaults, then `file`, then `-p key:=value` overrides.
    pub fn layered(file: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        tdp_node::load_layered(
            DEFAULTS,
            "config/tdp_policy.yaml (embedded)",
            file,
            overrides,
        )
    }

    pub fn validate(self) -> Result<Validated, ConfigError> {
        let arm_joints: [String; JOINTS] =
            self.joints
                .arm
                .clone()
                .try_into()
                .map_err(|v: Vec<String>| {
                    invalid(
                        "joints.arm",
                        format!("{} names given, the FR3 has 7 arm joints", v.len()),
                    )
                })?;
        if self.joints.fingers.is_empty() {
            return Err(invalid("joints.fingers", "no finger joints named".into()));
        }
        let s = &self.safety;
        let limits = Limits {
            q_min_rad: joint_array("safety.q_min_rad", &s.q_min_rad)?,
            q_max_rad: joint_array("safety.q_max_rad", &s.q_max_rad)?,
            dq_max_rad_s: joint_array("safety.dq_max_rad_s", &s.dq_max_rad_s)?,
            ddq_max_rad_s2: joint_array("safety.ddq_max_rad_s2", &s.ddq_max_rad_s2)?,
            max_step_rad: s.max_step_rad,
            max_clamp_rad: s.max_clamp_rad,
        };
        for j in 0..JOINTS {
            if limits.q_min_rad[j] >= limits.q_max_rad[j] {
                return Err(invalid(
                    "safety.q_min_rad",
                    format!(
                        "joint {}: min {} is not below max {}",
                        j + 1,
                        limits.q_min_rad[j],
                        limits.q_max_rad[j]
                    ),
                ));
            }
            if limits.dq_max_rad_s[j] <= 0.0 {
                return Err(invalid(
                    "safety.dq_max_rad_s",
                    format!("joint {}: {} is not > 0", j + 1, limits.dq_max_rad_s[j]),
                ));
            }
            use fr3_hardware::{DDQ_MAX_RAD_S2, DQ_MAX_RAD_S, Q_MAX_RAD, Q_MIN_RAD};
            let outside = |key: &str, v: f64, lo: f64, hi: f64| {
                invalid(
                    key,
                    format!(
                        "joint {}: {v} is outside the FR3's hardware range [{lo}, {hi}]",
                        j + 1
                    ),
                )
            };
            let (lo, hi) = (Q_MIN_RAD[j], Q_MAX_RAD[j]);
            if !(lo..=hi).contains(&limits.q_min_rad[j]) {
                return Err(outside("safety.q_min_rad", limits.q_min_rad[j], lo, hi));
            }
            if !(lo..=hi).contains(&limits.q_max_rad[j]) {
                return Err(outside("safety.q_max_rad", limits.q_max_rad[j], lo, hi));
            }
            if limits.dq_max_rad_s[j] > DQ_MAX_RAD_S[j] {
                let v = limits.dq_max_rad_s[j];
                return Err(outside("safety.dq_max_rad_s", v, 0.0, DQ_MAX_RAD_S[j]));
            }
            let a = limits.ddq_max_rad_s2[j];
            if !(a > 0.0 && a <= DDQ_MAX_RAD_S2[j]) {
                return Err(outside("safety.ddq_max_rad_s2", a, 0.0, DDQ_MAX_RAD_S2[j]));
            }
        }
        let positive = [
            ("safety.watchdog_ms", s.watchdog_ms),
            ("safety.joint_state_watchdog_ms", s.joint_state_watchdog_ms),
            (
                "safety.gripper_state_watchdog_ms",
                s.gripper_state_watchdog_ms,
            ),
            ("safety.max_step_rad", s.max_step_rad),
            ("command.max_time_stretch", self.command.max_time_stretch),
            (
                "command.controller_path_tolerance_rad",
                self.command.controller_path_tolerance_rad,
            ),
            (
                "observation.image_tolerance_ms",
                self.observation.image_tolerance_ms,
            ),
            (
                "observation.joint_tolerance_ms",
                self.observation.joint_tolerance_ms,
            ),
            (
                "observation.gripper_tolerance_ms",
                self.observation.gripper_tolerance_ms,
            ),
            ("observation.history_s", self.observation.history_s),
            ("gripper.grasp.speed_m_s", self.gripper.grasp.speed_m_s),
            ("gripper.grasp.force_n", self.gripper.grasp.force_n),
            ("gripper.open.speed_m_s", self.gripper.open.speed_m_s),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(key, format!("{v} is not > 0")));
            }
        }
        let non_negative = [
            ("safety.measured_margin_rad", s.measured_margin_rad),
            ("safety.max_clamp_rad", s.max_clamp_rad),
            ("safety.max_future_ms", s.max_future_ms),
            ("command.min_lead_ms", self.command.min_lead_ms),
            ("command.min_latency_ms", self.command.min_latency_ms),
            ("sampling.noise_scale", self.sampling.noise_scale),
            ("gripper.min_hold_s", self.gripper.min_hold_s),
            (
                "gripper.grasp.epsilon_inner_m",
                self.gripper.grasp.epsilon_inner_m,
            ),
            (
                "gripper.grasp.epsilon_outer_m",
                self.gripper.grasp.epsilon_outer_m,
            ),
        ];
        for (key, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(key, format!("{v} is not >= 0")));
            }
        }
        // Upper bounds of the other safety-relevant settings: beyond them a setting no
        // longer protects anything (a watchdog of minutes, a margin of a radian).
        let bounded = [
            ("safety.watchdog_ms", s.watchdog_ms, 1000.0, "ms"),
            (
                "safety.joint_state_watchdog_ms",
                s.joint_state_watchdog_ms,
                200.0,
                "ms",
            ),
            (
                "safety.gripper_state_watchdog_ms",
                s.gripper_state_watchdog_ms,
                1000.0,
                "ms",
            ),
            ("safety.max_future_ms", s.max_future_ms, 100.0, "ms"),
            (
                "safety.measured_margin_rad",
                s.measured_margin_rad,
                0.2,
                "rad",
            ),
            ("command.min_lead_ms", self.command.min_lead_ms, 500.0, "ms"),
            (
                "command.min_latency_ms",
                self.command.min_latency_ms,
                500.0,
                "ms",
            ),
            ("safety.max_step_rad", s.max_step_rad, 0.5, "rad"),
            ("safety.max_clamp_rad", s.max_clamp_rad, 0.1, "rad"),
            (
                "command.max_time_stretch",
                self.command.max_time_stretch,
                5.0,
                "(times slower)",
            ),
            (
                "gripper.grasp.speed_m_s",
                self.gripper.grasp.speed_m_s,
                0.2,
                "m/s",
            ),
            (
                "gripper.open.speed_m_s",
                self.gripper.open.speed_m_s,
                0.2,
                "m/s",
            ),
            (
                "gripper.grasp.force_n",
                self.gripper.grasp.force_n,
                fr3_hardware::GRASP_FORCE_MAX_N,
                "N",
            ),
        ];
        if self.command.max_time_stretch < 1.0 {
            return Err(invalid(
                "command.max_time_stretch",
                format!(
                    "{} is below 1 (a chunk is never sped up)",
                    self.command.max_time_stretch
                ),
            ));
        }
        for (key, v, max, unit) in bounded {
            if v > max {
                return Err(invalid(
                    key,
                    format!("{v} {unit} is above the allowed {max} {unit}"),
                ));
            }
        }
        let g = &self.gripper;
        for (key, w) in [
            ("gripper.grasp.width_m", g.grasp.width_m),
            ("gripper.open.width_m", g.open.width_m),
        ] {
            if !(0.0..=0.08).contains(&w) {
                return Err(invalid(
                    key,
                    format!("{w} m is outside the hand's 0 to 0.08 m"),
                ));
            }
        }
        if g.close_below_m.partial_cmp(&g.open_above_m) != Some(std::cmp::Ordering::Less) {
            return Err(invalid(
                "gripper.close_below_m",
                format!(
                    "{} must be below open_above_m {} (hysteresis)",
                    g.close_below_m, g.open_above_m
                ),
            ));
        }
        if self.command.replan_after_steps == 0 {
            return Err(invalid(
                "command.replan_after_steps",
                "must be at least 1".into(),
            ));
        }
        Ok(Validated {
            config: self,
            arm_joints,
            limits,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_configs_parse_and_validate() {
        let robot = PolicyNodeConfig::embedded().validate().unwrap();
        assert!(
            !robot.config.enable.at_start,
            "the robot config must start disabled"
        );
        assert_eq!(robot.limits.dq_max_rad_s[1], 1.0);
        let sim_path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/tdp_policy_sim.yaml");
        let sim = PolicyNodeConfig::layered(Some(&sim_path), &[])
            .unwrap()
            .validate()
            .unwrap();
        assert!(sim.config.enable.at_start && sim.config.node.use_sim_time);
        // What the sim file does not set stays the robot's.
        assert_eq!(sim.limits, robot.limits);
    }

    #[test]
    fn bad_values_name_the_key() {
        for (set, key) in [
            ("safety.q_min_rad:=[0, 0]", "safety.q_min_rad"),
            (
                "safety.dq_max_rad_s:=[1, 1, 1, 1, 1, 1, -1]",
                "safety.dq_max_rad_s",
            ),
            ("gripper.close_below_m:=0.075", "gripper.close_below_m"),
            ("gripper.open.width_m:=0.1", "gripper.open.width_m"),
            ("joints.arm:=[a, b]", "joints.arm"),
            ("safety.watchdog_ms:=0", "safety.watchdog_ms"),
            // Beyond the hardware or beyond any protective value (issue 16's examples).
            (
                "safety.dq_max_rad_s:=[1e9, 1, 1, 1, 1, 1, 1]",
                "safety.dq_max_rad_s",
            ),
            (
                "safety.dq_max_rad_s:=[2, 1, 1.5, 1.25, 3, 4.5, 3]",
                "[0, 4.18]",
            ),
            (
                "safety.q_max_rad:=[3.5, 1.5, 2.4, -0.5, 2.5, 4.2, 2.7]",
                "safety.q_max_rad",
            ),
            (
                "safety.q_min_rad:=[-2.3, -1.5, -2.4, -2.7, -2.5, 0.1, -2.7]",
                "[0.4398, 4.6216]",
            ),
            ("safety.watchdog_ms:=1e9", "above the allowed 1000 ms"),
            ("gripper.grasp.force_n:=500", "gripper.grasp.force_n"),
            ("gripper.grasp.speed_m_s:=3", "gripper.grasp.speed_m_s"),
            (
                "safety.measured_margin_rad:=1.5",
                "safety.measured_margin_rad",
            ),
            ("command.min_lead_ms:=5000", "command.min_lead_ms"),
        ] {
            let err = PolicyNodeConfig::layered(None, &[set.into()])
                .and_then(PolicyNodeConfig::validate)
                .unwrap_err()
                .to_string();
            assert!(err.contains(key), "{set}: {err}");
        }
        let err = PolicyNodeConfig::layered(None, &["command.end_velocity:=fast".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("command.end_velocity"), "{err}");
    }
}
