//! The real drivers' messages, built from the twin's state: franka_ros2's joint states,
//! franka_gripper's joint states, realsense2_camera's images and camera info, and the
//! static transforms. The DDS node and the recorder both use these, so a recorded
//! demo and a live twin look the same.

use nalgebra::Isometry3;
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::geometry_msgs::msg::{Point, Pose, PoseArray, Quaternion, TransformStamped};
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image, JointState};
use tdp_msgs::std_msgs::msg::{Header, String as RosString};
use tdp_msgs::tdp_msgs::msg::SubTask;
use tdp_msgs::tf2_msgs::msg::TFMessage;

use crate::cell::Cell;
use crate::sim::{Frame, Sim};

pub const BASE_FRAME: &str = "fr3_link0";
pub const HAND_FRAME: &str = "fr3_hand";
pub const FRONT_OPTICAL_FRAME: &str = "camera_color_optical_frame";
pub const WRIST_OPTICAL_FRAME: &str = "wrist_camera_color_optical_frame";

pub fn header(t_ns: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_ns(t_ns as i64),
        frame_id: frame.into(),
    }
}

/// `/franka/joint_states`: position, velocity and torque of the 7 arm joints.
pub fn arm_joint_state(sim: &Sim, names: &[String], t_ns: u64) -> JointState {
    JointState {
        header: header(t_ns, ""),
        name: names.to_vec(),
        position: sim.arm_positions_rad().to_vec(),
        velocity: sim.arm_velocities_rad_s().to_vec(),
        effort: sim.arm_efforts_nm().to_vec(),
    }
}

/// `/franka_gripper/joint_states`: each finger at width / 2.
pub fn gripper_joint_state(sim: &Sim, prefix: &str, t_ns: u64) -> JointState {
    let [a, b] = sim.finger_positions_m();
    JointState {
        header: header(t_ns, ""),
        name: vec![
            format!("{prefix}fr3_finger_joint1"),
            format!("{prefix}fr3_finger_joint2"),
        ],
        position: vec![a, b],
        velocity: vec![0.0, 0.0],
        effort: vec![0.0, 0.0],
    }
}

/// Pinhole intrinsics of a MuJoCo camera (square pixels, principal point at the image
/// centre in ROS's pixel-centre convention): (fx, fy, cx, cy).
pub fn intrinsics(width_px: u32, height_px: u32, fovy_deg: f64) -> (f64, f64, f64, f64) {
    let fy = height_px as f64 / 2.0 / (fovy_deg.to_radians() / 2.0).tan();
    (
        fy,
        fy,
        width_px as f64 / 2.0 - 0.5,
        height_px as f64 / 2.0 - 0.5,
    )
}

pub fn camera_info(
    width_px: u32,
    height_px: u32,
    fovy_deg: f64,
    frame: &str,
    t_ns: u64,
) -> CameraInfo {
    let (fx, fy, cx, cy) = intrinsics(width_px, height_px, fovy_deg);
    tdp_vision::Intrinsics {
        fx,
        fy,
        cx,
        cy,
        width_px,
        height_px,
    }
    .camera_info(header(t_ns, frame))
}

/// A colour image (rgb8) and, for the front camera, the aligned depth (16UC1 mm, 0 = no
/// data beyond 10 m), both with the same stamp as realsense2_camera publishes them.
pub fn images(frame: &Frame, frame_id: &str, t_ns: u64) -> (Image, Option<Image>) {
    let color = Image {
        header: header(t_ns, frame_id),
        height: frame.height_px,
        width: frame.width_px,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: frame.width_px * 3,
        data: frame.rgb.clone(),
    };
    let depth = frame.depth_m.as_ref().map(|d| Image {
        header: header(t_ns, frame_id),
        height: frame.height_px,
        width: frame.width_px,
        encoding: "16UC1".into(),
        is_bigendian: 0,
        step: frame.width_px * 2,
        data: d
            .iter()
            .flat_map(|m| {
                let mm = if m.is_finite() && *m < 10.0 {
                    (m * 1000.0).round() as u16
                } else {
                    0
                };
                mm.to_le_bytes()
            })
            .collect(),
    });
    (color, depth)
}

fn transform(parent: &str, child: &str, pose: &Isometry3<f64>, t_ns: u64) -> TransformStamped {
    tdp_geometry::tf::transform_stamped(header(t_ns, parent), child, pose)
}

/// `/tf_static`: both cameras' optical frames (front in the base, wrist in the hand).
pub fn static_transforms(
    base_from_front: &Isometry3<f64>,
    wrist_mount: crate::model::WristMount,
    t_ns: u64,
) -> TFMessage {
    TFMessage {
        transforms: vec![
            transform(BASE_FRAME, FRONT_OPTICAL_FRAME, base_from_front, t_ns),
            transform(
                HAND_FRAME,
                WRIST_OPTICAL_FRAME,
                &crate::model::hand_from_wrist_optical(wrist_mount),
                t_ns,
            ),
        ],
    }
}

/// Periodic streams at a rate [Hz] on sim time: each `due` at most once per call, and a
/// physics step longer than the period skips ahead rather than bursting.
#[derive(Debug, Clone, Copy)]
pub struct Period {
    period_s: f64,
    next_s: f64,
}

impl Period {
    pub fn new(hz: f64) -> Self {
        Self {
            period_s: 1.0 / hz,
            next_s: 0.0,
        }
    }

    pub fn due(&mut self, now_s: f64) -> bool {
        if now_s + 1e-9 < self.next_s {
            return false;
        }
        while self.next_s <= now_s + 1e-9 {
            self.next_s += self.period_s;
        }
        true
    }
}

fn ros_pose(p: &Isometry3<f64>) -> Pose {
    Pose {
        position: Point {
            x: p.translation.x,
            y: p.translation.y,
            z: p.translation.z,
        },
        orientation: Quaternion {
            x: p.rotation.i,
            y: p.rotation.j,
            z: p.rotation.k,
            w: p.rotation.w,
        },
    }
}

/// `/sim/expert/path`: TCP waypoints in the base frame.
pub fn pose_array(path: &[Isometry3<f64>], t_ns: u64) -> PoseArray {
    PoseArray {
        header: header(t_ns, BASE_FRAME),
        poses: path.iter().map(ros_pose).collect(),
    }
}

/// `/sim/objects`: each object's pose in the base frame, child frame = object name.
pub fn object_transforms(cell: &Cell, t_ns: u64) -> TFMessage {
    TFMessage {
        transforms: cell
            .episode
            .objects
            .iter()
            .zip(cell.sim.object_states())
            .map(|(o, s)| {
                let pose = Isometry3::from_parts(s.position_m.into(), s.orientation);
                transform(BASE_FRAME, &o.name, &pose, t_ns)
            })
            .collect(),
    }
}

/// `/sim/subtask`: the cell's current sub-task.
pub fn subtask(cell: &Cell, plan_id: &str, t_ns: u64) -> SubTask {
    let index = cell.progress.current;
    let spec = &cell.episode.subtasks[index];
    SubTask {
        header: header(t_ns, BASE_FRAME),
        plan_id: plan_id.into(),
        index: index as u32,
        count: cell.episode.subtasks.len() as u32,
        description: spec.description.clone(),
        ends_with_gripper: spec.ends_with.as_str().into(),
    }
}

/// `/sim/subtask_result`: which sub-task ended, how, and when (sim time [s]).
/// `/sim/controller_audit`: the [`crate::audit::AuditReport`] as JSON.
pub fn audit_message(report: &crate::audit::AuditReport) -> RosString {
    RosString {
        data: serde_json::to_string(report).expect("plain data serialises"),
    }
}

pub fn subtask_result(index: usize, success: bool, t_s: f64) -> RosString {
    RosString {
        data: format!("{{\"subtask\": {index}, \"success\": {success}, \"t_s\": {t_s:.3}}}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_follow_the_field_of_view() {
        let (fx, fy, cx, cy) = intrinsics(640, 480, 42.0);
        assert!((fy - 625.3).abs() < 0.5, "{fy}");
        assert_eq!((fx, cx, cy), (fy, 319.5, 239.5));
    }

    #[test]
    fn depth_is_millimetres_with_zero_for_no_data() {
        let frame = Frame {
            width_px: 3,
            height_px: 1,
            rgb: vec![0; 9],
            depth_m: Some(vec![0.5, f32::INFINITY, 1.2345]),
        };
        let (_, depth) = images(&frame, "f", 0);
        let d = depth.unwrap();
        let mm: Vec<u16> = d
            .data
            .chunks(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        assert_eq!(mm, vec![500, 0, 1235]);
        assert_eq!((d.encoding.as_str(), d.step), ("16UC1", 6));
    }
}
