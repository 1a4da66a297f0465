//! Per-dimension min-max normalisation to [-1, 1] (sampling clips x0 there). A
//! (near-)constant dimension gets scale 1 and maps its value to 0; for actions,
//! [`MinMax::pinning_constants`] keeps such a dimension at its value instead (an output
//! in [-1, 1] could otherwise move it by a whole unit).

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// Dimensions whose range is below this are treated as constant.
const MIN_RANGE: f64 = 1e-4;

/// `y = x * scale + offset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MinMax {
    pub scale: Vec<f32>,
    pub offset: Vec<f32>,
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl MinMax {
    /// Fits rows of equal length. Panics on no rows (callers refuse empty datasets first).
    pub fn fit<'a>(rows: impl IntoIterator<Item = &'a [f64]>) -> Self {
        let mut min: Vec<f64> = Vec::new();
        let mut max: Vec<f64> = Vec::new();
        for r in rows {
            if min.is_empty() {
                min = r.to_vec();
                max = r.to_vec();
            }
            for (i, v) in r.iter().enumerate() {
                min[i] = min[i].min(*v);
                max[i] = max[i].max(*v);
            }
        }
        assert!(!min.is_empty(), "min-max of no data");
        let (mut scale, mut offset) = (Vec::new(), Vec::new());
        for (lo, hi) in min.iter().zip(&max) {
            let range = hi - lo;
            let (s, o) = if range < MIN_RANGE {
                (1.0, -lo)
            } else {
                let s = 2.0 / range;
                (s, -1.0 - s * lo)
            };
            scale.push(s as f32);
            offset.push(o as f32);
        }
        Self {
            scale,
            offset,
            min: min.iter().map(|v| *v as f32).collect(),
            max: max.iter().map(|v| *v as f32).collect(),
        }
    }

    /// The same, with every (near-)constant dimension given a range of MIN_RANGE around
    /// its value: whatever the network outputs in [-1, 1] stays within 5e-5 of it.
    pub fn pinning_constants(mut self) -> Self {
        for d in 0..self.dim() {
            let (lo, hi) = (f64::from(self.min[d]), f64::from(self.max[d]));
            if hi - lo < MIN_RANGE {
                let half = MIN_RANGE / 2.0;
                let low = (lo + hi) / 2.0 - half;
                self.scale[d] = (1.0 / half) as f32;
                self.offset[d] = (-1.0 - low / half) as f32;
                self.min[d] = low as f32;
                self.max[d] = (low + 2.0 * half) as f32;
            }
        }
        self
    }

    pub fn dim(&self) -> usize {
        self.scale.len()
    }

    fn tensors(&self, device: Device) -> (Tensor, Tensor) {
        (
            Tensor::from_slice(&self.scale).to_device(device),
            Tensor::from_slice(&self.offset).to_device(device),
        )
    }

    /// Normalises a tensor whose last dimension is this one.
    pub fn normalize(&self, x: &Tensor) -> Tensor {
        let (s, o) = self.tensors(x.device());
        x.to_kind(Kind::Float) * s + o
    }

    /// The inverse of [`Self::normalize`].
    pub fn unnormalize(&self, y: &Tensor) -> Tensor {
        let (s, o) = self.tensors(y.device());
        (y - o) / s
    }

    pub fn normalize_row(&self, x: &[f64]) -> Vec<f32> {
        x.iter()
            .zip(self.scale.iter().zip(&self.offset))
            .map(|(v, (s, o))| *v as f32 * s + o)
            .collect()
    }
}

/// What the network was trained on: robot state and action statistics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub state: MinMax,
    pub action: MinMax,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_the_range_to_minus_one_one_and_constants_to_zero() {
        let rows = [[0.0, 5.0, 1.0], [2.0, 5.0, 3.0], [1.0, 5.0, 2.0]];
        let m = MinMax::fit(rows.iter().map(|r| r.as_slice()));
        assert_eq!(m.normalize_row(&[0.0, 5.0, 1.0]), [-1.0, 0.0, -1.0]);
        assert_eq!(m.normalize_row(&[2.0, 5.0, 3.0]), [1.0, 0.0, 1.0]);
        let x = Tensor::from_slice(&[1.5f32, 5.0, 2.5]);
        let back = m.unnormalize(&m.normalize(&x));
        assert!(back.allclose(&x, 1e-6, 1e-6, false));

        // Pinned: the constant still maps to 0, and the extremes of [-1, 1] land within
        // 5e-5 of it; the other dimensions are unchanged.
        let p = m.clone().pinning_constants();
        assert_eq!(p.normalize_row(&[1.0, 5.0, 2.0]), [0.0, 0.0, 0.0]);
        let out = p.unnormalize(&Tensor::from_slice(&[1.0f32, -1.0, 1.0]));
        let out: Vec<f32> = Vec::try_from(out).unwrap();
        assert_eq!((out[0], out[2]), (2.0, 3.0));
        assert!((out[1] - 5.0).abs() <= 5.1e-5, "{}", out[1]);
    }
}
