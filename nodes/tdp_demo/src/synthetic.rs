//! Synthetic demonstration bags with the real drivers' topics, for tests and for trying
//! the dataset/training pipeline before the digital twin's recordings exist.
//!
//! The arm moves in joint space between four key poses (start, pick, place, retreat)
//! with smooth blends; the gripper closes at the pick and opens at the place. The front
//! camera (pose from camera_ingest's shipped config) and a wrist camera looking along
//! the TCP's z axis are ray-cast by `tdp_vision::synthetic`, with a red block that
//! travels in the gripper between close and open, so images carry the task state.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Vector3};
use tdp_geometry::fr3;
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image, JointState};
use tdp_msgs::std_msgs::msg::Header;
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_rosbag::{BagError, BagWriter, Durability, QosProfile, WriterOptions};
use tdp_vision::synthetic::{render, to_messages, SceneBox};
use tdp_vision::Intrinsics;

use crate::config::DemoConfig;

/// What to record. `Default` is a clean 5 s pick-and-place.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticDemo {
    /// Bag start time [ns since the epoch].
    pub start_ns: u64,
    pub duration_s: f64,
    /// Arm joint_states rate (the real driver: 1 kHz) [Hz].
    pub arm_rate_hz: f64,
    /// Gripper joint_states rate [Hz].
    pub gripper_rate_hz: f64,
    /// Both cameras [Hz].
    pub camera_rate_hz: f64,
    pub image_width_px: u32,
    pub image_height_px: u32,
    /// When the gripper starts closing; `None` = it never closes [s].
    pub close_at_s: Option<f64>,
    /// When it starts opening; `None` = it stays closed [s].
    pub open_at_s: Option<f64>,
    /// Added to joint 1 at the pick and place poses: varies the episode [rad].
    pub yaw_offset_rad: f64,
    /// Arm joint names as published.
    pub arm_joint_names: Vec<String>,
    /// A topic left out of the recording.
    pub omit_topic: Option<String>,
    /// Arm joint 4 becomes NaN in the message nearest this time [s].
    pub nan_at_s: Option<f64>,
}

impl Default for SyntheticDemo {
    fn default() -> Self {
        Self {
            start_ns: 1_765_000_000_000_000_000,
            duration_s: 5.0,
            arm_rate_hz: 200.0,
            gripper_rate_hz: 30.0,
            camera_rate_hz: 30.0,
            image_width_px: 64,
            image_height_px: 48,
            close_at_s: Some(1.5),
            open_at_s: Some(3.2),
            yaw_offset_rad: 0.0,
            arm_joint_names: DemoConfig::default().arm_joints,
            omit_topic: None,
            nan_at_s: None,
        }
    }
}

/// Open and closed gripper widths [m] (the block is 4 cm wide).
pub const OPEN_WIDTH_M: f64 = 0.08;
pub const CLOSED_WIDTH_M: f64 = 0.04;
/// How long a close or open takes [s].
const GRIPPER_MOTION_S: f64 = 0.4;

impl SyntheticDemo {
    /// Joint positions at `t_s`: smooth blends between the key poses.
    pub fn joints_at(&self, t_s: f64) -> [f64; fr3::JOINTS] {
        let r = fr3::READY_POSE_RAD;
        let y = self.yaw_offset_rad;
        let pose =
            |d: [f64; fr3::JOINTS]| -> [f64; fr3::JOINTS] { std::array::from_fn(|j| r[j] + d[j]) };
        // TCP pointing down at about (0.49, 0.13, 0.03) and (0.51, -0.13, 0.07) m.
        let pick = pose([0.25 + y, 1.25, 0.0, 0.0, 0.0, 1.25, 0.0]);
        let place = pose([-0.25 + y, 1.2, 0.0, 0.1, 0.0, 1.1, 0.0]);
        let close = self.close_at_s.unwrap_or(0.3 * self.duration_s);
        let open = self.open_at_s.unwrap_or(0.65 * self.duration_s);
        // (time, pose): hold at the pick while closing and at the place while opening.
        let keys = [
            (0.0, r),
            (close, pick),
            (close + GRIPPER_MOTION_S, pick),
            (open, place),
            (open + GRIPPER_MOTION_S, place),
            (self.duration_s, pose([0.0, 0.1, 0.0, 0.1, 0.0, 0.0, 0.0])),
        ];
        let i = keys
            .windows(2)
            .position(|w| t_s < w[1].0)
            .unwrap_or(keys.len() - 2);
        let ((t0, a), (t1, b)) = (keys[i], keys[i + 1]);
        let f = ((t_s - t0) / (t1 - t0).max(1e-9)).clamp(0.0, 1.0);
        let s = f * f * (3.0 - 2.0 * f);
        std::array::from_fn(|j| a[j] + (b[j] - a[j]) * s)
    }

    /// Gripper width at `t_s` [m].
    pub fn width_at(&self, t_s: f64) -> f64 {
        let ramp =
            |t0: Option<f64>| t0.map_or(0.0, |t0| ((t_s - t0) / GRIPPER_MOTION_S).clamp(0.0, 1.0));
        let closed = ramp(self.close_at_s) - ramp(self.open_at_s);
        OPEN_WIDTH_M - (OPEN_WIDTH_M - CLOSED_WIDTH_M) * closed
    }
}

fn header(ns: u64, frame_id: &str) -> Header {
    Header {
        stamp: Time::from_ns(ns as i64),
        frame_id: frame_id.into(),
    }
}

/// The synthetic scene's front camera (its optical frame in the base frame, written to the
/// bag's /tf_static): 1.3 m in front of the robot, 0.9 m up, looking at the table centre,
/// like the default `T_base_camera` of config/camera_ingest.yaml.
pub fn front_camera_pose() -> Isometry3<f64> {
    tdp_geometry::PoseConfig {
        translation_m: [1.3, 0.0, 0.9],
        rotation_xyzw: [-0.660948, -0.660948, 0.251292, 0.251292],
    }
    .to_isometry()
    .expect("a unit quaternion")
}

/// Writes the demonstration to `path` (a rosbag2 directory, or a bare file if it ends in
/// `.mcap`) and returns what [`BagWriter::finish`] returns.
pub fn write_demo_bag(path: &Path, demo: &SyntheticDemo) -> Result<PathBuf, BagError> {
    let cfg = DemoConfig::default();
    let t = &cfg.topics;
    let mut bag = BagWriter::create(path, &WriterOptions::default())?;
    let sensor = [QosProfile::sensor_data()];
    let latched = [QosProfile {
        durability: Durability::TransientLocal,
        depth: 1,
        ..QosProfile::ros_default()
    }];
    let wanted = |topic: &str| demo.omit_topic.as_deref() != Some(topic);
    let arm = bag.add_typed_topic::<JointState>(&t.arm_joint_states, &sensor)?;
    let gripper = bag.add_typed_topic::<JointState>(&t.gripper_joint_states, &sensor)?;
    let color = bag.add_typed_topic::<Image>(&t.front_color, &sensor)?;
    let depth = bag.add_typed_topic::<Image>(&t.front_depth, &sensor)?;
    let info = bag.add_typed_topic::<CameraInfo>(&t.front_camera_info, &sensor)?;
    let wrist = bag.add_typed_topic::<Image>(&t.wrist_color, &sensor)?;
    let tf_static = bag.add_typed_topic::<TFMessage>("/tf_static", &latched)?;

    let base_from_front = front_camera_pose();
    let (w, h) = (demo.image_width_px, demo.image_height_px);
    let focal = f64::from(w) * 0.9;
    let (cx, cy) = (f64::from(w - 1) / 2.0, f64::from(h - 1) / 2.0);
    let k = Intrinsics::new(focal, focal, cx, cy, w, h)
        .map_err(|e| invalid(path, format!("synthetic intrinsics: {e}")))?;
    let t0 = demo.start_ns;
    let pose = tdp_geometry::tf::transform_stamped(
        header(t0, "fr3_link0"),
        "camera_color_optical_frame",
        &base_from_front,
    );
    bag.write_message(
        tf_static,
        t0,
        &TFMessage {
            transforms: vec![pose],
        },
    )?;

    // Every stream on its own clock, merged in time order as a recorder would write them.
    let period = |hz: f64| (1e9 / hz).round() as u64;
    let streams = [
        (0u8, period(demo.arm_rate_hz)),
        (1, period(demo.gripper_rate_hz)),
        (2, period(demo.camera_rate_hz)),
    ];
    let end_ns = t0 + (demo.duration_s * 1e9) as u64;
    let mut next = streams.map(|(s, _)| (s, t0));
    let nan_ns = demo.nan_at_s.map(|s| t0 + (s * 1e9) as u64);
    let arm_period = streams[0].1;
    while let Some(&(stream, now)) = next
        .iter()
        .filter(|(_, t)| *t <= end_ns)
        .min_by_key(|n| n.1)
    {
        next[stream as usize].1 += streams[stream as usize].1;
        let t_s = (now - t0) as f64 * 1e-9;
        match stream {
            0 if wanted(&t.arm_joint_states) => {
                let mut position = demo.joints_at(t_s).to_vec();
                if nan_ns.is_some_and(|n| n.abs_diff(now) < arm_period / 2 + 1) {
                    position[3] = f64::NAN;
                }
                let msg = JointState {
                    header: header(now, ""),
                    name: demo.arm_joint_names.clone(),
                    velocity: vec![0.0; position.len()],
                    effort: vec![0.0; position.len()],
                    position,
                };
                bag.write_message(arm, now, &msg)?;
            }
            1 if wanted(&t.gripper_joint_states) => {
                let half = demo.width_at(t_s) / 2.0;
                let msg = JointState {
                    header: header(now, ""),
                    name: cfg.finger_joints.clone(),
                    position: vec![half, half],
                    velocity: vec![0.0, 0.0],
                    effort: vec![0.0, 0.0],
                };
                bag.write_message(gripper, now, &msg)?;
            }
            2 => {
                let q = demo.joints_at(t_s);
                let tcp = fr3::base_from_tcp(&q);
                let scene = scene_at(demo, t_s, &tcp);
                let (rgb, d) = render(&k, &base_from_front, &scene);
                let hdr = header(now, "camera_color_optical_frame");
                let (c_msg, d_msg) = to_messages(&rgb, &d, &hdr);
                if wanted(&t.front_color) {
                    bag.write_message(color, now, &c_msg)?;
                }
                if wanted(&t.front_depth) {
                    bag.write_message(depth, now, &d_msg)?;
                }
                if wanted(&t.front_camera_info) {
                    bag.write_message(info, now, &k.camera_info(hdr))?;
                }
                if wanted(&t.wrist_color) {
                    // The wrist camera sits 8 cm behind the TCP, looking along its z.
                    let base_from_wrist = tcp * Isometry3::translation(0.0, 0.0, -0.08);
                    let (wrgb, wd) = render(&k, &base_from_wrist, &scene);
                    let (w_msg, _) =
                        to_messages(&wrgb, &wd, &header(now, "wrist_camera_color_optical_frame"));
                    bag.write_message(wrist, now, &w_msg)?;
                }
            }
            _ => {}
        }
    }
    bag.finish()
}

/// The blocks: the red one sits at the pick until grasped, rides under the TCP while
/// closed and stays where it was released; the blue one is the place target's marker.
fn scene_at(demo: &SyntheticDemo, t_s: f64, base_from_tcp: &Isometry3<f64>) -> Vec<SceneBox> {
    let half = Vector3::new(0.02, 0.02, 0.02);
    let at_time = |s: f64| fr3::base_from_tcp(&demo.joints_at(s)) * Point3::origin();
    let held = demo.close_at_s.is_some_and(|c| t_s >= c + GRIPPER_MOTION_S)
        && demo.open_at_s.is_none_or(|o| t_s < o + GRIPPER_MOTION_S);
    let centre = if held {
        base_from_tcp * Point3::origin()
    } else if demo.open_at_s.is_some_and(|o| t_s >= o + GRIPPER_MOTION_S) {
        at_time(demo.open_at_s.unwrap_or_default())
    } else {
        let pick = at_time(demo.close_at_s.unwrap_or(1.5));
        Point3::new(pick.x, pick.y, 0.02)
    };
    let place = at_time(demo.open_at_s.unwrap_or(3.2));
    vec![
        SceneBox {
            min_in_base: centre - half,
            max_in_base: centre + half,
            color: [200, 30, 30],
        },
        SceneBox {
            min_in_base: Point3::new(place.x - 0.03, place.y - 0.03, 0.0),
            max_in_base: Point3::new(place.x + 0.03, place.y + 0.03, 0.01),
            color: [30, 60, 200],
        },
    ]
}

fn invalid(path: &Path, message: String) -> BagError {
    BagError::Invalid {
        path: path.into(),
        message,
    }
}
