//! Training: DDPM epsilon-prediction loss, AdamW, cosine schedule with linear warm-up,
//! EMA of the weights, periodic validation on held-out episodes, resumable checkpoints,
//! optional deployable snapshots of the EMA network along the way.
//!
//! AdamW is written out here (torch.optim.AdamW's update, decoupled weight decay) so
//! its moments can be checkpointed with the weights and a resumed run continues exactly.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

use crate::checkpoint::{
    check_architecture, export_run, load_json, load_tensors, load_weights, save_json, save_tensors,
    save_weights, CheckpointError, History, RunDir, RunInfo, WeightPrecision,
};
use crate::config::TdpConfig;
use crate::dataset::{
    fit_normalizer, windows, Batch, Batcher, Crop, Dataset, Window, DECODING_VERSION,
};
use crate::net::TdpNet;
use crate::normalizer::Normalizer;
use crate::plot;
use crate::schedule::NoiseSchedule;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("no usable episodes in {dir} ({skipped} skipped; see the reasons above)")]
    NoEpisodes { dir: String, skipped: usize },
    #[error("the training episodes give no windows")]
    NoWindows,
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("{0}")]
    Config(String),
    #[error("{}: {source}", path.display())]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    #[error("{}: this run was trained on other demos than {} holds ({detail}); resume it on the demos it started with, or train into a new run directory", run.display(), data.display())]
    OtherDemos {
        run: std::path::PathBuf,
        data: std::path::PathBuf,
        detail: String,
    },
    #[error("{}: this run trained on voxel paths decoded by {}, this build decodes version {ours}: resuming would change its paths under it; train into a new run directory, or resume with the build that started it", run.display(), theirs.map_or("a build from before the version was recorded".to_string(), |v| format!("version {v}")))]
    OtherDecoding {
        run: std::path::PathBuf,
        theirs: Option<u32>,
        ours: u32,
    },
}

/// How long to train: optimiser steps, or epochs over the training windows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Length {
    Steps(usize),
    Epochs(usize),
}

/// What the trainer reports as it goes (the CLI draws the progress bar from these).
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    Start {
        train_episodes: usize,
        val_episodes: usize,
        train_windows: usize,
        start_step: usize,
        total_steps: usize,
        parameters: i64,
    },
    Step {
        step: usize,
        total_steps: usize,
        loss: f64,
        lr: f64,
        samples_per_s: f64,
    },
    Validation {
        step: usize,
        loss: f64,
    },
    Checkpoint {
        step: usize,
    },
    /// A deployable copy of the EMA network at `step` (train.snapshot_every_steps).
    Snapshot {
        step: usize,
        dir: PathBuf,
    },
}

/// The result of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    pub steps: usize,
    pub history: History,
    pub seconds: f64,
    pub samples_per_s: f64,
}

/// AdamW as torch.optim.AdamW (eps 1e-8, no amsgrad).
pub struct AdamW {
    names: Vec<String>,
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    pub step: i64,
    betas: [f64; 2],
    weight_decay: f64,
    eps: f64,
}

impl AdamW {
    pub fn new(vs: &VarStore, betas: [f64; 2], weight_decay: f64) -> Self {
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let (names, params): (Vec<String>, Vec<Tensor>) = named.into_iter().unzip();
        let zeros = |p: &Tensor| p.zeros_like().detach();
        Self {
            m: params.iter().map(zeros).collect(),
            v: params.iter().map(zeros).collect(),
            names,
            params,
            step: 0,
            betas,
            weight_decay,
            eps: 1e-8,
        }
    }

    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    /// One update with learning rate `lr` from the gradients in the parameters.
    pub fn step(&mut self, lr: f64) {
        self.step += 1;
        let [b1, b2] = self.betas;
        let bc1 = 1.0 - b1.powi(self.step as i32);
        let bc2 = 1.0 - b2.powi(self.step as i32);
        let step_size = lr / bc1;
        tch::no_grad(|| {
            for ((p, m), v) in self.params.iter_mut().zip(&mut self.m).zip(&mut self.v) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                // In place, two temporaries per parameter (as torch's single-tensor AdamW).
                let _ = p.g_mul_scalar_(1.0 - lr * self.weight_decay);
                let _ = m.lerp_(&g, 1.0 - b1);
                let _ = v.lerp_(&g.square(), 1.0 - b2);
                // p += m / denom with denom = -(sqrt(v / bc2) + eps) / step_size.
                let mut denom = v.sqrt();
                let _ = denom.g_div_scalar_(bc2.sqrt());
                let _ = denom.g_add_scalar_(self.eps);
                let _ = denom.g_mul_scalar_(-1.0 / step_size);
                let _ = p.addcdiv_(m, &denom);
            }
        });
    }

    pub fn save(&self, path: &Path) -> Result<(), CheckpointError> {
        let mut named = Vec::with_capacity(2 * self.names.len() + 1);
        for ((n, m), v) in self.names.iter().zip(&self.m).zip(&self.v) {
            named.push((format!("exp_avg.{n}"), m.shallow_clone()));
            named.push((format!("exp_avg_sq.{n}"), v.shallow_clone()));
        }
        named.push(("step".into(), Tensor::from_slice(&[self.step])));
        save_tensors(&named, path)
    }

    pub fn load(&mut self, path: &Path) -> Result<(), CheckpointError> {
        let t = load_tensors(path)?;
        let bad = |m: String| CheckpointError::Format {
            path: path.into(),
            message: m,
        };
        tch::no_grad(|| -> Result<(), CheckpointError> {
            for ((n, m), v) in self.names.iter().zip(&mut self.m).zip(&mut self.v) {
                for (key, dst) in [(format!("exp_avg.{n}"), m), (format!("exp_avg_sq.{n}"), v)] {
                    let src = t.get(&key).ok_or_else(|| bad(format!("no {key}")))?;
                    if src.size() != dst.size() {
                        return Err(bad(format!("{key} has shape {:?}", src.size())));
                    }
                    dst.copy_(&src.to_device(dst.device()));
                }
            }
            Ok(())
        })?;
        let step = t.get("step").ok_or_else(|| bad("no step".into()))?;
        self.step = step.int64_value(&[0]);
        Ok(())
    }
}

/// EMA decay after `updates` previous updates: 0 for the first two, then
/// clamp(1 - (1 + s)^-power, 0, max) with s = updates - 1.
pub fn ema_decay(updates: usize, power: f64, max: f64) -> f64 {
    let s = updates as f64 - 1.0;
    if s <= 0.0 {
        return 0.0;
    }
    (1.0 - (1.0 + s).powf(-power)).clamp(0.0, max)
}

/// ema = decay * ema + (1 - decay) * model, for every variable.
pub fn ema_update(ema: &VarStore, model: &VarStore, decay: f64) {
    let src = model.variables();
    tch::no_grad(|| {
        for (name, mut e) in ema.variables() {
            // e + (1 - decay) (p - e) = decay e + (1 - decay) p, without a temporary.
            let _ = e.lerp_(&src[&name], 1.0 - decay);
        }
    });
}

/// Learning rate at `step` (0-based): linear warm-up, then half a cosine to 0.
pub fn lr_at(step: usize, total: usize, warmup: usize, base: f64) -> f64 {
    if step < warmup {
        return base * step as f64 / warmup.max(1) as f64;
    }
    let progress = (step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64;
    base * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
}

/// The DDPM loss of a batch with the given noise and steps: MSE(eps_pred, eps).
pub fn diffusion_loss(
    net: &TdpNet,
    schedule: &NoiseSchedule,
    batch: &Batch,
    eps: &Tensor,
    t: &Tensor,
) -> Tensor {
    let noisy = schedule.add_noise(&batch.action, eps, t);
    let grid = net.trajectory.as_ref().map(|_| &batch.grid);
    let pred = net.predict_noise([&batch.front, &batch.wrist], &batch.state, grid, &noisy, t);
    pred.mse_loss(eps, tch::Reduction::Mean)
}

fn random_loss(net: &TdpNet, schedule: &NoiseSchedule, batch: &Batch) -> Tensor {
    let b = batch.action.size()[0];
    let eps = batch.action.randn_like();
    let t = Tensor::randint(
        schedule.train_steps() as i64,
        [b],
        (Kind::Int64, batch.action.device()),
    );
    diffusion_loss(net, schedule, batch, &eps, &t)
}

/// Splits episode indices into (train, val): the last `val_fraction` of the episodes
/// (at least one when there are two or more and the fraction is not 0).
pub fn split(n: usize, val_fraction: f64) -> (Vec<usize>, Vec<usize>) {
    let val = if n < 2 || val_fraction == 0.0 {
        0
    } else {
        ((n as f64 * val_fraction).round() as usize).clamp(1, n - 1)
    };
    ((0..n - val).collect(), (n - val..n).collect())
}

/// A resumed run must go on with the episodes it started with: other demos would change
/// the windows under a schedule and normaliser fitted to the first ones, and the run would
/// still name the old episodes (which `tdp eval` refuses as seeds). Compared by content
/// where the run recorded it (a re-recording under the same bag names differs), by bag
/// name in runs from before.
fn check_same_demos(
    run: &RunDir,
    ds: &Dataset,
    info: &RunInfo,
    names: &dyn Fn(&[usize]) -> Vec<String>,
    contents: &dyn Fn(&[usize]) -> Vec<String>,
    (train_eps, val_eps): (&[usize], &[usize]),
) -> Result<(), TrainError> {
    let by_content = !info.train_content.is_empty();
    let (ours, theirs) = if by_content {
        (
            [contents(train_eps), contents(val_eps)],
            [&info.train_content, &info.val_content],
        )
    } else {
        (
            [names(train_eps), names(val_eps)],
            [&info.train_episodes, &info.val_episodes],
        )
    };
    let sizes_differ = ours[0].len() != theirs[0].len() || ours[1].len() != theirs[1].len();
    let detail =
        if sizes_differ {
            format!(
                "it trains on {} and validates on {} episodes, the data gives {} and {}",
                theirs[0].len(),
                theirs[1].len(),
                ours[0].len(),
                ours[1].len()
            )
        } else {
            let differ: Vec<usize> = (0..ours[0].len())
                .filter(|&i| ours[0][i] != theirs[0][i])
                .collect();
            let val_differ = (0..ours[1].len())
                .filter(|&i| ours[1][i] != theirs[1][i])
                .count();
            if differ.is_empty() && val_differ == 0 {
                return Ok(());
            }
            let first = differ
                .first()
                .map(|&i| format!(", the first {}", ds.episodes[train_eps[i]].name))
                .unwrap_or_default();
            format!(
            "{} of its {} training and {val_differ} of its {} validation episodes differ{}{first}",
            differ.len(),
            ours[0].len(),
            ours[1].len(),
            if by_content { " in content" } else { " by name" },
        )
        };
    Err(TrainError::OtherDemos {
        run: run.root.clone(),
        data: ds.dir.clone(),
        detail,
    })
}

/// Trains (or resumes) into `run`.
pub fn train(
    cfg: &TdpConfig,
    config_text: &str,
    ds: &Dataset,
    run: &RunDir,
    length: Length,
    device: Device,
    on_event: &mut dyn FnMut(&Event),
) -> Result<Summary, TrainError> {
    cfg.validate()
        .map_err(|e| TrainError::Config(e.to_string()))?;
    if ds.episodes.is_empty() {
        return Err(TrainError::NoEpisodes {
            dir: ds.dir.display().to_string(),
            skipped: ds.skipped.len(),
        });
    }
    tch::set_num_threads(cfg.train.threads as i32);
    let grid = cfg
        .dataset
        .validate()
        .map_err(|e| TrainError::Config(e.to_string()))?;
    let (train_eps, val_eps) = split(ds.episodes.len(), cfg.train.val_fraction);
    let train_windows = windows(ds, &train_eps, cfg);
    let val_windows = windows(ds, &val_eps, cfg);
    if train_windows.is_empty() {
        return Err(TrainError::NoWindows);
    }
    let bs = cfg.train.batch_size;
    let steps_per_epoch = train_windows.len().div_ceil(bs);
    let total_steps = match length {
        Length::Steps(n) => n,
        Length::Epochs(n) => n * steps_per_epoch,
    };

    std::fs::create_dir_all(&run.root).map_err(|source| TrainError::Io {
        path: run.root.clone(),
        source,
    })?;
    tch::manual_seed(cfg.train.seed as i64);
    let mut vs = VarStore::new(device);
    let net = TdpNet::new(&vs.root(), cfg);
    let mut ema_vs = VarStore::new(device);
    let ema_net = TdpNet::new(&ema_vs.root(), cfg);
    ema_vs.copy(&vs)?;
    let mut opt = AdamW::new(&vs, cfg.train.betas, cfg.train.weight_decay);
    let names = |idx: &[usize]| -> Vec<String> {
        idx.iter().map(|i| ds.episodes[*i].name.clone()).collect()
    };
    let contents = |idx: &[usize]| -> Vec<String> {
        idx.iter().map(|i| ds.episodes[*i].content_id()).collect()
    };

    let (normalizer, mut info) = if run.has_checkpoint() {
        let info: RunInfo = load_json(&run.info())?;
        check_architecture(&run.root, &info, cfg)?;
        check_same_demos(run, ds, &info, &names, &contents, (&train_eps, &val_eps))?;
        if info.decoding_version != Some(DECODING_VERSION) {
            return Err(TrainError::OtherDecoding {
                run: run.root.clone(),
                theirs: info.decoding_version,
                ours: DECODING_VERSION,
            });
        }
        load_weights(&mut vs, &run.model())?;
        load_weights(&mut ema_vs, &run.ema())?;
        opt.load(&run.optimizer())?;
        let normalizer: Normalizer = run.load_normalizer()?;
        (normalizer, info)
    } else {
        let normalizer = fit_normalizer(ds, &train_eps, cfg);
        save_json(&run.normalizer(), &normalizer)?;
        std::fs::write(run.config(), config_text).map_err(|source| TrainError::Io {
            path: run.config(),
            source,
        })?;
        let recorded = crate::checkpoint::recorded_demos(&ds.dir);
        let info = RunInfo {
            variant: cfg.model.variant,
            architecture: cfg.architecture().into_iter().collect(),
            step: 0,
            total_steps,
            history: History::default(),
            train_episodes: names(&train_eps),
            val_episodes: names(&val_eps),
            demo_seeds: recorded.seeds,
            demo_wrist_mount: recorded.wrist_mount,
            train_content: contents(&train_eps),
            val_content: contents(&val_eps),
            decoding_version: Some(DECODING_VERSION),
        };
        (normalizer, info)
    };
    info.total_steps = total_steps;
    let schedule = NoiseSchedule::squaredcos_cap_v2(cfg.diffusion.train_steps);
    let mut batcher = Batcher::new(ds, cfg, &normalizer, grid);
    on_event(&Event::Start {
        train_episodes: train_eps.len(),
        val_episodes: val_eps.len(),
        train_windows: train_windows.len(),
        start_step: info.step,
        total_steps,
        parameters: crate::net::parameter_count(&vs),
    });

    let started = Instant::now();
    let mut trained = 0usize;
    let (mut loss_sum, mut loss_n) = (0.0, 0usize);
    let mut order: Vec<Window> = Vec::new();
    let seed = cfg.train.seed;
    let draw_loss = |history: &History| {
        plot::loss_curves(history, &run.loss_png()).map_err(|e| TrainError::Io {
            path: run.loss_png(),
            source: std::io::Error::other(e),
        })
    };
    while info.step < total_steps {
        let step = info.step;
        // Everything random in a step derives from (seed, step): a resumed run repeats it.
        let mut rng =
            StdRng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9).wrapping_add(step as u64));
        tch::manual_seed(
            (seed as i64)
                .wrapping_mul(1_000_003)
                .wrapping_add(step as i64),
        );
        let epoch_pos = step % steps_per_epoch;
        if epoch_pos == 0 || order.is_empty() {
            let mut erng = StdRng::seed_from_u64(seed ^ ((step / steps_per_epoch) as u64 + 1));
            order = train_windows.clone();
            order.shuffle(&mut erng);
        }
        let lo = epoch_pos * bs;
        let chunk: Vec<Window> = (lo..lo + bs).map(|i| order[i % order.len()]).collect();
        let t0 = Instant::now();
        let batch = batcher.batch(&chunk, Crop::Random, &mut rng, device);
        let lr = lr_at(step, total_steps, cfg.train.warmup_steps, cfg.train.lr);
        opt.zero_grad();
        let loss = random_loss(&net, &schedule, &batch);
        loss.backward();
        opt.step(lr);
        let decay = ema_decay(step, cfg.train.ema_power, cfg.train.ema_max_decay);
        ema_update(&ema_vs, &vs, decay);
        let loss_v = loss.double_value(&[]);
        let dt = t0.elapsed().as_secs_f64();
        trained += chunk.len();
        loss_sum += loss_v;
        loss_n += 1;
        info.step += 1;
        on_event(&Event::Step {
            step: info.step,
            total_steps,
            loss: loss_v,
            lr,
            samples_per_s: chunk.len() as f64 / dt.max(1e-9),
        });
        let last = info.step == total_steps;
        if info.step % cfg.train.val_every_steps.max(1) == 0 || last {
            info.history
                .train
                .push((info.step, loss_sum / loss_n as f64));
            (loss_sum, loss_n) = (0.0, 0);
            if !val_windows.is_empty() {
                let v = validate(&ema_net, &schedule, &mut batcher, &val_windows, cfg, device);
                info.history.val.push((info.step, v));
                on_event(&Event::Validation {
                    step: info.step,
                    loss: v,
                });
            }
        }
        let every = cfg.train.snapshot_every_steps;
        let snapshot = every > 0 && info.step % every == 0;
        // A snapshot is taken from a checkpoint, so that its run.json says its step.
        if info.step % cfg.train.checkpoint_every_steps.max(1) == 0 || last || snapshot {
            save_weights(&vs, &run.model())?;
            save_weights(&ema_vs, &run.ema())?;
            opt.save(&run.optimizer())?;
            save_json(&run.info(), &info)?;
            draw_loss(&info.history)?;
            on_event(&Event::Checkpoint { step: info.step });
        }
        if snapshot {
            let dir = run.snapshot(info.step);
            export_run(run, &dir, WeightPrecision::Float32)?;
            on_event(&Event::Snapshot {
                step: info.step,
                dir: dir.root,
            });
        }
    }
    if trained == 0 {
        // A finished run given again: its curve in today's drawing.
        draw_loss(&info.history)?;
    }
    let seconds = started.elapsed().as_secs_f64();
    Ok(Summary {
        steps: info.step,
        history: info.history,
        seconds,
        samples_per_s: trained as f64 / seconds.max(1e-9),
    })
}

/// Mean loss of the EMA network over (up to 4 batches of) the validation windows, with
/// fixed noise so successive validations compare.
fn validate(
    net: &TdpNet,
    schedule: &NoiseSchedule,
    batcher: &mut Batcher,
    val: &[Window],
    cfg: &TdpConfig,
    device: Device,
) -> f64 {
    let bs = cfg.train.batch_size;
    let mut rng = StdRng::seed_from_u64(7);
    let mut picked = val.to_vec();
    picked.shuffle(&mut rng);
    picked.truncate(4 * bs);
    tch::manual_seed(7);
    let mut total = 0.0;
    let mut n = 0;
    tch::no_grad(|| {
        for chunk in picked.chunks(bs) {
            let batch = batcher.batch(chunk, Crop::Centre, &mut rng, device);
            total += random_loss(net, schedule, &batch).double_value(&[]) * chunk.len() as f64;
            n += chunk.len();
        }
    });
    total / n.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lr_warms_up_then_decays_to_zero() {
        assert_eq!(lr_at(0, 100, 10, 1.0), 0.0);
        assert!((lr_at(5, 100, 10, 1.0) - 0.5).abs() < 1e-12);
        assert!((lr_at(10, 100, 10, 1.0) - 1.0).abs() < 1e-12);
        assert!((lr_at(55, 100, 10, 1.0) - 0.5).abs() < 1e-12);
        assert!(lr_at(100, 100, 10, 1.0).abs() < 1e-12);
    }

    #[test]
    fn ema_decay_follows_the_power_schedule() {
        assert_eq!(ema_decay(0, 0.75, 0.9999), 0.0);
        assert_eq!(ema_decay(1, 0.75, 0.9999), 0.0);
        assert!((ema_decay(2, 0.75, 0.9999) - (1.0 - 2f64.powf(-0.75))).abs() < 1e-12);
        assert_eq!(ema_decay(100_000_000, 0.75, 0.9999), 0.9999);
    }

    #[test]
    fn validation_holds_out_at_least_one_episode() {
        assert_eq!(split(1, 0.1), (vec![0], vec![]));
        assert_eq!(split(5, 0.1), (vec![0, 1, 2, 3], vec![4]));
        assert_eq!(split(40, 0.1).1.len(), 4);
        assert_eq!(split(3, 0.0).1.len(), 0);
    }
}
