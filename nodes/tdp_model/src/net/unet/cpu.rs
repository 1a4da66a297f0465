//! The U-Net's denoising step at batch 1 in plain f32, for deployment on a CPU.
//!
//! At batch 1 on 3-12 time steps libtorch spends most of a step dispatching ~300 small
//! ops (pad, unfold, addmm, group_norm, mish, …), not computing. Here every conv is one
//! matrix product over weights packed once ([`Packed`]: an AVX2/FMA kernel where the CPU
//! has them, matrixmultiply elsewhere) and
//! everything around it one pass over a preallocated buffer. Activations are time-major (T, C), so
//! the im2col rows are contiguous copies and the U-Net's (T, A) input needs no transpose.
//! Built from the loaded [`Unet`]'s weights ([`CpuUnet::of`]); it matches libtorch to
//! 1e-4 (the parity tests below).

use tch::{Device, Kind, Tensor};

use super::{Conv1dBlock, Prepared, ResBlock, Unet};

/// GroupNorm's epsilon: tch's default, which [`Unet`]'s layers use.
const GROUP_NORM_EPS: f64 = 1e-5;

/// A tensor's values as f32, row-major.
pub(crate) fn floats(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(
        t.detach()
            .to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .contiguous()
            .flatten(0, -1),
    )
    .expect("a float tensor converts to Vec<f32>")
}

/// A weight matrix (k x n) packed once for [`Packed::gemm_acc`]: panels of
/// [`PANEL`] columns, each k rows of PANEL contiguous values (the last panel padded
/// with zeros). A general GEMM (matrixmultiply, MKL) packs its operands on every call;
/// at batch 1 the weights are the big operand, and that copy cost more than the
/// products (a 3 x 1280 x 256 product: 144 µs in matrixmultiply, 27 µs here).
struct Packed {
    data: Vec<f32>,
    k: usize,
    n: usize,
}

/// Columns per panel: two 8-lane AVX registers.
const PANEL: usize = 16;

impl Packed {
    /// Packs `b` (k x n, row-major).
    fn new(b: &[f32], k: usize, n: usize) -> Self {
        assert_eq!(b.len(), k * n);
        let panels = n.div_ceil(PANEL);
        let mut data = vec![0.0; panels * k * PANEL];
        for p in 0..panels {
            let cols = PANEL.min(n - p * PANEL);
            for kk in 0..k {
                let dst = (p * k + kk) * PANEL;
                data[dst..dst + cols].copy_from_slice(&b[kk * n + p * PANEL..][..cols]);
            }
        }
        Self { data, k, n }
    }

    /// (first column, columns, k x PANEL values) per panel.
    fn panels(&self) -> impl Iterator<Item = (usize, usize, &[f32])> {
        self.data
            .chunks_exact(self.k * PANEL)
            .enumerate()
            .map(|(p, panel)| (p * PANEL, PANEL.min(self.n - p * PANEL), panel))
    }

    fn check(&self, m: usize, a: &[f32], c: &[f32]) {
        assert!(
            a.len() >= m * self.k,
            "a: {} values for {m} x {}",
            a.len(),
            self.k
        );
        assert!(
            c.len() >= m * self.n,
            "c: {} values for {m} x {}",
            c.len(),
            self.n
        );
    }

    /// `c` (m x n) += `a` (m x k) · self, row-major.
    fn gemm_acc(&self, m: usize, a: &[f32], c: &mut [f32]) {
        self.check(m, a, c);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            for (col0, cols, panel) in self.panels() {
                // SAFETY: the CPU has AVX2 and FMA (checked above); `check` keeps every
                // row of `a` and `c` the kernel touches inside the slices.
                unsafe { avx2::panel(m, self.k, a, panel, &mut c[col0..], self.n, cols) };
            }
            return;
        }
        self.gemm_acc_portable(m, a, c);
    }

    /// [`Self::gemm_acc`] without AVX2: matrixmultiply per panel.
    fn gemm_acc_portable(&self, m: usize, a: &[f32], c: &mut [f32]) {
        self.check(m, a, c);
        for (col0, cols, panel) in self.panels() {
            // SAFETY: `check` and the panel's k x PANEL values keep every index the
            // strides reach inside the slices.
            unsafe {
                matrixmultiply::sgemm(
                    m,
                    self.k,
                    cols,
                    1.0,
                    a.as_ptr(),
                    self.k as isize,
                    1,
                    panel.as_ptr(),
                    PANEL as isize,
                    1,
                    1.0,
                    c.as_mut_ptr().add(col0),
                    self.n as isize,
                    1,
                );
            }
        }
    }
}

/// The AVX2 + FMA kernel: tiles of up to 4 rows x 16 columns whose 8 accumulator
/// registers stay live over the whole k loop, reading the panel once per tile.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// `c[r * ldc + x] += Σ_kk a[r * k + kk] · panel[kk * 16 + x]` for r < m, x < cols.
    ///
    /// # Safety
    /// AVX2 and FMA available; `a` holds m x k values, `panel` k x 16, `c` reaches
    /// (m - 1) · ldc + cols.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn panel(
        m: usize,
        k: usize,
        a: &[f32],
        panel: &[f32],
        c: &mut [f32],
        ldc: usize,
        cols: usize,
    ) {
        let mut r0 = 0;
        while r0 < m {
            let (a, c) = (a[r0 * k..].as_ptr(), c[r0 * ldc..].as_mut_ptr());
            match m - r0 {
                1 => tile::<1>(k, a, panel.as_ptr(), c, ldc, cols),
                2 => tile::<2>(k, a, panel.as_ptr(), c, ldc, cols),
                3 => tile::<3>(k, a, panel.as_ptr(), c, ldc, cols),
                _ => tile::<4>(k, a, panel.as_ptr(), c, ldc, cols),
            }
            r0 += 4;
        }
    }

    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile<const R: usize>(
        k: usize,
        a: *const f32,
        panel: *const f32,
        c: *mut f32,
        ldc: usize,
        cols: usize,
    ) {
        let mut lo = [_mm256_setzero_ps(); R];
        let mut hi = [_mm256_setzero_ps(); R];
        for kk in 0..k {
            let w0 = _mm256_loadu_ps(panel.add(kk * 16));
            let w1 = _mm256_loadu_ps(panel.add(kk * 16 + 8));
            for r in 0..R {
                let s = _mm256_broadcast_ss(&*a.add(r * k + kk));
                lo[r] = _mm256_fmadd_ps(s, w0, lo[r]);
                hi[r] = _mm256_fmadd_ps(s, w1, hi[r]);
            }
        }
        for r in 0..R {
            let mut sums = [0f32; 16];
            _mm256_storeu_ps(sums.as_mut_ptr(), lo[r]);
            _mm256_storeu_ps(sums.as_mut_ptr().add(8), hi[r]);
            for (x, v) in sums.iter().take(cols).enumerate() {
                *c.add(r * ldc + x) += v;
            }
        }
    }
}

/// Mish, x · tanh(softplus(x)), with one exp: tanh(ln(1 + e)) = n / (n + 2) for
/// n = e (e + 2), e = exp(x). Above 20 it is x to f32 precision (and n would overflow).
fn mish(x: f32) -> f32 {
    if x > 20.0 {
        return x;
    }
    let e = x.exp();
    let n = e * (e + 2.0);
    x * n / (n + 2.0)
}

/// A Conv1d as im2col rows times its weight as a (k·C_in, C_out) matrix.
struct Conv {
    /// Row j·C_in + c, column o: the tch weight (o, c, j).
    weight: Packed,
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
    kernel: usize,
    pad: usize,
    stride: usize,
}

impl Conv {
    fn of(ws: &Tensor, bs: Option<&Tensor>, stride: usize) -> Self {
        let [c_out, c_in, kernel] = ws.size()[..] else {
            panic!("conv1d weights are (out, in, k)")
        };
        let (c_out, c_in, kernel) = (c_out as usize, c_in as usize, kernel as usize);
        Self {
            weight: Packed::new(&floats(&ws.permute([2, 1, 0])), kernel * c_in, c_out),
            bias: bs.map_or_else(|| vec![0.0; c_out], floats),
            c_in,
            c_out,
            kernel,
            pad: kernel / 2,
            stride,
        }
    }

    /// (t, C_in) → (t_out, C_out) in `out`; returns t_out.
    fn forward(&self, x: &[f32], t: usize, cols: &mut Vec<f32>, out: &mut Vec<f32>) -> usize {
        debug_assert_eq!(x.len(), t * self.c_in);
        let t_out = (t + 2 * self.pad - self.kernel) / self.stride + 1;
        let row = self.kernel * self.c_in;
        let a: &[f32] = if self.kernel == 1 && self.stride == 1 {
            x
        } else {
            cols.clear();
            cols.resize(t_out * row, 0.0);
            for to in 0..t_out {
                for j in 0..self.kernel {
                    // Taps in the zero padding stay 0.
                    let Some(ti) = (to * self.stride + j).checked_sub(self.pad) else {
                        continue;
                    };
                    if ti < t {
                        let dst = (to * self.kernel + j) * self.c_in;
                        cols[dst..dst + self.c_in]
                            .copy_from_slice(&x[ti * self.c_in..(ti + 1) * self.c_in]);
                    }
                }
            }
            cols
        };
        out.clear();
        for _ in 0..t_out {
            out.extend_from_slice(&self.bias);
        }
        self.weight.gemm_acc(t_out, a, out);
        t_out
    }
}

/// ConvTranspose1d: x · W as (C_in, k·C_out), then each input step's k columns added
/// where they land (t_out = t_in·stride − pad + j).
struct ConvTranspose {
    /// Row c, column j·C_out + o: the tch weight (c, o, j).
    weight: Packed,
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
}

impl ConvTranspose {
    fn of(conv: &tch::nn::ConvTranspose1D, stride: usize, pad: usize) -> Self {
        let [c_in, c_out, kernel] = conv.ws.size()[..] else {
            panic!("conv_transpose1d weights are (in, out, k)")
        };
        let (c_in, c_out, kernel) = (c_in as usize, c_out as usize, kernel as usize);
        Self {
            weight: Packed::new(&floats(&conv.ws.permute([0, 2, 1])), c_in, kernel * c_out),
            bias: conv.bs.as_ref().map_or_else(|| vec![0.0; c_out], floats),
            c_in,
            c_out,
            kernel,
            stride,
            pad,
        }
    }

    fn forward(&self, x: &[f32], t: usize, z: &mut Vec<f32>, out: &mut Vec<f32>) -> usize {
        debug_assert_eq!(x.len(), t * self.c_in);
        let t_out = (t - 1) * self.stride + self.kernel - 2 * self.pad;
        let row = self.kernel * self.c_out;
        z.clear();
        z.resize(t * row, 0.0);
        self.weight.gemm_acc(t, x, z);
        out.clear();
        for _ in 0..t_out {
            out.extend_from_slice(&self.bias);
        }
        for ti in 0..t {
            for j in 0..self.kernel {
                let Some(to) = (ti * self.stride + j).checked_sub(self.pad) else {
                    continue;
                };
                if to < t_out {
                    let src = &z[ti * row + j * self.c_out..ti * row + (j + 1) * self.c_out];
                    for (o, s) in out[to * self.c_out..(to + 1) * self.c_out]
                        .iter_mut()
                        .zip(src)
                    {
                        *o += s;
                    }
                }
            }
        }
        t_out
    }
}

/// Conv1d → GroupNorm → Mish.
struct Block {
    conv: Conv,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    groups: usize,
}

impl Block {
    fn of(b: &Conv1dBlock) -> Self {
        let n = b.norm.num_channels as usize;
        Self {
            conv: Conv::of(&b.conv.ws, b.conv.bs.as_ref(), 1),
            gamma: b.norm.ws.as_ref().map_or_else(|| vec![1.0; n], floats),
            beta: b.norm.bs.as_ref().map_or_else(|| vec![0.0; n], floats),
            groups: b.norm.num_groups as usize,
        }
    }

    fn forward(&self, x: &[f32], t: usize, cols: &mut Vec<f32>, out: &mut Vec<f32>) {
        self.conv.forward(x, t, cols, out);
        let c = self.conv.c_out;
        let per = c / self.groups;
        let n = (t * per) as f64;
        for g in 0..self.groups {
            let range = g * per..(g + 1) * per;
            let (mut sum, mut squares) = (0f64, 0f64);
            for row in out.chunks(c) {
                for &v in &row[range.clone()] {
                    sum += f64::from(v);
                    squares += f64::from(v) * f64::from(v);
                }
            }
            let mean = sum / n;
            let inv_std = 1.0 / ((squares / n - mean * mean).max(0.0) + GROUP_NORM_EPS).sqrt();
            let (mean, inv_std) = (mean as f32, inv_std as f32);
            for row in out.chunks_mut(c) {
                for ch in range.clone() {
                    row[ch] = mish((row[ch] - mean) * inv_std * self.gamma[ch] + self.beta[ch]);
                }
            }
        }
    }
}

/// Buffers reused by every layer of every step.
#[derive(Default)]
struct Scratch {
    cols: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
}

/// The conditional residual block: Block, FiLM, Block, + residual.
struct Res {
    blocks: [Block; 2],
    residual: Option<Conv>,
    out: usize,
    /// The observation part of FiLM's Linear as (G, 2·out): W[:, step:]ᵀ.
    film_obs: Packed,
    cond_dim: usize,
}

impl Res {
    fn of(r: &ResBlock) -> Self {
        let cols = r.cond.ws.size()[1] - r.step_dim;
        Self {
            blocks: [Block::of(&r.blocks[0]), Block::of(&r.blocks[1])],
            residual: r
                .residual
                .as_ref()
                .map(|c| Conv::of(&c.ws, c.bs.as_ref(), 1)),
            out: r.out as usize,
            film_obs: Packed::new(
                &floats(&r.cond.ws.narrow(1, r.step_dim, cols).tr()),
                cols as usize,
                2 * r.out as usize,
            ),
            cond_dim: cols as usize,
        }
    }

    fn forward(&self, x: &[f32], t: usize, film: &[f32], out: &mut Vec<f32>, s: &mut Scratch) {
        self.blocks[0].forward(x, t, &mut s.cols, &mut s.a);
        let (scale, bias) = film.split_at(self.out);
        for row in s.a.chunks_mut(self.out) {
            for ((v, sc), b) in row.iter_mut().zip(scale).zip(bias) {
                *v = *v * sc + b;
            }
        }
        self.blocks[1].forward(&s.a, t, &mut s.cols, out);
        let residual: &[f32] = match &self.residual {
            Some(conv) => {
                conv.forward(x, t, &mut s.cols, &mut s.b);
                &s.b
            }
            None => x,
        };
        for (o, r) in out.iter_mut().zip(residual) {
            *o += r;
        }
    }
}

/// The FiLM (scale, bias) of every residual block, in forward order.
pub struct Films(Vec<Vec<f32>>);

/// [`Unet`]'s inference on the CPU; see the module comment.
pub struct CpuUnet {
    down: Vec<(Res, Res, Option<Conv>)>,
    mid: [Res; 2],
    up: Vec<(Res, Res, ConvTranspose)>,
    final_block: Block,
    final_conv: Conv,
    action_dim: usize,
    scratch: Scratch,
    /// Activations between layers, the skips and the FiLM sums, reused.
    h: Vec<f32>,
    next: Vec<f32>,
    cat: Vec<f32>,
    skips: Vec<Vec<f32>>,
    films: Vec<Vec<f32>>,
}

impl CpuUnet {
    /// A copy of `unet`'s current weights (frozen from here on).
    pub fn of(unet: &Unet) -> Self {
        let _guard = tch::no_grad_guard();
        let conv = |c: &tch::nn::Conv1D, stride| Conv::of(&c.ws, c.bs.as_ref(), stride);
        let final_conv = conv(&unet.final_conv, 1);
        Self {
            down: unet
                .down
                .iter()
                .map(|(a, b, s)| (Res::of(a), Res::of(b), s.as_ref().map(|c| conv(c, 2))))
                .collect(),
            mid: [Res::of(&unet.mid[0]), Res::of(&unet.mid[1])],
            up: unet
                .up
                .iter()
                .map(|(a, b, s)| (Res::of(a), Res::of(b), ConvTranspose::of(s, 2, 1)))
                .collect(),
            final_block: Block::of(&unet.final_block),
            action_dim: final_conv.c_out,
            final_conv,
            scratch: Scratch::default(),
            h: Vec::new(),
            next: Vec::new(),
            cat: Vec::new(),
            skips: Vec::new(),
            films: Vec::new(),
        }
    }

    fn blocks(&self) -> impl Iterator<Item = &Res> {
        self.down
            .iter()
            .flat_map(|(a, b, _)| [a, b])
            .chain(self.mid.iter())
            .chain(self.up.iter().flat_map(|(a, b, _)| [a, b]))
    }

    /// The observation parts of FiLM for a global condition (G values): once per chunk.
    pub fn films_obs(&self, global_cond: &[f32]) -> Films {
        let cond: Vec<f32> = global_cond.iter().map(|&v| mish(v)).collect();
        Films(
            self.blocks()
                .map(|r| {
                    assert_eq!(cond.len(), r.cond_dim, "global condition length");
                    let mut film = vec![0.0; 2 * r.out];
                    r.film_obs.gemm_acc(1, &cond, &mut film);
                    film
                })
                .collect(),
        )
    }

    /// The step parts of FiLM as libtorch prepared them ([`Unet::prepare_step`]).
    pub fn films_step(step: &Prepared) -> Films {
        Films(step.films.iter().map(floats).collect())
    }

    /// The noise prediction (T x A, row-major) for `x` (T x A) under the summed FiLMs.
    pub fn forward(&mut self, x: &[f32], obs: &Films, step: &Films, eps: &mut Vec<f32>) {
        let a = self.action_dim;
        let mut t = x.len() / a;
        self.films.resize_with(obs.0.len(), Vec::new);
        for ((f, o), s) in self.films.iter_mut().zip(&obs.0).zip(&step.0) {
            f.clear();
            f.extend(o.iter().zip(s).map(|(o, s)| o + s));
        }
        let Self {
            down,
            mid,
            up,
            final_block,
            final_conv,
            scratch,
            h,
            next,
            cat,
            skips,
            films,
            ..
        } = self;
        let mut films = films.iter();
        let mut film = || {
            films
                .next()
                .expect("one FiLM per residual block")
                .as_slice()
        };
        h.clear();
        h.extend_from_slice(x);
        skips.resize_with(down.len(), Vec::new);
        for (level, (ra, rb, sample)) in down.iter().enumerate() {
            ra.forward(h, t, film(), next, scratch);
            rb.forward(next, t, film(), h, scratch);
            skips[level].clone_from(h);
            if let Some(conv) = sample {
                t = conv.forward(h, t, &mut scratch.cols, next);
                std::mem::swap(h, next);
            }
        }
        for r in mid.iter() {
            r.forward(h, t, film(), next, scratch);
            std::mem::swap(h, next);
        }
        for (level, (ra, rb, sample)) in up.iter().enumerate() {
            // Channels: [h, skip] per time step.
            let skip = &skips[down.len() - 1 - level];
            let (ch, cs) = (h.len() / t, skip.len() / t);
            cat.clear();
            for (hr, sr) in h.chunks(ch).zip(skip.chunks(cs)) {
                cat.extend_from_slice(hr);
                cat.extend_from_slice(sr);
            }
            ra.forward(cat, t, film(), next, scratch);
            rb.forward(next, t, film(), h, scratch);
            t = sample.forward(h, t, &mut scratch.cols, next);
            std::mem::swap(h, next);
        }
        final_block.forward(h, t, &mut scratch.cols, next);
        final_conv.forward(next, t, &mut scratch.cols, eps);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::UnetConfig;
    use tch::nn;

    fn unet(c: &UnetConfig, action_dim: i64, cond_dim: i64) -> (nn::VarStore, Unet) {
        tch::manual_seed(3);
        let vs = nn::VarStore::new(Device::Cpu);
        let u = Unet::new(vs.root(), action_dim, cond_dim, c);
        // Non-trivial norms and biases: tch initialises them to 1 and 0.
        tch::no_grad(|| {
            for (_, mut v) in vs.variables() {
                let noise = v.randn_like() * 0.1;
                let _ = v.g_add_(&noise);
            }
        });
        (vs, u)
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn the_cpu_unet_matches_libtorch() {
        // The CPU recipe's sizes, and a small odd one (kernel 3, two levels, T 16).
        let sizes = [
            (
                UnetConfig {
                    down_dims: vec![64, 128, 256],
                    kernel_size: 5,
                    n_groups: 8,
                    step_embed_dim: 128,
                },
                12,
            ),
            (
                UnetConfig {
                    down_dims: vec![32, 64],
                    kernel_size: 3,
                    n_groups: 4,
                    step_embed_dim: 32,
                },
                16,
            ),
        ];
        for (c, horizon) in sizes {
            let (a, g) = (8i64, 100i64);
            let (_vs, net) = unet(&c, a, g);
            let mut cpu = CpuUnet::of(&net);
            let x = Tensor::randn([1, horizon, a], (Kind::Float, Device::Cpu));
            let cond = Tensor::randn([1, g], (Kind::Float, Device::Cpu)) * 2.0;
            for step in [0i64, 37, 99] {
                let want = tch::no_grad(|| net.forward(&x, &Tensor::from_slice(&[step]), &cond));
                let obs = cpu.films_obs(&floats(&cond));
                let films = CpuUnet::films_step(&tch::no_grad(|| net.prepare_step(step)));
                let mut eps = Vec::new();
                cpu.forward(&floats(&x), &obs, &films, &mut eps);
                let err = max_abs_diff(&eps, &floats(&want));
                assert!(
                    err < 1e-4,
                    "{:?} step {step}: max |diff| {err}",
                    c.down_dims
                );
                // A second call on the reused buffers gives the same answer.
                let mut again = Vec::new();
                cpu.forward(&floats(&x), &obs, &films, &mut again);
                assert_eq!(eps, again);
            }
        }
    }

    #[test]
    fn the_packed_product_is_the_matrix_product() {
        // Odd sizes: partial tiles (m not a multiple of 4), a partial panel (n 37).
        for (m, k, n) in [(1, 5, 3), (3, 40, 37), (7, 17, 16), (12, 64, 48)] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 5) % 13) as f32 * 0.25).collect();
            let start: Vec<f32> = (0..m * n).map(|i| i as f32).collect();
            let mut want = start.clone();
            for r in 0..m {
                for c in 0..n {
                    want[r * n + c] += (0..k).map(|i| a[r * k + i] * b[i * n + c]).sum::<f32>();
                }
            }
            let packed = Packed::new(&b, k, n);
            let (mut dispatched, mut portable) = (start.clone(), start);
            packed.gemm_acc(m, &a, &mut dispatched);
            packed.gemm_acc_portable(m, &a, &mut portable);
            for got in [&dispatched, &portable] {
                let err = max_abs_diff(got, &want);
                assert!(err <= 1e-3, "{m}x{k}x{n}: max |diff| {err}");
            }
        }
    }

    #[test]
    fn mish_matches_libtorch_over_its_range() {
        let xs: Vec<f32> = (-400..=400).map(|i| i as f32 * 0.1).collect();
        let want = floats(&Tensor::from_slice(&xs).mish());
        let got: Vec<f32> = xs.iter().map(|&x| mish(x)).collect();
        for ((x, w), g) in xs.iter().zip(&want).zip(&got) {
            assert!(
                (w - g).abs() <= 1e-6 * (1.0 + w.abs()),
                "mish({x}): {g} vs {w}"
            );
        }
    }
}
