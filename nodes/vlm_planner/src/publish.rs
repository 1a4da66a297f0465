//! Plans and trajectories as the messages the node publishes (and `tdp plan` writes).

use image::RgbImage;
use serde_json::json;
use tdp_geometry::{Cell, GridError, VoxelGrid};
use tdp_msgs::sensor_msgs::msg::Image;
use tdp_msgs::std_msgs::msg::Header;
use tdp_msgs::tdp_msgs::msg::{SubTask, TaskPlan, VoxelTrajectory};
use tdp_msgs::visualization_msgs::msg::MarkerArray;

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

/// The path for RViz/Foxglove (see [`tdp_geometry::markers::voxel_path`]), replacing
/// the previous markers.
pub fn markers(grid: &VoxelGrid, cells: &[Cell], header: &Header) -> MarkerArray {
    tdp_geometry::markers::voxel_path(grid, cells, header, "tdp_voxel_trajectory")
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
        assert_eq!(
            m.markers[0].action,
            tdp_msgs::visualization_msgs::msg::Marker::DELETEALL
        );
    }
}
