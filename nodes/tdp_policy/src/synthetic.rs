//! Stand-in inputs for benchmarks and tests without a robot: policy images as
//! camera_ingest publishes them and joint states as franka_ros2's drivers do, stamped by
//! the caller. The arm is wherever `q_rad` says (a test moves it, a benchmark lets it
//! follow the commanded trajectory).

use tdp_geometry::fr3::{JOINTS, READY_POSE_RAD};
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::Header;

pub struct SyntheticRobot {
    image_px: u32,
    patterns: Vec<Vec<u8>>,
    frame: usize,
    pub arm_joints: Vec<String>,
    pub finger_joints: Vec<String>,
    pub q_rad: [f64; JOINTS],
    pub width_m: f64,
}

fn header(stamp_ns: i64) -> Header {
    Header {
        stamp: Time::from_ns(stamp_ns),
        frame_id: String::new(),
    }
}

impl SyntheticRobot {
    /// An FR3 at the ready pose with the hand open, and `image_px` square rgb8 images.
    pub fn new(image_px: u32) -> Self {
        let n = image_px * image_px * 3;
        Self {
            image_px,
            // A few different frames, so consecutive observations differ.
            patterns: (0..8u32)
                .map(|s| (0..n).map(|i| ((i * 31 + s * 97) % 253) as u8).collect())
                .collect(),
            frame: 0,
            arm_joints: (1..=JOINTS).map(|j| format!("fr3_joint{j}")).collect(),
            finger_joints: vec!["fr3_finger_joint1".into(), "fr3_finger_joint2".into()],
            q_rad: READY_POSE_RAD,
            width_m: 0.08,
        }
    }

    /// The next camera frame (front and wrist alike), rgb8.
    pub fn image(&mut self, stamp_ns: i64) -> Image {
        self.frame += 1;
        Image {
            header: header(stamp_ns),
            height: self.image_px,
            width: self.image_px,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: self.image_px * 3,
            data: self.patterns[self.frame % self.patterns.len()].clone(),
        }
    }

    /// `/franka/joint_states`.
    pub fn arm_state(&self, stamp_ns: i64) -> JointState {
        JointState {
            header: header(stamp_ns),
            name: self.arm_joints.clone(),
            position: self.q_rad.to_vec(),
            velocity: vec![0.0; JOINTS],
            effort: vec![0.0; JOINTS],
        }
    }

    /// `/franka_gripper/joint_states` (each finger is width/2).
    pub fn gripper_state(&self, stamp_ns: i64) -> JointState {
        JointState {
            header: header(stamp_ns),
            name: self.finger_joints.clone(),
            position: vec![self.width_m / 2.0; 2],
            velocity: vec![0.0; 2],
            effort: vec![0.0; 2],
        }
    }
}
