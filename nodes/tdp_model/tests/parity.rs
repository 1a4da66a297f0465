//! Parity with the PyTorch implementation in `tests/peers/tdp_torch.py`: the same
//! safetensors weights load strictly into it (same names and shapes), and for fixed
//! inputs and noise the noise prediction, a full DDIM chunk and the loss before and
//! after one AdamW step agree to 1e-4 (the chunk from the CPU denoiser, which must also
//! match libtorch's U-Net). Tiny config, both variants, a few seconds.

use std::path::{Path, PathBuf};
use std::process::Command;

use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};
use tdp_geometry::Cell;
use tdp_model::checkpoint::{load_weights, save_json, save_tensors, save_weights};
use tdp_model::dataset::{trajectory_grid, Batch};
use tdp_model::net::TdpNet;
use tdp_model::normalizer::{MinMax, Normalizer};
use tdp_model::policy::{Camera, Denoiser, ObsFeatures, Policy};
use tdp_model::schedule::NoiseSchedule;
use tdp_model::train::{diffusion_loss, AdamW};
use tdp_model::{TdpConfig, Variant};

fn tiny(variant: Variant) -> TdpConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tdp_tiny.yaml");
    let mut cfg = TdpConfig::load(&path).unwrap();
    cfg.model.variant = variant;
    cfg.validate().unwrap();
    cfg
}

fn python() -> PathBuf {
    let py = std::env::var("TDP_PYTHON")
        .expect("TDP_PYTHON is not set: `source launch_scripts/env.sh` (setup.sh makes the venv)");
    PathBuf::from(py)
}

/// Random but not default weights: GroupNorm scales and all biases perturbed too.
fn network(cfg: &TdpConfig, seed: i64) -> (VarStore, TdpNet) {
    tch::manual_seed(seed);
    let vs = VarStore::new(Device::Cpu);
    let net = TdpNet::new(&vs.root(), cfg);
    tch::no_grad(|| {
        for (_, mut v) in vs.variables() {
            let _ = v.g_add_(&(v.randn_like() * 0.05));
        }
    });
    (vs, net)
}

fn parity(variant: Variant) {
    let cfg = tiny(variant);
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (vs, net) = network(&cfg, 3);
    save_weights(&vs, &d.join("weights.safetensors")).unwrap();
    std::fs::write(d.join("dims.json"), cfg.dims_json().to_string()).unwrap();
    let a = cfg.action_dim();
    let to = cfg.model.n_obs_steps as i64;
    let t_h = cfg.model.horizon as i64;
    tch::manual_seed(11);
    let rows: Vec<Vec<f64>> = (0..20)
        .map(|i| (0..a).map(|j| (i as f64 * 0.1 + j as f64).sin()).collect())
        .collect();
    let fit = MinMax::fit(rows.iter().map(Vec::as_slice));
    let normalizer = Normalizer {
        state: fit.clone(),
        action: fit,
    };
    save_json(&d.join("normalizer.json"), &normalizer).unwrap();

    // A batch for the noise prediction and the loss.
    let b = 3;
    let [ch, cw] = cfg.model.crop_px;
    let opts = (Kind::Float, Device::Cpu);
    let img = || Tensor::rand([b, to, 3, ch, cw], opts) * 2.0 - 1.0;
    let grid = cfg.dataset.validate().unwrap();
    let path = [(0, 0, 5), (1, 1, 4), (2, 2, 3), (2, 3, 2)].map(|(i, j, k)| Cell { i, j, k });
    let g1 = Tensor::from_slice(&trajectory_grid(&grid, &path)).reshape([1, 1, 6, 6, 6]);
    let batch = Batch {
        front: img(),
        wrist: img(),
        state: Tensor::rand([b, to, a], opts) * 2.0 - 1.0,
        grid: g1.repeat([b, 1, 1, 1, 1]),
        action: Tensor::rand([b, t_h, a], opts) * 2.0 - 1.0,
    };
    let eps = Tensor::randn([b, t_h, a], opts);
    let t = Tensor::from_slice(&[3i64, 47, 99]);
    let schedule = NoiseSchedule::squaredcos_cap_v2(cfg.diffusion.train_steps);
    let noisy = schedule.add_noise(&batch.action, &eps, &t);
    let grid_in = net.trajectory.as_ref().map(|_| &batch.grid);
    let eps_pred = tch::no_grad(|| {
        net.predict_noise(
            [&batch.front, &batch.wrist],
            &batch.state,
            grid_in,
            &noisy,
            &t,
        )
    });

    // A chunk through the policy's path: u8 frames, cached features, split FiLM, DDIM.
    let (h, w) = (
        cfg.dataset.policy_image.height_px,
        cfg.dataset.policy_image.width_px,
    );
    let frames = |n: i64| {
        Tensor::randint(
            256,
            [n, i64::from(h), i64::from(w), 3],
            (Kind::Uint8, Device::Cpu),
        )
    };
    let (front_u8, wrist_u8) = (frames(to), frames(to));
    let states: Vec<Vec<f64>> = vec![rows[3].clone(), rows[4].clone()];
    let noise = Tensor::randn([1, t_h, a], opts);
    let mut policy = Policy::new(cfg.clone(), vs, net, normalizer).unwrap();
    policy.set_trajectory(&path).unwrap();
    let bytes = |x: &Tensor| Vec::<u8>::try_from(x.flatten(0, -1)).unwrap();
    let obs: Vec<ObsFeatures> = (0..to)
        .map(|i| ObsFeatures {
            front: policy
                .encode_camera(Camera::Front, &bytes(&front_u8.get(i)), w, h)
                .unwrap(),
            wrist: policy
                .encode_camera(Camera::Wrist, &bytes(&wrist_u8.get(i)), w, h)
                .unwrap(),
        })
        .collect();
    let refs: Vec<&[f64]> = states.iter().map(Vec::as_slice).collect();
    assert_eq!(policy.denoiser(), Denoiser::Cpu, "the default on the CPU");
    let chunk = policy.sample(&obs, &refs, &noise).unwrap();
    assert_eq!(chunk.actions.len(), cfg.model.horizon);
    // libtorch's U-Net gives the same chunk (PyTorch checks the CPU one below).
    policy.set_denoiser(Denoiser::Libtorch).unwrap();
    let libtorch = policy.sample(&obs, &refs, &noise).unwrap();
    for (r, (c, l)) in chunk.actions.iter().zip(&libtorch.actions).enumerate() {
        for (j, (c, l)) in c.iter().zip(l).enumerate() {
            assert!(
                (c - l).abs() < 1e-4,
                "row {r} column {j}: CPU {c}, libtorch {l}"
            );
        }
    }
    let flat: Vec<f64> = chunk.actions.concat();
    let ddim_actions = Tensor::from_slice(&flat).reshape([1, t_h, a]);

    // One training step on a fresh copy of the weights.
    let mut vs2 = VarStore::new(Device::Cpu);
    let net2 = TdpNet::new(&vs2.root(), &cfg);
    load_weights(&mut vs2, &d.join("weights.safetensors")).unwrap();
    let mut opt = AdamW::new(&vs2, cfg.train.betas, cfg.train.weight_decay);
    opt.zero_grad();
    let loss0 = diffusion_loss(&net2, &schedule, &batch, &eps, &t);
    loss0.backward();
    opt.step(cfg.train.lr);
    let loss1 = tch::no_grad(|| diffusion_loss(&net2, &schedule, &batch, &eps, &t));

    let st: Vec<f64> = states.concat();
    let inputs = vec![
        ("batch.front".into(), batch.front.shallow_clone()),
        ("batch.wrist".into(), batch.wrist.shallow_clone()),
        ("batch.state".into(), batch.state.shallow_clone()),
        ("batch.grid".into(), batch.grid.shallow_clone()),
        ("batch.action".into(), batch.action.shallow_clone()),
        ("batch.eps".into(), eps),
        ("batch.t".into(), t),
        ("batch.noisy".into(), noisy),
        ("front_u8".into(), front_u8),
        ("wrist_u8".into(), wrist_u8),
        ("states".into(), Tensor::from_slice(&st).reshape([to, a])),
        ("grid".into(), g1),
        ("noise".into(), noise),
    ];
    save_tensors(&inputs, &d.join("inputs.safetensors")).unwrap();
    let outputs = vec![
        ("eps_pred".into(), eps_pred),
        ("ddim_actions".into(), ddim_actions),
        ("loss0".into(), loss0.detach().reshape([1])),
        ("loss1".into(), loss1.reshape([1])),
    ];
    save_tensors(&outputs, &d.join("rust.safetensors")).unwrap();

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/peers/tdp_torch.py");
    let out = Command::new(python())
        .arg(&script)
        .arg("parity")
        .arg(d)
        .output()
        .expect("running the PyTorch reference");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{variant:?}: {stdout}{stderr}");
    assert!(
        out.status.success(),
        "PyTorch parity failed: {stdout} {stderr}"
    );
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    for key in [
        "noise_prediction",
        "ddim_actions",
        "loss_before_step",
        "loss_after_step",
    ] {
        assert!(report[key].as_f64().unwrap() <= 1e-4, "{key}: {report}");
    }
    // The step did something: the loss moved.
    let (l0, l1) = (
        report["torch_loss_before_step"].as_f64().unwrap(),
        report["torch_loss_after_step"].as_f64().unwrap(),
    );
    assert!((l0 - l1).abs() > 1e-6, "{l0} vs {l1}");
}

#[test]
fn tdp_matches_pytorch() {
    parity(Variant::Tdp);
}

#[test]
fn dp_matches_pytorch() {
    parity(Variant::Dp);
}
