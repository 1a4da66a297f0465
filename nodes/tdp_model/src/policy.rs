//! The deployed policy: EMA weights from a run directory, batch 1, under `no_grad`.
//!
//! Latency comes from doing each thing once:
//! - [`Policy::encode_camera`] runs a camera's encoder when its frame arrives; the node
//!   keeps the features per observation step ([`ObsFeatures`]), so a chunk re-encodes
//!   nothing older than the newest frames.
//! - [`Policy::set_trajectory`] encodes the sub-task's voxel trajectory once.
//! - Per chunk, the observation part of every FiLM layer is computed once
//!   ([`crate::net::Unet::prepare_obs`]); the step part of every denoising timestep was
//!   computed at load. The loop then runs the U-Net convolutions and the sampler update
//!   in place, without new condition tensors.
//! - On the CPU the DDIM loop runs [`CpuUnet`] (plain f32, no libtorch dispatch per op;
//!   [`Denoiser`]), the same network to 1e-4.

use std::path::Path;

use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};
use tdp_geometry::{Cell, VoxelGrid};

use crate::checkpoint::{load_weights, CheckpointError, RunDir};
use crate::config::{Sampler, TdpConfig};
use crate::dataset::trajectory_grid;
use crate::net::{CpuUnet, Films, Prepared, TdpNet};
use crate::normalizer::Normalizer;
use crate::schedule::NoiseSchedule;

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{camera} image is {got_w}x{got_h}, the policy was trained on {want_w}x{want_h}")]
    ImageSize {
        camera: &'static str,
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("{0} observation steps given, the policy needs {1}")]
    ObsSteps(usize, usize),
    #[error("state has {0} values, the policy needs {1} (joints + gripper)")]
    StateSize(usize, usize),
    #[error("state value {0} is not finite")]
    NonFinite(f64),
    #[error("no voxel trajectory set: a TDP policy needs the sub-task's trajectory")]
    NoTrajectory,
    #[error("voxel trajectory: {0}")]
    Trajectory(String),
    #[error("bad config: {0}")]
    Config(String),
}

/// The cameras.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Camera {
    Front = 0,
    Wrist = 1,
}

impl Camera {
    pub fn name(self) -> &'static str {
        crate::net::CAMERAS[self as usize]
    }
}

/// Encoded images of one observation step, (1, F) each.
#[derive(Debug)]
pub struct ObsFeatures {
    pub front: Tensor,
    pub wrist: Tensor,
}

/// An action chunk: `horizon` rows of joint targets + gripper width, in robot units.
#[derive(Debug, Clone, PartialEq)]
pub struct Chunk {
    pub actions: Vec<Vec<f64>>,
    /// The first row to execute (n_obs_steps - 1) and how many (n_action_steps).
    pub first_executed: usize,
    pub n_executed: usize,
}

/// What runs the U-Net while sampling.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Denoiser {
    /// libtorch's ops: any device, either sampler.
    Libtorch,
    /// [`CpuUnet`]: the default on the CPU with DDIM.
    Cpu,
}

/// Values a denoising holds fixed: the first `values.len()` entries of action row `row`
/// (normalised).
struct Held {
    row: usize,
    values: Vec<f32>,
}

/// The CPU denoiser with the step parts of FiLM for every timestep and its buffers.
struct CpuDenoiser {
    unet: CpuUnet,
    step_films: Vec<Films>,
    x: Vec<f32>,
    eps: Vec<f32>,
}

pub struct Policy {
    pub cfg: TdpConfig,
    vs: VarStore,
    net: TdpNet,
    normalizer: Normalizer,
    schedule: NoiseSchedule,
    device: Device,
    grid: VoxelGrid,
    timesteps: Vec<i64>,
    step_films: Vec<Prepared>,
    trajectory: Option<Tensor>,
    scratch: Vec<Tensor>,
    cpu: Option<CpuDenoiser>,
    denoiser: Denoiser,
}

impl Policy {
    /// Loads a run directory's EMA weights (the deployed ones) with its config.
    pub fn load(run: &Path, device: Device) -> Result<Self, PolicyError> {
        let dir = RunDir::new(run);
        let (cfg, _info) = dir.load_config()?;
        let normalizer = dir.load_normalizer()?;
        let mut vs = VarStore::new(device);
        let net = TdpNet::new(&vs.root(), &cfg);
        load_weights(&mut vs, &dir.ema())?;
        Self::new(cfg, vs, net, normalizer)
    }

    /// A policy from a network in memory (benchmarks, tests).
    pub fn new(
        cfg: TdpConfig,
        mut vs: VarStore,
        net: TdpNet,
        normalizer: Normalizer,
    ) -> Result<Self, PolicyError> {
        cfg.validate()
            .map_err(|e| PolicyError::Config(e.to_string()))?;
        let grid = cfg
            .dataset
            .validate()
            .map_err(|e| PolicyError::Config(e.to_string()))?;
        tch::set_num_threads(cfg.inference.threads as i32);
        vs.freeze();
        let mut net = net;
        net.unet.use_matmul_convs();
        for e in &mut net.encoders {
            e.use_matmul_convs();
        }
        let device = vs.device();
        let schedule = NoiseSchedule::squaredcos_cap_v2(cfg.diffusion.train_steps);
        let timesteps = match cfg.diffusion.sampler {
            Sampler::Ddim => schedule.ddim_timesteps(cfg.diffusion.inference_steps),
            Sampler::Ddpm => (0..schedule.train_steps() as i64).rev().collect(),
        };
        let step_films: Vec<Prepared> = tch::no_grad(|| {
            timesteps
                .iter()
                .map(|t| net.unet.prepare_step(*t))
                .collect()
        });
        let cpu = (device == Device::Cpu && cfg.diffusion.sampler == Sampler::Ddim).then(|| {
            CpuDenoiser {
                unet: CpuUnet::of(&net.unet),
                step_films: step_films.iter().map(CpuUnet::films_step).collect(),
                x: Vec::new(),
                eps: Vec::new(),
            }
        });
        let denoiser = if cpu.is_some() {
            Denoiser::Cpu
        } else {
            Denoiser::Libtorch
        };
        Ok(Self {
            cfg,
            vs,
            net,
            normalizer,
            schedule,
            device,
            grid,
            timesteps,
            step_films,
            trajectory: None,
            scratch: Vec::new(),
            cpu,
            denoiser,
        })
    }

    pub fn denoiser(&self) -> Denoiser {
        self.denoiser
    }

    /// Chooses what runs the U-Net (benchmarks and tests compare the two); the CPU
    /// denoiser needs the CPU and DDIM.
    pub fn set_denoiser(&mut self, denoiser: Denoiser) -> Result<(), PolicyError> {
        if denoiser == Denoiser::Cpu && self.cpu.is_none() {
            return Err(PolicyError::Config(format!(
                "the CPU denoiser needs the CPU and the ddim sampler (device {:?}, sampler {:?})",
                self.device, self.cfg.diffusion.sampler
            )));
        }
        self.denoiser = denoiser;
        Ok(())
    }

    pub fn device(&self) -> Device {
        self.device
    }

    pub fn var_store(&self) -> &VarStore {
        &self.vs
    }

    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }

    /// Whether this is the TDP variant (needs [`Self::set_trajectory`]).
    pub fn needs_trajectory(&self) -> bool {
        self.net.trajectory.is_some()
    }

    /// Encodes one camera frame: an rgb8 policy image (camera_ingest's output size),
    /// centre-cropped to the network's crop. Returns (1, F).
    pub fn encode_camera(
        &self,
        camera: Camera,
        rgb: &[u8],
        width_px: u32,
        height_px: u32,
    ) -> Result<Tensor, PolicyError> {
        let want = self.cfg.dataset.policy_image;
        if (width_px, height_px) != (want.width_px, want.height_px)
            || rgb.len() != (width_px * height_px * 3) as usize
        {
            return Err(PolicyError::ImageSize {
                camera: camera.name(),
                got_w: width_px,
                got_h: height_px,
                want_w: want.width_px,
                want_h: want.height_px,
            });
        }
        let [ch, cw] = self.cfg.model.crop_px;
        let (h, w) = (i64::from(height_px), i64::from(width_px));
        let x = Tensor::from_slice(rgb)
            .reshape([h, w, 3])
            .narrow(0, (h - ch) / 2, ch)
            .narrow(1, (w - cw) / 2, cw)
            .permute([2, 0, 1])
            .unsqueeze(0)
            .to_device(self.device)
            .to_kind(Kind::Float)
            / 127.5
            - 1.0;
        Ok(tch::no_grad(|| {
            self.net.encoders[camera as usize].forward(&x)
        }))
    }

    /// Encodes the current sub-task's voxel trajectory (once per sub-task).
    pub fn set_trajectory(&mut self, cells: &[Cell]) -> Result<(), PolicyError> {
        let Some(enc) = &self.net.trajectory else {
            return Ok(());
        };
        if let Some(c) = cells.iter().find(|c| !self.grid.contains(**c)) {
            return Err(PolicyError::Trajectory(format!(
                "cell {c:?} is outside the {:?} grid",
                self.grid.dims()
            )));
        }
        let [m, n, k] = self.grid.dims().map(i64::from);
        let g = Tensor::from_slice(&trajectory_grid(&self.grid, cells))
            .reshape([1, 1, m, n, k])
            .to_device(self.device);
        self.trajectory = Some(tch::no_grad(|| enc.forward(&g)));
        Ok(())
    }

    pub fn clear_trajectory(&mut self) {
        self.trajectory = None;
    }

    /// The global condition (1, G) for `obs` (oldest first) and the matching states.
    pub fn condition(&self, obs: &[ObsFeatures], states: &[&[f64]]) -> Result<Tensor, PolicyError> {
        let to = self.cfg.model.n_obs_steps;
        if obs.len() != to || states.len() != to {
            return Err(PolicyError::ObsSteps(obs.len().min(states.len()), to));
        }
        let a = self.cfg.action_dim() as usize;
        let mut norm = Vec::with_capacity(to * a);
        for s in states {
            if s.len() != a {
                return Err(PolicyError::StateSize(s.len(), a));
            }
            if let Some(v) = s.iter().find(|v| !v.is_finite()) {
                return Err(PolicyError::NonFinite(*v));
            }
            norm.extend(self.normalizer.state.normalize_row(s));
        }
        let traj = match (&self.net.trajectory, &self.trajectory) {
            (Some(_), None) => return Err(PolicyError::NoTrajectory),
            (_, t) => t.as_ref().map(Tensor::shallow_clone),
        };
        let cat = |f: &dyn Fn(&ObsFeatures) -> &Tensor| {
            Tensor::cat(
                &obs.iter().map(|o| f(o).unsqueeze(1)).collect::<Vec<_>>(),
                1,
            )
        };
        let state = Tensor::from_slice(&norm)
            .reshape([1, to as i64, a as i64])
            .to_device(self.device);
        Ok(self.net.global_cond(
            &cat(&|o| &o.front),
            &cat(&|o| &o.wrist),
            &state,
            traj.as_ref(),
        ))
    }

    /// Denoises `noise` (1, T, A) under `cond`; returns the normalised x0. DDPM draws
    /// its per-step noise from libtorch's generator.
    pub fn denoise(&mut self, cond: &Tensor, noise: &Tensor) -> Tensor {
        self.denoise_held(cond, noise, None)
    }

    /// [`Self::denoise`] with `hold`'s values fixed: before the first step and after each
    /// one they are set to the forward process at that step's noise level, made of the
    /// known values and their entries of `noise` (inpainting by replacement), so x0
    /// holds them exactly and the network denoises the rest to agree with them.
    fn denoise_held(&mut self, cond: &Tensor, noise: &Tensor, hold: Option<&Held>) -> Tensor {
        let ratio = (self.schedule.train_steps() / self.cfg.diffusion.inference_steps) as i64;
        let prev_of = |t: i64| match self.cfg.diffusion.sampler {
            Sampler::Ddim => t - ratio,
            Sampler::Ddpm => t - 1,
        };
        let first = self.timesteps[0];
        if let (Denoiser::Cpu, Some(cpu)) = (self.denoiser, &mut self.cpu) {
            let obs = cpu.unet.films_obs(&crate::net::floats(cond));
            cpu.x = crate::net::floats(noise);
            // The held entries' offset in x and their starting noise (nothing when off).
            let held = hold.map(|h| {
                let at = h.row * noise.size()[2] as usize;
                (at, cpu.x[at..at + h.values.len()].to_vec(), &h.values)
            });
            let set = |x: &mut [f32], ab: f64| {
                if let Some((at, start, values)) = &held {
                    for (j, (&v, &z)) in values.iter().zip(start).enumerate() {
                        let noised = ab.sqrt() * f64::from(v) + (1.0 - ab).sqrt() * f64::from(z);
                        x[at + j] = noised as f32;
                    }
                }
            };
            set(&mut cpu.x, self.schedule.alpha_bar(first));
            for (i, t) in self.timesteps.iter().enumerate() {
                cpu.unet
                    .forward(&cpu.x, &obs, &cpu.step_films[i], &mut cpu.eps);
                self.schedule
                    .ddim_step_values(&mut cpu.x, &cpu.eps, *t, prev_of(*t));
                set(&mut cpu.x, self.schedule.alpha_bar(prev_of(*t)));
            }
            return Tensor::from_slice(&cpu.x).reshape(noise.size());
        }
        tch::no_grad(|| {
            let obs = self.net.unet.prepare_obs(cond);
            let start = noise.to_device(self.device);
            let mut x = start.copy();
            let held = hold.map(|h| {
                let n = h.values.len() as i64;
                let known = Tensor::from_slice(&h.values)
                    .reshape([1, 1, n])
                    .to_device(self.device);
                (
                    h.row as i64,
                    n,
                    known,
                    start.narrow(1, h.row as i64, 1).narrow(2, 0, n),
                )
            });
            let set = |x: &mut Tensor, ab: f64| {
                if let Some((row, n, known, noise)) = &held {
                    let noised = known * ab.sqrt() + noise * (1.0 - ab).sqrt();
                    x.narrow(1, *row, 1).narrow(2, 0, *n).copy_(&noised);
                }
            };
            set(&mut x, self.schedule.alpha_bar(first));
            for (i, t) in self.timesteps.iter().enumerate() {
                let eps = self.net.unet.forward_prepared(
                    &x,
                    &obs,
                    &self.step_films[i],
                    &mut self.scratch,
                );
                match self.cfg.diffusion.sampler {
                    Sampler::Ddim => self.schedule.ddim_step(&mut x, &eps, *t, prev_of(*t)),
                    Sampler::Ddpm => {
                        let z = x.randn_like();
                        self.schedule.ddpm_step(&mut x, &eps, *t, &z)
                    }
                }
                set(&mut x, self.schedule.alpha_bar(prev_of(*t)));
            }
            x
        })
    }

    /// One chunk from encoded observations, their states (robot units) and `noise`
    /// (1, T, A; standard normal).
    pub fn sample(
        &mut self,
        obs: &[ObsFeatures],
        states: &[&[f64]],
        noise: &Tensor,
    ) -> Result<Chunk, PolicyError> {
        let cond = self.condition(obs, states)?;
        // `condition` has checked that there are n_obs_steps states.
        let current = states[states.len() - 1];
        let frame = self.cfg.model.actions;
        let first_executed = self.cfg.model.n_obs_steps - 1;
        let held = self.cfg.inference.inpaint_current_state.then(|| {
            // The arm joints only: the gripper's command is its target, not its width.
            let mut values = self
                .normalizer
                .action
                .normalize_row(&frame.encode(current, current));
            values.truncate(self.cfg.dataset.arm_joints.len());
            Held {
                row: first_executed,
                values,
            }
        });
        let x0 = self.denoise_held(&cond, noise, held.as_ref());
        let actions = self
            .normalizer
            .action
            .unnormalize(&x0)
            .to_kind(Kind::Double);
        let a = self.cfg.action_dim() as usize;
        let flat: Vec<f64> = Vec::try_from(actions.flatten(0, -1).to_device(Device::Cpu))
            .map_err(|e: tch::TchError| PolicyError::Config(e.to_string()))?;
        Ok(Chunk {
            actions: flat
                .chunks(a)
                .map(|row| frame.decode(row, current))
                .collect(),
            first_executed,
            n_executed: self.cfg.model.n_action_steps,
        })
    }

    /// Standard normal noise (1, T, A) from a seed.
    pub fn noise(&self, seed: i64) -> Tensor {
        tch::manual_seed(seed);
        Tensor::randn(
            [1, self.cfg.model.horizon as i64, self.cfg.action_dim()],
            (Kind::Float, self.device),
        )
    }
}
