//! The training dataset: episodes from `tdp_demo` (with policy images), cached on disk,
//! cut into windows that never cross a sub-task, and batched into tensors.
//!
//! Cache: `DIR/.tdp_cache/` holds one safetensors file per usable episode (states, TCP
//! positions, images, sub-tasks, voxel paths) and `index.json` with each bag's size and
//! mtime, the dataset config it was built with and the reason for every skipped bag. A
//! bag that is unchanged under the same config is not decoded again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Point3;
use rand::rngs::StdRng;
use rand::Rng;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};
use tdp_demo::{DemoConfig, GripperEvent, LoadOptions};
use tdp_geometry::{Cell, VoxelGrid};
use thiserror::Error;

use crate::checkpoint::{load_json, load_tensors, save_json, save_tensors, CheckpointError};
use crate::config::{ActionFrame, TdpConfig};
use crate::normalizer::{MinMax, Normalizer};

/// One sub-task of a cached episode.
#[derive(Debug, Clone, PartialEq)]
pub struct SubTaskData {
    pub start: usize,
    pub end: usize,
    pub ends_with: GripperEvent,
    pub voxels: Vec<Cell>,
}

/// Bumped when decoding a bag changes what an episode holds (2: voxel paths with an entry
/// margin, `tdp_geometry::ENTRY_MARGIN_OF_EDGE`). It keys the cache, and a run records it:
/// a resume on episodes decoded otherwise is refused.
pub const DECODING_VERSION: u32 = 2;

/// One episode as training uses it.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeData {
    /// The bag's file name (e.g. `episode_0003`).
    pub name: String,
    /// Arm joints + gripper width per sample.
    pub states: Vec<Vec<f64>>,
    /// Per sample, H x W x 3 rgb8 at the policy image size.
    pub front: Vec<Vec<u8>>,
    pub wrist: Vec<Vec<u8>>,
    /// The TCP position per sample by forward kinematics [m, base frame]: a sub-task's
    /// voxel path is these points `start..end` voxelised.
    pub tcp_in_base_m: Vec<[f64; 3]>,
    pub subtasks: Vec<SubTaskData>,
}

impl EpisodeData {
    /// What the recording holds, whatever its bag is called: an FNV-1a hash of every
    /// state (bits), hex. Runs record the ids of their train/validation episodes, so a
    /// renamed bag is still recognised and another recording with the same name is not.
    pub fn content_id(&self) -> String {
        use std::hash::Hasher;
        let mut h = fnv::FnvHasher::default();
        for row in &self.states {
            for v in row {
                h.write(&v.to_bits().to_le_bytes());
            }
        }
        format!("{:016x}", h.finish())
    }
}

/// A skipped bag and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Skipped {
    pub bag: String,
    pub reason: String,
    pub message: String,
}

/// The usable episodes and the skipped bags of a recording folder.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub dir: PathBuf,
    pub episodes: Vec<EpisodeData>,
    pub skipped: Vec<Skipped>,
    pub image_hw: (usize, usize),
    /// How many episodes came from the cache (not decoded again).
    pub cached: usize,
}

#[derive(Debug, Error)]
pub enum DatasetError {
    #[error("{}: {source}", dir.display())]
    Io {
        dir: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Cache(#[from] CheckpointError),
    #[error("{}: bad dataset config: {message}", dir.display())]
    Config { dir: PathBuf, message: String },
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct CacheIndex {
    config: String,
    entries: BTreeMap<String, CacheEntry>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CacheEntry {
    size: u64,
    mtime_ns: u128,
    /// None = usable (a `<name>.safetensors` is in the cache).
    skipped: Option<Skipped>,
}

/// Size and newest mtime of a bag (file or directory).
fn fingerprint(bag: &Path) -> std::io::Result<(u64, u128)> {
    let files: Vec<PathBuf> = if bag.is_dir() {
        std::fs::read_dir(bag)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect()
    } else {
        vec![bag.to_path_buf()]
    };
    let (mut size, mut mtime) = (0u64, 0u128);
    for f in files {
        let m = std::fs::metadata(&f)?;
        size += m.len();
        let t = m
            .modified()?
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        mtime = mtime.max(t);
    }
    Ok((size, mtime))
}

fn bag_name(bag: &Path) -> String {
    bag.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

impl Dataset {
    /// The cache folder of a recording folder.
    pub fn cache_dir(dir: &Path) -> PathBuf {
        dir.join(".tdp_cache")
    }

    /// Loads every episode of `dir`, from the cache where it is current.
    pub fn load(dir: &Path, cfg: &DemoConfig) -> Result<Self, DatasetError> {
        let grid = cfg.validate().map_err(|e| DatasetError::Config {
            dir: dir.into(),
            message: e.to_string(),
        })?;
        let ioerr = |source| DatasetError::Io {
            dir: dir.into(),
            source,
        };
        let cache = Self::cache_dir(dir);
        std::fs::create_dir_all(&cache).map_err(ioerr)?;
        let index_path = cache.join("index.json");
        // The config's every field, as text, and the decoding's version: any change
        // rebuilds the cache.
        let config_key = format!("v{DECODING_VERSION} {cfg:?}");
        let mut index: CacheIndex = load_json(&index_path).unwrap_or_default();
        if index.config != config_key {
            index = CacheIndex {
                config: config_key,
                entries: BTreeMap::new(),
            };
        }
        let bags = tdp_demo::episode_bags(dir).map_err(ioerr)?;
        let (mut episodes, mut skipped, mut cached) = (Vec::new(), Vec::new(), 0);
        let mut entries = BTreeMap::new();
        for bag in bags {
            let name = bag_name(&bag);
            let (size, mtime_ns) = fingerprint(&bag).map_err(ioerr)?;
            let file = cache.join(format!("{name}.safetensors"));
            let hit = index
                .entries
                .get(&name)
                .filter(|e| e.size == size && e.mtime_ns == mtime_ns);
            // From the cache when it holds this bag as it is now, else decoded again
            // (also when the cached file is unreadable).
            let cached_entry = match hit {
                Some(e) if e.skipped.is_some() => Some(e.clone()),
                Some(e) if file.exists() => read_episode(&file, &name).ok().map(|ep| {
                    cached += 1;
                    episodes.push(ep);
                    e.clone()
                }),
                _ => None,
            };
            let entry = match cached_entry {
                Some(e) => e,
                None => build(
                    &bag,
                    &name,
                    &file,
                    cfg,
                    &grid,
                    size,
                    mtime_ns,
                    &mut episodes,
                )?,
            };
            if let Some(s) = &entry.skipped {
                skipped.push(s.clone());
            }
            entries.insert(name, entry);
        }
        index.entries = entries;
        save_json(&index_path, &index)?;
        Ok(Self {
            dir: dir.into(),
            episodes,
            skipped,
            image_hw: (
                cfg.policy_image.height_px as usize,
                cfg.policy_image.width_px as usize,
            ),
            cached,
        })
    }
}

#[allow(clippy::too_many_arguments)]
fn build(
    bag: &Path,
    name: &str,
    file: &Path,
    cfg: &DemoConfig,
    grid: &VoxelGrid,
    size: u64,
    mtime_ns: u128,
    episodes: &mut Vec<EpisodeData>,
) -> Result<CacheEntry, DatasetError> {
    match tdp_demo::load_episode(bag, cfg, grid, LoadOptions { images: true }) {
        Ok(ep) => {
            let images = ep.images.as_ref().expect("asked for images");
            let data = EpisodeData {
                name: name.into(),
                states: ep
                    .samples
                    .iter()
                    .map(|s| {
                        let mut v = s.joints_rad.to_vec();
                        v.push(s.gripper_width_m);
                        v
                    })
                    .collect(),
                front: images.front.iter().map(|i| i.as_raw().clone()).collect(),
                wrist: images.wrist.iter().map(|i| i.as_raw().clone()).collect(),
                tcp_in_base_m: ep
                    .samples
                    .iter()
                    .map(|s| [s.tcp_in_base.x, s.tcp_in_base.y, s.tcp_in_base.z])
                    .collect(),
                subtasks: ep
                    .subtasks
                    .iter()
                    .map(|s| SubTaskData {
                        start: s.start,
                        end: s.end,
                        ends_with: s.ends_with,
                        voxels: s.voxels.clone(),
                    })
                    .collect(),
            };
            write_episode(file, &data, cfg)?;
            episodes.push(data);
            Ok(CacheEntry {
                size,
                mtime_ns,
                skipped: None,
            })
        }
        Err(e) => Ok(CacheEntry {
            size,
            mtime_ns,
            skipped: Some(Skipped {
                bag: name.into(),
                reason: e.reason().into(),
                message: e.to_string(),
            }),
        }),
    }
}

fn write_episode(file: &Path, ep: &EpisodeData, cfg: &DemoConfig) -> Result<(), CheckpointError> {
    let n = ep.states.len() as i64;
    let a = ep.states.first().map_or(0, |s| s.len()) as i64;
    let (h, w) = (
        i64::from(cfg.policy_image.height_px),
        i64::from(cfg.policy_image.width_px),
    );
    let states: Vec<f64> = ep.states.iter().flatten().copied().collect();
    let tcp: Vec<f64> = ep.tcp_in_base_m.iter().flatten().copied().collect();
    let img = |v: &[Vec<u8>]| Tensor::from_slice(&v.concat()).reshape([n, h, w, 3]);
    let subtasks: Vec<i64> = ep
        .subtasks
        .iter()
        .flat_map(|s| {
            [
                s.start as i64,
                s.end as i64,
                i64::from(s.ends_with == GripperEvent::Open),
            ]
        })
        .collect();
    let voxels: Vec<i64> = ep
        .subtasks
        .iter()
        .enumerate()
        .flat_map(|(i, s)| {
            s.voxels
                .iter()
                .flat_map(move |c| [i as i64, i64::from(c.i), i64::from(c.j), i64::from(c.k)])
        })
        .collect();
    let named = vec![
        (
            "state".to_string(),
            Tensor::from_slice(&states).reshape([n, a]),
        ),
        (
            "tcp_in_base".to_string(),
            Tensor::from_slice(&tcp).reshape([-1, 3]),
        ),
        ("front".to_string(), img(&ep.front)),
        ("wrist".to_string(), img(&ep.wrist)),
        (
            "subtasks".to_string(),
            Tensor::from_slice(&subtasks).reshape([-1, 3]),
        ),
        (
            "voxels".to_string(),
            Tensor::from_slice(&voxels).reshape([-1, 4]),
        ),
    ];
    save_tensors(&named, file)
}

fn read_episode(file: &Path, name: &str) -> Result<EpisodeData, CheckpointError> {
    let t = load_tensors(file)?;
    let bad = |m: &str| CheckpointError::Format {
        path: file.into(),
        message: m.into(),
    };
    let get = |k: &str| t.get(k).ok_or_else(|| bad(&format!("no tensor {k}")));
    let state = get("state")?;
    let (n, a) = state.size2().map_err(|_| bad("state is not 2-D"))?;
    let states_flat: Vec<f64> = Vec::try_from(state.flatten(0, -1)).map_err(|_| bad("state"))?;
    let states = states_flat
        .chunks(a as usize)
        .map(<[f64]>::to_vec)
        .collect();
    let frames = |k: &str| -> Result<Vec<Vec<u8>>, CheckpointError> {
        let x = get(k)?;
        let per = x.numel() / (n.max(1) as usize);
        let flat: Vec<u8> = Vec::try_from(x.flatten(0, -1)).map_err(|_| bad(k))?;
        Ok(flat.chunks(per.max(1)).map(<[u8]>::to_vec).collect())
    };
    // Missing in caches from before it was kept: an error, so the bag is decoded again.
    let tcp: Vec<f64> =
        Vec::try_from(get("tcp_in_base")?.flatten(0, -1)).map_err(|_| bad("tcp_in_base"))?;
    if tcp.len() != 3 * n as usize {
        return Err(bad("tcp_in_base does not hold one position per state"));
    }
    let st: Vec<i64> =
        Vec::try_from(get("subtasks")?.flatten(0, -1)).map_err(|_| bad("subtasks"))?;
    let vx: Vec<i64> = Vec::try_from(get("voxels")?.flatten(0, -1)).map_err(|_| bad("voxels"))?;
    let mut subtasks: Vec<SubTaskData> = st
        .chunks(3)
        .map(|s| SubTaskData {
            start: s[0] as usize,
            end: s[1] as usize,
            ends_with: if s[2] == 1 {
                GripperEvent::Open
            } else {
                GripperEvent::Close
            },
            voxels: Vec::new(),
        })
        .collect();
    for v in vx.chunks(4) {
        let st = subtasks
            .get_mut(v[0] as usize)
            .ok_or_else(|| bad("voxel of an unknown sub-task"))?;
        st.voxels.push(Cell {
            i: v[1] as u32,
            j: v[2] as u32,
            k: v[3] as u32,
        });
    }
    Ok(EpisodeData {
        name: name.into(),
        states,
        front: frames("front")?,
        wrist: frames("wrist")?,
        tcp_in_base_m: tcp.chunks(3).map(|p| [p[0], p[1], p[2]]).collect(),
        subtasks,
    })
}

/// A training window: sub-task `subtask` of episode `episode`, starting at sample
/// `start` relative to the sub-task (negative = padded with its first frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub episode: usize,
    pub subtask: usize,
    pub start: i64,
}

/// Windows of `horizon` samples over the given episodes' sub-tasks, padded by
/// n_obs_steps - 1 before and n_action_steps - 1 after (as Chi et al.'s sampler).
pub fn windows(ds: &Dataset, episodes: &[usize], cfg: &TdpConfig) -> Vec<Window> {
    let m = &cfg.model;
    let (before, after) = (m.n_obs_steps as i64 - 1, m.n_action_steps as i64 - 1);
    let mut out = Vec::new();
    for &e in episodes {
        for (s, st) in ds.episodes[e].subtasks.iter().enumerate() {
            let len = (st.end - st.start) as i64;
            let last = (len - m.horizon as i64 + after).max(-before);
            for start in -before..=last {
                out.push(Window {
                    episode: e,
                    subtask: s,
                    start,
                });
            }
        }
    }
    out
}

/// The order values of a voxel path on the grid, scaled to [0, 1] (the last cell = 1),
/// as (M, N, K) in `VoxelGrid::flat_index` order.
pub fn trajectory_grid(grid: &VoxelGrid, cells: &[Cell]) -> Vec<f32> {
    let msg = grid.to_message(cells).unwrap_or_default();
    let top = msg.voxels.iter().copied().max().unwrap_or(0).max(1);
    let mut out: Vec<f32> = msg
        .voxels
        .iter()
        .map(|v| f32::from(*v) / f32::from(top))
        .collect();
    out.resize(grid.cell_count(), 0.0);
    out
}

/// The voxel path of a TCP path moved by one random offset, uniform in
/// `±max_offset_m` per axis: how the path would have come out had the grid sat that much
/// elsewhere. A path that ends near a cell face then ends in either neighbouring cell, so
/// the last centimetres of an approach must come from the cameras.
pub fn jittered_path(
    grid: &VoxelGrid,
    tcp_in_base_m: &[[f64; 3]],
    max_offset_m: f64,
    rng: &mut StdRng,
) -> Vec<Cell> {
    let mut offset = [0.0; 3];
    for o in &mut offset {
        *o = rng.gen_range(-max_offset_m..=max_offset_m);
    }
    let moved: Vec<Point3<f64>> = tcp_in_base_m
        .iter()
        .map(|p| Point3::new(p[0] + offset[0], p[1] + offset[1], p[2] + offset[2]))
        .collect();
    grid.voxelise_path(&moved)
}

/// `cells` moved by one random offset of up to `max_cells` per axis, chosen so that the
/// whole path stays on the grid (an axis the path spans end to end does not move).
pub fn shift_path(grid: &VoxelGrid, cells: &[Cell], max_cells: u32, rng: &mut StdRng) -> Vec<Cell> {
    let dims = grid.dims();
    let axis = |c: &Cell, a: usize| [c.i, c.j, c.k][a] as i64;
    let mut offset = [0i64; 3];
    for (a, o) in offset.iter_mut().enumerate() {
        let lo = cells.iter().map(|c| axis(c, a)).min().unwrap_or(0);
        let hi = cells.iter().map(|c| axis(c, a)).max().unwrap_or(0);
        let m = i64::from(max_cells);
        let (from, to) = ((-lo).max(-m), (i64::from(dims[a]) - 1 - hi).min(m));
        *o = if from < to {
            rng.gen_range(from..=to)
        } else {
            0
        };
    }
    cells
        .iter()
        .map(|c| Cell {
            i: (axis(c, 0) + offset[0]) as u32,
            j: (axis(c, 1) + offset[1]) as u32,
            k: (axis(c, 2) + offset[2]) as u32,
        })
        .collect()
}

/// `cells` moved exactly `n` cells along one axis (a planner that is off by `n`: `tdp eval
/// offline --path shifted`): the axis and direction drawn from `key`; a
/// direction that leaves the grid is reversed, an axis where neither fits is skipped.
/// None when no axis fits.
pub fn shift_path_along_one_axis(
    grid: &VoxelGrid,
    cells: &[Cell],
    n: u32,
    key: u64,
) -> Option<Vec<Cell>> {
    let dims = grid.dims();
    let get = |c: &Cell, a: usize| i64::from([c.i, c.j, c.k][a]);
    let first_axis = (key % 3) as usize;
    let first_sign = if (key / 3).is_multiple_of(2) { 1 } else { -1 };
    for a in (0..3).map(|d| (first_axis + d) % 3) {
        for sign in [first_sign, -first_sign] {
            let step = sign * i64::from(n);
            let fits = cells
                .iter()
                .all(|c| (0..i64::from(dims[a])).contains(&(get(c, a) + step)));
            if fits {
                let moved = cells.iter().map(|c| {
                    let mut v = [c.i, c.j, c.k];
                    v[a] = (get(c, a) + step) as u32;
                    Cell {
                        i: v[0],
                        j: v[1],
                        k: v[2],
                    }
                });
                return Some(moved.collect());
            }
        }
    }
    None
}

/// The sample a window's step `k` reads (0 = its first observation): the sub-task's
/// first sample before it starts, its last after it ends.
fn sample_at(st: &SubTaskData, win: &Window, k: i64) -> usize {
    let len = (st.end - st.start) as i64;
    st.start + (win.start + k).clamp(0, len - 1) as usize
}

/// A window's action rows in the network's frame (`model.actions`): the action at a
/// step is the next step's state (the target reached), the sub-task's last state
/// repeating at its end; relative rows are offsets from the current (last observed) state.
fn window_actions<'d>(
    ep: &'d EpisodeData,
    win: &'d Window,
    cfg: &'d TdpConfig,
) -> impl Iterator<Item = Vec<f64>> + 'd {
    let m = &cfg.model;
    let st = &ep.subtasks[win.subtask];
    let current = &ep.states[sample_at(st, win, m.n_obs_steps as i64 - 1)];
    (0..m.horizon as i64).map(move |k| {
        m.actions
            .encode(&ep.states[sample_at(st, win, k + 1)], current)
    })
}

/// Fits the normaliser on the training episodes: states, and actions (the next states,
/// or for relative actions every offset a training window holds; a dimension the
/// actions never move stays where it is).
pub fn fit_normalizer(ds: &Dataset, episodes: &[usize], cfg: &TdpConfig) -> Normalizer {
    let rows: Vec<&[f64]> = episodes
        .iter()
        .flat_map(|e| ds.episodes[*e].states.iter().map(Vec::as_slice))
        .collect();
    let state = MinMax::fit(rows.iter().copied());
    let action = match cfg.model.actions {
        ActionFrame::Absolute => state.clone(),
        ActionFrame::Relative => {
            let rows: Vec<Vec<f64>> = windows(ds, episodes, cfg)
                .iter()
                .flat_map(|w| window_actions(&ds.episodes[w.episode], w, cfg))
                .collect();
            MinMax::fit(rows.iter().map(Vec::as_slice))
        }
    };
    Normalizer {
        action: action.pinning_constants(),
        state,
    }
}

/// A batch on a device: images (B, To, 3, h, w) in [-1, 1] per camera, states
/// (B, To, A) and actions (B, T, A) normalised, grids (B, 1, M, N, K).
pub struct Batch {
    pub front: Tensor,
    pub wrist: Tensor,
    pub state: Tensor,
    pub grid: Tensor,
    pub action: Tensor,
}

/// How images are cropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Crop {
    Random,
    Centre,
}

/// Builds batches; keeps its buffers between batches.
pub struct Batcher<'a> {
    pub ds: &'a Dataset,
    pub cfg: &'a TdpConfig,
    pub grid: VoxelGrid,
    pub normalizer: &'a Normalizer,
    pub noise: Option<tdp_vision::GaussianNoise>,
    grids: Vec<Vec<f32>>,
}

impl<'a> Batcher<'a> {
    pub fn new(
        ds: &'a Dataset,
        cfg: &'a TdpConfig,
        normalizer: &'a Normalizer,
        grid: VoxelGrid,
    ) -> Self {
        let sigma = cfg.train.image_noise_max_sigma;
        let grids = ds
            .episodes
            .iter()
            .flat_map(|e| e.subtasks.iter().map(|s| trajectory_grid(&grid, &s.voxels)))
            .collect();
        Self {
            ds,
            cfg,
            grid,
            normalizer,
            noise: (sigma > 0.0).then(|| tdp_vision::GaussianNoise::new(sigma, cfg.train.seed)),
            grids,
        }
    }

    fn grid_of(&self, episode: usize, subtask: usize) -> &[f32] {
        let before: usize = self.ds.episodes[..episode]
            .iter()
            .map(|e| e.subtasks.len())
            .sum();
        &self.grids[before + subtask]
    }

    pub fn batch(&mut self, ws: &[Window], crop: Crop, rng: &mut StdRng, device: Device) -> Batch {
        let m = &self.cfg.model;
        let (to, t) = (m.n_obs_steps, m.horizon);
        let [ch, cw] = m.crop_px.map(|v| v as usize);
        let (h, w) = self.ds.image_hw;
        let b = ws.len();
        let a = self.cfg.action_dim() as usize;
        let mut images = [
            Vec::with_capacity(b * to * ch * cw * 3),
            Vec::with_capacity(b * to * ch * cw * 3),
        ];
        let mut states = Vec::with_capacity(b * to * a);
        let mut actions = Vec::with_capacity(b * t * a);
        let mut grids = Vec::with_capacity(b * self.grid.cell_count());
        let jitter = tdp_vision::ColorJitter {
            brightness: self.cfg.train.color_jitter_brightness,
            contrast: self.cfg.train.color_jitter_contrast,
        };
        let max_sigma = self.cfg.train.image_noise_max_sigma;
        let noise_probability = self.cfg.train.image_noise_probability;
        for win in ws {
            let ep = &self.ds.episodes[win.episode];
            let st = &ep.subtasks[win.subtask];
            // One lighting per window and camera: both observation steps share it.
            let lighting = (crop == Crop::Random && !jitter.is_off())
                .then(|| [jitter.draw(rng), jitter.draw(rng)]);
            let sigmas = (crop == Crop::Random && max_sigma > 0.0).then(|| {
                // At probability 1 no draw is made: runs from before the knob reproduce.
                let mut sigma = || {
                    let noisy = noise_probability >= 1.0 || rng.gen_bool(noise_probability);
                    if noisy {
                        rng.gen_range(0.0..=max_sigma)
                    } else {
                        0.0
                    }
                };
                [sigma(), sigma()]
            });
            for k in 0..to as i64 {
                let s = sample_at(st, win, k);
                for (cam, frames) in [&ep.front, &ep.wrist].into_iter().enumerate() {
                    let (y0, x0) = match crop {
                        Crop::Random => (rng.gen_range(0..=h - ch), rng.gen_range(0..=w - cw)),
                        Crop::Centre => ((h - ch) / 2, (w - cw) / 2),
                    };
                    let start = images[cam].len();
                    for y in y0..y0 + ch {
                        let row = &frames[s][(y * w + x0) * 3..(y * w + x0 + cw) * 3];
                        images[cam].extend_from_slice(row);
                    }
                    if let Some(lighting) = &lighting {
                        lighting[cam].apply(&mut images[cam][start..]);
                    }
                    if let (Some(n), Some(sigmas)) = (self.noise.as_mut(), &sigmas) {
                        n.apply_sigma(&mut images[cam][start..], sigmas[cam]);
                    }
                }
                states.extend(self.normalizer.state.normalize_row(&ep.states[s]));
            }
            for row in window_actions(ep, win, self.cfg) {
                actions.extend(self.normalizer.action.normalize_row(&row));
            }
            let train = &self.cfg.train;
            // No draw at probability 0 (or jitter 0): runs from before a knob reproduce.
            let dropped = crop == Crop::Random
                && train.trajectory_dropout_probability > 0.0
                && rng.gen_bool(train.trajectory_dropout_probability);
            if dropped {
                grids.resize(grids.len() + self.grid.cell_count(), 0.0);
                continue;
            }
            let shifted = crop == Crop::Random
                && train.trajectory_shift_cells > 0
                && rng.gen_bool(train.trajectory_shift_probability);
            let jittered = (crop == Crop::Random && train.trajectory_jitter_m > 0.0).then(|| {
                let tcp = &ep.tcp_in_base_m[st.start..st.end];
                jittered_path(&self.grid, tcp, train.trajectory_jitter_m, rng)
            });
            let path = jittered.as_deref().unwrap_or(&st.voxels);
            if shifted {
                let moved = shift_path(&self.grid, path, train.trajectory_shift_cells, rng);
                grids.extend(trajectory_grid(&self.grid, &moved));
            } else if jittered.is_some() {
                grids.extend(trajectory_grid(&self.grid, path));
            } else {
                grids.extend_from_slice(self.grid_of(win.episode, win.subtask));
            }
        }
        let (bi, toi, chi, cwi) = (b as i64, to as i64, ch as i64, cw as i64);
        let img = |v: &[u8]| {
            Tensor::from_slice(v)
                .reshape([bi, toi, chi, cwi, 3])
                .permute([0, 1, 4, 2, 3])
                .to_device(device)
                .to_kind(Kind::Float)
                / 127.5
                - 1.0
        };
        let [gm, gn, gk] = self.grid.dims().map(i64::from);
        Batch {
            front: img(&images[0]),
            wrist: img(&images[1]),
            state: Tensor::from_slice(&states)
                .reshape([bi, toi, a as i64])
                .to_device(device),
            action: Tensor::from_slice(&actions)
                .reshape([bi, t as i64, a as i64])
                .to_device(device),
            grid: Tensor::from_slice(&grids)
                .reshape([bi, 1, gm, gn, gk])
                .to_device(device),
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use tdp_geometry::WorkspaceConfig;

    use super::*;

    #[test]
    fn a_shifted_path_keeps_its_shape_and_stays_on_the_grid() {
        let grid = WorkspaceConfig {
            min_m: [0.0; 3],
            max_m: [0.6, 0.6, 0.6],
            dims: [6, 6, 6],
        }
        .grid()
        .unwrap();
        let cell = |i, j, k| Cell { i, j, k };
        // Spans axis i end to end, sits on the j = 0 border, in the middle of k.
        let path: Vec<Cell> = (0..6).map(|i| cell(i, 0, 2 + i % 2)).collect();
        let mut rng = StdRng::seed_from_u64(1);
        let mut moved_j = std::collections::BTreeSet::new();
        for _ in 0..200 {
            let moved = shift_path(&grid, &path, 2, &mut rng);
            let d = |a: &Cell, b: &Cell| {
                [
                    a.i as i64 - b.i as i64,
                    a.j as i64 - b.j as i64,
                    a.k as i64 - b.k as i64,
                ]
            };
            let offset = d(&moved[0], &path[0]);
            assert!(moved.iter().zip(&path).all(|(m, p)| d(m, p) == offset));
            assert_eq!(offset[0], 0, "the i axis is full: {offset:?}");
            assert!((0..=2).contains(&offset[1]), "{offset:?}");
            assert!((-2..=2).contains(&offset[2]), "{offset:?}");
            assert!(moved.iter().all(|c| c.j < 6 && c.k < 6));
            moved_j.insert(offset[1]);
        }
        assert_eq!(moved_j.len(), 3, "every allowed offset occurs: {moved_j:?}");
        assert_eq!(shift_path(&grid, &[], 1, &mut rng), Vec::<Cell>::new());
    }

    #[test]
    fn a_shifted_path_moves_whole_along_one_axis_and_stays_on_the_grid() {
        let grid = WorkspaceConfig {
            min_m: [0.2, -0.3, 0.0],
            max_m: [0.8, 0.3, 0.5],
            dims: [6, 6, 6],
        }
        .grid()
        .unwrap();
        let c = |i, j, k| Cell { i, j, k };
        let path = [c(0, 2, 5), c(1, 2, 4), c(2, 3, 0)];
        for key in 0..12 {
            let moved = shift_path_along_one_axis(&grid, &path, 2, key).unwrap();
            let delta: Vec<[i64; 3]> = path
                .iter()
                .zip(&moved)
                .map(|(a, b)| {
                    [
                        i64::from(b.i) - i64::from(a.i),
                        i64::from(b.j) - i64::from(a.j),
                        i64::from(b.k) - i64::from(a.k),
                    ]
                })
                .collect();
            // One offset for every cell, two cells along exactly one axis.
            assert!(delta.windows(2).all(|w| w[0] == w[1]), "{key}: {delta:?}");
            let d = delta[0];
            assert_eq!(d.iter().map(|v| v.abs()).sum::<i64>(), 2, "{key}: {d:?}");
            assert_eq!(d.iter().filter(|v| **v != 0).count(), 1, "{key}: {d:?}");
            assert!(moved.iter().all(|m| m.i < 6 && m.j < 6 && m.k < 6));
        }
        // A path spanning every level and row and column cannot move 2 cells anywhere.
        let span = [c(0, 0, 0), c(5, 5, 5)];
        assert_eq!(shift_path_along_one_axis(&grid, &span, 2, 0), None);
    }
}
