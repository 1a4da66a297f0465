//! Chi et al.'s conditional 1-D U-Net (noise predictor) with FiLM conditioning. Names
//! follow the reference implementation's state dict (`diffusion_step_encoder.1`,
//! `down_modules.0.0.blocks.0.block.0`, `cond_encoder.1`, `final_conv.1`, …).
//!
//! FiLM in every residual block is `Linear(Mish([step_embedding, global_cond]))`. Mish is
//! elementwise, so that Linear splits into a step part and an observation part:
//! [`Unet::prepare`] computes the observation part once per chunk and the step part once
//! per timestep, and the denoising loop only adds them.

use tch::nn;
use tch::{Kind, Tensor};

use crate::config::UnetConfig;

mod cpu;
pub(crate) use cpu::floats;
pub use cpu::{CpuUnet, Films};

/// A stride-1 Conv1d as one matrix product, for inference at batch 1. On short
/// sequences (T = 12, 6, 3) libtorch's conv1d runs a thin GEMM in its slow orientation
/// (~145 µs for 128→128, k 5, T 6 on the 2-core CPU); im2col rows times the weight as a
/// (C_in·k, C_out) matrix does the same sums in ~30 µs. The matrix is a detached copy
/// made after loading: only for frozen weights ([`Unet::use_matmul_convs`]).
#[derive(Debug)]
struct ConvMat {
    /// (C_in·k, C_out), rows in unfold's (channel, tap) order.
    weight: Tensor,
    bias: Tensor,
    kernel: i64,
    pad: i64,
    stride: i64,
}

impl ConvMat {
    fn of(conv: &nn::Conv1D) -> Self {
        Self::strided(conv, 1)
    }

    fn strided(conv: &nn::Conv1D, stride: i64) -> Self {
        let [cout, cin, k] = conv.ws.size()[..] else {
            panic!("conv1d weights are (out, in, k)")
        };
        Self {
            weight: conv.ws.detach().reshape([cout, cin * k]).tr().contiguous(),
            bias: conv
                .bs
                .as_ref()
                .expect("our conv1d layers have biases")
                .detach(),
            kernel: k,
            pad: k / 2,
            stride,
        }
    }

    /// (B, C_in, T) → (B, C_out, T).
    fn forward(&self, x: &Tensor) -> Tensor {
        let (b, c, t) = x.size3().expect("(B, C, T)");
        let t_out = (t + 2 * self.pad - self.kernel) / self.stride + 1;
        let cols = if self.kernel == 1 && self.stride == 1 {
            x.transpose(1, 2).reshape([b * t, c])
        } else {
            x.constant_pad_nd([self.pad, self.pad])
                .unfold(2, self.kernel, self.stride)
                .permute([0, 2, 1, 3])
                .reshape([b * t_out, c * self.kernel])
        };
        self.bias
            .addmm(&cols, &self.weight)
            .reshape([b, t_out, -1])
            .transpose(1, 2)
    }
}

#[derive(Debug)]
struct Conv1dBlock {
    conv: nn::Conv1D,
    norm: nn::GroupNorm,
    mat: Option<ConvMat>,
}

impl Conv1dBlock {
    fn new(p: nn::Path, i: i64, o: i64, k: i64, groups: i64) -> Self {
        let b = &p / "block";
        Self {
            conv: nn::conv1d(
                &b / 0,
                i,
                o,
                k,
                nn::ConvConfig {
                    padding: k / 2,
                    ..Default::default()
                },
            ),
            norm: nn::group_norm(&b / 1, groups, o, Default::default()),
            mat: None,
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        match &self.mat {
            Some(m) => m.forward(x),
            None => x.apply(&self.conv),
        }
        .apply(&self.norm)
        .mish()
    }
}

#[derive(Debug)]
struct ResBlock {
    blocks: [Conv1dBlock; 2],
    cond: nn::Linear,
    residual: Option<nn::Conv1D>,
    residual_mat: Option<ConvMat>,
    out: i64,
    step_dim: i64,
}

impl ResBlock {
    fn new(p: nn::Path, i: i64, o: i64, cond_dim: i64, step_dim: i64, c: &UnetConfig) -> Self {
        let (k, g) = (c.kernel_size, c.n_groups);
        Self {
            blocks: [
                Conv1dBlock::new(&p / "blocks" / 0, i, o, k, g),
                Conv1dBlock::new(&p / "blocks" / 1, o, o, k, g),
            ],
            cond: nn::linear(&p / "cond_encoder" / 1, cond_dim, 2 * o, Default::default()),
            residual: (i != o)
                .then(|| nn::conv1d(&p / "residual_conv", i, o, 1, Default::default())),
            residual_mat: None,
            out: o,
            step_dim,
        }
    }

    /// FiLM (B, 2*out) of the full condition.
    fn film(&self, cond: &Tensor) -> Tensor {
        cond.mish().apply(&self.cond)
    }

    /// The step part of FiLM: W[:, :step] · Mish(step_embedding) + bias.
    fn film_step(&self, step_emb: &Tensor) -> Tensor {
        let w = self.cond.ws.narrow(1, 0, self.step_dim);
        let b = self.cond.bs.as_ref().expect("cond_encoder has a bias");
        step_emb.mish().matmul(&w.tr()) + b
    }

    /// The observation part: W[:, step:] · Mish(global_cond).
    fn film_obs(&self, global_cond: &Tensor) -> Tensor {
        let cols = self.cond.ws.size()[1] - self.step_dim;
        let w = self.cond.ws.narrow(1, self.step_dim, cols);
        global_cond.mish().matmul(&w.tr())
    }

    fn forward(&self, x: &Tensor, film: &Tensor) -> Tensor {
        let h = self.blocks[0].forward(x);
        let scale = film.narrow(1, 0, self.out).unsqueeze(-1);
        let bias = film.narrow(1, self.out, self.out).unsqueeze(-1);
        let h = self.blocks[1].forward(&(h * scale + bias));
        match (&self.residual_mat, &self.residual) {
            (Some(m), _) => h + m.forward(x),
            (None, Some(r)) => h + x.apply(r),
            (None, None) => h + x,
        }
    }
}

/// The U-Net. Input and output (B, T, A).
#[derive(Debug)]
pub struct Unet {
    freqs: Tensor,
    step_fc1: nn::Linear,
    step_fc2: nn::Linear,
    /// Per down level: two residual blocks and the downsampling conv (not at the last).
    down: Vec<(ResBlock, ResBlock, Option<nn::Conv1D>)>,
    /// The downsampling convs as matrix products (deployment).
    down_mats: Vec<Option<ConvMat>>,
    mid: [ResBlock; 2],
    up: Vec<(ResBlock, ResBlock, nn::ConvTranspose1D)>,
    final_block: Conv1dBlock,
    final_conv: nn::Conv1D,
    final_mat: Option<ConvMat>,
}

/// The FiLM of every residual block for one condition, in forward order.
pub struct Prepared {
    films: Vec<Tensor>,
}

impl Unet {
    pub fn new(p: nn::Path, action_dim: i64, global_cond_dim: i64, c: &UnetConfig) -> Self {
        let d = c.step_embed_dim;
        let cond_dim = d + global_cond_dim;
        let half = d / 2;
        let scale = (10000f64).ln() / (half - 1) as f64;
        let freqs = (Tensor::arange(half, (Kind::Float, p.device())) * -scale).exp();
        let se = &p / "diffusion_step_encoder";
        let mut dims = vec![action_dim];
        dims.extend(&c.down_dims);
        let levels = c.down_dims.len();
        let res = |p: nn::Path, i, o| ResBlock::new(p, i, o, cond_dim, d, c);
        let mut down = Vec::new();
        for l in 0..levels {
            let (i, o) = (dims[l], dims[l + 1]);
            let dp = &p / "down_modules" / l;
            let sample = (l + 1 < levels).then(|| {
                nn::conv1d(
                    &dp / 2 / "conv",
                    o,
                    o,
                    3,
                    nn::ConvConfig {
                        stride: 2,
                        padding: 1,
                        ..Default::default()
                    },
                )
            });
            down.push((res(&dp / 0, i, o), res(&dp / 1, o, o), sample));
        }
        let m = dims[levels];
        let mid = [
            res(&p / "mid_modules" / 0, m, m),
            res(&p / "mid_modules" / 1, m, m),
        ];
        let mut up = Vec::new();
        // Over the levels except the first, reversed; every up level upsamples.
        for (u, l) in (1..levels).rev().enumerate() {
            let (i, o) = (dims[l], dims[l + 1]);
            let upp = &p / "up_modules" / u;
            let sample = nn::conv_transpose1d(
                &upp / 2 / "conv",
                i,
                i,
                4,
                nn::ConvTransposeConfig {
                    stride: 2,
                    padding: 1,
                    ..Default::default()
                },
            );
            up.push((res(&upp / 0, 2 * o, i), res(&upp / 1, i, i), sample));
        }
        let d0 = c.down_dims[0];
        Self {
            freqs,
            step_fc1: nn::linear(&se / 1, d, 4 * d, Default::default()),
            step_fc2: nn::linear(&se / 3, 4 * d, d, Default::default()),
            down,
            down_mats: Vec::new(),
            mid,
            up,
            final_block: Conv1dBlock::new(&p / "final_conv" / 0, d0, d0, c.kernel_size, c.n_groups),
            final_conv: nn::conv1d(&p / "final_conv" / 1, d0, action_dim, 1, Default::default()),
            final_mat: None,
        }
    }

    /// The step embedding (B, d) of integer steps `t` (B).
    pub fn step_embedding(&self, t: &Tensor) -> Tensor {
        let arg = t.to_kind(Kind::Float).unsqueeze(1) * self.freqs.unsqueeze(0);
        Tensor::cat(&[arg.sin(), arg.cos()], -1)
            .apply(&self.step_fc1)
            .mish()
            .apply(&self.step_fc2)
    }

    fn blocks(&self) -> impl Iterator<Item = &ResBlock> {
        self.down
            .iter()
            .flat_map(|(a, b, _)| [a, b])
            .chain(self.mid.iter())
            .chain(self.up.iter().flat_map(|(a, b, _)| [a, b]))
    }

    /// Noise prediction for `x` (B, T, A) at steps `t` (B), conditioned on `global_cond`.
    pub fn forward(&self, x: &Tensor, t: &Tensor, global_cond: &Tensor) -> Tensor {
        let cond = Tensor::cat(&[self.step_embedding(t), global_cond.shallow_clone()], -1);
        let films: Vec<Tensor> = self.blocks().map(|b| b.film(&cond)).collect();
        self.run(x, &films)
    }

    /// FiLM observation parts for one condition (B, G): computed once per chunk.
    pub fn prepare_obs(&self, global_cond: &Tensor) -> Prepared {
        Prepared {
            films: self.blocks().map(|b| b.film_obs(global_cond)).collect(),
        }
    }

    /// FiLM step parts for one step embedding (1, d): computed once per timestep.
    pub fn prepare_step(&self, t: i64) -> Prepared {
        let e = self.step_embedding(&Tensor::from_slice(&[t]).to_device(self.freqs.device()));
        Prepared {
            films: self.blocks().map(|b| b.film_step(&e)).collect(),
        }
    }

    /// [`Self::forward`] from prepared parts; `scratch` keeps the summed FiLMs' buffers.
    pub fn forward_prepared(
        &self,
        x: &Tensor,
        obs: &Prepared,
        step: &Prepared,
        scratch: &mut Vec<Tensor>,
    ) -> Tensor {
        if scratch.len() != obs.films.len() {
            *scratch = obs.films.iter().map(|f| f.zeros_like()).collect();
        }
        for ((s, o), t) in scratch.iter_mut().zip(&obs.films).zip(&step.films) {
            // In place: no new FiLM tensors per denoising step.
            s.copy_(o);
            let _ = s.g_add_(t);
        }
        self.run(x, scratch)
    }

    fn run(&self, x: &Tensor, films: &[Tensor]) -> Tensor {
        let mut f = films.iter();
        let mut next = || f.next().expect("one FiLM per residual block");
        let mut h = x.transpose(1, 2);
        let mut skips = Vec::with_capacity(self.down.len());
        for (level, (a, b, sample)) in self.down.iter().enumerate() {
            h = a.forward(&h, next());
            h = b.forward(&h, next());
            skips.push(h.shallow_clone());
            if let Some(s) = sample {
                h = match self.down_mats.get(level).and_then(Option::as_ref) {
                    Some(m) => m.forward(&h),
                    None => h.apply(s),
                };
            }
        }
        for m in &self.mid {
            h = m.forward(&h, next());
        }
        for (a, b, sample) in &self.up {
            let skip = skips.pop().expect("one skip per level");
            h = a.forward(&Tensor::cat(&[h, skip], 1), next());
            h = b.forward(&h, next());
            h = h.apply(sample);
        }
        let h = self.final_block.forward(&h);
        match &self.final_mat {
            Some(m) => m.forward(&h),
            None => h.apply(&self.final_conv),
        }
        .transpose(1, 2)
    }

    /// Runs every stride-1 conv as a matrix product of copies of the current weights
    /// ([`ConvMat`]): for deployment, after the weights are loaded and frozen.
    pub fn use_matmul_convs(&mut self) {
        tch::no_grad(|| {
            let block = |b: &mut Conv1dBlock| b.mat = Some(ConvMat::of(&b.conv));
            let res = |r: &mut ResBlock| {
                for b in &mut r.blocks {
                    block(b);
                }
                r.residual_mat = r.residual.as_ref().map(ConvMat::of);
            };
            for (a, b, _) in &mut self.down {
                res(a);
                res(b);
            }
            self.down_mats = self
                .down
                .iter()
                .map(|(_, _, d)| d.as_ref().map(|c| ConvMat::strided(c, 2)))
                .collect();
            for m in &mut self.mid {
                res(m);
            }
            for (a, b, _) in &mut self.up {
                res(a);
                res(b);
            }
            block(&mut self.final_block);
            self.final_mat = Some(ConvMat::of(&self.final_conv));
        });
    }
}
