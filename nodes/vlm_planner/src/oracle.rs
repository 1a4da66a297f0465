//! Oracle mode, live: the twin's ground truth (`/sim/subtask`, and the expert's planned
//! TCP waypoints on `/sim/expert/path`) relayed as the plan, the sub-task and a voxel
//! trajectory (voxelised with the one grid mapping), all labelled `source: oracle`.
//! This is what the paper's "TDP" rows are fed. Mode perturbed moves the waypoints
//! first ([`perturb_waypoints`]) and labels everything `source: perturbed`.

use futures::StreamExt;
use nalgebra::Point3;
use tdp_geometry::{Cell, VoxelGrid};
use tdp_msgs::geometry_msgs::msg::PoseArray;
use tdp_msgs::std_msgs::msg::{Header, String as RosString};
use tdp_msgs::tdp_msgs::msg::{SubTask, TaskPlan, VoxelTrajectory};
use tdp_msgs::visualization_msgs::msg::MarkerArray;
use tdp_node::{qos, NodeRuntime, Shutdown};

use crate::config::{Mode, PerturbSettings, Validated};
use crate::publish;

/// What the relay publishes.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    Plan(TaskPlan),
    SubTask(SubTask),
    Trajectory(VoxelTrajectory, Vec<Cell>),
}

/// The relay's logic, without DDS.
#[derive(Debug, Clone)]
pub struct OracleRelay {
    grid: VoxelGrid,
    base_frame: String,
    plan: Option<TaskPlan>,
    current: Option<SubTask>,
    last_path: Option<PoseArray>,
    perturb: Option<PerturbSettings>,
    source: &'static str,
}

impl OracleRelay {
    pub fn new(grid: VoxelGrid, base_frame: &str) -> Self {
        Self {
            grid,
            base_frame: base_frame.into(),
            plan: None,
            current: None,
            last_path: None,
            perturb: None,
            source: Mode::Oracle.source(),
        }
    }

    /// The relay of mode perturbed.
    pub fn perturbed(grid: VoxelGrid, base_frame: &str, perturb: PerturbSettings) -> Self {
        Self {
            perturb: Some(perturb),
            source: Mode::Perturbed.source(),
            ..Self::new(grid, base_frame)
        }
    }

    pub fn on_subtask(&mut self, st: SubTask) -> Vec<Output> {
        let mut out = Vec::new();
        let count = st.count.max(st.index + 1) as usize;
        let same_plan = self
            .plan
            .as_ref()
            .is_some_and(|p| p.plan_id == st.plan_id && p.subtasks.len() == count);
        if !same_plan {
            self.plan = Some(TaskPlan {
                header: st.header.clone(),
                plan_id: st.plan_id.clone(),
                instruction: String::new(),
                subtasks: vec![String::new(); count],
                source: self.source.into(),
            });
        }
        let plan = self.plan.as_mut().expect("set above");
        let slot = &mut plan.subtasks[st.index as usize];
        if *slot != st.description || !same_plan {
            *slot = st.description.clone();
            plan.header = st.header.clone();
            out.push(Output::Plan(plan.clone()));
        }
        out.push(Output::SubTask(st.clone()));
        let changed = self
            .current
            .as_ref()
            .is_none_or(|c| c.plan_id != st.plan_id || c.index != st.index);
        self.current = Some(st.clone());
        // The path that arrived first (latched topics arrive in any order).
        if let (true, Some(path)) = (changed, self.last_path.clone()) {
            if path.header.stamp == st.header.stamp {
                out.extend(self.trajectory(&path));
            }
        }
        out
    }

    /// The twin stamps each sub-task's path with the sub-task's own stamp, and sends the
    /// path first: a path stamped after the current sub-task is the next one's (kept
    /// until it is announced), one stamped before it is an earlier one's (dropped).
    pub fn on_path(&mut self, path: PoseArray) -> Vec<Output> {
        let stamp = path.header.stamp.to_ns();
        let current = self.current.as_ref().map(|st| st.header.stamp.to_ns());
        if current.is_some_and(|c| stamp < c) {
            tracing::debug!("dropped a path stamped before the current sub-task");
            return Vec::new();
        }
        let out = if current == Some(stamp) {
            self.trajectory(&path)
        } else {
            Vec::new()
        };
        self.last_path = Some(path);
        out
    }

    fn trajectory(&self, path: &PoseArray) -> Vec<Output> {
        let Some(st) = &self.current else {
            return Vec::new();
        };
        let points: Vec<Point3<f64>> = path
            .poses
            .iter()
            .map(|p| Point3::new(p.position.x, p.position.y, p.position.z))
            .filter(|p| p.coords.iter().all(|v| v.is_finite()))
            .collect();
        let points = match self.perturb {
            Some(p) => perturb_waypoints(&self.grid, &points, p, &st.plan_id, st.index),
            None => points,
        };
        // Joined by lines, as the executed paths the policy was trained on are dense.
        let cells = self.grid.voxelise_polyline(&points);
        if cells.is_empty() {
            return Vec::new();
        }
        let Ok(mut msg) = self.grid.to_message(&cells) else {
            return Vec::new();
        };
        msg.header = Header {
            stamp: path.header.stamp.clone(),
            frame_id: self.base_frame.clone(),
        };
        msg.plan_id = st.plan_id.clone();
        msg.subtask_index = st.index;
        msg.source = self.source.into();
        vec![Output::Trajectory(msg, cells)]
    }
}

/// Moves every waypoint after the first (where the gripper is) `p.cells` cells along one
/// axis; the axis and direction come from `p.seed`, the plan and the sub-task, so the
/// same sub-task is always perturbed the same way. A move that would leave the grid
/// goes the other way; where neither fits (a grid too small), the point stays.
pub fn perturb_waypoints(
    grid: &VoxelGrid,
    points: &[Point3<f64>],
    p: PerturbSettings,
    plan_id: &str,
    subtask_index: u32,
) -> Vec<Point3<f64>> {
    if p.cells == 0 {
        return points.to_vec();
    }
    let mut plan_hash = fnv::FnvHasher::default();
    std::hash::Hasher::write(&mut plan_hash, plan_id.as_bytes());
    let plan_hash = std::hash::Hasher::finish(&plan_hash);
    let mut rng = fastrand::Rng::with_seed(
        p.seed ^ plan_hash ^ u64::from(subtask_index).wrapping_mul(0x9e37_79b9_7f4a_7c15),
    );
    let (lo, hi) = (grid.min_in_base(), grid.max_in_base());
    let dims = grid.dims();
    points
        .iter()
        .enumerate()
        .map(|(i, point)| {
            let (axis, sign) = (rng.usize(0..3), if rng.bool() { 1.0 } else { -1.0 });
            if i == 0 {
                return *point;
            }
            let step = f64::from(p.cells) * (hi[axis] - lo[axis]) / f64::from(dims[axis]);
            let inside = |v: f64| v >= lo[axis] && v < hi[axis];
            let mut moved = *point;
            for s in [sign, -sign] {
                if inside(point[axis] + s * step) {
                    moved[axis] = point[axis] + s * step;
                    break;
                }
            }
            moved
        })
        .collect()
}

pub async fn run(
    v: Validated,
    rosout: &tdp_node::logging::RosoutSink,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let topics = v.config.topics.clone();
    let mut node = NodeRuntime::start_with_logging(v.config.node.clone(), Some(rosout))?;
    let sim_subtask = node.subscription::<SubTask>(&topics.sim_subtask, qos::latched())?;
    let sim_path = node.subscription::<PoseArray>(&topics.sim_expert_path, qos::latched())?;
    let plan_pub = node.publisher::<TaskPlan>(&topics.plan, qos::latched())?;
    let subtask_pub = node.publisher::<SubTask>(&topics.subtask, qos::latched())?;
    let traj_pub = node.publisher::<VoxelTrajectory>(&topics.voxel_trajectory, qos::latched())?;
    let markers_pub = node.publisher::<MarkerArray>(&topics.markers, qos::latched())?;
    let status_pub = node.publisher::<RosString>(&topics.status, qos::latched())?;
    tracing::info!(
        "vlm_planner ({}): {} + {} -> {}",
        v.config.mode.source(),
        topics.sim_subtask,
        topics.sim_expert_path,
        topics.voxel_trajectory
    );
    let mut relay = match v.config.mode {
        Mode::Perturbed => {
            OracleRelay::perturbed(v.grid.clone(), &v.config.base_frame, v.config.perturb)
        }
        _ => OracleRelay::new(v.grid.clone(), &v.config.base_frame),
    };
    {
        let mut st_s = std::pin::pin!(sim_subtask.async_stream());
        let mut path_s = std::pin::pin!(sim_path.async_stream());
        loop {
            let outputs = tokio::select! {
                _ = shutdown.token.cancelled() => break,
                Some(m) = st_s.next() => match m {
                    Ok((msg, _)) => relay.on_subtask(msg),
                    Err(e) => { tracing::warn!("{}: {e:?}", topics.sim_subtask); continue }
                },
                Some(m) = path_s.next() => match m {
                    Ok((msg, _)) => relay.on_path(msg),
                    Err(e) => { tracing::warn!("{}: {e:?}", topics.sim_expert_path); continue }
                },
            };
            for o in outputs {
                let r = match o {
                    Output::Plan(p) => plan_pub.publish(p).map_err(|e| format!("{e:?}")),
                    Output::SubTask(s) => {
                        let text = publish::status_json(
                            &s.plan_id,
                            "executing",
                            Some(s.index as usize),
                            s.count as usize,
                            &s.description,
                        );
                        let _ = status_pub.publish(RosString { data: text });
                        subtask_pub.publish(s).map_err(|e| format!("{e:?}"))
                    }
                    Output::Trajectory(t, cells) => {
                        let _ = markers_pub.publish(publish::markers(&v.grid, &cells, &t.header));
                        traj_pub.publish(t).map_err(|e| format!("{e:?}"))
                    }
                };
                if let Err(e) = r {
                    tracing::warn!("publish failed: {e}");
                }
            }
        }
    }
    drop((
        sim_subtask,
        sim_path,
        plan_pub,
        subtask_pub,
        traj_pub,
        markers_pub,
        status_pub,
    ));
    node.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tdp_msgs::builtin_interfaces::msg::Time;
    use tdp_msgs::geometry_msgs::msg::Pose;

    fn subtask(index: u32, description: &str, sec: i32) -> SubTask {
        SubTask {
            header: Header {
                stamp: Time { sec, nanosec: 0 },
                frame_id: String::new(),
            },
            plan_id: "ep7".into(),
            index,
            count: 2,
            description: description.into(),
            ends_with_gripper: if index == 0 { "close" } else { "open" }.into(),
        }
    }

    fn path(sec: i32, points: &[[f64; 3]]) -> PoseArray {
        PoseArray {
            header: Header {
                stamp: Time { sec, nanosec: 0 },
                frame_id: "fr3_link0".into(),
            },
            poses: points
                .iter()
                .map(|p| Pose {
                    position: tdp_msgs::geometry_msgs::msg::Point {
                        x: p[0],
                        y: p[1],
                        z: p[2],
                    },
                    ..Pose::default()
                })
                .collect(),
        }
    }

    #[test]
    fn the_twins_truth_becomes_an_oracle_plan_and_trajectories() {
        let v = crate::config::PlannerConfig::embedded().validate().unwrap();
        let mut relay = OracleRelay::new(v.grid.clone(), "fr3_link0");
        // A path before any sub-task is kept, and used once its sub-task arrives.
        assert!(relay
            .on_path(path(5, &[[0.25, 0.25, 0.3], [0.45, 0.05, 0.05]]))
            .is_empty());
        let out = relay.on_subtask(subtask(0, "grasp the cube", 5));
        assert!(
            matches!(&out[0], Output::Plan(p) if p.source == "oracle" && p.subtasks == ["grasp the cube", ""])
        );
        assert!(matches!(&out[1], Output::SubTask(s) if s.index == 0));
        let Output::Trajectory(t, cells) = &out[2] else {
            panic!("{out:?}")
        };
        assert_eq!((t.source.as_str(), t.subtask_index), ("oracle", 0));
        assert_eq!(
            cells.first(),
            v.grid.cell_of(&Point3::new(0.25, 0.25, 0.3)).as_ref()
        );
        assert_eq!(
            cells.last(),
            v.grid.cell_of(&Point3::new(0.45, 0.05, 0.05)).as_ref()
        );
        // The next sub-task's path comes first (the twin sends it first): it is not
        // published under the sub-task still current, but once its own is announced.
        let next = path(9, &[[0.45, 0.05, 0.05], [0.65, -0.2, 0.1]]);
        assert!(relay.on_path(next.clone()).is_empty());
        let out = relay.on_subtask(subtask(1, "place it", 9));
        assert!(
            matches!(&out[..], [Output::Plan(_), Output::SubTask(s), Output::Trajectory(t, _)]
                if s.index == 1 && t.subtask_index == 1),
            "{out:?}"
        );
        // Sent again (latched) it is republished; an earlier sub-task's path is not.
        assert!(
            matches!(&relay.on_path(next)[..], [Output::Trajectory(t, _)] if t.subtask_index == 1)
        );
        assert!(relay.on_path(path(5, &[[0.25, 0.25, 0.3]])).is_empty());
        // Announced without a path yet: the sub-task alone, then its path.
        let mut relay = OracleRelay::new(v.grid.clone(), "fr3_link0");
        assert_eq!(relay.on_subtask(subtask(0, "grasp the cube", 5)).len(), 2);
        let out = relay.on_path(path(5, &[[0.25, 0.25, 0.3], [0.45, 0.05, 0.05]]));
        assert!(matches!(&out[..], [Output::Trajectory(t, _)] if t.subtask_index == 0));
    }

    #[test]
    fn perturbed_waypoints_move_exactly_n_cells_and_are_labelled_perturbed() {
        let v = crate::config::PlannerConfig::embedded().validate().unwrap();
        let grid = v.grid.clone();
        // Waypoints at cell centres, so a move of whole cells lands on a centre again.
        let cells = [
            [1, 1, 4],
            [2, 2, 3],
            [3, 3, 1],
            [4, 3, 0],
            [5, 5, 5],
            [0, 0, 0],
        ];
        let points: Vec<Point3<f64>> = cells
            .iter()
            .map(|c| {
                grid.center_of(Cell {
                    i: c[0],
                    j: c[1],
                    k: c[2],
                })
            })
            .collect();
        for n in [1u32, 2] {
            let p = PerturbSettings { cells: n, seed: 3 };
            let moved = perturb_waypoints(&grid, &points, p, "ep7", 0);
            assert_eq!(moved[0], points[0], "the start (the gripper) stays");
            let mut axes = std::collections::BTreeSet::new();
            for (a, b) in points.iter().zip(&moved).skip(1) {
                let (ca, cb) = (grid.cell_of(a).unwrap(), grid.cell_of(b).unwrap());
                let d = [
                    ca.i.abs_diff(cb.i),
                    ca.j.abs_diff(cb.j),
                    ca.k.abs_diff(cb.k),
                ];
                let mut sorted = d;
                sorted.sort();
                assert_eq!(sorted, [0, 0, n], "{ca:?} -> {cb:?}: one axis, {n} cells");
                axes.insert(d.iter().position(|v| *v == n));
            }
            assert!(axes.len() > 1, "not always the same axis");
            // Deterministic per sub-task, different for another sub-task.
            assert_eq!(moved, perturb_waypoints(&grid, &points, p, "ep7", 0));
            assert_ne!(moved, perturb_waypoints(&grid, &points, p, "ep7", 1));
        }
        let none = PerturbSettings { cells: 0, seed: 3 };
        assert_eq!(perturb_waypoints(&grid, &points, none, "ep7", 0), points);

        let mut relay = OracleRelay::perturbed(
            grid.clone(),
            "fr3_link0",
            PerturbSettings { cells: 1, seed: 0 },
        );
        relay.on_path(path(5, &[[0.25, 0.25, 0.3], [0.45, 0.05, 0.05]]));
        let out = relay.on_subtask(subtask(0, "grasp the cube", 5));
        assert!(matches!(&out[0], Output::Plan(p) if p.source == "perturbed"));
        let Output::Trajectory(t, _) = &out[2] else {
            panic!("{out:?}")
        };
        assert_eq!(t.source, "perturbed");
    }
}
