//! Plans and trajectories as the messages the node publishes (and `tdp plan` writes).

use image::RgbImage;
use serde_json::json;
use tdp_geometry::{Cell, GridError, VoxelGrid};
use tdp_msgs::geometry_msgs::msg::{Point, Pose, Quaternion, Vector3};
use tdp_msgs::sensor_msgs::msg::Image;
use tdp_msgs::std_msgs::msg::{ColorRGBA, Header};
use tdp_msgs::tdp_msgs::msg::{SubTask, TaskPlan, VoxelTrajectory};
use tdp_msgs::visualization_msgs::msg::{Marker, MarkerArray};

use crate::planner::{Plan, Trajectory};

pub fn task_plan(plan: &Plan, header: &Header) -> TaskPlan {
    TaskPlan {
        header: header.clone(),
        plan_id: plan.plan_id.clone(),
        instruction: plan.instruction.clone(),
        subtasks: plan
            .subtasks
            .iter()
            .map(|s| s.description.clone())
            .collect(),
        source: plan.source.clone(),
    }
}

pub fn subtask(plan: &Plan, index: usize, header: &Header) -> Option<SubTask> {
    let s = plan.subtasks.get(index)?;
    Some(SubTask {
        header: header.clone(),
        plan_id: plan.plan_id.clone(),
        index: index as u32,
        count: plan.subtasks.len() as u32,
        description: s.description.clone(),
        ends_with_gripper: s.ends_with_gripper.as_str().into(),
    })
}

pub fn voxel_trajectory(
    grid: &VoxelGrid,
    plan_id: &str,
    t: &Trajectory,
    header: &Header,
) -> Result<VoxelTrajectory, GridError> {
    let mut msg = grid.to_message(&t.cells)?;
    msg.header = header.clone();
    msg.plan_id = plan_id.into();
    msg.subtask_index = t.subtask_index as u32;
    msg.source = t.source.clone();
    Ok(msg)
}

pub fn rgb_image(img: &RgbImage, header: &Header) -> Image {
    Image {
        header: header.clone(),
        height: img.height(),
        width: img.width(),
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: img.width() * 3,
        data: img.as_raw().clone(),
    }
}

/// The path for RViz/Foxglove: a cube per voxel (blue at the start to red at the end)
/// and a line through the cell centres. Replaces the previous markers (DELETEALL first).
pub fn markers(grid: &VoxelGrid, cells: &[Cell], header: &Header) -> MarkerArray {
    let point = |c: &Cell| {
        let p = grid.center_of(*c);
        Point {
            x: p.x,
            y: p.y,
            z: p.z,
        }
    };
    let extent = grid.max_in_base() - grid.min_in_base();
    let [m, n, k] = grid.dims();
    let n_cells = cells.len().max(2) - 1;
    let colour = |s: usize, a: f32| {
        let t = s as f32 / n_cells as f32;
        ColorRGBA {
            r: t,
            g: 0.3,
            b: 1.0 - t,
            a,
        }
    };
    let identity = Pose {
        position: Point::default(),
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    };
    let base = Marker {
        header: header.clone(),
        ns: "tdp_voxel_trajectory".into(),
        action: Marker::ADD,
        pose: identity,
        ..Marker::default()
    };
    let clear = Marker {
        action: Marker::DELETEALL,
        ..base.clone()
    };
    let cubes = Marker {
        id: 0,
        r#type: Marker::CUBE_LIST,
        scale: Vector3 {
            x: extent.x / f64::from(m) * 0.9,
            y: extent.y / f64::from(n) * 0.9,
            z: extent.z / f64::from(k) * 0.9,
        },
        color: colour(0, 0.4),
        points: cells.iter().map(point).collect(),
        colors: (0..cells.len()).map(|s| colour(s, 0.4)).collect(),
        ..base.clone()
    };
    let line = Marker {
        id: 1,
        r#type: Marker::LINE_STRIP,
        scale: Vector3 {
            x: 0.01,
            ..Vector3::default()
        },
        color: colour(0, 1.0),
        points: cells.iter().map(point).collect(),
        colors: (0..cells.len()).map(|s| colour(s, 1.0)).collect(),
        ..base
    };
    MarkerArray {
        markers: vec![clear, cubes, line],
    }
}

/// The plan status as one JSON line (on a std_msgs/String topic).
pub fn status_json(
    plan_id: &str,
    state: &str,
    subtask_index: Option<usize>,
    count: usize,
    message: &str,
) -> String {
    json!({
        "plan_id": plan_id,
        "state": state,
        "subtask_index": subtask_index,
        "count": count,
        "message": message,
    })
    .to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::answer::{GripperEvent, SubTaskSpec};

    #[test]
    fn messages_carry_the_plan_and_the_path() {
        let grid = crate::config::PlannerConfig::embedded()
            .validate()
            .unwrap()
            .grid;
        let plan = Plan {
            plan_id: "p1".into(),
            instruction: "stack".into(),
            subtasks: vec![SubTaskSpec {
                description: "grasp".into(),
                ends_with_gripper: GripperEvent::Close,
            }],
            reasoning: String::new(),
            source: "vlm".into(),
        };
        let h = Header {
            frame_id: "fr3_link0".into(),
            ..Header::default()
        };
        assert_eq!(task_plan(&plan, &h).subtasks, ["grasp"]);
        let s = subtask(&plan, 0, &h).unwrap();
        assert_eq!(
            (s.index, s.count, s.ends_with_gripper.as_str()),
            (0, 1, "close")
        );
        assert!(subtask(&plan, 1, &h).is_none());
        let cells = vec![Cell { i: 0, j: 0, k: 0 }, Cell { i: 1, j: 0, k: 0 }];
        let t = Trajectory {
            subtask_index: 0,
            cells: cells.clone(),
            answered: cells.clone(),
            reasoning: String::new(),
            prompt: None,
            source: "vlm".into(),
        };
        let msg = voxel_trajectory(&grid, "p1", &t, &h).unwrap();
        assert_eq!(msg.waypoints, [0, 36]);
        assert_eq!((msg.voxels[0], msg.voxels[36]), (1, 2));
        let m = markers(&grid, &cells, &h);
        assert_eq!(m.markers[1].points.len(), 2);
        assert_eq!(m.markers[0].action, Marker::DELETEALL);
    }
}
