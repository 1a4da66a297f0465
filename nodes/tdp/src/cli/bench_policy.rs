//! `tdp bench policy`: the policy's latency per chunk (the newest frame of each camera
//! encoded, the voxel trajectory encoded, DDIM sampling) and training samples/s, for
//! tch (ours: on the CPU with its CPU U-Net, then again with libtorch's) and the PyTorch
//! implementation of the same network (`tests/peers/tdp_torch.py`) with the same
//! weights, CPU and thread count.

use super::bench_all::{Figure, FiguresOut};
use super::stats::percentile;
use std::path::PathBuf;
use std::process::{Command, ExitCode};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};
use tdp_geometry::Cell;
use tdp_model::checkpoint::{save_json, save_weights};
use tdp_model::dataset::Batch;
use tdp_model::net::{parameter_count, TdpNet};
use tdp_model::normalizer::{MinMax, Normalizer};
use tdp_model::policy::{Camera, Denoiser, ObsFeatures, Policy};
use tdp_model::schedule::NoiseSchedule;
use tdp_model::train::{diffusion_loss, AdamW};
use tdp_model::TdpConfig;

#[derive(Debug, Args)]
pub struct PolicyBenchArgs {
    /// The config whose network is measured (default: the shipped config/tdp.yaml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Timed chunks per implementation (after the warm-up).
    #[arg(long, default_value_t = 50)]
    iterations: usize,
    /// Untimed chunks first.
    #[arg(long, default_value_t = 5)]
    warmup: usize,
    /// libtorch threads for both implementations, inference and training (default: the
    /// config's inference.threads and train.threads).
    #[arg(long)]
    threads: Option<usize>,
    /// Windows per training step for the samples/s figure.
    #[arg(long, default_value_t = 16)]
    train_batch: usize,
    /// Timed training steps (after one untimed).
    #[arg(long, default_value_t = 3)]
    train_steps: usize,
    /// Python with torch (default: $TDP_PYTHON, then python3).
    #[arg(long)]
    python: Option<PathBuf>,
    /// Only measure tch.
    #[arg(long)]
    no_python: bool,
    #[command(flatten)]
    out: FiguresOut,
}

struct Numbers {
    /// Medians of the parts (tch only): encoders + trajectory, sampling.
    parts_ms: Option<(f64, f64)>,
    p50_ms: f64,
    p99_ms: f64,
    mean_ms: f64,
    train_samples_per_s: f64,
}

pub fn run(a: PolicyBenchArgs) -> anyhow::Result<ExitCode> {
    let mut cfg = match &a.config {
        Some(p) => TdpConfig::load(p)?,
        None => TdpConfig::embedded(),
    };
    if let Some(t) = a.threads {
        cfg.inference.threads = t;
        cfg.train.threads = t;
    }
    cfg.validate()?;
    if a.iterations == 0 {
        bail!("--iterations must be at least 1");
    }
    let threads = cfg.inference.threads;
    tch::manual_seed(0);
    let vs = VarStore::new(Device::Cpu);
    let net = TdpNet::new(&vs.root(), &cfg);
    let params = parameter_count(&vs);
    let dir = tempfile::tempdir()?;
    save_weights(&vs, &dir.path().join("weights.safetensors"))?;
    let adim = cfg.action_dim() as usize;
    let lo = vec![-1.0; adim];
    let hi = vec![1.0; adim];
    let fit = MinMax::fit([lo.as_slice(), hi.as_slice()]);
    let normalizer = Normalizer {
        state: fit.clone(),
        action: fit,
    };
    save_json(&dir.path().join("normalizer.json"), &normalizer)?;

    println!(
        "policy: {} variant, {:.1} M parameters, down_dims {:?}, {} DDIM steps, T = {}, {}x{} crop, {} thread(s) (training: {}, batch {})",
        cfg.model.variant.as_str(),
        params as f64 / 1e6,
        cfg.model.unet.down_dims,
        cfg.diffusion.inference_steps,
        cfg.model.horizon,
        cfg.model.crop_px[0],
        cfg.model.crop_px[1],
        threads,
        cfg.train.threads,
        a.train_batch
    );
    let (ours, libtorch_unet) = bench_tch(&cfg, vs, net, normalizer, &a)?;
    let theirs = if a.no_python {
        None
    } else {
        let mut dims = cfg.dims_json();
        dims["iterations"] = a.iterations.into();
        dims["warmup"] = a.warmup.into();
        dims["train_batch"] = a.train_batch.into();
        dims["train_steps_timed"] = a.train_steps.into();
        dims["threads"] = threads.into();
        dims["train_threads"] = cfg.train.threads.into();
        std::fs::write(dir.path().join("dims.json"), dims.to_string())?;
        Some(bench_torch(&a, dir.path())?)
    };

    println!();
    println!(
        "{:<28} {:>9} {:>9} {:>9} {:>17}",
        "per chunk", "p50 ms", "p99 ms", "mean ms", "train samples/s"
    );
    let row = |name: &str, n: &Numbers| {
        let train = if n.train_samples_per_s.is_nan() {
            "-".to_string()
        } else {
            format!("{:.1}", n.train_samples_per_s)
        };
        println!(
            "{:<28} {:>9.1} {:>9.1} {:>9.1} {:>17}",
            name, n.p50_ms, n.p99_ms, n.mean_ms, train
        )
    };
    row("tch (tdp_model)", &ours);
    if let Some(l) = &libtorch_unet {
        row("  with libtorch's U-Net", l);
    }
    let which = a
        .config
        .as_deref()
        .map_or("config/tdp.yaml".to_string(), |p| p.display().to_string());
    let torch = "PyTorch eager, same network and weights";
    let figures = theirs.as_ref().map_or_else(Vec::new, |t| {
        let mut figures: Vec<Figure> = libtorch_unet
            .iter()
            .map(|l| {
                Figure::against(
                    format!("policy chunk p50, libtorch's U-Net [{which}]"),
                    "ms",
                    l.p50_ms,
                    t.p50_ms,
                    torch,
                    true,
                )
            })
            .collect();
        figures.extend([
            Figure::against(
                format!("policy chunk p50 [{which}]"),
                "ms",
                ours.p50_ms,
                t.p50_ms,
                torch,
                true,
            ),
            Figure::against(
                format!("policy chunk p99 [{which}]"),
                "ms",
                ours.p99_ms,
                t.p99_ms,
                torch,
                true,
            ),
            Figure::against(
                format!("policy training [{which}]"),
                "samples/s",
                ours.train_samples_per_s,
                t.train_samples_per_s,
                torch,
                false,
            ),
        ]);
        figures
    });
    a.out.write(&figures)?;
    if let Some(t) = &theirs {
        row("PyTorch (tdp_torch.py)", t);
        println!(
            "{:<28} {:>9.2} {:>9.2} {:>9.2} {:>17.2}",
            "ratio tch / PyTorch",
            ours.p50_ms / t.p50_ms,
            ours.p99_ms / t.p99_ms,
            ours.mean_ms / t.mean_ms,
            ours.train_samples_per_s / t.train_samples_per_s
        );
    }
    let sampler = match cfg.diffusion.sampler {
        tdp_model::config::Sampler::Ddim => "DDIM",
        tdp_model::config::Sampler::Ddpm => "DDPM",
    };
    let parts = |name: &str, n: &Numbers| {
        if let Some((enc, sample)) = n.parts_ms {
            println!(
                "{name} parts (medians): encoders + trajectory {enc:.1} ms, {} {sampler} steps {sample:.1} ms",
                cfg.diffusion.inference_steps,
            );
        }
    };
    parts("tch", &ours);
    if let Some(l) = &libtorch_unet {
        parts("tch with libtorch's U-Net", l);
    }
    println!(
        "\nbudget: p50 <= 100 ms {}, p99 <= 200 ms {}",
        if ours.p50_ms <= 100.0 {
            "met"
        } else {
            "MISSED"
        },
        if ours.p99_ms <= 200.0 {
            "met"
        } else {
            "MISSED"
        }
    );
    Ok(ExitCode::SUCCESS)
}

fn random_image(len: usize, seed: u64) -> Vec<u8> {
    // A cheap LCG: the content does not matter for timing, only that frames differ.
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
    (0..len)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 56) as u8
        })
        .collect()
}

/// Chunk times (ms, sorted): whole chunk, encoders + trajectory, sampling.
struct ChunkTimes {
    total: Vec<f64>,
    encoders: Vec<f64>,
    sampling: Vec<f64>,
}

fn time_chunks(
    policy: &mut Policy,
    cfg: &TdpConfig,
    a: &PolicyBenchArgs,
) -> anyhow::Result<ChunkTimes> {
    let img = cfg.dataset.policy_image;
    let (w, h) = (img.width_px, img.height_px);
    let path: Vec<Cell> = (0..6)
        .map(|k| Cell {
            i: 2,
            j: 3,
            k: 5 - k.min(5),
        })
        .collect();
    let state = vec![0.0; cfg.action_dim() as usize];
    let n = (w * h * 3) as usize;
    let mut previous: Option<ObsFeatures> = None;
    let mut t = ChunkTimes {
        total: Vec::with_capacity(a.iterations),
        encoders: Vec::with_capacity(a.iterations),
        sampling: Vec::with_capacity(a.iterations),
    };
    for i in 0..a.warmup + a.iterations {
        let (front, wrist) = (
            random_image(n, 2 * i as u64),
            random_image(n, 2 * i as u64 + 1),
        );
        let noise = policy.noise(i as i64);
        let t0 = Instant::now();
        // The newest frames; the older step's features come from the previous chunk.
        let newest = ObsFeatures {
            front: policy.encode_camera(Camera::Front, &front, w, h)?,
            wrist: policy.encode_camera(Camera::Wrist, &wrist, w, h)?,
        };
        policy.set_trajectory(&path)?;
        let older = previous.take().unwrap_or(ObsFeatures {
            front: newest.front.shallow_clone(),
            wrist: newest.wrist.shallow_clone(),
        });
        let obs = [older, newest];
        let encoded = t0.elapsed().as_secs_f64() * 1e3;
        let chunk = policy.sample(&obs, &[&state, &state], &noise)?;
        let elapsed = t0.elapsed().as_secs_f64() * 1e3;
        anyhow::ensure!(chunk.actions.len() == cfg.model.horizon, "chunk length");
        let [_, newest] = obs;
        previous = Some(newest);
        if i >= a.warmup {
            t.total.push(elapsed);
            t.encoders.push(encoded);
            t.sampling.push(elapsed - encoded);
        }
    }
    for v in [&mut t.total, &mut t.encoders, &mut t.sampling] {
        v.sort_by(f64::total_cmp);
    }
    Ok(t)
}

fn bench_tch(
    cfg: &TdpConfig,
    vs: VarStore,
    net: TdpNet,
    normalizer: Normalizer,
    a: &PolicyBenchArgs,
) -> anyhow::Result<(Numbers, Option<Numbers>)> {
    let mut policy = Policy::new(cfg.clone(), vs, net, normalizer)?;
    let chunks = time_chunks(&mut policy, cfg, a)?;
    // The same weights with libtorch's U-Net, where the CPU denoiser ran first.
    let libtorch = if policy.denoiser() == Denoiser::Cpu {
        policy.set_denoiser(Denoiser::Libtorch)?;
        let t = time_chunks(&mut policy, cfg, a)?;
        Some(Numbers {
            parts_ms: Some((percentile(&t.encoders, 0.5), percentile(&t.sampling, 0.5))),
            p50_ms: percentile(&t.total, 0.5),
            p99_ms: percentile(&t.total, 0.99),
            mean_ms: t.total.iter().sum::<f64>() / t.total.len() as f64,
            train_samples_per_s: f64::NAN,
        })
    } else {
        None
    };

    // Training: random batches of the configured shapes, AdamW, forward + backward.
    tch::set_num_threads(cfg.train.threads as i32);
    let train_vs = VarStore::new(Device::Cpu);
    let train_net = TdpNet::new(&train_vs.root(), cfg);
    let mut opt = AdamW::new(&train_vs, cfg.train.betas, cfg.train.weight_decay);
    let schedule = NoiseSchedule::squaredcos_cap_v2(cfg.diffusion.train_steps);
    let b = a.train_batch as i64;
    let (to, t, ad) = (
        cfg.model.n_obs_steps as i64,
        cfg.model.horizon as i64,
        cfg.action_dim(),
    );
    let [ch, cw] = cfg.model.crop_px;
    let [gm, gn, gk] = cfg.dataset.workspace.dims.map(i64::from);
    let opts = (Kind::Float, Device::Cpu);
    let batch = Batch {
        front: Tensor::rand([b, to, 3, ch, cw], opts) * 2.0 - 1.0,
        wrist: Tensor::rand([b, to, 3, ch, cw], opts) * 2.0 - 1.0,
        state: Tensor::rand([b, to, ad], opts) * 2.0 - 1.0,
        grid: Tensor::rand([b, 1, gm, gn, gk], opts),
        action: Tensor::rand([b, t, ad], opts) * 2.0 - 1.0,
    };
    let mut step_s = 0.0;
    for i in 0..=a.train_steps {
        let eps = Tensor::randn([b, t, ad], opts);
        let ts = Tensor::randint(
            cfg.diffusion.train_steps as i64,
            [b],
            (Kind::Int64, Device::Cpu),
        );
        let t0 = Instant::now();
        opt.zero_grad();
        diffusion_loss(&train_net, &schedule, &batch, &eps, &ts).backward();
        opt.step(1e-4);
        if i > 0 {
            step_s += t0.elapsed().as_secs_f64();
        }
    }
    let times = &chunks.total;
    let ours = Numbers {
        parts_ms: Some((
            percentile(&chunks.encoders, 0.5),
            percentile(&chunks.sampling, 0.5),
        )),
        p50_ms: percentile(times, 0.5),
        p99_ms: percentile(times, 0.99),
        mean_ms: times.iter().sum::<f64>() / times.len() as f64,
        train_samples_per_s: (b as f64 * a.train_steps as f64) / step_s.max(1e-9),
    };
    Ok((ours, libtorch))
}

fn bench_torch(a: &PolicyBenchArgs, dir: &std::path::Path) -> anyhow::Result<Numbers> {
    let python = a
        .python
        .clone()
        .or_else(|| std::env::var_os("TDP_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("python3"));
    let script = ["tests/peers/tdp_torch.py", "../../tests/peers/tdp_torch.py"]
        .into_iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .context("tests/peers/tdp_torch.py not found: run from the repository root")?;
    let out = Command::new(&python)
        .arg(&script)
        .arg("bench")
        .arg(dir)
        .output()
        .with_context(|| format!("running {}", python.display()))?;
    if !out.status.success() {
        bail!(
            "{} {} failed: {}",
            python.display(),
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .with_context(|| format!("reading {}'s output", script.display()))?;
    let f = |k: &str| {
        v[k].as_f64()
            .with_context(|| format!("no {k} in the PyTorch output: {v}"))
    };
    Ok(Numbers {
        parts_ms: None,
        p50_ms: f("p50_ms")?,
        p99_ms: f("p99_ms")?,
        mean_ms: f("mean_ms")?,
        train_samples_per_s: f("train_samples_per_s")?,
    })
}
