//! What the engine publishes besides the command: the predicted chunk, its markers.

use tdp_geometry::fr3::{self, JOINTS};
use tdp_geometry::markers;
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::std_msgs::msg::{ColorRGBA, Header};
use tdp_msgs::tdp_msgs::msg::ActionChunk;
use tdp_msgs::visualization_msgs::msg::MarkerArray;

use super::Engine;
use crate::command::ChunkTiming;

impl Engine {
    pub(super) fn conditioned_on(&self) -> String {
        if !self.policy.needs_trajectory() {
            return "none".into();
        }
        match &self.trajectory {
            Some((path, _)) => format!("{}/{}", path.plan_id, path.subtask_index),
            None => "none".into(),
        }
    }

    pub(super) fn header(&self, t_ns: i64) -> Header {
        Header {
            stamp: Time::from_ns(t_ns),
            frame_id: self.v.config.joints.base_frame.clone(),
        }
    }

    pub(super) fn action_chunk(
        &self,
        rows: &[Vec<f64>],
        t_ns: i64,
        latency_ms: f64,
    ) -> ActionChunk {
        ActionChunk {
            header: self.header(t_ns),
            joint_names: self.v.arm_joints.to_vec(),
            horizon: rows.len() as u32,
            executed: self.policy.cfg.model.n_action_steps as u32,
            dt: self.dt_ns as f64 * 1e-9,
            positions: rows.iter().flatten().copied().collect(),
            inference_ms: latency_ms,
            conditioned_on: self.conditioned_on(),
        }
    }

    /// The predicted TCP path (all rows, grey; the executed ones, orange) and the voxel
    /// trajectory it follows.
    pub(super) fn markers(
        &self,
        rows: &[Vec<f64>],
        timing: &ChunkTiming,
        t_ns: i64,
    ) -> MarkerArray {
        let header = self.header(t_ns);
        let tcp = |r: &Vec<f64>| {
            let q: [f64; JOINTS] = r[..JOINTS]
                .try_into()
                .expect("rows have 7 joints + gripper");
            fr3::base_from_tcp(&q).translation.vector.into()
        };
        let all: Vec<_> = rows.iter().map(tcp).collect();
        let executed: Vec<_> = all
            .iter()
            .skip(timing.first_executed)
            .take(timing.n_executed)
            .copied()
            .collect();
        let mut m = match &self.trajectory {
            Some((_, cells)) => {
                markers::voxel_path(&self.grid, cells, &header, "tdp_policy/voxel_trajectory")
            }
            None => MarkerArray::default(),
        };
        let grey = ColorRGBA {
            r: 0.6,
            g: 0.6,
            b: 0.6,
            a: 0.8,
        };
        let orange = ColorRGBA {
            r: 1.0,
            g: 0.5,
            b: 0.0,
            a: 1.0,
        };
        m.markers.extend(markers::polyline(
            &all,
            &header,
            "tdp_policy/predicted_tcp",
            0,
            grey,
        ));
        m.markers.extend(markers::polyline(
            &executed,
            &header,
            "tdp_policy/executed_tcp",
            0,
            orange,
        ));
        m
    }
}
