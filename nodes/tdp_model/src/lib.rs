//! The Trajectory-conditioned Diffusion Policy network in tch.
//!
//! The network itself arrives with its own issue; for now this crate proves that the
//! libtorch install path (`launch_scripts/setup.sh` + `env.sh`) works from a fresh
//! machine: it links against libtorch 2.13.0 and runs tensor arithmetic.

use tch::{Device, Kind, Tensor};

/// The device to compute on: CUDA when asked for and available, otherwise CPU.
pub fn device(prefer_cuda: bool) -> Device {
    if prefer_cuda && tch::Cuda::is_available() {
        Device::Cuda(0)
    } else {
        Device::Cpu
    }
}

/// `a @ b` for row-major `f32` matrices, through libtorch.
pub fn matmul(a: &[f32], b: &[f32], rows: usize, inner: usize, cols: usize) -> Vec<f32> {
    let a = Tensor::from_slice(a).reshape([rows as i64, inner as i64]);
    let b = Tensor::from_slice(b).reshape([inner as i64, cols as i64]);
    let c = a.matmul(&b).to_kind(Kind::Float).flatten(0, -1);
    Vec::<f32>::try_from(&c).expect("a float tensor converts to Vec<f32>")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn libtorch_runs_arithmetic() {
        assert_eq!(tch::manual_seed(0), ());
        let c = matmul(&[1.0, 2.0, 3.0, 4.0], &[5.0, 6.0, 7.0, 8.0], 2, 2, 2);
        assert_eq!(c, [19.0, 22.0, 43.0, 50.0]);
        assert_eq!(device(false), Device::Cpu);
        let t = Tensor::randn([64, 64], (Kind::Float, Device::Cpu));
        let identity = Tensor::eye(64, (Kind::Float, Device::Cpu));
        assert!(t.matmul(&identity).allclose(&t, 1e-6, 1e-6, false));
    }
}
