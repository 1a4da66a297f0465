//! Per-camera image encoder: ResNet-18 trunk (conv1 … layer4, no pooling or fc) with every
//! BatchNorm replaced by GroupNorm(channels/16 groups), then spatial-softmax keypoints
//! and Linear + ReLU. Parameter names follow torchvision (`conv1`, `bn1`, `layer1.0.conv1`,
//! `layer2.0.downsample.0`, …) so a state dict compares key by key.

use tch::nn;
use tch::{Kind, Tensor};

fn gn(p: nn::Path, c: i64) -> nn::GroupNorm {
    nn::group_norm(p, (c / 16).max(1), c, Default::default())
}

fn conv(p: nn::Path, i: i64, o: i64, k: i64, stride: i64, padding: i64) -> nn::Conv2D {
    nn::conv2d(
        p,
        i,
        o,
        k,
        nn::ConvConfig {
            stride,
            padding,
            bias: false,
            ..Default::default()
        },
    )
}

/// A bias-free Conv2d as im2col times the weight matrix, for inference at batch 1 on
/// small feature maps: at 3x3 with 512 channels libtorch's conv2d reaches ~9 GFLOP/s on
/// the 2-core CPU, the matrix product ~35 (4.7 ms → 1.2 ms per conv). A detached copy of
/// the loaded weights ([`ImageEncoder::use_matmul_convs`]).
#[derive(Debug)]
struct Conv2dMat {
    /// (C_in·k·k, C_out)
    weight: Tensor,
    kernel: i64,
    stride: i64,
    pad: i64,
}

impl Conv2dMat {
    fn of(conv: &nn::Conv2D, stride: i64, pad: i64) -> Self {
        let [cout, cin, k, _] = conv.ws.size()[..] else {
            panic!("conv2d weights are (out, in, k, k)")
        };
        Self {
            weight: conv
                .ws
                .detach()
                .reshape([cout, cin * k * k])
                .tr()
                .contiguous(),
            kernel: k,
            stride,
            pad,
        }
    }

    /// (1, C_in, H, W) → (1, C_out, H', W').
    fn forward(&self, x: &Tensor) -> Tensor {
        let (n, _, h, w) = x.size4().expect("(N, C, H, W)");
        let (k, s, p) = (self.kernel, self.stride, self.pad);
        let (ho, wo) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
        let cols = x.im2col([k, k], [1, 1], [p, p], [s, s]); // (N, C·k·k, H'·W')
        cols.transpose(1, 2)
            .matmul(&self.weight)
            .transpose(1, 2)
            .reshape([n, -1, ho, wo])
    }
}

fn apply_conv(x: &Tensor, conv: &nn::Conv2D, mat: &Option<Conv2dMat>) -> Tensor {
    match mat {
        Some(m) => m.forward(x),
        None => x.apply(conv),
    }
}

#[derive(Debug)]
struct BasicBlock {
    conv1: nn::Conv2D,
    bn1: nn::GroupNorm,
    conv2: nn::Conv2D,
    bn2: nn::GroupNorm,
    downsample: Option<(nn::Conv2D, nn::GroupNorm)>,
    stride: i64,
    /// conv1, conv2, downsample as matrix products (deployment, small maps).
    mats: [Option<Conv2dMat>; 3],
}

impl BasicBlock {
    fn new(p: nn::Path, i: i64, o: i64, stride: i64) -> Self {
        let downsample = (stride != 1 || i != o).then(|| {
            (
                conv(&p / "downsample" / 0, i, o, 1, stride, 0),
                gn(&p / "downsample" / 1, o),
            )
        });
        Self {
            conv1: conv(&p / "conv1", i, o, 3, stride, 1),
            bn1: gn(&p / "bn1", o),
            conv2: conv(&p / "conv2", o, o, 3, 1, 1),
            bn2: gn(&p / "bn2", o),
            downsample,
            stride,
            mats: [None, None, None],
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let h = apply_conv(x, &self.conv1, &self.mats[0])
            .apply(&self.bn1)
            .relu();
        let h = apply_conv(&h, &self.conv2, &self.mats[1]).apply(&self.bn2);
        let skip = match &self.downsample {
            Some((c, g)) => apply_conv(x, c, &self.mats[2]).apply(g),
            None => x.shallow_clone(),
        };
        (h + skip).relu()
    }

    fn use_matmul_convs(&mut self) {
        self.mats = [
            Some(Conv2dMat::of(&self.conv1, self.stride, 1)),
            Some(Conv2dMat::of(&self.conv2, 1, 1)),
            self.downsample
                .as_ref()
                .map(|(c, _)| Conv2dMat::of(c, self.stride, 0)),
        ];
    }
}

/// ResNet-18 + spatial softmax + Linear + ReLU for one camera.
#[derive(Debug)]
pub struct ImageEncoder {
    conv1: nn::Conv2D,
    bn1: nn::GroupNorm,
    layers: Vec<BasicBlock>,
    keypoints: nn::Conv2D,
    proj: nn::Linear,
}

impl ImageEncoder {
    /// `width` = stem channels (64 for the standard ResNet-18).
    pub fn new(p: nn::Path, width: i64, keypoints: i64, feature_dim: i64) -> Self {
        let b = &p / "backbone";
        let mut layers = Vec::new();
        let mut c_in = width;
        for (l, mult) in [1, 2, 4, 8].into_iter().enumerate() {
            let c = width * mult;
            let stride = if l == 0 { 1 } else { 2 };
            let lp = &b / format!("layer{}", l + 1);
            layers.push(BasicBlock::new(&lp / 0, c_in, c, stride));
            layers.push(BasicBlock::new(&lp / 1, c, c, 1));
            c_in = c;
        }
        Self {
            conv1: conv(&b / "conv1", 3, width, 7, 2, 3),
            bn1: gn(&b / "bn1", width),
            layers,
            keypoints: nn::conv2d(&p / "keypoints", c_in, keypoints, 1, Default::default()),
            proj: nn::linear(&p / "proj", 2 * keypoints, feature_dim, Default::default()),
        }
    }

    /// Runs layer3 and layer4 (the small feature maps, where libtorch's conv2d is slow at
    /// batch 1) as matrix products of copies of the current weights: for deployment,
    /// after the weights are loaded and frozen.
    pub fn use_matmul_convs(&mut self) {
        tch::no_grad(|| {
            for block in self.layers.iter_mut().skip(4) {
                block.use_matmul_convs();
            }
        });
    }

    /// Images (N, 3, H, W) with values in [-1, 1] → features (N, feature_dim).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = x.apply(&self.conv1).apply(&self.bn1).relu().max_pool2d(
            [3, 3],
            [2, 2],
            [1, 1],
            [1, 1],
            false,
        );
        for l in &self.layers {
            h = l.forward(&h);
        }
        spatial_softmax(&h.apply(&self.keypoints))
            .apply(&self.proj)
            .relu()
    }
}

/// Expected (x, y) of each channel's softmax over the pixels, on a [-1, 1] grid;
/// (N, K, H, W) → (N, 2K) as [x0, y0, x1, y1, …].
fn spatial_softmax(f: &Tensor) -> Tensor {
    let (n, k, h, w) = f.size4().expect("a 4-D feature map");
    let opts = (Kind::Float, f.device());
    let attention = f.reshape([n, k, h * w]).softmax(-1, Kind::Float);
    let xs = Tensor::linspace(-1.0, 1.0, w, opts).repeat([h]);
    let ys = Tensor::linspace(-1.0, 1.0, h, opts).repeat_interleave_self_int(w, 0, None);
    let ex = (&attention * xs).sum_dim_intlist(-1, false, Kind::Float);
    let ey = (&attention * ys).sum_dim_intlist(-1, false, Kind::Float);
    Tensor::stack(&[ex, ey], -1).reshape([n, 2 * k])
}
