//! Gaussian image noise: camera_ingest adds it on the robot side, the dataset builder in
//! training, with this one implementation.

use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

/// Gaussian image noise as in the paper's robustness study: on intensities in [0, 1],
/// `x' = clamp(x + sigma * n, 0, 1)` with `n ~ N(0, 1)` drawn independently per channel
/// value (sigma 0.08, 0.16, 0.32, 0.64 there).
#[derive(Debug, Clone)]
pub struct GaussianNoise {
    sigma: f32,
    rng: StdRng,
}

impl GaussianNoise {
    /// `sigma` on the [0, 1] scale; the same seed gives the same noise sequence.
    pub fn new(sigma: f32, seed: u64) -> Self {
        Self {
            sigma: sigma.max(0.0),
            rng: StdRng::seed_from_u64(seed),
        }
    }

    pub fn sigma(&self) -> f32 {
        self.sigma
    }

    /// Adds noise in place to 8-bit intensities (any channel layout).
    pub fn apply(&mut self, pixels: &mut [u8]) {
        if self.sigma == 0.0 {
            return;
        }
        for p in pixels {
            let n: f32 = self.rng.sample(StandardNormal);
            let x = f32::from(*p) / 255.0 + self.sigma * n;
            *p = (x.clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_asked_spread_is_seeded_and_off_at_zero() {
        let mut img = vec![128u8; 60_000];
        GaussianNoise::new(0.08, 7).apply(&mut img);
        let values: Vec<f64> = img.iter().map(|p| f64::from(*p) / 255.0).collect();
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let std =
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt();
        assert!((mean - 128.0 / 255.0).abs() < 0.005, "mean {mean}");
        assert!((std - 0.08).abs() < 0.004, "std {std}");
        let mut again = vec![128u8; 60_000];
        GaussianNoise::new(0.08, 7).apply(&mut again);
        assert_eq!(img, again, "same seed, same noise");
        let mut clean = vec![10u8, 250];
        GaussianNoise::new(0.0, 1).apply(&mut clean);
        assert_eq!(clean, [10, 250]);
        let mut saturated = vec![255u8; 1000];
        GaussianNoise::new(0.64, 3).apply(&mut saturated);
        assert!(
            saturated.contains(&255) && saturated.iter().any(|p| *p < 255),
            "clamped at the top, spread below"
        );
    }
}
