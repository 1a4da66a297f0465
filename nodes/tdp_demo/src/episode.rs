//! One demonstration bag → one [`Episode`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use fast_image_resize::Resizer;
use image::RgbImage;
use nalgebra::Point3;
use tdp_geometry::{fr3, Cell, JointMap, JointMapError, VoxelGrid};
use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::Header;
use tdp_rosbag::BagReader;
use tdp_vision::decode_color;

use crate::config::DemoConfig;
use crate::error::DemoError;
use crate::segment::{detect_events, GripperEvent};

/// The robot state at one control step, aligned to a front camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The front camera frame's header stamp; the state is interpolated to it [ns].
    pub stamp_ns: i64,
    /// Arm joint positions in `DemoConfig::arm_joints` order [rad].
    pub joints_rad: [f64; fr3::JOINTS],
    /// Sum of the finger joint positions [m].
    pub gripper_width_m: f64,
    /// The TCP (`fr3_hand_tcp`) position by forward kinematics [m, base frame].
    pub tcp_in_base: Point3<f64>,
}

/// A sub-task: the samples `start..end` of the episode, ending with a gripper event.
#[derive(Debug, Clone, PartialEq)]
pub struct SubTask {
    /// 0-based position in the episode.
    pub index: usize,
    /// First sample.
    pub start: usize,
    /// One past the last sample (the one where the gripper motion has settled).
    pub end: usize,
    pub ends_with: GripperEvent,
    /// The TCP positions of the sub-task's samples [m, base frame].
    pub tcp_path_in_base: Vec<Point3<f64>>,
    /// The path voxelised by [`VoxelGrid::voxelise_path`]: each newly entered cell once.
    pub voxels: Vec<Cell>,
}

impl SubTask {
    pub fn len(&self) -> usize {
        self.end - self.start
    }

    pub fn is_empty(&self) -> bool {
        self.end == self.start
    }
}

/// The policy's camera inputs per sample, made by camera_ingest's own decode + resize +
/// centre crop, so training sees exactly what the deployed node publishes.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyImages {
    pub width_px: u32,
    pub height_px: u32,
    /// One per sample.
    pub front: Vec<RgbImage>,
    /// One per sample.
    pub wrist: Vec<RgbImage>,
}

/// A demonstration at the control rate, split into sub-tasks.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The bag it came from.
    pub bag: PathBuf,
    /// Nominal control period [s].
    pub dt_s: f64,
    pub samples: Vec<Sample>,
    /// In order; samples after the last gripper event belong to none.
    pub subtasks: Vec<SubTask>,
    /// Present when asked for ([`LoadOptions::images`]).
    pub images: Option<PolicyImages>,
}

/// What to load besides states.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// Decode the front and wrist frames of every sample into policy images (a second
    /// pass over the bag; the planner does not need them, training does).
    pub images: bool,
}

/// A time series of fixed-width vectors, for linear interpolation.
#[derive(Default)]
struct Series {
    t_ns: Vec<i64>,
    values: Vec<Vec<f64>>,
}

impl Series {
    fn push(&mut self, t: i64, v: Vec<f64>) {
        self.t_ns.push(t);
        self.values.push(v);
    }

    fn sort(&mut self) {
        if self.t_ns.windows(2).all(|w| w[0] <= w[1]) {
            return;
        }
        let mut order: Vec<usize> = (0..self.t_ns.len()).collect();
        order.sort_by_key(|i| self.t_ns[*i]);
        self.t_ns = order.iter().map(|i| self.t_ns[*i]).collect();
        self.values = order.iter().map(|i| self.values[*i].clone()).collect();
    }

    /// Linear interpolation at `t` (clamped at the ends).
    fn at(&self, t: i64) -> Vec<f64> {
        let i = self.t_ns.partition_point(|x| *x <= t);
        if i == 0 {
            return self.values[0].clone();
        }
        if i == self.t_ns.len() {
            return self.values[i - 1].clone();
        }
        let (t0, t1) = (self.t_ns[i - 1], self.t_ns[i]);
        let f = if t1 > t0 {
            (t - t0) as f64 / (t1 - t0) as f64
        } else {
            0.0
        };
        let (a, b) = (&self.values[i - 1], &self.values[i]);
        a.iter().zip(b).map(|(a, b)| a + (b - a) * f).collect()
    }
}

/// Index of the stamp in sorted `stamps` nearest `t`.
fn nearest(stamps: &[i64], t: i64) -> usize {
    let i = stamps.partition_point(|x| *x < t);
    if i == 0 {
        0
    } else if i == stamps.len() || t - stamps[i - 1] <= stamps[i] - t {
        i - 1
    } else {
        i
    }
}

/// Camera frames of one topic: (stamp, per-topic message index), sorted by stamp.
type Frames = Vec<(i64, u64)>;

/// Reads one demonstration bag (bare `.mcap` or rosbag2 directory).
pub fn load_episode(
    bag_path: &Path,
    cfg: &DemoConfig,
    grid: &VoxelGrid,
    options: LoadOptions,
) -> Result<Episode, DemoError> {
    let bag = BagReader::open(bag_path)?;
    let topics = &cfg.topics;
    let (mut arm, mut gripper) = (Series::default(), Series::default());
    let (mut front, mut wrist): (Frames, Frames) = (Vec::new(), Vec::new());
    let (mut arm_names, mut finger_names) = (
        JointMap::new(&cfg.arm_joints),
        JointMap::new(&cfg.finger_joints),
    );
    let decode_err = |topic: &str, index: u64, e: tdp_msgs::cdr::CdrError| DemoError::Decode {
        bag: bag_path.into(),
        topic: topic.into(),
        index,
        message: e.to_string(),
    };
    for message in bag.messages() {
        let m = message?;
        let topic = m.topic.name.as_str();
        let (is_arm, is_gripper) = (
            topic == topics.arm_joint_states,
            topic == topics.gripper_joint_states,
        );
        if is_arm || is_gripper {
            let js: JointState =
                tdp_msgs::cdr::decode(&m.data).map_err(|e| decode_err(topic, m.index, e))?;
            let names = if is_arm {
                &mut arm_names
            } else {
                &mut finger_names
            };
            let values = names.positions(&js).map_err(|e| match e {
                JointMapError::Missing(missing, names) => DemoError::JointNames {
                    bag: bag_path.into(),
                    topic: topic.into(),
                    index: m.index,
                    missing,
                    names,
                },
                JointMapError::NonFinite(joint, value) => DemoError::NonFinite {
                    bag: bag_path.into(),
                    topic: topic.into(),
                    index: m.index,
                    joint,
                    value,
                },
                lengths @ JointMapError::Lengths { .. } => DemoError::Decode {
                    bag: bag_path.into(),
                    topic: topic.into(),
                    index: m.index,
                    message: lengths.to_string(),
                },
            })?;
            let t = js.header.stamp.to_ns();
            if is_arm {
                arm.push(t, values);
            } else {
                gripper.push(t, vec![values.iter().sum()]);
            }
        } else if topic == topics.front_color || topic == topics.wrist_color {
            // Header is an Image's first field; decoding only it skips copying the pixels.
            let h: Header =
                tdp_msgs::cdr::decode(&m.data).map_err(|e| decode_err(topic, m.index, e))?;
            let frames = if topic == topics.front_color {
                &mut front
            } else {
                &mut wrist
            };
            frames.push((h.stamp.to_ns(), m.index));
        }
    }
    let missing = |topic: &str| DemoError::MissingTopic {
        bag: bag_path.into(),
        topic: topic.into(),
    };
    for (empty, topic) in [
        (arm.t_ns.is_empty(), &topics.arm_joint_states),
        (gripper.t_ns.is_empty(), &topics.gripper_joint_states),
        (front.is_empty(), &topics.front_color),
        (wrist.is_empty(), &topics.wrist_color),
    ] {
        if empty {
            return Err(missing(topic));
        }
    }
    arm.sort();
    gripper.sort();
    front.sort_unstable();
    wrist.sort_unstable();
    let front_t: Vec<i64> = front.iter().map(|f| f.0).collect();
    let wrist_t: Vec<i64> = wrist.iter().map(|f| f.0).collect();

    // Samples on a fixed grid from the first moment every stream has data, each moved to
    // the nearest front frame so images and states are of the same instant.
    let t_begin = [arm.t_ns[0], gripper.t_ns[0], front_t[0], wrist_t[0]]
        .into_iter()
        .max()
        .unwrap_or_default();
    let t_end = [
        *arm.t_ns.last().unwrap_or(&0),
        *gripper.t_ns.last().unwrap_or(&0),
        *front_t.last().unwrap_or(&0),
        *wrist_t.last().unwrap_or(&0),
    ]
    .into_iter()
    .min()
    .unwrap_or_default();
    let tolerance_ns = (cfg.frame_tolerance_ms * 1e6) as i64;
    let dt_ns = cfg.dt_ns();
    let first = front_t.partition_point(|t| *t < t_begin);
    let mut samples = Vec::new();
    let mut chosen: Vec<(usize, usize)> = Vec::new(); // (front idx, wrist idx) per sample
    if first < front_t.len() {
        let t0 = front_t[first];
        let mut k = 0i64;
        while t0 + k * dt_ns <= t_end {
            let g = t0 + k * dt_ns;
            k += 1;
            let gap = |topic: &str, at: i64| DemoError::FrameGap {
                bag: bag_path.into(),
                topic: topic.into(),
                at_s: (at - t0) as f64 * 1e-9,
                tolerance_ms: cfg.frame_tolerance_ms,
            };
            let f = nearest(&front_t, g);
            let t = front_t[f];
            if (t - g).abs() > tolerance_ns || chosen.last().is_some_and(|c| c.0 == f) {
                return Err(gap(&topics.front_color, g));
            }
            if t > t_end {
                break;
            }
            let w = nearest(&wrist_t, t);
            if (wrist_t[w] - t).abs() > tolerance_ns {
                return Err(gap(&topics.wrist_color, t));
            }
            let q = arm.at(t);
            let joints_rad: [f64; fr3::JOINTS] = std::array::from_fn(|j| q[j]);
            samples.push(Sample {
                stamp_ns: t,
                joints_rad,
                gripper_width_m: gripper.at(t)[0],
                tcp_in_base: fr3::base_from_tcp(&joints_rad) * Point3::origin(),
            });
            chosen.push((f, w));
        }
    }
    if samples.len() < cfg.min_samples {
        return Err(DemoError::TooShort {
            bag: bag_path.into(),
            samples: samples.len(),
            needed: cfg.min_samples,
        });
    }

    let widths: Vec<f64> = samples.iter().map(|s| s.gripper_width_m).collect();
    let dt_s = 1.0 / cfg.control_rate_hz;
    let events = detect_events(&widths, dt_s, &cfg.gripper);
    if !events.iter().any(|e| e.kind == GripperEvent::Close) {
        let (min_m, max_m) = widths
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), w| {
                (a.min(*w), b.max(*w))
            });
        return Err(DemoError::GripperNeverCloses {
            bag: bag_path.into(),
            min_m,
            max_m,
        });
    }
    let mut subtasks = Vec::with_capacity(events.len());
    let mut start = 0;
    for (index, e) in events.iter().enumerate() {
        let end = e.end + 1;
        let tcp_path_in_base: Vec<Point3<f64>> =
            samples[start..end].iter().map(|s| s.tcp_in_base).collect();
        subtasks.push(SubTask {
            index,
            start,
            end,
            ends_with: e.kind,
            voxels: grid.voxelise_path(&tcp_path_in_base),
            tcp_path_in_base,
        });
        start = end;
    }

    let images = if options.images {
        let frame_of = |frames: &Frames, idx: usize| frames[idx].1;
        Some(load_images(
            &bag,
            bag_path,
            cfg,
            chosen
                .iter()
                .map(|(f, w)| (frame_of(&front, *f), frame_of(&wrist, *w)))
                .collect(),
        )?)
    } else {
        None
    };
    Ok(Episode {
        bag: bag_path.into(),
        dt_s,
        samples,
        subtasks,
        images,
    })
}

/// Second pass: decodes the chosen frames (per-topic message indices per sample).
fn load_images(
    bag: &BagReader,
    bag_path: &Path,
    cfg: &DemoConfig,
    chosen: Vec<(u64, u64)>,
) -> Result<PolicyImages, DemoError> {
    let policy_image = cfg.policy_image;
    let mut want_front: HashMap<u64, Vec<usize>> = HashMap::new();
    let mut want_wrist: HashMap<u64, Vec<usize>> = HashMap::new();
    for (s, (f, w)) in chosen.iter().enumerate() {
        want_front.entry(*f).or_default().push(s);
        want_wrist.entry(*w).or_default().push(s);
    }
    let n = chosen.len();
    let mut front: Vec<Option<RgbImage>> = vec![None; n];
    let mut wrist: Vec<Option<RgbImage>> = vec![None; n];
    let mut resizer = Resizer::new();
    for message in bag.messages() {
        let m = message?;
        let topic = m.topic.name.as_str();
        let (want, out, is_wrist) = if topic == cfg.topics.front_color {
            (&want_front, &mut front, false)
        } else if topic == cfg.topics.wrist_color {
            (&want_wrist, &mut wrist, true)
        } else {
            continue;
        };
        let Some(slots) = want.get(&m.index) else {
            continue;
        };
        let bad = |message: String| DemoError::Image {
            bag: bag_path.into(),
            topic: topic.into(),
            index: m.index,
            message,
        };
        let msg: Image = tdp_msgs::cdr::decode(&m.data).map_err(|e| bad(e.to_string()))?;
        let rgb = decode_color(&msg).map_err(|e| bad(e.to_string()))?;
        let policy = if is_wrist {
            policy_image.wrist(&rgb, &mut resizer)
        } else {
            policy_image.front(&rgb, &mut resizer)
        };
        for s in slots {
            out[*s] = Some(policy.clone());
        }
    }
    let complete = |v: Vec<Option<RgbImage>>, topic: &str| {
        v.into_iter()
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| DemoError::Image {
                bag: bag_path.into(),
                topic: topic.into(),
                index: 0,
                message: "a frame seen in the first pass was missing in the second".into(),
            })
    };
    Ok(PolicyImages {
        width_px: policy_image.width_px,
        height_px: policy_image.height_px,
        front: complete(front, &cfg.topics.front_color)?,
        wrist: complete(wrist, &cfg.topics.wrist_color)?,
    })
}

/// The episode bags in a recording folder (`DIR/episode_NNNN/` directories or bare
/// `.mcap` files, ground-truth `*.sim.mcap` excluded), sorted by name.
pub fn episode_bags(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut bags = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let p = entry?.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        let is_bag_dir = p.is_dir()
            && (p.join("metadata.yaml").exists()
                || std::fs::read_dir(&p)?
                    .filter_map(Result::ok)
                    .any(|e| e.path().extension().is_some_and(|x| x == "mcap")));
        let is_bare = p.is_file() && name.ends_with(".mcap") && !name.ends_with(".sim.mcap");
        if is_bag_dir || is_bare {
            bags.push(p);
        }
    }
    bags.sort();
    Ok(bags)
}

/// Every episode of a recording folder, each with its result: callers report the
/// failures (with [`DemoError::reason`]) and use the rest.
pub fn load_episodes(
    dir: &Path,
    cfg: &DemoConfig,
    grid: &VoxelGrid,
    options: LoadOptions,
) -> std::io::Result<Vec<(PathBuf, Result<Episode, DemoError>)>> {
    Ok(episode_bags(dir)?
        .into_iter()
        .map(|b| {
            let r = load_episode(&b, cfg, grid, options);
            (b, r)
        })
        .collect())
}
