//! The simulated cell: physics + the arm's trajectory controller + the gripper node +
//! the task's bookkeeping (which sub-task runs, and whether each one succeeded). Both the
//! DDS node and the demo recorder drive the twin through this one type.

use tdp_geometry::fr3::READY_POSE_RAD;
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;

use crate::audit::ExecutionAudit;
use crate::controller::{Rejection, TrajectoryController};
use crate::gripper::{Gripper, GripperGoal, GripperOutcome, MAX_WIDTH_M};
use crate::sim::Sim;
use crate::tasks::{episode_succeeded, subtask_succeeded, Episode, GripperEvent};

/// Placements are judged once the released object has settled [s].
const SETTLE_BEFORE_JUDGING_S: f64 = 0.4;

/// FR3 joint names in controller order (the twin's topics use these).
pub fn fr3_joint_names(prefix: &str) -> Vec<String> {
    (1..=7).map(|j| format!("{prefix}fr3_joint{j}")).collect()
}

/// What happened during a step that the outside world may want to know.
#[derive(Debug, Clone, PartialEq)]
pub enum CellEvent {
    GripperDone(GripperOutcome),
    /// Sub-task `index` ended with its gripper event; `success` from ground truth.
    SubTaskEnded {
        index: usize,
        success: bool,
    },
}

/// Sub-task results so far.
#[derive(Debug, Clone, Default)]
pub struct Progress {
    pub current: usize,
    pub results: Vec<bool>,
}

pub struct Cell {
    pub sim: Sim,
    pub controller: TrajectoryController,
    pub gripper: Gripper,
    pub episode: Episode,
    pub progress: Progress,
    /// A gripper event waiting to be judged: (sub-task, judge at time).
    pending: Option<(usize, f64)>,
    /// Whether the running gripper goal closes or opens the hand.
    goal_events: Vec<(u64, GripperEvent)>,
    /// What the controller commands, checked at every step (the node sets it).
    pub audit: Option<ExecutionAudit>,
}

impl Cell {
    /// A cell for `episode`, reset to the ready pose.
    pub fn new(sim: Sim, episode: Episode, joint_names: Vec<String>) -> Self {
        let mut cell = Self {
            sim,
            controller: TrajectoryController::new(joint_names, READY_POSE_RAD),
            gripper: Gripper::new(MAX_WIDTH_M),
            episode: episode.clone(),
            progress: Progress::default(),
            pending: None,
            goal_events: Vec::new(),
            audit: None,
        };
        cell.reset(episode);
        cell
    }

    /// Starts `episode` from the ready pose with the gripper open.
    pub fn reset(&mut self, episode: Episode) {
        self.sim.reset(&episode, &READY_POSE_RAD);
        self.controller.hold(READY_POSE_RAD);
        self.gripper = Gripper::new(MAX_WIDTH_M);
        self.episode = episode;
        self.progress = Progress::default();
        self.pending = None;
        self.goal_events.clear();
        if let Some(a) = &mut self.audit {
            a.reset();
        }
    }

    pub fn time_s(&self) -> f64 {
        self.sim.time_s()
    }

    /// A JointTrajectory from the topic: accepted (replacing the running one) or rejected
    /// the way ros2_controllers rejects it (the arm keeps what it was doing).
    pub fn command_trajectory(&mut self, msg: &JointTrajectory) -> Result<(), Rejection> {
        let (q, dq) = (
            self.sim.arm_positions_rad(),
            self.sim.arm_velocities_rad_s(),
        );
        self.controller.accept(msg, self.sim.time_s(), q, dq)
    }

    /// A gripper goal from one of the actions.
    pub fn command_gripper(&mut self, goal: GripperGoal) -> Result<u64, GripperOutcome> {
        let width = self.sim.gripper_width_m();
        let event = match goal {
            GripperGoal::Grasp { .. } => GripperEvent::Close,
            GripperGoal::Move { width_m, .. } if width_m < width - 0.005 => GripperEvent::Close,
            GripperGoal::Move { .. } | GripperGoal::Homing => GripperEvent::Open,
        };
        let id = self.gripper.submit(goal)?;
        self.goal_events.push((id, event));
        Ok(id)
    }

    pub fn episode_done(&self) -> bool {
        self.progress.results.len() >= self.episode.subtasks.len() && self.pending.is_none()
    }

    pub fn episode_succeeded(&self) -> bool {
        self.episode_done()
            && self.progress.results.iter().all(|&ok| ok)
            && episode_succeeded(
                &self.episode,
                &self.sim.object_states(),
                self.sim.held_object(),
            )
    }

    /// One physics step; returns what finished during it.
    pub fn step(&mut self) -> Vec<CellEvent> {
        let now = self.sim.time_s();
        if let Some(lag) = self
            .controller
            .check_path(now, &self.sim.arm_positions_rad())
        {
            tracing::warn!(
                "fr3_arm_controller: the arm is {lag:.3} rad behind the trajectory (path tolerance): holding where it is"
            );
            if let Some(a) = &mut self.audit {
                a.on_path_abort();
            }
        }
        let (q_target, _) = self.controller.sample(now);
        if let Some(a) = &mut self.audit {
            a.sample(now, &q_target);
        }
        self.sim.set_arm_target(&q_target);
        let mut events = Vec::new();
        if let Some(outcome) = self.gripper.update(now, self.sim.gripper_width_m()) {
            let event = self
                .goal_events
                .iter()
                .find(|(id, _)| *id == outcome.goal_id)
                .map(|(_, e)| *e);
            self.goal_events.retain(|(id, _)| *id != outcome.goal_id);
            let index = self.progress.current;
            if let (Some(event), Some(spec)) = (event, self.episode.subtasks.get(index)) {
                // The paper's definition: a sub-task ends with its gripper event.
                if event == spec.ends_with && self.pending.is_none() {
                    let delay = if event == GripperEvent::Open {
                        SETTLE_BEFORE_JUDGING_S
                    } else {
                        0.0
                    };
                    self.pending = Some((index, now + delay));
                }
            }
            events.push(CellEvent::GripperDone(outcome));
        }
        self.sim.set_gripper_target(self.gripper.servo_width_m());
        self.sim.step();
        if let Some((index, at)) = self.pending {
            if self.sim.time_s() >= at {
                let goal = &self.episode.subtasks[index].goal;
                let success = subtask_succeeded(
                    &self.episode,
                    goal,
                    &self.sim.object_states(),
                    self.sim.held_object(),
                );
                self.progress.results.push(success);
                self.progress.current = index + 1;
                self.pending = None;
                events.push(CellEvent::SubTaskEnded { index, success });
            }
        }
        events
    }
}
