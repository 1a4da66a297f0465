//! A run directory: everything needed to resume training or deploy the policy.
//!
//! ```text
//! RUN/config.yaml          the config trained with (as given)
//! RUN/run.json             variant, architecture (key = value), training progress
//! RUN/normalizer.json      state and action min-max statistics
//! RUN/model.safetensors    the trained weights
//! RUN/ema.safetensors      their EMA (what is evaluated and deployed)
//! RUN/optimizer.safetensors AdamW moments (resume)
//! RUN/loss.png             loss curves
//! ```
//! Weights load strictly: a missing, extra or differently shaped tensor is an error
//! naming it; a checkpoint of another architecture or variant is refused naming the
//! first setting that differs.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use tch::nn::VarStore;
use tch::Tensor;

use crate::config::{TdpConfig, Variant};
use crate::normalizer::Normalizer;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
    #[error("{}: {source}", path.display())]
    Config {
        path: PathBuf,
        source: tdp_config::ConfigError,
    },
    #[error("{}: checkpoint was trained with {key} = {theirs}, this config has {ours}", run.display())]
    Mismatch {
        run: PathBuf,
        key: String,
        theirs: String,
        ours: String,
    },
    #[error("{}: weights do not fit the network: {problems}", path.display())]
    Weights { path: PathBuf, problems: String },
    #[error("a hold run needs model.actions: absolute (relative actions hold whatever state the arm is in)")]
    HoldNeedsAbsolute,
}

/// Losses recorded so far (for the curve and for resuming).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct History {
    /// (step, mean training loss since the previous entry)
    pub train: Vec<(usize, f64)>,
    /// (step, validation loss with the EMA weights)
    pub val: Vec<(usize, f64)>,
}

/// `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    pub variant: Variant,
    pub architecture: BTreeMap<String, String>,
    /// Optimiser steps done.
    pub step: usize,
    /// Steps the run was asked for.
    pub total_steps: usize,
    pub history: History,
    /// Episodes trained on / held out (bag names).
    pub train_episodes: Vec<String>,
    pub val_episodes: Vec<String>,
    /// The twin seeds of every demonstration in the data (from `tdp sim record`'s
    /// summary.yaml), so evaluations can refuse them; empty when unknown.
    #[serde(default)]
    pub demo_seeds: Vec<u64>,
    /// Where the twin's wrist camera sat in the demos (their summary.yaml's
    /// `wrist_mount`): `tdp eval` mounts the twin's camera there too. None for recordings
    /// the twin did not make, and for runs from before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub demo_wrist_mount: Option<String>,
    /// [`crate::dataset::EpisodeData::content_id`] of the episodes trained on / held
    /// out; empty in runs from before they were recorded.
    #[serde(default)]
    pub train_content: Vec<String>,
    #[serde(default)]
    pub val_content: Vec<String>,
    /// The [`crate::dataset::DECODING_VERSION`] its episodes were decoded with; None in
    /// runs from before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decoding_version: Option<u32>,
}

/// What `tdp sim record`'s `summary.yaml` says about a twin dataset.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordedDemos {
    /// The seeds of the kept episodes.
    pub seeds: Vec<u64>,
    /// Where the twin's wrist camera sat (`cameras.wrist.mount`).
    pub wrist_mount: Option<String>,
}

/// The twin's wrist mount of recordings from before `summary.yaml` named it: the only
/// one there was.
const WRIST_MOUNT_BEFORE_IT_WAS_RECORDED: &str = "behind_finger";

/// `dir/summary.yaml` (written by `tdp sim record`); empty when there is none (other
/// recordings).
pub fn recorded_demos(dir: &Path) -> RecordedDemos {
    #[derive(serde::Deserialize)]
    struct Line {
        seed: u64,
        #[serde(default)]
        kept: bool,
    }
    #[derive(serde::Deserialize)]
    struct Summary {
        results: Vec<Line>,
        wrist_mount: Option<String>,
    }
    let Ok(text) = std::fs::read_to_string(dir.join("summary.yaml")) else {
        return RecordedDemos::default();
    };
    tdp_config::parse_yaml::<Summary>(&text, "summary.yaml")
        .map(|s| RecordedDemos {
            seeds: s
                .results
                .iter()
                .filter(|l| l.kept)
                .map(|l| l.seed)
                .collect(),
            wrist_mount: Some(
                s.wrist_mount
                    .unwrap_or_else(|| WRIST_MOUNT_BEFORE_IT_WAS_RECORDED.into()),
            ),
        })
        .unwrap_or_default()
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.into(),
        source,
    }
}

/// Writes `path` through a temporary file of its own in the same folder and a rename: a
/// crash never leaves half a file, and two processes writing the same file (two trainings
/// sharing a dataset cache) each replace it whole instead of renaming each other's
/// temporary away.
fn write_atomic(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), CheckpointError>,
) -> Result<(), CheckpointError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(io(dir))?;
    write(tmp.path())?;
    tmp.persist(path).map_err(|e| CheckpointError::Io {
        path: path.into(),
        source: e.error,
    })?;
    Ok(())
}

pub fn save_json<T: Serialize>(path: &Path, value: &T) -> Result<(), CheckpointError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| CheckpointError::Format {
        path: path.into(),
        message: e.to_string(),
    })?;
    write_atomic(path, |tmp| {
        std::fs::write(tmp, text.as_bytes()).map_err(io(tmp))
    })
}

pub fn load_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, CheckpointError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| CheckpointError::Format {
        path: path.into(),
        message: e.to_string(),
    })
}

/// Saves every variable of `vs` (names as in a PyTorch state dict).
pub fn save_weights(vs: &VarStore, path: &Path) -> Result<(), CheckpointError> {
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    save_tensors(&named, path)
}

/// Writes tensors as safetensors, atomically (see `write_atomic`).
pub fn save_tensors(named: &[(String, Tensor)], path: &Path) -> Result<(), CheckpointError> {
    let cpu: Vec<(String, Tensor)> = named
        .iter()
        .map(|(n, t)| (n.clone(), t.to_device(tch::Device::Cpu).contiguous()))
        .collect();
    write_atomic(path, |tmp| {
        Tensor::write_safetensors(&cpu, tmp).map_err(|e| CheckpointError::Format {
            path: path.into(),
            message: e.to_string(),
        })
    })
}

pub fn load_tensors(path: &Path) -> Result<HashMap<String, Tensor>, CheckpointError> {
    if !path.exists() {
        return Err(CheckpointError::Io {
            path: path.into(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    Ok(Tensor::read_safetensors(path)
        .map_err(|e| CheckpointError::Format {
            path: path.into(),
            message: e.to_string(),
        })?
        .into_iter()
        .collect())
}

/// Loads weights into `vs`, refusing missing, extra or mis-shaped tensors.
pub fn load_weights(vs: &mut VarStore, path: &Path) -> Result<(), CheckpointError> {
    let file = load_tensors(path)?;
    let vars = vs.variables();
    let mut names: Vec<&String> = vars.keys().collect();
    names.sort();
    let missing: Vec<String> = names
        .iter()
        .filter(|n| !file.contains_key(**n))
        .map(|n| n.to_string())
        .collect();
    let mut unexpected: Vec<String> = file
        .keys()
        .filter(|k| !vars.contains_key(*k))
        .cloned()
        .collect();
    unexpected.sort();
    let misshaped: Vec<String> = names
        .iter()
        .filter_map(|n| {
            let t = file.get(*n)?;
            (t.size() != vars[*n].size()).then(|| {
                format!(
                    "{n} ({:?} in the file, {:?} in the network)",
                    t.size(),
                    vars[*n].size()
                )
            })
        })
        .collect();
    // Each kind with its count and first few names, so every kind of fault shows.
    let mut problems = Vec::new();
    for (what, list) in [
        ("missing", &missing),
        ("unexpected", &unexpected),
        ("mis-shaped", &misshaped),
    ] {
        if !list.is_empty() {
            let more = if list.len() > 3 { ", ..." } else { "" };
            let shown = list[..list.len().min(3)].join(", ");
            problems.push(format!("{} {what}: {shown}{more}", list.len()));
        }
    }
    if !problems.is_empty() {
        return Err(CheckpointError::Weights {
            path: path.into(),
            problems: problems.join("; "),
        });
    }
    tch::no_grad(|| {
        for (name, var) in &vars {
            let mut v = var.shallow_clone();
            v.copy_(&file[name].to_device(v.device()).to_kind(v.kind()));
        }
    });
    Ok(())
}

/// How `export_run` writes the EMA weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightPrecision {
    /// As trained: what a training snapshot keeps, so it evaluates as the run would.
    Float32,
    /// Half the bytes, for shipping; the policy loads them into its float32 network.
    Float16,
}

/// Writes the deployable part of run `src` into `dst`: config.yaml, run.json,
/// normalizer.json, loss.png and the EMA weights at `precision`. This is what ships with
/// a repository or goes to a robot PC (and what a training snapshot keeps); training
/// cannot resume from it. Returns the bytes of the weights written.
pub fn export_run(
    src: &RunDir,
    dst: &RunDir,
    precision: WeightPrecision,
) -> Result<u64, CheckpointError> {
    std::fs::create_dir_all(&dst.root).map_err(io(&dst.root))?;
    for (from, to, required) in [
        (src.config(), dst.config(), true),
        (src.info(), dst.info(), true),
        (src.normalizer(), dst.normalizer(), true),
        (src.loss_png(), dst.loss_png(), false),
    ] {
        if required || from.exists() {
            std::fs::copy(&from, &to).map_err(io(&from))?;
        }
    }
    match precision {
        WeightPrecision::Float32 => {
            std::fs::copy(src.ema(), dst.ema()).map_err(io(&src.ema()))?;
        }
        WeightPrecision::Float16 => {
            let mut named: Vec<(String, Tensor)> = load_tensors(&src.ema())?
                .into_iter()
                .map(|(n, t)| (n, t.to_kind(tch::Kind::Half)))
                .collect();
            named.sort_by(|a, b| a.0.cmp(&b.0));
            save_tensors(&named, &dst.ema())?;
        }
    }
    Ok(std::fs::metadata(dst.ema()).map_err(io(&dst.ema()))?.len())
}

/// The folder of a run that holds its snapshots (RUN/snapshots/step_NNNNNN).
const SNAPSHOTS: &str = "snapshots";

/// Paths of a run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    pub root: PathBuf,
}

impl RunDir {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }
    pub fn config(&self) -> PathBuf {
        self.root.join("config.yaml")
    }
    pub fn info(&self) -> PathBuf {
        self.root.join("run.json")
    }
    pub fn normalizer(&self) -> PathBuf {
        self.root.join("normalizer.json")
    }
    pub fn model(&self) -> PathBuf {
        self.root.join("model.safetensors")
    }
    pub fn ema(&self) -> PathBuf {
        self.root.join("ema.safetensors")
    }
    pub fn optimizer(&self) -> PathBuf {
        self.root.join("optimizer.safetensors")
    }
    pub fn loss_png(&self) -> PathBuf {
        self.root.join("loss.png")
    }
    /// Where training keeps the deployable snapshot of step `step`.
    pub fn snapshot(&self, step: usize) -> RunDir {
        RunDir::new(self.root.join(SNAPSHOTS).join(format!("step_{step:06}")))
    }

    /// The run's name in results: its folder's, and for a snapshot the training's with
    /// the step (`RUN_step_004000`), so snapshots of two trainings stay apart.
    pub fn name(&self) -> String {
        let folder = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned());
        let own = folder(&self.root).unwrap_or_else(|| self.root.display().to_string());
        let training = self
            .root
            .parent()
            .filter(|p| p.ends_with(SNAPSHOTS))
            .and_then(Path::parent)
            .and_then(folder);
        match training {
            Some(training) => format!("{training}_{own}"),
            None => own,
        }
    }

    /// Whether a checkpoint is there to resume from.
    pub fn has_checkpoint(&self) -> bool {
        self.info().exists() && self.model().exists()
    }

    /// The run's config (variant from run.json applied) and its info.
    pub fn load_config(&self) -> Result<(TdpConfig, RunInfo), CheckpointError> {
        let path = self.config();
        let mut cfg = TdpConfig::load(&path).map_err(|source| CheckpointError::Config {
            path: path.clone(),
            source,
        })?;
        let info: RunInfo = load_json(&self.info())?;
        cfg.model.variant = info.variant;
        cfg.validate().map_err(|source| CheckpointError::Config {
            path: path.clone(),
            source,
        })?;
        check_architecture(&self.root, &info, &cfg)?;
        Ok((cfg, info))
    }

    pub fn load_normalizer(&self) -> Result<Normalizer, CheckpointError> {
        load_json(&self.normalizer())
    }
}

/// Refuses `cfg` unless every architecture setting equals the run's.
pub fn check_architecture(
    run: &Path,
    info: &RunInfo,
    cfg: &TdpConfig,
) -> Result<(), CheckpointError> {
    for (key, ours) in cfg.architecture() {
        let theirs = info
            .architecture
            .get(&key)
            .cloned()
            .unwrap_or_else(|| "(not recorded)".into());
        if theirs != ours {
            return Err(CheckpointError::Mismatch {
                run: run.into(),
                key,
                theirs,
                ours,
            });
        }
    }
    Ok(())
}

/// Writes an untrained run that always commands `hold` (joints + gripper width): the
/// network runs in full at `cfg`'s size with random weights, but the action normaliser's
/// range is the single row `hold`, so every chunk maps onto it. For bring-up and latency
/// measurements of the deployed pipeline without a trained model — never for control.
pub fn write_hold_run(
    run: &RunDir,
    config_text: &str,
    hold: &[f64],
    seed: i64,
) -> Result<(), CheckpointError> {
    let cfg = TdpConfig::parse(config_text, "hold run config").map_err(|source| {
        CheckpointError::Config {
            path: run.config(),
            source,
        }
    })?;
    if cfg.model.actions != crate::config::ActionFrame::Absolute {
        // Relative rows would hold whatever state the arm is in, not `hold`.
        return Err(CheckpointError::HoldNeedsAbsolute);
    }
    std::fs::create_dir_all(&run.root).map_err(io(&run.root))?;
    std::fs::write(run.config(), config_text).map_err(io(&run.config()))?;
    tch::manual_seed(seed);
    let vs = VarStore::new(tch::Device::Cpu);
    let _net = crate::net::TdpNet::new(&vs.root(), &cfg);
    save_weights(&vs, &run.model())?;
    save_weights(&vs, &run.ema())?;
    // A range of ±1 µ(rad|m) around `hold`: any output in [-1, 1] lands on it.
    let half = 1e-6;
    let mm = crate::normalizer::MinMax {
        scale: hold.iter().map(|_| (1.0 / half) as f32).collect(),
        offset: hold
            .iter()
            .map(|h| (-1.0 - (h - half) / half) as f32)
            .collect(),
        min: hold.iter().map(|h| (h - half) as f32).collect(),
        max: hold.iter().map(|h| (h + half) as f32).collect(),
    };
    save_json(
        &run.normalizer(),
        &Normalizer {
            state: mm.clone(),
            action: mm,
        },
    )?;
    save_json(
        &run.info(),
        &RunInfo {
            variant: cfg.model.variant,
            architecture: cfg.architecture().into_iter().collect(),
            step: 0,
            total_steps: 0,
            history: History::default(),
            train_episodes: Vec::new(),
            demo_seeds: Vec::new(),
            demo_wrist_mount: None,
            val_episodes: Vec::new(),
            train_content: Vec::new(),
            val_content: Vec::new(),
            decoding_version: Some(crate::dataset::DECODING_VERSION),
        },
    )
}

#[cfg(test)]
mod tests {
    use tch::{nn, Device, Kind};

    use super::*;

    #[test]
    fn a_snapshot_is_named_after_its_training_and_step() {
        let run = RunDir::new("runs/stack1_tdp");
        assert_eq!(run.name(), "stack1_tdp");
        assert_eq!(run.snapshot(4000).name(), "stack1_tdp_step_004000");
        assert_eq!(
            run.snapshot(4000).root,
            Path::new("runs/stack1_tdp/snapshots/step_004000")
        );
        // A folder merely called step_... is named as it is.
        assert_eq!(RunDir::new("runs/step_000100").name(), "step_000100");
        assert_eq!(RunDir::new("step_000100").name(), "step_000100");
    }

    /// summary.yaml names the wrist mount since session 16; the older ones had the only
    /// mount there was; recordings without a summary (a robot's) say nothing.
    #[test]
    fn the_demos_wrist_mount_is_read_from_their_summary() {
        let dir = tempfile::tempdir().unwrap();
        let lines = "results:\n- seed: 3\n  kept: true\n- seed: 4\n  kept: false\n";
        assert_eq!(recorded_demos(dir.path()), RecordedDemos::default());
        std::fs::write(dir.path().join("summary.yaml"), lines).unwrap();
        assert_eq!(
            recorded_demos(dir.path()),
            RecordedDemos {
                seeds: vec![3],
                wrist_mount: Some("behind_finger".into())
            }
        );
        std::fs::write(
            dir.path().join("summary.yaml"),
            format!("wrist_mount: between_fingers\n{lines}"),
        )
        .unwrap();
        assert_eq!(
            recorded_demos(dir.path()).wrist_mount.as_deref(),
            Some("between_fingers")
        );
    }

    /// Two trainings on one dataset write the same cache files at once (measured: the
    /// second `tdp train` of a side-by-side pair died with "index.json: No such file"
    /// when both renamed one shared `index.tmp`).
    #[test]
    fn two_writers_of_one_file_each_replace_it_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("index.json");
        let writers: Vec<_> = (0..2u64)
            .map(|id| {
                let path = path.clone();
                std::thread::spawn(move || {
                    for round in 0..300u64 {
                        let value = vec![id * 1_000_000 + round; 500];
                        save_json(&path, &value).expect("a concurrent write fails");
                        let back: Vec<u64> = load_json(&path).expect("a torn file is read");
                        assert!(back.len() == 500 && back.iter().all(|v| *v == back[0]));
                    }
                })
            })
            .collect();
        for w in writers {
            w.join().unwrap();
        }
        let left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(
            left,
            vec![std::ffi::OsString::from("index.json")],
            "temporaries left behind"
        );
    }

    #[test]
    fn an_exported_run_is_half_the_weights_and_loads_into_the_same_network() {
        let dir = tempfile::tempdir().unwrap();
        let (src, dst) = (
            RunDir::new(dir.path().join("run")),
            RunDir::new(dir.path().join("export")),
        );
        std::fs::create_dir_all(&src.root).unwrap();
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = vs.root() / "layer";
        let _w = layer.randn("weight", &[64, 32], 0.0, 0.5);
        let _b = layer.randn("bias", &[64], 0.0, 0.5);
        save_weights(&vs, &src.ema()).unwrap();
        for p in [src.config(), src.info(), src.normalizer()] {
            std::fs::write(p, "{}").unwrap();
        }
        let bytes = export_run(&src, &dst, WeightPrecision::Float16).unwrap();
        let full = std::fs::metadata(src.ema()).unwrap().len();
        assert!(bytes * 10 < full * 6, "{bytes} of {full} bytes");
        assert!(dst.config().exists() && dst.info().exists() && dst.normalizer().exists());
        assert!(
            !dst.loss_png().exists(),
            "no loss.png to copy, none made up"
        );
        let file = load_tensors(&dst.ema()).unwrap();
        assert_eq!(file["layer.weight"].kind(), Kind::Half);
        let mut back = nn::VarStore::new(Device::Cpu);
        let layer = back.root() / "layer";
        let _w2 = layer.zeros("weight", &[64, 32]);
        let _b2 = layer.zeros("bias", &[64]);
        load_weights(&mut back, &dst.ema()).unwrap();
        for (name, var) in back.variables() {
            assert_eq!(var.kind(), Kind::Float);
            let want = &vs.variables()[&name];
            let err = (&var - want).abs().max().double_value(&[]);
            let scale = want.abs().max().double_value(&[]);
            assert!(err <= scale * 1e-3, "{name}: {err} of {scale}");
        }
        // A run without EMA weights cannot be exported, and says which file is missing.
        std::fs::remove_file(src.ema()).unwrap();
        let err = export_run(&src, &dst, WeightPrecision::Float16)
            .unwrap_err()
            .to_string();
        assert!(err.contains("ema.safetensors"), "{err}");
    }
}
