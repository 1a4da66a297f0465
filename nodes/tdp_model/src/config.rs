//! `config/tdp.yaml`: dataset, network, diffusion, training and inference. Every size of
//! the network comes from here; a checkpoint records the config it was trained with and
//! refuses to load into another.

use std::path::Path;

use serde::{Deserialize, Serialize};
use tdp_config::ConfigError;
use tdp_demo::DemoConfig;

/// TDP (conditioned on the sub-task's voxel trajectory) or plain DP (no trajectory input).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    Tdp,
    Dp,
}

impl Variant {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Tdp => "tdp",
            Self::Dp => "dp",
        }
    }
}

impl std::str::FromStr for Variant {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "tdp" => Ok(Self::Tdp),
            "dp" => Ok(Self::Dp),
            other => Err(format!("'{other}' is not a variant (tdp | dp)")),
        }
    }
}

/// What an action row is: the joint targets + gripper width themselves, or their
/// offsets from the current measured state (the observation at n_obs_steps - 1).
/// Relative actions start where the arm is, so a chunk's first point is never a jump
/// from a state the network got slightly wrong; the chunk handed out is always absolute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionFrame {
    #[default]
    Absolute,
    Relative,
}

impl ActionFrame {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Absolute => "absolute",
            Self::Relative => "relative",
        }
    }

    /// The network's action row for the absolute `target` seen from state `current`.
    pub fn encode(self, target: &[f64], current: &[f64]) -> Vec<f64> {
        match self {
            Self::Absolute => target.to_vec(),
            Self::Relative => target.iter().zip(current).map(|(t, c)| t - c).collect(),
        }
    }

    /// The absolute target of the network's action row `action` seen from `current`.
    pub fn decode(self, action: &[f64], current: &[f64]) -> Vec<f64> {
        match self {
            Self::Absolute => action.to_vec(),
            Self::Relative => action.iter().zip(current).map(|(a, c)| a + c).collect(),
        }
    }
}

/// The voxel-trajectory encoder: three Conv3d layers (kernel 3, padding 1, strides 1, 2,
/// 1, each followed by ReLU), flatten, Linear.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryEncoderConfig {
    /// Output channels of the three Conv3d layers (default [16, 32, 32]).
    pub channels: [i64; 3],
    /// Length of the trajectory feature (default 64).
    pub feature_dim: i64,
}

/// Chi et al.'s conditional 1-D U-Net.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct UnetConfig {
    /// Channels per level (default [64, 128, 256]; [256, 512, 1024] for GPU training).
    pub down_dims: Vec<i64>,
    /// Conv1d kernel (default 5).
    pub kernel_size: i64,
    /// GroupNorm groups (default 8).
    pub n_groups: i64,
    /// Sinusoidal step embedding size (default 128).
    pub step_embed_dim: i64,
}

/// The network.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// tdp | dp (default tdp); `tdp train --variant` overrides.
    pub variant: Variant,
    /// Observation steps the policy sees (default 2).
    pub n_obs_steps: usize,
    /// Predicted actions per chunk, T (default 12).
    pub horizon: usize,
    /// Executed actions per chunk, from index n_obs_steps - 1 (default 8).
    pub n_action_steps: usize,
    /// absolute | relative (to the current state); default absolute.
    #[serde(default)]
    pub actions: ActionFrame,
    /// Crop of the policy image: random in training, centre at inference [px]
    /// (default [84, 84] of 96x96).
    pub crop_px: [i64; 2],
    /// ResNet-18 stem width; the four stages have 1, 2, 4, 8 times it (default 64 =
    /// the standard ResNet-18). GroupNorm has channels/16 groups (at least 1).
    pub resnet_width: i64,
    /// Spatial-softmax keypoints per camera (default 32).
    pub keypoints: i64,
    /// Image feature per camera after Linear + ReLU (default 64).
    pub image_feature_dim: i64,
    pub trajectory: TrajectoryEncoderConfig,
    pub unet: UnetConfig,
}

/// Which sampler inference uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampler {
    Ddim,
    Ddpm,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DiffusionConfig {
    /// Training noise steps, squaredcos_cap_v2 betas (default 100).
    pub train_steps: usize,
    /// ddim | ddpm (default ddim).
    pub sampler: Sampler,
    /// DDIM steps per chunk; must divide train_steps (default 10).
    pub inference_steps: usize,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Windows per batch (default 64).
    pub batch_size: usize,
    /// AdamW peak learning rate (default 1e-4).
    pub lr: f64,
    /// AdamW betas (default [0.95, 0.999]).
    pub betas: [f64; 2],
    /// AdamW weight decay (default 1e-6).
    pub weight_decay: f64,
    /// Linear warm-up before the cosine decay [steps] (default 500).
    pub warmup_steps: usize,
    /// EMA decay = clamp(1 - (1 + s)^-power, 0, max) (defaults 0.75, 0.9999).
    pub ema_power: f64,
    pub ema_max_decay: f64,
    /// Share of episodes held out for validation, at least one when there are two or
    /// more (default 0.1).
    pub val_fraction: f64,
    /// Validation loss every this many steps (default 200).
    pub val_every_steps: usize,
    /// Checkpoint every this many steps (default 500; and always at the end).
    pub checkpoint_every_steps: usize,
    /// Keep a deployable copy of the EMA network every this many steps, in
    /// RUN/snapshots/step_NNNNNN/ (a run directory `tdp eval --run` takes), so one
    /// training gives a success-against-steps curve (default 0 = off).
    #[serde(default)]
    pub snapshot_every_steps: usize,
    /// Gaussian image noise augmentation: each window and camera gets a sigma drawn
    /// uniformly in [0, this] on [0, 1] intensities, clamped as a camera clamps (default
    /// 0 = off).
    #[serde(alias = "image_noise_sigma")]
    pub image_noise_max_sigma: f32,
    /// Share of windows (per camera) that get that noise at all; the others stay clean,
    /// as most of a deployed camera's frames are (default 1).
    #[serde(default = "one")]
    pub image_noise_probability: f64,
    /// Colour jitter augmentation: brightness offset up to this on [0, 1] intensities
    /// (default 0 = off).
    #[serde(default)]
    pub color_jitter_brightness: f32,
    /// Colour jitter augmentation: contrast factor in [1 - this, 1 + this] about the
    /// image's mean (default 0 = off).
    #[serde(default)]
    pub color_jitter_contrast: f32,
    /// Trajectory augmentation: a training sample's whole voxel path moves by up to this
    /// many cells along each axis (staying inside the grid), so the network takes the path
    /// as a guide and finds the object in the images, as it must with an imprecise planner
    /// (default 0 = off; TDP only).
    #[serde(default)]
    pub trajectory_shift_cells: u32,
    /// Share of training samples whose path is shifted (default 0.5).
    #[serde(default = "half")]
    pub trajectory_shift_probability: f64,
    /// Trajectory dropout: share of training samples whose voxel grid is all zeros (no
    /// path), so the images alone must carry the task and a path cannot stand in for
    /// an episode's identity (default 0 = off; TDP only; validation always sees the path).
    #[serde(default)]
    pub trajectory_dropout_probability: f64,
    /// Trajectory jitter: a training sample's path is voxelised from its TCP path moved by
    /// a random offset of up to this per axis [m], so a block near a cell face gets either
    /// neighbouring cell and the network takes the last centimetres from the cameras
    /// (default 0 = off; TDP only; before any shift; validation sees the recorded path).
    #[serde(default)]
    pub trajectory_jitter_m: f64,
    /// Seeds weights, window order, crops, noise (default 0).
    pub seed: u64,
    /// libtorch intra-op threads (default 2).
    pub threads: usize,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct InferenceConfig {
    /// libtorch intra-op threads for the policy (default 1).
    pub threads: usize,
    /// Inpaint the chunk's first executed row: while denoising, its arm joints are held
    /// at the measured state (noised to each step's level), so the chunk starts where
    /// the arm is and the rest is drawn to agree with it (default false).
    #[serde(default)]
    pub inpaint_current_state: bool,
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TdpConfig {
    pub dataset: DemoConfig,
    pub model: ModelConfig,
    pub diffusion: DiffusionConfig,
    pub train: TrainConfig,
    pub inference: InferenceConfig,
}

fn half() -> f64 {
    0.5
}

fn one() -> f64 {
    1.0
}

fn invalid(key: &str, message: String) -> ConfigError {
    ConfigError::Invalid {
        source_name: "tdp config".into(),
        key: key.into(),
        message,
    }
}

impl TdpConfig {
    /// `config/tdp.yaml` as shipped.
    pub fn embedded() -> Self {
        Self::parse(
            include_str!("../../../config/tdp.yaml"),
            "config/tdp.yaml (embedded)",
        )
        .expect("the shipped config parses (a test checks it)")
    }

    pub fn parse(text: &str, source_name: &str) -> Result<Self, ConfigError> {
        tdp_config::parse_yaml(text, source_name)
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        tdp_config::load_yaml(path)
    }

    /// Robot state / action size: the arm joints + the gripper width.
    pub fn action_dim(&self) -> i64 {
        self.dataset.arm_joints.len() as i64 + 1
    }

    /// Checks what the network and samplers rely on.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let grid = self
            .dataset
            .validate()
            .map_err(|e| invalid(&format!("dataset.{}", e.key), e.message))?;
        let m = &self.model;
        if m.n_obs_steps == 0 || m.n_obs_steps > m.horizon {
            return Err(invalid(
                "model.n_obs_steps",
                format!("{} must be in 1..=horizon ({})", m.n_obs_steps, m.horizon),
            ));
        }
        if m.n_action_steps == 0 || m.n_obs_steps - 1 + m.n_action_steps > m.horizon {
            return Err(invalid(
                "model.n_action_steps",
                format!(
                    "{} actions from index {} do not fit the horizon {}",
                    m.n_action_steps,
                    m.n_obs_steps - 1,
                    m.horizon
                ),
            ));
        }
        let levels = m.unet.down_dims.len();
        if levels == 0 || !m.horizon.is_multiple_of(1 << (levels - 1)) {
            return Err(invalid(
                "model.horizon",
                format!(
                    "{} is not divisible by 2^(levels-1) = {} for {levels} U-Net levels",
                    m.horizon,
                    1 << levels.saturating_sub(1)
                ),
            ));
        }
        if let Some(d) = m
            .unet
            .down_dims
            .iter()
            .find(|d| **d <= 0 || *d % m.unet.n_groups != 0)
        {
            return Err(invalid(
                "model.unet.down_dims",
                format!(
                    "{d} is not a positive multiple of n_groups {}",
                    m.unet.n_groups
                ),
            ));
        }
        if m.unet.kernel_size % 2 == 0 || m.unet.kernel_size < 1 {
            return Err(invalid(
                "model.unet.kernel_size",
                format!("{} must be odd", m.unet.kernel_size),
            ));
        }
        if m.unet.step_embed_dim < 4 || m.unet.step_embed_dim % 2 != 0 {
            return Err(invalid(
                "model.unet.step_embed_dim",
                format!("{} must be even and >= 4", m.unet.step_embed_dim),
            ));
        }
        let img = self.dataset.policy_image;
        let [ch, cw] = m.crop_px;
        if ch < 8 || cw < 8 || ch > i64::from(img.height_px) || cw > i64::from(img.width_px) {
            return Err(invalid(
                "model.crop_px",
                format!(
                    "{ch}x{cw} must be at least 8x8 and fit the {}x{} policy image",
                    img.height_px, img.width_px
                ),
            ));
        }
        for (key, v) in [
            ("model.resnet_width", m.resnet_width),
            ("model.keypoints", m.keypoints),
            ("model.image_feature_dim", m.image_feature_dim),
            ("model.trajectory.feature_dim", m.trajectory.feature_dim),
        ] {
            if v <= 0 {
                return Err(invalid(key, format!("{v} must be positive")));
            }
        }
        let d = &self.diffusion;
        if d.train_steps < 2
            || d.inference_steps == 0
            || !d.train_steps.is_multiple_of(d.inference_steps)
        {
            return Err(invalid(
                "diffusion.inference_steps",
                format!(
                    "{} must divide train_steps {}",
                    d.inference_steps, d.train_steps
                ),
            ));
        }
        let t = &self.train;
        if t.batch_size == 0 {
            return Err(invalid("train.batch_size", "must be positive".into()));
        }
        if !(t.lr > 0.0 && t.lr < 1.0) {
            return Err(invalid("train.lr", format!("{} is not in (0, 1)", t.lr)));
        }
        if !(0.0..1.0).contains(&t.val_fraction) {
            return Err(invalid(
                "train.val_fraction",
                format!("{} is not in [0, 1)", t.val_fraction),
            ));
        }
        if !(0.0..=1.0).contains(&t.ema_max_decay) {
            return Err(invalid(
                "train.ema_max_decay",
                format!("{} is not in [0, 1]", t.ema_max_decay),
            ));
        }
        for (key, v) in [
            ("train.color_jitter_brightness", t.color_jitter_brightness),
            ("train.color_jitter_contrast", t.color_jitter_contrast),
        ] {
            if !(0.0..1.0).contains(&v) {
                return Err(invalid(key, format!("{v} is not in [0, 1)")));
            }
        }
        if !(0.0..=1.0).contains(&t.image_noise_probability) {
            return Err(invalid(
                "train.image_noise_probability",
                format!("{} is not in [0, 1]", t.image_noise_probability),
            ));
        }
        for (key, v) in [
            (
                "train.trajectory_shift_probability",
                t.trajectory_shift_probability,
            ),
            (
                "train.trajectory_dropout_probability",
                t.trajectory_dropout_probability,
            ),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(key, format!("{v} is not in [0, 1]")));
            }
        }
        if t.trajectory_shift_cells > tdp_geometry::MAX_DIM {
            return Err(invalid(
                "train.trajectory_shift_cells",
                format!(
                    "{} is more than a grid can have (at most {})",
                    t.trajectory_shift_cells,
                    tdp_geometry::MAX_DIM
                ),
            ));
        }
        // Up to half the shortest cell edge: a jitter that large already moves a block
        // at a cell's centre into the next cell.
        let half_edge = grid.smallest_cell_edge_m() / 2.0;
        if !(0.0..=half_edge).contains(&t.trajectory_jitter_m) {
            return Err(invalid(
                "train.trajectory_jitter_m",
                format!(
                    "{} m is not in [0, {half_edge:.3}] (half the grid's shortest cell edge)",
                    t.trajectory_jitter_m
                ),
            ));
        }
        if t.threads == 0 || self.inference.threads == 0 {
            return Err(invalid("threads", "at least 1".into()));
        }
        Ok(())
    }

    /// The network's sizes as JSON, for the PyTorch reference (`tests/peers/tdp_torch.py`).
    pub fn dims_json(&self) -> serde_json::Value {
        let m = &self.model;
        let img = self.dataset.policy_image;
        serde_json::json!({
            "variant": m.variant.as_str(),
            "action_dim": self.action_dim(),
            "n_obs_steps": m.n_obs_steps,
            "horizon": m.horizon,
            "n_action_steps": m.n_action_steps,
            "image_hw": [img.height_px, img.width_px],
            "crop": m.crop_px,
            "resnet_width": m.resnet_width,
            "keypoints": m.keypoints,
            "image_feature_dim": m.image_feature_dim,
            "grid_dims": self.dataset.workspace.dims,
            "traj_channels": m.trajectory.channels,
            "traj_feature_dim": m.trajectory.feature_dim,
            "down_dims": m.unet.down_dims,
            "kernel_size": m.unet.kernel_size,
            "n_groups": m.unet.n_groups,
            "step_embed_dim": m.unet.step_embed_dim,
            "train_steps": self.diffusion.train_steps,
            "inference_steps": self.diffusion.inference_steps,
            "lr": self.train.lr,
            "betas": self.train.betas,
            "weight_decay": self.train.weight_decay,
            "threads": self.inference.threads,
        })
    }

    /// What a checkpoint must agree on to load: every size of the network and the
    /// variant. As `key = value` lines, so a mismatch can be named.
    pub fn architecture(&self) -> Vec<(String, String)> {
        let m = &self.model;
        let img = self.dataset.policy_image;
        vec![
            ("model.variant".into(), m.variant.as_str().into()),
            ("model.n_obs_steps".into(), m.n_obs_steps.to_string()),
            ("model.horizon".into(), m.horizon.to_string()),
            ("model.n_action_steps".into(), m.n_action_steps.to_string()),
            ("model.actions".into(), m.actions.as_str().into()),
            ("model.crop_px".into(), format!("{:?}", m.crop_px)),
            ("model.resnet_width".into(), m.resnet_width.to_string()),
            ("model.keypoints".into(), m.keypoints.to_string()),
            (
                "model.image_feature_dim".into(),
                m.image_feature_dim.to_string(),
            ),
            ("model.trajectory".into(), format!("{:?}", m.trajectory)),
            ("model.unet".into(), format!("{:?}", m.unet)),
            (
                "diffusion.train_steps".into(),
                self.diffusion.train_steps.to_string(),
            ),
            (
                "dataset.policy_image".into(),
                // The region only when there is one: runs from before it keep their key.
                if img.has_front_roi() {
                    format!(
                        "{}x{} of front {:?}",
                        img.width_px, img.height_px, img.front_roi
                    )
                } else {
                    format!("{}x{}", img.width_px, img.height_px)
                },
            ),
            (
                "dataset.arm_joints".into(),
                format!("{:?}", self.dataset.arm_joints),
            ),
            (
                "dataset.workspace.dims".into(),
                format!("{:?}", self.dataset.workspace.dims),
            ),
        ]
    }
}
