//! `tdp bag sample`: a small recording of every topic the system speaks, for trying the
//! tools without a robot (bundled as `bags/tdp_sample.mcap`).

use std::f64::consts::PI;
use std::path::Path;

use camera_ingest::config::CameraIngestConfig;
use nalgebra::Point3;
use tdp_geometry::{Cell, VoxelGrid};
use tdp_msgs::builtin_interfaces::msg::{Duration as RosDuration, Time};
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image, JointState};
use tdp_msgs::std_msgs::msg::{Header, String as RosString};
use tdp_msgs::tdp_msgs::msg::{ActionChunk, SubTask, TaskPlan, VoxelTrajectory};
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_msgs::trajectory_msgs::msg::{JointTrajectory, JointTrajectoryPoint};
use tdp_rosbag::{BagWriter, Durability, QosProfile, WriterOptions};
use tdp_vision::synthetic::{render, to_messages, SceneBox};
use tdp_vision::Intrinsics;

/// Fixed start (2025-12-06T05:33:20Z) so the file is byte-for-byte reproducible.
const START_NS: u64 = 1_765_000_000_000_000_000;
const JOINTS: usize = 7;
const WIDTH_PX: u32 = 160;
const HEIGHT_PX: u32 = 120;
/// Pinhole intrinsics of the sample camera [px].
const FOCAL_PX: f64 = 140.0;

fn stamp(ns: u64) -> Time {
    Time::from_ns(ns as i64)
}

fn header(ns: u64, frame_id: &str) -> Header {
    Header {
        stamp: stamp(ns),
        frame_id: frame_id.into(),
    }
}

fn joint_names() -> Vec<String> {
    (1..=JOINTS).map(|j| format!("fr3_joint{j}")).collect()
}

/// A smooth arm motion around the FR3's ready pose [rad].
fn arm_position(t_s: f64) -> [f64; JOINTS] {
    let ready = [
        0.0,
        -PI / 4.0,
        0.0,
        -3.0 * PI / 4.0,
        0.0,
        PI / 2.0,
        PI / 4.0,
    ];
    std::array::from_fn(|j| ready[j] + 0.1 * (2.0 * PI * 0.5 * t_s + j as f64).sin())
}

pub fn write(path: &Path, overwrite: bool) -> anyhow::Result<u64> {
    // Small chunks, so that even this little file has several (as long recordings do).
    let mut bag = BagWriter::create(
        path,
        &WriterOptions {
            chunk_size: 8 * 1024,
            overwrite,
            ..WriterOptions::default()
        },
    )?;
    let reliable = [QosProfile::ros_default()];
    let sensor = [QosProfile::sensor_data()];
    let latched = [QosProfile {
        durability: Durability::TransientLocal,
        depth: 1,
        ..QosProfile::ros_default()
    }];

    let arm = bag.add_typed_topic::<JointState>("/franka/joint_states", &reliable)?;
    let gripper = bag.add_typed_topic::<JointState>("/franka_gripper/joint_states", &sensor)?;
    let color = bag.add_typed_topic::<Image>("/camera/camera/color/image_raw", &sensor)?;
    let depth =
        bag.add_typed_topic::<Image>("/camera/camera/aligned_depth_to_color/image_raw", &sensor)?;
    let info = bag.add_typed_topic::<CameraInfo>("/camera/camera/color/camera_info", &sensor)?;
    let tf_static = bag.add_typed_topic::<TFMessage>("/tf_static", &latched)?;
    let instruction = bag.add_typed_topic::<RosString>("/tdp/instruction", &reliable)?;
    let plan = bag.add_typed_topic::<TaskPlan>("/tdp/plan", &latched)?;
    let subtask = bag.add_typed_topic::<SubTask>("/tdp/subtask", &latched)?;
    let voxels = bag.add_typed_topic::<VoxelTrajectory>("/tdp/voxel_trajectory", &latched)?;
    let chunk = bag.add_typed_topic::<ActionChunk>("/tdp/action_chunk", &reliable)?;
    let command =
        bag.add_typed_topic::<JointTrajectory>("/fr3_arm_controller/joint_trajectory", &reliable)?;

    // The front camera where camera_ingest's shipped config expects it, looking at a table
    // with a red and a blue block; colour and depth are ray-cast, so they agree.
    let base_from_camera = CameraIngestConfig::embedded().validate()?.base_from_camera;
    let camera_pose = tdp_geometry::tf::transform_stamped(
        header(START_NS, "fr3_link0"),
        "camera_color_optical_frame",
        &base_from_camera,
    );
    bag.write_message(
        tf_static,
        START_NS,
        &TFMessage {
            transforms: vec![camera_pose],
        },
    )?;
    let (cx, cy) = (
        f64::from(WIDTH_PX - 1) / 2.0,
        f64::from(HEIGHT_PX - 1) / 2.0,
    );
    let intrinsics = Intrinsics::new(FOCAL_PX, FOCAL_PX, cx, cy, WIDTH_PX, HEIGHT_PX)?;
    let blocks = [
        SceneBox {
            min_in_base: Point3::new(0.47, 0.07, 0.0),
            max_in_base: Point3::new(0.53, 0.13, 0.06),
            color: [200, 30, 30],
        },
        SceneBox {
            min_in_base: Point3::new(0.52, -0.15, 0.0),
            max_in_base: Point3::new(0.58, -0.09, 0.06),
            color: [30, 60, 200],
        },
    ];
    let (scene_rgb, scene_depth) = render(&intrinsics, &base_from_camera, &blocks);
    let optical = "camera_color_optical_frame";
    let (color_frame, depth_frame) =
        to_messages(&scene_rgb, &scene_depth, &header(START_NS, optical));

    let text = "stack the red block on the blue block";
    bag.write_message(instruction, START_NS, &RosString { data: text.into() })?;
    let plan_id = "sample-0001";
    let subtasks = vec![
        "grasp the red block".to_string(),
        "place it on the blue block".to_string(),
    ];
    bag.write_message(
        plan,
        START_NS + 1_000_000,
        &TaskPlan {
            header: header(START_NS, "fr3_link0"),
            plan_id: plan_id.into(),
            instruction: text.into(),
            subtasks,
            source: "oracle".into(),
        },
    )?;
    bag.write_message(
        subtask,
        START_NS + 1_000_000,
        &SubTask {
            header: header(START_NS, "fr3_link0"),
            plan_id: plan_id.into(),
            index: 0,
            count: 2,
            description: "grasp the red block".into(),
            ends_with_gripper: "close".into(),
        },
    )?;
    // A short path down a column of the 6x6x6 grid: cells (2,3,5) -> (2,3,4) -> (2,3,3).
    let grid = VoxelGrid::new(
        Point3::new(0.25, -0.3, 0.0),
        Point3::new(0.75, 0.3, 0.5),
        [6, 6, 6],
    )?;
    let path = [(2, 3, 5), (2, 3, 4), (2, 3, 3)].map(|(i, j, k)| Cell { i, j, k });
    let trajectory = VoxelTrajectory {
        header: header(START_NS, "fr3_link0"),
        plan_id: plan_id.into(),
        subtask_index: 0,
        source: "oracle".into(),
        ..grid.to_message(&path)?
    };
    bag.write_message(voxels, START_NS + 1_000_000, &trajectory)?;

    // 1 s of driver traffic: arm at 100 Hz, cameras and gripper at 10 Hz, policy at 10 Hz.
    for step in 0..100u64 {
        let t_ns = START_NS + 10_000_000 + step * 10_000_000;
        let t_s = (t_ns - START_NS) as f64 * 1e-9;
        let q = arm_position(t_s);
        bag.write_message(
            arm,
            t_ns,
            &JointState {
                header: header(t_ns, ""),
                name: joint_names(),
                position: q.to_vec(),
                velocity: vec![0.0; JOINTS],
                effort: vec![0.0; JOINTS],
            },
        )?;
        if step % 10 != 0 {
            continue;
        }
        let half_width_m = 0.04;
        bag.write_message(
            gripper,
            t_ns,
            &JointState {
                header: header(t_ns, ""),
                name: vec!["fr3_finger_joint1".into(), "fr3_finger_joint2".into()],
                position: vec![half_width_m; 2],
                velocity: vec![0.0; 2],
                effort: vec![0.0; 2],
            },
        )?;
        for (channel, frame) in [(color, &color_frame), (depth, &depth_frame)] {
            bag.write_message(
                channel,
                t_ns,
                &Image {
                    header: header(t_ns, optical),
                    ..frame.clone()
                },
            )?;
        }
        bag.write_message(info, t_ns, &intrinsics.camera_info(header(t_ns, optical)))?;
        // The policy's prediction for this frame: 12 steps at 0.1 s, 8 executed.
        let (horizon, executed, dt_s) = (12usize, 8usize, 0.1);
        let future: Vec<[f64; JOINTS]> = (1..=horizon)
            .map(|k| arm_position(t_s + k as f64 * dt_s))
            .collect();
        let positions: Vec<f64> = future
            .iter()
            .flat_map(|q| q.iter().copied().chain([2.0 * half_width_m]))
            .collect();
        bag.write_message(
            chunk,
            t_ns + 25_000_000,
            &ActionChunk {
                header: header(t_ns, "fr3_link0"),
                joint_names: joint_names(),
                horizon: horizon as u32,
                executed: executed as u32,
                dt: dt_s,
                positions,
                inference_ms: 25.0,
                conditioned_on: format!("{plan_id}/0"),
            },
        )?;
        let points = future[..executed]
            .iter()
            .enumerate()
            .map(|(k, q)| JointTrajectoryPoint {
                positions: q.to_vec(),
                velocities: vec![0.0; JOINTS],
                time_from_start: RosDuration::from_ns((k as i64 + 1) * 100_000_000),
                ..Default::default()
            })
            .collect();
        bag.write_message(
            command,
            t_ns + 25_000_000,
            &JointTrajectory {
                header: header(t_ns, ""),
                joint_names: joint_names(),
                points,
            },
        )?;
    }
    let count = bag.message_count();
    bag.finish()?;
    Ok(count)
}
