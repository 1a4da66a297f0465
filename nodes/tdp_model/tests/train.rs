//! End to end on synthetic demonstration bags, tiny config: dataset (and its cache),
//! training with a falling loss, resuming, the EMA checkpoint loading in the policy's
//! code path, and checkpoints of another variant or size refused by name.

use std::path::Path;

use tch::Device;
use tdp_demo::synthetic::{write_demo_bag, SyntheticDemo};
use tdp_model::checkpoint::{load_weights, CheckpointError, RunDir};
use tdp_model::dataset::{fit_normalizer, windows, Batcher, Crop, Dataset};
use tdp_model::policy::{Camera, Chunk, Denoiser, ObsFeatures, Policy};
use tdp_model::train::{train, Event, Length, TrainError};
use tdp_model::{TdpConfig, Variant};

fn tiny_text() -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tdp_tiny.yaml");
    std::fs::read_to_string(path).unwrap()
}

/// The episode's first two frames encoded by the policy (32x32, the tiny config's size).
fn first_two_observations(
    policy: &Policy,
    ep: &tdp_model::dataset::EpisodeData,
) -> Vec<ObsFeatures> {
    (0..2)
        .map(|i| ObsFeatures {
            front: policy
                .encode_camera(Camera::Front, &ep.front[i], 32, 32)
                .unwrap(),
            wrist: policy
                .encode_camera(Camera::Wrist, &ep.wrist[i], 32, 32)
                .unwrap(),
        })
        .collect()
}

/// One 3 s pick-and-place bag per yaw offset, `episode_0000`, `episode_0001`, ...
fn write_pick_and_place_demos(dir: &Path, yaws_rad: &[f64]) {
    for (i, yaw) in yaws_rad.iter().enumerate() {
        let demo = SyntheticDemo {
            duration_s: 3.0,
            close_at_s: Some(0.8),
            open_at_s: Some(1.9),
            yaw_offset_rad: *yaw,
            ..Default::default()
        };
        write_demo_bag(&dir.join(format!("episode_{i:04}")), &demo).unwrap();
    }
}

#[test]
fn train_resume_deploy_and_refuse_mismatches() {
    // A snapshot every 20 steps: one at step 20 of the 30, none in the resume to 33.
    let text = tiny_text().replace(
        "  checkpoint_every_steps: 10\n",
        "  checkpoint_every_steps: 10\n  snapshot_every_steps: 20\n",
    );
    let cfg = TdpConfig::parse(&text, "tdp_tiny.yaml").unwrap();
    cfg.validate().unwrap();
    let data = tempfile::tempdir().unwrap();
    write_pick_and_place_demos(data.path(), &[0.0, 0.1, -0.1]);
    // A bad one is skipped with its reason, not fatal.
    let never = SyntheticDemo {
        close_at_s: None,
        open_at_s: None,
        duration_s: 2.0,
        ..Default::default()
    };
    write_demo_bag(&data.path().join("episode_0003"), &never).unwrap();

    let ds = Dataset::load(data.path(), &cfg.dataset).unwrap();
    assert_eq!(ds.episodes.len(), 3);
    assert_eq!(ds.cached, 0);
    assert_eq!(ds.skipped.len(), 1);
    assert_eq!(ds.skipped[0].reason, "gripper_never_closes");
    assert_eq!(ds.episodes[0].front[0].len(), 32 * 32 * 3);
    let again = Dataset::load(data.path(), &cfg.dataset).unwrap();
    assert_eq!(again.cached, 3, "the second load reads the cache");
    assert_eq!(again.episodes, ds.episodes);
    assert!(!windows(&ds, &[0, 1], &cfg).is_empty());

    let run_dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(run_dir.path().join("run"));
    let mut losses = Vec::new();
    let mut vals = 0;
    let mut snapshots = Vec::new();
    let summary = train(
        &cfg,
        &text,
        &ds,
        &run,
        Length::Steps(30),
        Device::Cpu,
        &mut |e| match e {
            Event::Step { loss, .. } => losses.push(*loss),
            Event::Validation { .. } => vals += 1,
            Event::Snapshot { step, dir } => snapshots.push((*step, dir.clone())),
            _ => {}
        },
    )
    .unwrap();
    assert_eq!(summary.steps, 30);
    assert_eq!(snapshots, [(20, run.snapshot(20).root)]);
    assert_eq!(losses.len(), 30);
    assert_eq!(vals, 3, "validation every 10 steps on the held-out episode");
    let first: f64 = losses[..8].iter().sum::<f64>() / 8.0;
    let last: f64 = losses[22..].iter().sum::<f64>() / 8.0;
    eprintln!("loss {first:.3} -> {last:.3}");
    assert!(last < 0.8 * first, "loss falls: {first:.3} -> {last:.3}");
    for f in [
        run.model(),
        run.ema(),
        run.optimizer(),
        run.normalizer(),
        run.config(),
        run.loss_png(),
    ] {
        assert!(f.exists(), "{}", f.display());
    }

    // Resume: continues from step 30, not from scratch.
    let mut start = None;
    train(
        &cfg,
        &text,
        &ds,
        &run,
        Length::Steps(33),
        Device::Cpu,
        &mut |e| {
            if let Event::Start { start_step, .. } = e {
                start = Some(*start_step);
            }
        },
    )
    .unwrap();
    assert_eq!(start, Some(30));
    let kept: Vec<_> = std::fs::read_dir(run.root.join("snapshots"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(
        kept,
        ["step_000020"],
        "no snapshot at 33: not a multiple of 20"
    );

    // Resuming on other demos is refused: the same bag names, recorded differently.
    let other = tempfile::tempdir().unwrap();
    write_pick_and_place_demos(other.path(), &[0.0, 0.2, -0.1]);
    let other_ds = Dataset::load(other.path(), &cfg.dataset).unwrap();
    let err = train(
        &cfg,
        &text,
        &other_ds,
        &run,
        Length::Steps(40),
        Device::Cpu,
        &mut |_| {},
    )
    .unwrap_err();
    assert!(matches!(err, TrainError::OtherDemos { .. }), "{err}");
    let message = err.to_string();
    assert!(message.contains("trained on other demos"), "{message}");
    assert!(message.contains("differ in content"), "{message}");
    let info: tdp_model::checkpoint::RunInfo =
        serde_json::from_slice(&std::fs::read(run.info()).unwrap()).unwrap();
    assert_eq!(info.step, 33, "the refused resume trained nothing");

    // Resuming a run whose paths an older decoding made is refused, as is one from before
    // the decoding was recorded: the same bags would give it other voxel paths.
    let recorded: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.info()).unwrap()).unwrap();
    assert_eq!(
        recorded["decoding_version"],
        tdp_model::dataset::DECODING_VERSION
    );
    let older_version = tdp_model::dataset::DECODING_VERSION - 1;
    for (older, names) in [
        (
            serde_json::json!(older_version),
            format!("decoded by version {older_version}"),
        ),
        (
            serde_json::Value::Null,
            "from before the version was recorded".into(),
        ),
    ] {
        let mut edited = recorded.clone();
        match older {
            serde_json::Value::Null => edited.as_object_mut().unwrap().remove("decoding_version"),
            v => edited
                .as_object_mut()
                .unwrap()
                .insert("decoding_version".into(), v),
        };
        std::fs::write(run.info(), serde_json::to_vec(&edited).unwrap()).unwrap();
        let err = train(
            &cfg,
            &text,
            &ds,
            &run,
            Length::Steps(40),
            Device::Cpu,
            &mut |_| {},
        )
        .unwrap_err();
        assert!(matches!(err, TrainError::OtherDecoding { .. }), "{err}");
        let message = err.to_string();
        assert!(message.contains(&names), "{message}");
        assert!(
            message.contains("train into a new run directory"),
            "{message}"
        );
    }
    std::fs::write(run.info(), serde_json::to_vec(&recorded).unwrap()).unwrap();

    // The EMA checkpoint in the policy's code path.
    let mut policy = Policy::load(&run.root, Device::Cpu).unwrap();
    assert!(policy.needs_trajectory());
    let ep = &ds.episodes[0];
    policy.set_trajectory(&ep.subtasks[0].voxels).unwrap();
    let obs = first_two_observations(&policy, ep);
    let states = [ep.states[0].as_slice(), ep.states[1].as_slice()];
    let noise = policy.noise(0);
    let chunk = policy.sample(&obs, &states, &noise).unwrap();
    assert_eq!(chunk.actions.len(), 12);
    assert_eq!((chunk.first_executed, chunk.n_executed), (1, 8));
    assert!(chunk.actions.iter().flatten().all(|v| v.is_finite()));
    // The same weights sampled with DDPM (all 100 steps).
    let (mut ddpm_cfg, _) = run.load_config().unwrap();
    ddpm_cfg.diffusion.sampler = tdp_model::config::Sampler::Ddpm;
    let mut vs = tch::nn::VarStore::new(Device::Cpu);
    let net = tdp_model::net::TdpNet::new(&vs.root(), &ddpm_cfg);
    load_weights(&mut vs, &run.ema()).unwrap();
    let mut ddpm = Policy::new(ddpm_cfg, vs, net, run.load_normalizer().unwrap()).unwrap();
    ddpm.set_trajectory(&ep.subtasks[0].voxels).unwrap();
    let chunk = ddpm.sample(&obs, &states, &noise).unwrap();
    assert!(chunk.actions.iter().flatten().all(|v| v.is_finite()));

    // Inpainting the current state: with the arm 0.3 rad from where the demo had it, the
    // chunk's first executed row holds the measured arm joints (not the gripper), with
    // either denoiser and with DDPM; without it, the network's row is elsewhere.
    let mut moved = ep.states[1].clone();
    moved[1] += 0.3;
    let moved_states = [ep.states[0].as_slice(), moved.as_slice()];
    let arm = moved.len() - 1;
    let gap = |chunk: &Chunk| {
        let row = &chunk.actions[chunk.first_executed];
        (0..arm)
            .map(|j| (row[j] - moved[j]).abs())
            .fold(0.0, f64::max)
    };
    let free = policy.sample(&obs, &moved_states, &noise).unwrap();
    assert!(gap(&free) > 0.05, "{}", gap(&free));
    policy.cfg.inference.inpaint_current_state = true;
    ddpm.cfg.inference.inpaint_current_state = true;
    for denoiser in [Denoiser::Cpu, Denoiser::Libtorch] {
        policy.set_denoiser(denoiser).unwrap();
        let held = policy.sample(&obs, &moved_states, &noise).unwrap();
        assert!(gap(&held) < 1e-4, "{denoiser:?}: {}", gap(&held));
        assert_ne!(held.actions[0], free.actions[0], "{denoiser:?}");
    }
    let held = ddpm.sample(&obs, &moved_states, &noise).unwrap();
    assert!(gap(&held) < 1e-4, "ddpm: {}", gap(&held));
    policy.cfg.inference.inpaint_current_state = false;
    policy.set_denoiser(Denoiser::Cpu).unwrap();
    // The snapshot is a run of its own, at its step, with other weights than the end's.
    let snap = run.snapshot(20);
    let snap_info: tdp_model::checkpoint::RunInfo =
        serde_json::from_slice(&std::fs::read(snap.info()).unwrap()).unwrap();
    assert_eq!(snap_info.step, 20);
    assert_eq!(snap_info.history.val.last().map(|v| v.0), Some(20));
    assert!(
        !snap.model().exists(),
        "a snapshot is deployable, not resumable"
    );
    let mut early = Policy::load(&snap.root, Device::Cpu).unwrap();
    early.set_trajectory(&ep.subtasks[0].voxels).unwrap();
    let early_obs = first_two_observations(&early, ep);
    let early_chunk = early.sample(&early_obs, &states, &noise).unwrap();
    let end_chunk = policy.sample(&obs, &states, &noise).unwrap();
    assert_ne!(early_chunk.actions, end_chunk.actions);
    let wrong = policy.encode_camera(Camera::Front, &ep.front[0], 16, 16);
    assert!(wrong.unwrap_err().to_string().contains("trained on 32x32"));

    // Another variant into the same run is refused, naming the setting.
    let mut dp = cfg.clone();
    dp.model.variant = Variant::Dp;
    let err = train(
        &dp,
        &text,
        &ds,
        &run,
        Length::Steps(50),
        Device::Cpu,
        &mut |_| {},
    )
    .unwrap_err();
    assert!(
        matches!(&err, TrainError::Checkpoint(CheckpointError::Mismatch { key, .. }) if key == "model.variant"),
        "{err}"
    );
    assert!(err.to_string().contains("model.variant = tdp"), "{err}");
    let mut bigger = cfg.clone();
    bigger.model.unet.down_dims = vec![16, 32, 128];
    let err = train(
        &bigger,
        &text,
        &ds,
        &run,
        Length::Steps(50),
        Device::Cpu,
        &mut |_| {},
    )
    .unwrap_err();
    assert!(err.to_string().contains("model.unet"), "{err}");

    // The weights themselves load strictly: a DP network lacks the trajectory encoder.
    let mut vs = tch::nn::VarStore::new(Device::Cpu);
    let _net = tdp_model::net::TdpNet::new(&vs.root(), &dp);
    let err = load_weights(&mut vs, &run.ema()).unwrap_err();
    assert!(
        err.to_string().contains("unexpected: traj_encoder."),
        "{err}"
    );
}

#[test]
fn training_refuses_zero_usable_episodes() {
    let text = tiny_text();
    let cfg = TdpConfig::parse(&text, "tdp_tiny.yaml").unwrap();
    let data = tempfile::tempdir().unwrap();
    let short = SyntheticDemo {
        duration_s: 0.5,
        ..Default::default()
    };
    write_demo_bag(&data.path().join("episode_0000"), &short).unwrap();
    let ds = Dataset::load(data.path(), &cfg.dataset).unwrap();
    assert_eq!(ds.skipped[0].reason, "too_short");
    let run = RunDir::new(data.path().join("run"));
    let err = train(
        &cfg,
        &text,
        &ds,
        &run,
        Length::Steps(1),
        Device::Cpu,
        &mut |_| {},
    )
    .unwrap_err();
    assert!(err.to_string().contains("no usable episodes"), "{err}");
}

#[test]
fn the_shipped_config_is_valid_and_matches_the_dataset_defaults() {
    let cfg = TdpConfig::embedded();
    cfg.validate().unwrap();
    assert_eq!(cfg.dataset, tdp_demo::DemoConfig::default());
    assert_eq!(cfg.model.horizon, 12);
    assert_eq!(cfg.model.unet.down_dims, [64, 128, 256]);
    let bad = tiny_text().replace("horizon: 12", "horizon: 10");
    let err = TdpConfig::parse(&bad, "t").unwrap().validate().unwrap_err();
    assert!(err.to_string().contains("model.horizon"), "{err}");
    let unknown = tiny_text().replace("  horizon: 12", "  horizon: 12\n  horizn: 3");
    let err = TdpConfig::parse(&unknown, "t").unwrap_err();
    assert!(err.to_string().contains("horizn"), "{err}");
}

#[test]
fn relative_actions_are_offsets_from_the_current_state_and_deploy_absolute() {
    let text = tiny_text().replace(
        "  n_action_steps: 8",
        "  n_action_steps: 8\n  actions: relative",
    );
    let cfg = TdpConfig::parse(&text, "tdp_tiny.yaml (relative)").unwrap();
    cfg.validate().unwrap();
    let data = tempfile::tempdir().unwrap();
    for (i, yaw) in [0.0, 0.2].iter().enumerate() {
        // Sub-tasks long enough for windows wholly inside them (T = 12 at 10 Hz).
        let demo = SyntheticDemo {
            duration_s: 6.0,
            close_at_s: Some(2.5),
            open_at_s: Some(4.5),
            yaw_offset_rad: *yaw,
            ..Default::default()
        };
        write_demo_bag(&data.path().join(format!("episode_{i:04}")), &demo).unwrap();
    }
    let ds = Dataset::load(data.path(), &cfg.dataset).unwrap();
    let normalizer = fit_normalizer(&ds, &[0, 1], &cfg);
    let grid = cfg.dataset.validate().unwrap();
    let mut batcher = Batcher::new(&ds, &cfg, &normalizer, grid);
    // Windows wholly inside their sub-task, where the target of row k is simply the
    // state k + 1 samples after the window's first observation.
    let inside: Vec<_> = windows(&ds, &[0, 1], &cfg)
        .into_iter()
        .filter(|w| {
            let st = &ds.episodes[w.episode].subtasks[w.subtask];
            w.start >= 0 && w.start + 13 < (st.end - st.start) as i64
        })
        .collect();
    assert!(inside.len() > 4, "{} interior windows", inside.len());
    let mut rng: rand::rngs::StdRng = rand::SeedableRng::seed_from_u64(0);
    let batch = batcher.batch(&inside, Crop::Centre, &mut rng, Device::Cpu);
    let rows = normalizer.action.unnormalize(&batch.action);
    let rows: Vec<f64> = Vec::try_from(rows.to_kind(tch::Kind::Double).flatten(0, -1)).unwrap();
    let a = cfg.action_dim() as usize;
    let mut largest = 0.0f64;
    for (b, w) in inside.iter().enumerate() {
        let ep = &ds.episodes[w.episode];
        let first = ep.subtasks[w.subtask].start + w.start as usize;
        let current = &ep.states[first + 1];
        for k in 0..12 {
            let target = &ep.states[first + k + 1];
            for j in 0..a {
                let offset = rows[(b * 12 + k) * a + j];
                assert!(
                    (offset - (target[j] - current[j])).abs() < 1e-5,
                    "window {w:?} row {k} joint {j}: {offset} vs {}",
                    target[j] - current[j]
                );
                largest = largest.max(offset.abs());
            }
        }
    }
    assert!(largest > 1e-3, "the windows move: largest offset {largest}");

    // Trained briefly and deployed: every row handed out is the current state plus an
    // offset inside the range the training windows held (x0 is clipped to [-1, 1]).
    let run_dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(run_dir.path().join("run"));
    train(
        &cfg,
        &text,
        &ds,
        &run,
        Length::Steps(4),
        Device::Cpu,
        &mut |_| {},
    )
    .unwrap();
    let mut policy = Policy::load(&run.root, Device::Cpu).unwrap();
    let ep = &ds.episodes[1];
    policy.set_trajectory(&ep.subtasks[0].voxels).unwrap();
    let obs = first_two_observations(&policy, ep);
    // A state the demos never held: relative rows follow it.
    let current: Vec<f64> = ep.states[1].iter().map(|v| v + 0.3).collect();
    let states = [ep.states[0].as_slice(), current.as_slice()];
    let chunk = policy.sample(&obs, &states, &policy.noise(0)).unwrap();
    let range = &policy.normalizer().action;
    for row in &chunk.actions {
        for j in 0..a {
            let offset = row[j] - current[j];
            let (lo, hi) = (f64::from(range.min[j]), f64::from(range.max[j]));
            assert!(
                offset >= lo - 1e-4 && offset <= hi + 1e-4,
                "joint {j}: offset {offset} outside [{lo}, {hi}]"
            );
        }
    }
    // A hold run cannot be relative: it would hold any state, not the one asked for.
    let err = tdp_model::checkpoint::write_hold_run(
        &RunDir::new(run_dir.path().join("hold")),
        &text,
        &current,
        0,
    )
    .unwrap_err();
    assert!(err.to_string().contains("model.actions: absolute"), "{err}");
}

#[test]
fn image_augmentation_reaches_training_batches_only_with_one_lighting_per_window() {
    let data = tempfile::tempdir().unwrap();
    write_demo_bag(
        &data.path().join("episode_0000"),
        &SyntheticDemo {
            duration_s: 6.0,
            close_at_s: Some(2.5),
            open_at_s: Some(4.5),
            ..Default::default()
        },
    )
    .unwrap();
    let clean = TdpConfig::parse(&tiny_text(), "tdp_tiny.yaml").unwrap();
    let jittered_text = tiny_text().replace(
        "  color_jitter_contrast: 0.0",
        "  color_jitter_contrast: 0.9",
    );
    let jittered = TdpConfig::parse(&jittered_text, "tdp_tiny.yaml (contrast jitter)").unwrap();
    jittered.validate().unwrap();
    assert_eq!(jittered.train.color_jitter_contrast, 0.9);
    let ds = Dataset::load(data.path(), &clean.dataset).unwrap();
    let normalizer = fit_normalizer(&ds, &[0], &clean);
    let grid = clean.dataset.validate().unwrap();
    let ws = windows(&ds, &[0], &clean);
    let batch = |cfg: &TdpConfig, crop| {
        let mut rng: rand::rngs::StdRng = rand::SeedableRng::seed_from_u64(3);
        Batcher::new(&ds, cfg, &normalizer, grid.clone()).batch(&ws, crop, &mut rng, Device::Cpu)
    };
    // Validation and inference images are never augmented.
    let (a, b) = (batch(&clean, Crop::Centre), batch(&jittered, Crop::Centre));
    assert!(a.front.equal(&b.front) && a.wrist.equal(&b.wrist));

    // Per image spread [B, To]; with contrast jitter it varies from window to window, but
    // both observation steps of a window share it.
    let spread = |t: &tch::Tensor| t.flatten(2, -1).std_dim(-1, true, false);
    let ratio_spread = |s: &tch::Tensor| {
        let across = s.select(1, 1).std(true).double_value(&[]) / s.mean(None).double_value(&[]);
        let within = (s.select(1, 0) - s.select(1, 1))
            .abs()
            .mean(None)
            .double_value(&[])
            / s.mean(None).double_value(&[]);
        (across, within)
    };
    let (plain, _) = ratio_spread(&spread(&batch(&clean, Crop::Random).front));
    let (across, within) = ratio_spread(&spread(&batch(&jittered, Crop::Random).front));
    assert!(
        across > 0.15 && across > 3.0 * plain,
        "contrast varies across windows: {across:.3} against {plain:.3} without jitter"
    );
    assert!(
        within < 0.3 * across,
        "one lighting per window: steps differ by {within:.3}, windows by {across:.3}"
    );
}

/// One synthetic 6 s demonstration (a grasp and a release), in a folder of its own.
fn six_second_demo() -> tempfile::TempDir {
    let data = tempfile::tempdir().unwrap();
    write_demo_bag(
        &data.path().join("episode_0000"),
        &SyntheticDemo {
            duration_s: 6.0,
            ..Default::default()
        },
    )
    .unwrap();
    data
}

#[test]
fn image_noise_reaches_the_share_of_windows_its_probability_says() {
    let data = six_second_demo();
    let config = |max_sigma: &str, probability: &str| {
        let text = tiny_text()
            .replace(
                "  image_noise_max_sigma: 0.0",
                &format!("  image_noise_max_sigma: {max_sigma}"),
            )
            .replace(
                "  image_noise_probability: 1.0",
                &format!("  image_noise_probability: {probability}"),
            );
        let cfg = TdpConfig::parse(&text, "tdp_tiny.yaml (noise)").unwrap();
        cfg.validate().unwrap();
        cfg
    };
    let clean = config("0.0", "1.0");
    let ds = Dataset::load(data.path(), &clean.dataset).unwrap();
    let normalizer = fit_normalizer(&ds, &[0], &clean);
    let grid = clean.dataset.validate().unwrap();
    let ws = windows(&ds, &[0], &clean);
    // Per window: the front image's mean step between horizontal neighbours, which noise
    // raises and a rendered scene keeps small.
    let roughness = |cfg: &TdpConfig| -> Vec<f64> {
        let mut rng: rand::rngs::StdRng = rand::SeedableRng::seed_from_u64(5);
        let b = Batcher::new(&ds, cfg, &normalizer, grid.clone()).batch(
            &ws,
            Crop::Random,
            &mut rng,
            Device::Cpu,
        );
        let f = b.front.select(1, 0);
        let w = f.size()[3];
        let step = (f.narrow(3, 1, w - 1) - f.narrow(3, 0, w - 1)).abs();
        Vec::<f64>::try_from(step.flatten(1, -1).mean_dim(-1, false, tch::Kind::Double)).unwrap()
    };
    let smooth = roughness(&clean).into_iter().fold(0.0, f64::max);
    let noisy_share = |cfg: &TdpConfig| {
        let r = roughness(cfg);
        r.iter().filter(|&&x| x > 1.5 * smooth + 1e-3).count() as f64 / r.len() as f64
    };
    let all = noisy_share(&config("0.5", "1.0"));
    let some = noisy_share(&config("0.5", "0.3"));
    let none = noisy_share(&config("0.5", "0.0"));
    assert!(ws.len() >= 30, "{} windows", ws.len());
    assert!(all > 0.85, "probability 1: {all:.2} of the windows noisy");
    assert!(
        (0.1..0.5).contains(&some),
        "probability 0.3: {some:.2} of the windows noisy"
    );
    assert_eq!(none, 0.0, "probability 0: {none:.2} of the windows noisy");
    let invalid = tiny_text().replace(
        "  image_noise_probability: 1.0",
        "  image_noise_probability: 1.5",
    );
    let err = TdpConfig::parse(&invalid, "x")
        .unwrap()
        .validate()
        .unwrap_err();
    assert!(
        err.to_string().contains("train.image_noise_probability"),
        "{err}"
    );
}

#[test]
fn trajectory_dropout_empties_the_share_of_training_paths_its_probability_says() {
    let data = six_second_demo();
    let config = |probability: &str| {
        let text = tiny_text().replace(
            "  color_jitter_contrast: 0.0\n",
            &format!(
                "  color_jitter_contrast: 0.0\n  trajectory_dropout_probability: {probability}\n"
            ),
        );
        TdpConfig::parse(&text, "tdp_tiny.yaml (trajectory dropout)").unwrap()
    };
    let off = config("0.0");
    let ds = Dataset::load(data.path(), &off.dataset).unwrap();
    let normalizer = fit_normalizer(&ds, &[0], &off);
    let grid = off.dataset.validate().unwrap();
    let ws = windows(&ds, &[0], &off);
    assert!(ws.len() >= 30, "{} windows", ws.len());
    // Share of windows whose voxel grid holds no path at all.
    let empty_share = |cfg: &TdpConfig, crop| {
        cfg.validate().unwrap();
        let mut rng: rand::rngs::StdRng = rand::SeedableRng::seed_from_u64(7);
        let b = Batcher::new(&ds, cfg, &normalizer, grid.clone()).batch(
            &ws,
            crop,
            &mut rng,
            Device::Cpu,
        );
        let per_window = b.grid.flatten(1, -1).abs().sum_dim_intlist(-1, false, None);
        let sums = Vec::<f64>::try_from(per_window.to_kind(tch::Kind::Double)).unwrap();
        sums.iter().filter(|&&s| s == 0.0).count() as f64 / sums.len() as f64
    };
    assert_eq!(empty_share(&off, Crop::Random), 0.0, "off: every path kept");
    let some = empty_share(&config("0.3"), Crop::Random);
    assert!(
        (0.1..0.5).contains(&some),
        "probability 0.3: {some:.2} empty"
    );
    assert_eq!(empty_share(&config("1.0"), Crop::Random), 1.0);
    // Validation batches always carry the path.
    assert_eq!(empty_share(&config("1.0"), Crop::Centre), 0.0);
    let err = config("1.5").validate().unwrap_err();
    assert!(
        err.to_string()
            .contains("train.trajectory_dropout_probability"),
        "{err}"
    );
}

#[test]
fn trajectory_jitter_moves_paths_by_no_more_than_its_offset_and_only_in_training() {
    let data = six_second_demo();
    let config = |jitter_m: &str| {
        let text = tiny_text().replace(
            "  color_jitter_contrast: 0.0\n",
            &format!("  color_jitter_contrast: 0.0\n  trajectory_jitter_m: {jitter_m}\n"),
        );
        TdpConfig::parse(&text, "tdp_tiny.yaml (trajectory jitter)").unwrap()
    };
    let off = config("0.0");
    let ds = Dataset::load(data.path(), &off.dataset).unwrap();
    let ep = &ds.episodes[0];
    assert_eq!(ep.tcp_in_base_m.len(), ep.states.len());
    let normalizer = fit_normalizer(&ds, &[0], &off);
    let grid = off.dataset.validate().unwrap();
    let ws = windows(&ds, &[0], &off);
    let grids = |cfg: &TdpConfig, crop| {
        cfg.validate().unwrap();
        let mut rng: rand::rngs::StdRng = rand::SeedableRng::seed_from_u64(3);
        let b = Batcher::new(&ds, cfg, &normalizer, grid.clone()).batch(
            &ws,
            crop,
            &mut rng,
            Device::Cpu,
        );
        let flat = b.grid.flatten(1, -1).to_kind(tch::Kind::Double);
        let n = ws.len() as i64;
        (0..n)
            .map(|w| Vec::<f64>::try_from(flat.get(w)).unwrap())
            .collect::<Vec<_>>()
    };
    let recorded = grids(&off, Crop::Random);
    assert_eq!(
        grids(&config("0.03"), Crop::Centre),
        recorded,
        "validation sees the recorded paths"
    );
    let jittered = grids(&config("0.03"), Crop::Random);
    let moved = (0..ws.len())
        .filter(|&w| jittered[w] != recorded[w])
        .count();
    assert!(moved > 0, "a 3 cm jitter moved none of {} paths", ws.len());
    // Every cell of a jittered path lies within the jitter (and the 1 cm entry margin)
    // of a point the TCP passed: the cell boxes from the fixture's workspace
    // (x 0.2..0.8, y 0.3..-0.3 by columns, z 0..0.5; 6 x 6 x 6), not from VoxelGrid.
    let edge = [0.1, 0.1, 0.5 / 6.0];
    let reach_m = 0.03 + 0.1 * 0.1 + 1e-9;
    for (w, win) in ws.iter().enumerate() {
        let st = &ep.subtasks[win.subtask];
        let tcp = &ep.tcp_in_base_m[st.start..st.end];
        for (flat, v) in jittered[w].iter().enumerate() {
            if *v == 0.0 {
                continue;
            }
            let (i, j, k) = (flat / 36, (flat / 6) % 6, flat % 6);
            let lo = [
                0.2 + edge[0] * i as f64,
                0.3 - edge[1] * (j + 1) as f64,
                edge[2] * k as f64,
            ];
            let near = tcp.iter().any(|p| {
                (0..3).all(|a| p[a] >= lo[a] - reach_m && p[a] <= lo[a] + edge[a] + reach_m)
            });
            assert!(
                near,
                "window {w}: cell ({i}, {j}, {k}) is beyond the jitter of the TCP path"
            );
        }
    }
    let err = config("0.06").validate().unwrap_err();
    assert!(
        err.to_string().contains("train.trajectory_jitter_m"),
        "{err}"
    );
}
