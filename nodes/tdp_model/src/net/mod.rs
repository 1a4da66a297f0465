//! The TDP / DP network: one image encoder per camera, the trajectory encoder (TDP
//! only), and the conditional U-Net. Global condition = the observation steps' features
//! flattened time-major ([front, wrist, state] per step), then the trajectory feature.
//!
//! VarStore paths: `obs_encoder.front.*`, `obs_encoder.wrist.*`, `traj_encoder.*`,
//! `noise_pred_net.*`.

mod resnet;
mod traj;
mod unet;

pub use resnet::ImageEncoder;
pub use traj::TrajectoryEncoder;
pub(crate) use unet::floats;
pub use unet::{CpuUnet, Films, Prepared, Unet};

use tch::{nn, Tensor};

use crate::config::{TdpConfig, Variant};

/// The cameras, in the order their features enter the condition.
pub const CAMERAS: [&str; 2] = ["front", "wrist"];

#[derive(Debug)]
pub struct TdpNet {
    pub encoders: [ImageEncoder; 2],
    pub trajectory: Option<TrajectoryEncoder>,
    pub unet: Unet,
    pub n_obs_steps: i64,
    pub horizon: i64,
    pub action_dim: i64,
    pub image_feature_dim: i64,
}

impl TdpNet {
    /// Builds the network under `root` (a VarStore's root) with `cfg`'s sizes.
    pub fn new(root: &nn::Path, cfg: &TdpConfig) -> Self {
        let m = &cfg.model;
        let a = cfg.action_dim();
        let encoder = |cam: &str| {
            ImageEncoder::new(
                root / "obs_encoder" / cam,
                m.resnet_width,
                m.keypoints,
                m.image_feature_dim,
            )
        };
        let trajectory = (m.variant == Variant::Tdp).then(|| {
            TrajectoryEncoder::new(
                root / "traj_encoder",
                cfg.dataset.workspace.dims,
                m.trajectory.channels,
                m.trajectory.feature_dim,
            )
        });
        let n_obs = m.n_obs_steps as i64;
        let per_step = 2 * m.image_feature_dim + a;
        let global = n_obs * per_step + trajectory.as_ref().map_or(0, |_| m.trajectory.feature_dim);
        Self {
            encoders: [encoder(CAMERAS[0]), encoder(CAMERAS[1])],
            trajectory,
            unet: Unet::new(root / "noise_pred_net", a, global, &m.unet),
            n_obs_steps: n_obs,
            horizon: m.horizon as i64,
            action_dim: a,
            image_feature_dim: m.image_feature_dim,
        }
    }

    /// Global condition (B, G) from per-step image features (B, To, F) per camera, the
    /// normalised states (B, To, A) and, for TDP, the trajectory feature (B, Ft).
    pub fn global_cond(
        &self,
        front: &Tensor,
        wrist: &Tensor,
        state: &Tensor,
        trajectory: Option<&Tensor>,
    ) -> Tensor {
        let per_step = Tensor::cat(&[front, wrist, state], -1);
        let b = per_step.size()[0];
        let obs = per_step.reshape([b, -1]);
        match trajectory {
            Some(t) => Tensor::cat(&[obs, t.shallow_clone()], -1),
            None => obs,
        }
    }

    /// Everything from raw inputs, for training and the parity test:
    /// images (B, To, 3, h, w) in [-1, 1] per camera, states (B, To, A) normalised,
    /// grids (B, 1, M, N, K) (ignored for DP), noisy actions (B, T, A), steps (B).
    pub fn predict_noise(
        &self,
        images: [&Tensor; 2],
        state: &Tensor,
        grid: Option<&Tensor>,
        noisy: &Tensor,
        t: &Tensor,
    ) -> Tensor {
        let cond = self.condition(images, state, grid);
        self.unet.forward(noisy, t, &cond)
    }

    /// The global condition from raw inputs (see [`Self::predict_noise`]).
    pub fn condition(&self, images: [&Tensor; 2], state: &Tensor, grid: Option<&Tensor>) -> Tensor {
        let feats: Vec<Tensor> = images
            .iter()
            .zip(&self.encoders)
            .map(|(x, enc)| {
                let s = x.size();
                let flat = x.reshape([s[0] * s[1], s[2], s[3], s[4]]);
                enc.forward(&flat).reshape([s[0], s[1], -1])
            })
            .collect();
        let traj = match (&self.trajectory, grid) {
            (Some(e), Some(g)) => Some(e.forward(g)),
            // A caller bug, not bad data: the dataset and the policy always pass a grid.
            (Some(_), None) => panic!("a TDP network needs the trajectory grid"),
            (None, _) => None,
        };
        self.global_cond(&feats[0], &feats[1], state, traj.as_ref())
    }
}

/// Scalar parameter count of a VarStore.
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables()
        .iter()
        .map(|t| t.numel() as i64)
        .sum()
}
