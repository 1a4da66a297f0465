//! A policy checkpoint trained on twin demonstrations, for closed-loop tests.
//!
//! [`twin_checkpoint`] records `stack1` expert demos with `tdp sim record` and trains the
//! small TDP of `tests/fixtures/tdp_closed_loop.yaml` on them with `tdp train` (~9 CPU
//! minutes on 2 cores), once: the result is cached under the cargo target dir,
//! `target/tdp-test-cache/closed_loop_v1-<hash>/`, keyed by [`RECIPE_VERSION`], the recipe
//! constants below and the contents of the training config and of
//! `config/franka_sim.yaml`, so a changed recipe retrains and an unchanged one is reused.
//! A file lock makes tests that ask at the same time (threads of one test binary, or
//! several binaries) wait for one training instead of training twice; a run that was
//! killed half-way is picked up (recording starts over, training resumes its checkpoint).
//!
//! The policy memorises its few demonstrations: it is meant to be evaluated on the seeds
//! it was trained on ([`TwinCheckpoint::seeds`]), where it reproduces the expert
//! (open-loop error: `tdp eval offline --run RUN --data DEMOS`), not on new scenes.
//!
//! Its policy images are 32x32 (training speed), not camera_ingest's default 96x96: run
//! camera_ingest with `--config` [`TwinCheckpoint::camera_ingest_config`].
//!
//! Use: `mod common;` then `let ckpt = common::twin_checkpoint::twin_checkpoint();`.
#![allow(dead_code)]

use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// Bump when the recipe changes in a way the hashed inputs do not show (the twin's code,
/// the expert, the trainer).
pub const RECIPE_VERSION: &str = "closed_loop_v1";
/// The twin task the demos are recorded on.
pub const TASK: &str = "stack1";
/// Expert episodes recorded (seeds FIRST_SEED, FIRST_SEED + 1, …; failed ones are not kept).
pub const EPISODES: usize = 6;
pub const FIRST_SEED: u64 = 0;
/// Optimiser steps of `tdp train` (~9 min on 2 shared cores; 1500 take half that, but
/// that policy closes the gripper early on the approach: see the config's header).
pub const TRAIN_STEPS: usize = 3000;
/// The training config, relative to the repo root.
pub const CONFIG: &str = "tests/fixtures/tdp_closed_loop.yaml";

/// The cached checkpoint and what it was trained on.
#[derive(Debug, Clone)]
pub struct TwinCheckpoint {
    /// `tdp train`'s run directory: `ema.safetensors` (deploy this), `config.yaml`,
    /// `normalizer.json`, `run.json`.
    pub run: PathBuf,
    /// The recorded demos (one rosbag2 directory per kept episode, `summary.yaml`).
    pub demos: PathBuf,
    /// The twin task and the seeds of the kept (trained-on) episodes: run the twin with
    /// `--task TASK --seed S` for one of these to see the policy reproduce its demo.
    pub task: &'static str,
    pub seeds: Vec<u64>,
}

impl TwinCheckpoint {
    /// The policy image size the checkpoint was trained on (width, height) [px], from
    /// its config's `dataset.policy_image`.
    pub fn policy_image_px(&self) -> (u32, u32) {
        let text = fs::read_to_string(self.run.join("config.yaml")).unwrap();
        let mut lines = text.lines().skip_while(|l| l.trim() != "policy_image:");
        let mut get = |key: &str| -> u32 {
            lines
                .find_map(|l| l.trim().strip_prefix(key)?.trim().parse().ok())
                .unwrap_or_else(|| panic!("no dataset.policy_image.{key} in the run's config"))
        };
        let w = get("width_px:");
        let h = get("height_px:");
        (w, h)
    }

    /// Writes `dir/camera_ingest.yaml`: the shipped config/camera_ingest.yaml with its
    /// `policy_image` set to the checkpoint's size, for `camera_ingest --config`.
    pub fn camera_ingest_config(&self, dir: &Path) -> PathBuf {
        let (w, h) = self.policy_image_px();
        let shipped = super::repo_root().join("config/camera_ingest.yaml");
        let text = fs::read_to_string(&shipped).unwrap();
        let old = "policy_image:\n  width_px: 96\n  height_px: 96\n";
        assert!(
            text.contains(old),
            "{} no longer has a 96x96 policy_image section",
            shipped.display()
        );
        let path = dir.join("camera_ingest.yaml");
        let new = format!("policy_image:\n  width_px: {w}\n  height_px: {h}\n");
        fs::write(&path, text.replace(old, &new)).unwrap();
        path
    }
}

/// 64-bit FNV-1a: a hash that stays the same across Rust versions (the cache key).
fn fnv1a(bytes: &[u8], mut h: u64) -> u64 {
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The cargo target dir of the running test binary (`<target>/<profile>/deps/<exe>`).
fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.ancestors()
        .nth(3)
        .expect("test binaries live in <target>/<profile>/deps")
        .to_path_buf()
}

/// The cache key: recipe version and constants, the training config, the twin config.
fn recipe_key(root: &Path) -> String {
    let mut h = 0xcbf2_9ce4_8422_2325;
    let recipe = format!("{RECIPE_VERSION} {TASK} {EPISODES} {FIRST_SEED} {TRAIN_STEPS}");
    h = fnv1a(recipe.as_bytes(), h);
    for file in [CONFIG, "config/franka_sim.yaml"] {
        let path = root.join(file);
        let bytes = fs::read(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
        h = fnv1a(file.as_bytes(), h);
        h = fnv1a(&bytes, h);
    }
    format!("{RECIPE_VERSION}-{h:016x}")
}

/// Runs `tdp ARGS`, its output into `log`; panics with the log's tail on failure.
fn run_tdp(args: &[&str], log: &Path) {
    let out = File::create(log).unwrap();
    let mut cmd = Command::new(super::bin("tdp"));
    // libtorch's OpenMP threads spin while they wait for each other; on a 2-core machine
    // busy with other tests that makes a training step 20x slower. Passive waiting costs
    // nothing when the machine is idle.
    if std::env::var_os("OMP_WAIT_POLICY").is_none() {
        cmd.env("OMP_WAIT_POLICY", "PASSIVE");
    }
    let status = cmd
        .args(args)
        .current_dir(super::repo_root())
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .status()
        .unwrap_or_else(|e| panic!("starting tdp {}: {e}", args.join(" ")));
    if !status.success() {
        let text = fs::read_to_string(log).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(30).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        panic!(
            "tdp {} failed ({status}); {}:\n{}",
            args.join(" "),
            log.display(),
            tail.join("\n")
        );
    }
}

/// The kept episodes' seeds: `tdp sim record` names episode `i` (seed FIRST_SEED + i)
/// `episode_{i:04}` and keeps only the successful ones.
fn kept_seeds(demos: &Path) -> Vec<u64> {
    let mut seeds: Vec<u64> = fs::read_dir(demos)
        .unwrap_or_else(|e| panic!("{}: {e}", demos.display()))
        .filter_map(|e| {
            let e = e.ok()?;
            let name = e.file_name().into_string().ok()?;
            let index: u64 = name.strip_prefix("episode_")?.parse().ok()?;
            e.path().is_dir().then_some(FIRST_SEED + index)
        })
        .collect();
    seeds.sort_unstable();
    seeds
}

/// The checkpoint, recorded and trained first if the cache does not hold it (minutes on
/// a 2-core CPU; progress goes to stderr).
pub fn twin_checkpoint() -> TwinCheckpoint {
    let root = super::repo_root();
    let key = recipe_key(&root);
    let cache = target_dir().join("tdp-test-cache");
    let dir = cache.join(&key);
    let ckpt = TwinCheckpoint {
        run: dir.join("run"),
        demos: dir.join("demos"),
        task: TASK,
        seeds: Vec::new(),
    };
    let done = dir.join("DONE");
    let finish = |mut c: TwinCheckpoint| {
        c.seeds = kept_seeds(&c.demos);
        assert!(
            !c.seeds.is_empty(),
            "{}: no kept episodes",
            c.demos.display()
        );
        c
    };
    if done.exists() {
        return finish(ckpt);
    }
    fs::create_dir_all(&dir).unwrap();
    // One trainer at a time; the others wait here and then find DONE. The OS drops the
    // lock when its holder dies.
    let lock = File::create(cache.join(format!("{key}.lock"))).unwrap();
    if lock.try_lock().is_err() {
        eprintln!(
            "twin_checkpoint: another test is building {}; waiting for it",
            dir.display()
        );
        lock.lock().unwrap();
    }
    if done.exists() {
        eprintln!("twin_checkpoint: another test built it: {}", dir.display());
        return finish(ckpt);
    }
    let t0 = Instant::now();
    let recorded = dir.join("demos.done");
    if !recorded.exists() {
        if ckpt.demos.exists() {
            fs::remove_dir_all(&ckpt.demos).unwrap();
        }
        eprintln!(
            "twin_checkpoint: recording {EPISODES} {TASK} demos (seeds {FIRST_SEED}..) into {}",
            ckpt.demos.display()
        );
        run_tdp(
            &[
                "sim",
                "record",
                "--task",
                TASK,
                "--episodes",
                &EPISODES.to_string(),
                "--seed",
                &FIRST_SEED.to_string(),
                "--out",
                ckpt.demos.to_str().unwrap(),
            ],
            &dir.join("record.log"),
        );
        fs::write(&recorded, "").unwrap();
        eprintln!(
            "twin_checkpoint: recorded in {:.0} s",
            t0.elapsed().as_secs_f64()
        );
    }
    let t1 = Instant::now();
    eprintln!(
        "twin_checkpoint: training {TRAIN_STEPS} steps with {CONFIG} into {} (log: {})",
        ckpt.run.display(),
        dir.join("train.log").display()
    );
    let config = root.join(CONFIG);
    run_tdp(
        &[
            "train",
            "--data",
            ckpt.demos.to_str().unwrap(),
            "--config",
            config.to_str().unwrap(),
            "--out",
            ckpt.run.to_str().unwrap(),
            "--steps",
            &TRAIN_STEPS.to_string(),
        ],
        &dir.join("train.log"),
    );
    let log = fs::read_to_string(dir.join("train.log")).unwrap_or_default();
    if let Some(line) = log.lines().find(|l| l.starts_with("trained to step")) {
        eprintln!("twin_checkpoint: {line}");
    }
    eprintln!(
        "twin_checkpoint: trained in {:.0} s; cached in {}",
        t1.elapsed().as_secs_f64(),
        dir.display()
    );
    fs::write(&done, format!("{key}\n")).unwrap();
    finish(ckpt)
}

/// `tdp eval` of the checkpoint on its training seeds, deterministic (oracle planner,
/// `--noise-scale 0`), with `args` added; returns results.json.
pub fn eval(args: &[&str], out: &Path, domain: u16) -> serde_json::Value {
    eval_run(&twin_checkpoint().run, args, out, domain)
}

/// [`eval`] of another run directory (a copy of the checkpoint's, say).
pub fn eval_run(run: &Path, args: &[&str], out: &Path, domain: u16) -> serde_json::Value {
    let status = Command::new(super::bin("tdp"))
        .args(["eval", "--task", TASK, "--run"])
        .arg(run)
        .args([
            "--planner",
            "oracle",
            "--allow-training-seeds",
            "--noise-scale",
            "0",
        ])
        .args(["--domain", &domain.to_string(), "--out"])
        .arg(out)
        .args(args)
        .status()
        .unwrap();
    assert!(
        status.success(),
        "tdp eval failed (logs under {})",
        out.display()
    );
    let text = fs::read_to_string(out.join("results.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}
