//! `config/vlm_planner.yaml`: every key, its unit and default (the file documents them).

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use tdp_geometry::{VoxelGrid, WorkspaceConfig};
use tdp_node::{ConfigError, NodeSettings};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Topics {
    pub instruction: String,
    pub front_color: String,
    pub topdown_image: String,
    pub topdown_height: String,
    pub joint_states: String,
    pub gripper_joint_states: String,
    pub sim_subtask: String,
    pub sim_expert_path: String,
    pub plan: String,
    pub subtask: String,
    pub voxel_trajectory: String,
    pub annotated: String,
    pub markers: String,
    pub status: String,
}

/// Where answers come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    Vlm,
    Replay,
    Oracle,
    /// The oracle's path with every waypoint after the first moved `perturb.cells` cells:
    /// a stand-in for an imprecise VLM, labelled `perturbed`, never `vlm`.
    Perturbed,
}

impl Mode {
    /// The `source` field of what this mode publishes.
    pub fn source(self) -> &'static str {
        match self {
            Mode::Vlm => "vlm",
            Mode::Replay => "replay",
            Mode::Oracle => "oracle",
            Mode::Perturbed => "perturbed",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageDetail {
    Low,
    High,
    Auto,
}

/// The Chat Completions client's settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VlmSettings {
    pub base_url: String,
    /// Environment variable that replaces `base_url` when set and not empty.
    #[serde(default)]
    pub base_url_env: String,
    pub model: String,
    pub api_key_env: String,
    pub temperature: f64,
    pub n: u32,
    pub max_tokens: u32,
    pub timeout_s: f64,
    pub response_format: bool,
    pub image_detail: ImageDetail,
    pub max_retries: u32,
    pub backoff_initial_s: f64,
    pub backoff_max_s: f64,
    pub retry_after_max_s: f64,
}

impl VlmSettings {
    pub fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.timeout_s)
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CacheSettings {
    pub record: bool,
    pub dir: PathBuf,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PromptPaths {
    pub decompose: Option<PathBuf>,
    pub trajectory: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnnotationSettings {
    pub size_px: u32,
    pub label_height_px: u32,
    pub front_width_px: u32,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationSettings {
    pub max_subtasks: usize,
    pub max_waypoints: usize,
    pub max_gap_cells: u32,
    pub start_tolerance_cells: u32,
    pub require_alternating: bool,
}

/// The robot's joint names (mapped by name: any order, a prefix).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointNames {
    /// The 7 arm joints in kinematic order (default fr3_joint1..7).
    pub arm: Vec<String>,
    /// The finger joints; their sum is the gripper width (default fr3_finger_joint1/2).
    pub fingers: Vec<String>,
}

/// When a sub-task ends: the dataset's gripper-event keys and rate (config/tdp.yaml
/// `dataset.gripper`, `dataset.control_rate_hz`), so the planner advances where training
/// split the demonstrations.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperSettings {
    /// The width must move this far from its running extreme [m] (default 0.005).
    pub event_delta_m: f64,
    /// ... and hold it this long [s] (default 0.3).
    pub debounce_s: f64,
    /// The sub-task ends when the width changes less than this per sample [m] (default 0.001).
    pub settle_m: f64,
    /// The width is sampled at this rate, as the dataset samples it [Hz] (default 10).
    pub sample_rate_hz: f64,
}

impl GripperSettings {
    /// The detector's settings.
    pub fn events(&self) -> tdp_demo::GripperEvents {
        tdp_demo::GripperEvents {
            event_delta_m: self.event_delta_m,
            debounce_s: self.debounce_s,
            settle_m: self.settle_m,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    pub node: NodeSettings,
    pub topics: Topics,
    pub mode: Mode,
    pub vlm: VlmSettings,
    pub cache: CacheSettings,
    pub prompts: PromptPaths,
    pub annotation: AnnotationSettings,
    pub validation: ValidationSettings,
    pub joints: JointNames,
    pub gripper: GripperSettings,
    pub base_frame: String,
    pub workspace: WorkspaceConfig,
    pub perturb: PerturbSettings,
}

/// Mode perturbed: how far the oracle's waypoints are moved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerturbSettings {
    /// Each waypoint after the first moves this many cells along one random axis.
    pub cells: u32,
    /// With the plan id and sub-task index, fixes which axis and direction.
    pub seed: u64,
}

/// The prompt templates as shipped.
pub const DECOMPOSE_PROMPT: &str = include_str!("../../../config/vlm_planner_decompose.txt");
pub const TRAJECTORY_PROMPT: &str = include_str!("../../../config/vlm_planner_trajectory.txt");

/// The prompt templates in use.
#[derive(Debug, Clone, PartialEq)]
pub struct Prompts {
    pub decompose: String,
    pub trajectory: String,
}

/// The validated form the planner runs on.
#[derive(Debug, Clone)]
pub struct Validated {
    pub config: PlannerConfig,
    pub grid: VoxelGrid,
    pub prompts: Prompts,
}

/// The VLM's URL: https, or plain http only to this machine or a private network named by
/// its address (`localhost`, 127.0.0.0/8, ::1, 10/8, 172.16/12, 192.168/16, fc00::/7):
/// the API key goes in every request's header, and must not cross the internet in clear.
pub fn check_base_url(url: &str) -> Result<(), String> {
    let parsed = url::Url::parse(url).map_err(|e| format!("'{url}' is not a URL ({e})"))?;
    match parsed.scheme() {
        "https" => Ok(()),
        "http" => {
            let local = match parsed.host() {
                Some(url::Host::Domain(d)) => d.eq_ignore_ascii_case("localhost"),
                Some(url::Host::Ipv4(ip)) => ip.is_loopback() || ip.is_private(),
                Some(url::Host::Ipv6(ip)) => {
                    ip.is_loopback() || (ip.segments()[0] & 0xfe00) == 0xfc00
                }
                None => false,
            };
            if local {
                Ok(())
            } else {
                Err(format!(
                    "'{url}' would send the API key in clear text: use https:// (plain http \
                     only to localhost or a loopback/private IP address)"
                ))
            }
        }
        other => Err(format!("'{url}': {other}:// is not http:// or https://")),
    }
}

fn invalid(key: &str, message: String) -> ConfigError {
    ConfigError::Invalid {
        source_name: "vlm_planner config".into(),
        key: key.into(),
        message,
    }
}

/// Placeholders every template must use (a template without them cannot work).
const DECOMPOSE_NEEDS: [&str; 1] = ["{instruction}"];
const TRAJECTORY_NEEDS: [&str; 3] = ["{subtask}", "{start_cell}", "{start_level}"];

impl PlannerConfig {
    /// The defaults: `config/vlm_planner.yaml` as shipped (embedded).
    pub fn embedded() -> Self {
        tdp_node::parse_yaml(
            include_str!("../../../config/vlm_planner.yaml"),
            "config/vlm_planner.yaml (embedded)",
        )
        .expect("the shipped config parses (a test checks it)")
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::layered(Some(path), &[])
    }

    /// The shipped defaults, `path` layered over them (only what differs), then ROS-style
    /// `overrides` (`mode:=oracle`).
    pub fn layered(path: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        tdp_node::load_layered(
            include_str!("../../../config/vlm_planner.yaml"),
            "config/vlm_planner.yaml (embedded)",
            path,
            overrides,
        )
    }

    pub fn validate(mut self) -> Result<Validated, ConfigError> {
        let grid = self
            .workspace
            .grid()
            .map_err(|e| invalid("workspace", e.to_string()))?;
        let mut url_from = "vlm.base_url".to_string();
        if let Some(url) = (!self.vlm.base_url_env.is_empty())
            .then(|| std::env::var(&self.vlm.base_url_env).ok())
            .flatten()
            .filter(|u| !u.trim().is_empty())
        {
            url_from = format!("vlm.base_url (from ${})", self.vlm.base_url_env);
            self.vlm.base_url = url.trim().to_string();
        }
        let v = &self.vlm;
        check_base_url(&v.base_url).map_err(|m| invalid(&url_from, m))?;
        if v.model.trim().is_empty() {
            return Err(invalid("vlm.model", "must not be empty".into()));
        }
        if !(0.0..=2.0).contains(&v.temperature) {
            return Err(invalid(
                "vlm.temperature",
                format!("{} is outside 0..=2", v.temperature),
            ));
        }
        if !(1..=16).contains(&v.n) {
            return Err(invalid("vlm.n", format!("{} is outside 1..=16", v.n)));
        }
        if v.max_tokens == 0 {
            return Err(invalid("vlm.max_tokens", "must be at least 1".into()));
        }
        for (key, value) in [
            ("vlm.timeout_s", v.timeout_s),
            ("vlm.backoff_initial_s", v.backoff_initial_s),
            ("vlm.backoff_max_s", v.backoff_max_s),
            ("vlm.retry_after_max_s", v.retry_after_max_s),
        ] {
            if !(0.0..=3600.0).contains(&value) {
                return Err(invalid(key, format!("{value} is not a time in 0..=3600 s")));
            }
        }
        if v.timeout_s == 0.0 {
            return Err(invalid("vlm.timeout_s", "must be > 0".into()));
        }
        if v.max_retries > 10 {
            return Err(invalid(
                "vlm.max_retries",
                format!("{} is more than 10", v.max_retries),
            ));
        }
        let a = &self.annotation;
        if !(96..=2048).contains(&a.size_px) {
            return Err(invalid(
                "annotation.size_px",
                format!("{} is outside 96..=2048", a.size_px),
            ));
        }
        let cell_px = a.size_px / grid.dims()[0].max(grid.dims()[1]);
        if a.label_height_px < 8 || a.label_height_px * 2 > cell_px {
            return Err(invalid(
                "annotation.label_height_px",
                format!(
                    "{} px: must be at least 8 and at most half a cell ({cell_px} px)",
                    a.label_height_px
                ),
            ));
        }
        if !(64..=2048).contains(&a.front_width_px) {
            return Err(invalid(
                "annotation.front_width_px",
                format!("{} is outside 64..=2048", a.front_width_px),
            ));
        }
        let val = &self.validation;
        if val.max_subtasks == 0 || val.max_waypoints == 0 {
            return Err(invalid(
                "validation",
                "max_subtasks and max_waypoints must be at least 1".into(),
            ));
        }
        if val.max_gap_cells == 0 {
            return Err(invalid(
                "validation.max_gap_cells",
                "must be at least 1 (1 = adjacent cells only)".into(),
            ));
        }
        if self.joints.arm.len() != tdp_geometry::fr3::JOINTS {
            return Err(invalid(
                "joints.arm",
                format!(
                    "{} names, the FR3 has {}",
                    self.joints.arm.len(),
                    tdp_geometry::fr3::JOINTS
                ),
            ));
        }
        if self.joints.fingers.is_empty() {
            return Err(invalid(
                "joints.fingers",
                "must name at least one joint".into(),
            ));
        }
        let g = &self.gripper;
        if !(g.sample_rate_hz.is_finite() && g.sample_rate_hz >= 1.0 && g.sample_rate_hz <= 1000.0)
        {
            return Err(invalid(
                "gripper.sample_rate_hz",
                format!("{} is outside [1, 1000] Hz", g.sample_rate_hz),
            ));
        }
        g.events()
            .check()
            .map_err(|(key, message)| invalid(&format!("gripper.{key}"), message))?;
        if self.base_frame.trim().is_empty() {
            return Err(invalid("base_frame", "must not be empty".into()));
        }
        let read = |key: &str, path: &Option<PathBuf>, shipped: &str| match path {
            None => Ok(shipped.to_string()),
            Some(p) => std::fs::read_to_string(p)
                .map_err(|e| invalid(key, format!("{}: {e}", p.display()))),
        };
        let prompts = Prompts {
            decompose: read(
                "prompts.decompose",
                &self.prompts.decompose,
                DECOMPOSE_PROMPT,
            )?,
            trajectory: read(
                "prompts.trajectory",
                &self.prompts.trajectory,
                TRAJECTORY_PROMPT,
            )?,
        };
        for (key, text, needs) in [
            (
                "prompts.decompose",
                &prompts.decompose,
                &DECOMPOSE_NEEDS[..],
            ),
            (
                "prompts.trajectory",
                &prompts.trajectory,
                &TRAJECTORY_NEEDS[..],
            ),
        ] {
            if let Some(missing) = needs.iter().find(|p| !text.contains(**p)) {
                return Err(invalid(
                    key,
                    format!("the template does not use the placeholder {missing}"),
                ));
            }
        }
        Ok(Validated {
            config: self,
            grid,
            prompts,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_config_is_valid() {
        let v = PlannerConfig::embedded().validate().unwrap();
        assert_eq!(v.config.node.name, "vlm_planner");
        assert_eq!(v.grid.dims(), [6, 6, 6]);
        assert_eq!(v.config.mode, Mode::Vlm);
        assert_eq!(v.prompts.decompose, DECOMPOSE_PROMPT);
    }

    #[test]
    fn the_base_url_can_come_from_the_environment() {
        // A variable only this test uses, so no other test sees it.
        let var = "TDP_TEST_VLM_BASE_URL_ENV";
        let mut cfg = PlannerConfig::embedded();
        cfg.vlm.base_url_env = var.into();
        std::env::set_var(var, " http://127.0.0.1:9/v1 ");
        let v = cfg.clone().validate().unwrap();
        assert_eq!(v.config.vlm.base_url, "http://127.0.0.1:9/v1");
        std::env::set_var(var, "ftp://nowhere");
        let err = cfg.clone().validate().unwrap_err().to_string();
        assert!(err.contains("$TDP_TEST_VLM_BASE_URL_ENV"), "{err}");
        std::env::set_var(var, "");
        let v = cfg.validate().unwrap();
        assert_eq!(
            v.config.vlm.base_url, "http://localhost:8000/v1",
            "empty = unset"
        );
        std::env::remove_var(var);
    }

    #[test]
    fn bad_values_name_their_key() {
        let text = include_str!("../../../config/vlm_planner.yaml");
        for (from, to, key) in [
            ("  n: 1", "  n: 0", "vlm.n"),
            ("temperature: 0.0", "temperature: 3.0", "vlm.temperature"),
            (
                "base_url: http://localhost:8000/v1",
                "base_url: localhost:8000",
                "vlm.base_url",
            ),
            ("timeout_s: 60.0", "timeout_s: 0.0", "vlm.timeout_s"),
            (
                "label_height_px: 32",
                "label_height_px: 100",
                "annotation.label_height_px",
            ),
            (
                "max_gap_cells: 2",
                "max_gap_cells: 0",
                "validation.max_gap_cells",
            ),
            ("dims: [6, 6, 6]", "dims: [6, 0, 6]", "workspace"),
            (
                "  decompose: null",
                "  decompose: /nonexistent/prompt.txt",
                "prompts.decompose",
            ),
        ] {
            let changed = text.replace(from, to);
            assert_ne!(changed, text, "{from}");
            let err = tdp_node::parse_yaml::<PlannerConfig>(&changed, "t")
                .unwrap()
                .validate()
                .unwrap_err()
                .to_string();
            assert!(err.contains(key), "{key}: {err}");
        }
        for (from, to, key) in [
            ("mode: vlm", "mode: gpt", "mode"),
            (
                "image_detail: high",
                "image_detail: max",
                "vlm.image_detail",
            ),
            ("debounce_s", "debounce", "gripper"),
        ] {
            let err = tdp_node::parse_yaml::<PlannerConfig>(&text.replace(from, to), "t")
                .unwrap_err()
                .to_string();
            assert!(err.contains(key), "{key}: {err}");
        }
    }

    #[test]
    fn a_prompt_without_its_placeholders_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.txt");
        std::fs::write(&path, "Plan something.").unwrap();
        let mut c = PlannerConfig::embedded();
        c.prompts.trajectory = Some(path);
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("{subtask}"), "{err}");
    }
}
