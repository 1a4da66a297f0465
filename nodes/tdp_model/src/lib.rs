//! The Trajectory-conditioned Diffusion Policy (TDP) and plain Diffusion Policy (DP) in
//! tch (libtorch), as DESIGN section 3 and `reference/diffusion_policy.md` describe.
//!
//! - [`config`]: `config/tdp.yaml` ([`TdpConfig`]): every size, the variant, schedules.
//! - [`net`]: per-camera ResNet-18 (GroupNorm) + spatial softmax encoders, the Conv3d
//!   voxel-trajectory encoder (TDP only), Chi et al.'s conditional 1-D U-Net with FiLM.
//!   VarStore paths read like a PyTorch state dict (`noise_pred_net.down_modules.0.0…`).
//! - [`schedule`]: squaredcos_cap_v2 betas, DDPM and DDIM updates.
//! - [`normalizer`]: min-max to [-1, 1].
//! - [`dataset`]: episodes from `tdp_demo` with policy images, cached on disk, windows
//!   within sub-tasks, batches with random crop and optional image noise.
//! - [`train()`]: DDPM loss, AdamW, cosine + warm-up, EMA, validation, checkpoints.
//! - [`checkpoint`]: the run directory (safetensors weights + normaliser + config),
//!   strict loading that names what does not match.
//! - [`policy`]: [`Policy`], the deployed EMA network at batch 1: `encode_camera` per
//!   frame, `set_trajectory` per sub-task, `sample` per chunk.
//!
//! ```no_run
//! use tdp_model::policy::{Camera, ObsFeatures, Policy};
//! let mut policy = Policy::load("runs/stack1".as_ref(), tch::Device::Cpu)?;
//! policy.set_trajectory(&[tdp_geometry::Cell { i: 2, j: 3, k: 5 }])?;
//! let img = vec![0u8; 96 * 96 * 3];
//! let step = || -> Result<ObsFeatures, tdp_model::policy::PolicyError> {
//!     Ok(ObsFeatures {
//!         front: policy.encode_camera(Camera::Front, &img, 96, 96)?,
//!         wrist: policy.encode_camera(Camera::Wrist, &img, 96, 96)?,
//!     })
//! };
//! let obs = [step()?, step()?];
//! let state = [0.0f64; 8];
//! let noise = policy.noise(0);
//! let chunk = policy.sample(&obs, &[&state, &state], &noise)?;
//! println!("execute rows {}..{}", chunk.first_executed, chunk.first_executed + chunk.n_executed);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod checkpoint;
pub mod config;
pub mod dataset;
pub mod net;
pub mod normalizer;
pub mod plot;
pub mod policy;
pub mod schedule;
pub mod train;

pub use config::{TdpConfig, Variant};
pub use policy::Policy;
pub use train::train;

use tch::Device;

/// The device to compute on: CUDA when asked for and available, otherwise CPU.
pub fn device(prefer_cuda: bool) -> Device {
    if prefer_cuda && tch::Cuda::is_available() {
        Device::Cuda(0)
    } else {
        Device::Cpu
    }
}
