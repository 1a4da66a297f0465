//! The DDPM noise schedule (squaredcos_cap_v2) and the DDPM / DDIM update rules, as in
//! `reference/diffusion_policy.md`. Coefficients are computed in f64 from the f32
//! `alphas_cumprod`, as diffusers does.

use tch::Tensor;

/// The factors of one DDIM step (see [`NoiseSchedule::ddim_step`]).
struct Ddim {
    eps_in_x: f64,
    x0_of_x: f64,
    x0_in_x: f64,
    eps_in_prev: f64,
}

/// The schedule of `n` training steps.
#[derive(Debug, Clone)]
pub struct NoiseSchedule {
    pub betas: Vec<f32>,
    pub alphas_cumprod: Vec<f32>,
}

impl NoiseSchedule {
    pub fn squaredcos_cap_v2(n: usize) -> Self {
        let alpha_bar = |s: f64| {
            (((s + 0.008) / 1.008) * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        let betas: Vec<f32> = (0..n)
            .map(|i| {
                let (t1, t2) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
                (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(0.999) as f32
            })
            .collect();
        let mut acc = 1.0f32;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Self {
            betas,
            alphas_cumprod,
        }
    }

    pub fn train_steps(&self) -> usize {
        self.betas.len()
    }

    /// `x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) eps` for per-sample steps `t` (B).
    pub fn add_noise(&self, x0: &Tensor, eps: &Tensor, t: &Tensor) -> Tensor {
        let ab = Tensor::from_slice(&self.alphas_cumprod)
            .to_device(x0.device())
            .index_select(0, t)
            .reshape([-1, 1, 1]);
        x0 * ab.sqrt() + eps * (ab.ones_like() - &ab).sqrt()
    }

    /// DDIM timesteps for `n` inference steps, descending: (0..n) * (N / n) reversed.
    pub fn ddim_timesteps(&self, n: usize) -> Vec<i64> {
        let ratio = self.train_steps() / n;
        (0..n).rev().map(|i| (i * ratio) as i64).collect()
    }

    /// The cumulative alpha at `t`; 1 before the first step (t < 0).
    pub fn alpha_bar(&self, t: i64) -> f64 {
        if t < 0 {
            1.0
        } else {
            f64::from(self.alphas_cumprod[t as usize])
        }
    }

    /// DDIM (eta 0) from `t` to `prev`: x0 = (x - sqrt(1 - ab_t) eps) / sqrt(ab_t), clipped
    /// to [-1, 1]; x = sqrt(ab_p) x0 + sqrt(1 - ab_p) eps. Returns the four square roots.
    fn ddim_coefficients(&self, t: i64, prev: i64) -> Ddim {
        let (ab_t, ab_p) = (self.alpha_bar(t), self.alpha_bar(prev));
        Ddim {
            eps_in_x: (1.0 - ab_t).sqrt(),
            x0_of_x: 1.0 / ab_t.sqrt(),
            x0_in_x: ab_p.sqrt(),
            eps_in_prev: (1.0 - ab_p).sqrt(),
        }
    }

    /// One DDIM (eta 0) step from `t` to `prev` in place on `x`; x0 clipped to [-1, 1].
    pub fn ddim_step(&self, x: &mut Tensor, eps: &Tensor, t: i64, prev: i64) {
        let c = self.ddim_coefficients(t, prev);
        let mut x0 = &*x - eps * c.eps_in_x;
        let _ = x0.g_mul_scalar_(c.x0_of_x);
        let _ = x0.clamp_(-1.0, 1.0);
        let _ = x0.g_mul_scalar_(c.x0_in_x);
        let _ = x0.g_add_(&(eps * c.eps_in_prev));
        x.copy_(&x0);
    }

    /// [`Self::ddim_step`] on plain values (the CPU denoiser).
    pub fn ddim_step_values(&self, x: &mut [f32], eps: &[f32], t: i64, prev: i64) {
        let c = self.ddim_coefficients(t, prev);
        for (x, &e) in x.iter_mut().zip(eps) {
            let e = f64::from(e);
            let x0 = ((f64::from(*x) - e * c.eps_in_x) * c.x0_of_x).clamp(-1.0, 1.0);
            *x = (x0 * c.x0_in_x + e * c.eps_in_prev) as f32;
        }
    }

    /// One DDPM step at `t` in place on `x`; `z` is standard noise (unused at t = 0).
    pub fn ddpm_step(&self, x: &mut Tensor, eps: &Tensor, t: i64, z: &Tensor) {
        let (ab_t, ab_p) = (self.alpha_bar(t), self.alpha_bar(t - 1));
        let a_t = ab_t / ab_p;
        let b_t = 1.0 - a_t;
        let x0 = ((&*x - eps * (1.0 - ab_t).sqrt()) / ab_t.sqrt()).clamp(-1.0, 1.0);
        let c0 = ab_p.sqrt() * b_t / (1.0 - ab_t);
        let ct = a_t.sqrt() * (1.0 - ab_p) / (1.0 - ab_t);
        let mut mean = x0 * c0 + &*x * ct;
        if t > 0 {
            let var = ((1.0 - ab_p) / (1.0 - ab_t) * b_t).max(1e-20);
            let _ = mean.g_add_(&(z * var.sqrt()));
        }
        x.copy_(&mean);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_has_the_published_values() {
        let s = NoiseSchedule::squaredcos_cap_v2(100);
        assert!((s.betas[0] - 6.31e-4).abs() < 1e-6, "{}", s.betas[0]);
        assert_eq!(s.betas[99], 0.999);
        let ab = &s.alphas_cumprod;
        assert!((ab[0] - 0.99937).abs() < 1e-5);
        assert!((ab[50] - 0.4783).abs() < 1e-4, "{}", ab[50]);
        assert!((ab[90] - 0.01954).abs() < 1e-4, "{}", ab[90]);
        assert!((ab[99] - 2.43e-7).abs() < 1e-8, "{}", ab[99]);
        assert_eq!(
            s.ddim_timesteps(10),
            [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
        );
        assert_eq!(s.ddim_timesteps(16)[..2], [90, 84]);
    }

    #[test]
    fn a_perfect_noise_prediction_recovers_x0() {
        let s = NoiseSchedule::squaredcos_cap_v2(100);
        let x0 = Tensor::from_slice(&[0.5f32, -0.25, 0.9]).reshape([1, 1, 3]);
        let eps = Tensor::from_slice(&[0.3f32, -1.2, 0.7]).reshape([1, 1, 3]);
        let mut x = s.add_noise(&x0, &eps, &Tensor::from_slice(&[50i64]));
        // One DDIM step straight to the end with the true noise gives x0 exactly.
        s.ddim_step(&mut x, &eps, 50, -1);
        assert!(x.allclose(&x0, 1e-5, 1e-5, false), "{x}");
        // The same step on plain values, from t 80 to 60: with the true noise (x0 inside
        // the clip) and with none predicted (x0 far outside it).
        for guess in [eps.shallow_clone(), eps.zeros_like()] {
            let mut xt = s.add_noise(&x0, &eps, &Tensor::from_slice(&[80i64]));
            let mut values = Vec::<f32>::try_from(xt.flatten(0, -1)).unwrap();
            let guess_values = Vec::<f32>::try_from(guess.flatten(0, -1)).unwrap();
            s.ddim_step(&mut xt, &guess, 80, 60);
            s.ddim_step_values(&mut values, &guess_values, 80, 60);
            let want = Vec::<f32>::try_from(xt.flatten(0, -1)).unwrap();
            for (v, w) in values.iter().zip(&want) {
                assert!((v - w).abs() < 1e-6, "{values:?} vs {want:?}");
            }
        }
        // DDPM's last step (t = 0) is the x0 estimate itself, without noise.
        let mut x = s.add_noise(&x0, &eps, &Tensor::from_slice(&[0i64]));
        let z = Tensor::ones_like(&x) * 100.0;
        s.ddpm_step(&mut x, &eps, 0, &z);
        assert!(x.allclose(&x0, 1e-4, 1e-4, false), "{x}");
        // Earlier steps move towards x0 and add sqrt(var) z.
        let mut x = s.add_noise(&x0, &eps, &Tensor::from_slice(&[50i64]));
        let before = (&x - &x0).abs().sum(tch::Kind::Float).double_value(&[]);
        s.ddpm_step(&mut x, &eps, 50, &Tensor::zeros_like(&x0));
        let after = (&x - &x0).abs().sum(tch::Kind::Float).double_value(&[]);
        assert!(after < before, "{before} -> {after}");
    }
}
