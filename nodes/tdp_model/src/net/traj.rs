//! The voxel-trajectory encoder: the M x N x K grid of visiting orders scaled to [0, 1]
//! → Conv3d(3, stride 1) → ReLU → Conv3d(3, stride 2) → ReLU → Conv3d(3, stride 1) →
//! ReLU → flatten → Linear. Included once in the global condition.

use tch::nn;
use tch::Tensor;

#[derive(Debug)]
pub struct TrajectoryEncoder {
    convs: [nn::Conv3D; 3],
    proj: nn::Linear,
}

impl TrajectoryEncoder {
    pub fn new(p: nn::Path, dims: [u32; 3], channels: [i64; 3], feature_dim: i64) -> Self {
        let c = |name: &str, i: i64, o: i64, stride: i64| {
            nn::conv3d(
                &p / name,
                i,
                o,
                3,
                nn::ConvConfig {
                    stride,
                    padding: 1,
                    ..Default::default()
                },
            )
        };
        let halved: i64 = dims.iter().map(|d| i64::from(d.div_ceil(2))).product();
        Self {
            convs: [
                c("conv1", 1, channels[0], 1),
                c("conv2", channels[0], channels[1], 2),
                c("conv3", channels[1], channels[2], 1),
            ],
            proj: nn::linear(
                &p / "proj",
                channels[2] * halved,
                feature_dim,
                Default::default(),
            ),
        }
    }

    /// Grids (B, 1, M, N, K) → features (B, feature_dim).
    pub fn forward(&self, grid: &Tensor) -> Tensor {
        let mut h = grid.shallow_clone();
        for c in &self.convs {
            h = h.apply(c).relu();
        }
        h.flatten(1, -1).apply(&self.proj)
    }
}
