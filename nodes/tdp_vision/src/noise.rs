//! Image perturbations: Gaussian noise (the twin's cameras and training augmentation, with
//! this one implementation) and the brightness/contrast jitter of training augmentation.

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
        self.apply_sigma(pixels, self.sigma);
    }

    /// As [`Self::apply`] with another sigma (training draws one per window), same stream.
    pub fn apply_sigma(&mut self, pixels: &mut [u8], sigma: f32) {
        if sigma <= 0.0 {
            return;
        }
        for p in pixels {
            let n: f32 = self.rng.sample(StandardNormal);
            let x = f32::from(*p) / 255.0 + sigma * n;
            *p = (x.clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
}

/// Brightness and contrast jitter, drawn once per training window and camera so that both
/// observation steps see the same lighting: `x' = clamp((x - mean) * contrast + mean +
/// brightness, 0, 1)` on [0, 1] intensities, `mean` the image's own, `contrast` uniform in
/// `[1 - c, 1 + c]` and `brightness` in `[-b, b]`. Part of what a noisy camera does to the
/// policy's image is lost contrast (clamping pulls dark and bright pixels inwards).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorJitter {
    pub brightness: f32,
    pub contrast: f32,
}

/// One draw of [`ColorJitter`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jitter {
    brightness: f32,
    contrast: f32,
}

impl ColorJitter {
    pub fn is_off(&self) -> bool {
        self.brightness == 0.0 && self.contrast == 0.0
    }

    pub fn draw(&self, rng: &mut impl Rng) -> Jitter {
        let uniform = |rng: &mut dyn rand::RngCore, half: f32| {
            if half > 0.0 {
                rng.gen_range(-half..=half)
            } else {
                0.0
            }
        };
        Jitter {
            brightness: uniform(rng, self.brightness),
            contrast: 1.0 + uniform(rng, self.contrast),
        }
    }
}

impl Jitter {
    /// Applies it in place to 8-bit intensities (any channel layout).
    pub fn apply(&self, pixels: &mut [u8]) {
        if pixels.is_empty() {
            return;
        }
        let mean = pixels.iter().map(|&p| f32::from(p)).sum::<f32>() / pixels.len() as f32;
        let offset = mean * (1.0 - self.contrast) + self.brightness * 255.0;
        for p in pixels {
            *p = (f32::from(*p) * self.contrast + offset)
                .clamp(0.0, 255.0)
                .round() as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jitter_scales_about_the_mean_shifts_and_is_identity_when_off() {
        let img: Vec<u8> = (0..=250).step_by(10).map(|v| v as u8).collect();
        let mean = img.iter().map(|&p| f64::from(p)).sum::<f64>() / img.len() as f64;
        let lower = Jitter {
            brightness: 0.0,
            contrast: 0.5,
        };
        let mut low = img.clone();
        lower.apply(&mut low);
        for (a, b) in img.iter().zip(&low) {
            let want = (f64::from(*a) - mean) * 0.5 + mean;
            assert!(
                (f64::from(*b) - want).abs() <= 0.5,
                "{a} -> {b}, want {want}"
            );
        }
        let mut brighter = img.clone();
        Jitter {
            brightness: 0.1,
            contrast: 1.0,
        }
        .apply(&mut brighter);
        assert_eq!(brighter[0], 26, "0 + 0.1 * 255, rounded");
        assert_eq!(*brighter.last().unwrap(), 255, "clamped at the top");

        let off = ColorJitter {
            brightness: 0.0,
            contrast: 0.0,
        };
        assert!(off.is_off());
        let mut rng = StdRng::seed_from_u64(1);
        let mut same = img.clone();
        off.draw(&mut rng).apply(&mut same);
        assert_eq!(same, img);
        let on = ColorJitter {
            brightness: 0.2,
            contrast: 0.4,
        };
        for _ in 0..100 {
            let j = on.draw(&mut rng);
            assert!((-0.2..=0.2).contains(&j.brightness) && (0.6..=1.4).contains(&j.contrast));
        }
    }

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
