//! Runs the scripted expert through an episode in the cell, step by step, calling back
//! after every physics step so a recorder (or a test) can observe it.

use nalgebra::Vector3;
use tdp_geometry::fr3::base_from_tcp;
use tdp_msgs::builtin_interfaces::msg::Duration;
use tdp_msgs::trajectory_msgs::msg::{JointTrajectory, JointTrajectoryPoint};

use crate::cell::{Cell, CellEvent};
use crate::config::ExpertConfig;
use crate::expert::Expert;

/// How an expert episode ended.
#[derive(Debug, Clone)]
pub struct ExpertOutcome {
    pub success: bool,
    pub subtask_results: Vec<bool>,
    pub duration_s: f64,
    /// Why it stopped early, if it did.
    pub failure: Option<String>,
}

/// The longest an expert sub-task may take [s].
const SUBTASK_TIMEOUT_S: f64 = 20.0;
/// After the last sub-task the arm lifts away for this long [s].
const RETREAT_S: f64 = 0.8;

/// A one-point trajectory reaching `q` with velocity `dq` in `dt_s`: what a 10 Hz
/// policy sends.
pub fn trajectory_to(
    joint_names: &[String],
    q: &[f64; 7],
    dq: &[f64; 7],
    dt_s: f64,
) -> JointTrajectory {
    JointTrajectory {
        joint_names: joint_names.to_vec(),
        points: vec![JointTrajectoryPoint {
            positions: q.to_vec(),
            velocities: dq.to_vec(),
            time_from_start: Duration::from_secs_f64(dt_s),
            ..Default::default()
        }],
        ..Default::default()
    }
}

/// Runs the expert at `control_dt_s` (taking the detours and off-centre grasps `config` asks for) until the
/// episode ends (or fails), calling `after_step` after every physics step with the
/// step's events.
pub fn run_expert_episode(
    cell: &mut Cell,
    control_dt_s: f64,
    config: ExpertConfig,
    mut after_step: impl FnMut(&mut Cell, &[CellEvent], Option<&Expert>) -> anyhow::Result<()>,
) -> anyhow::Result<ExpertOutcome> {
    let mut expert = Expert::new(control_dt_s).with_variations(config, cell.episode.seed);
    let mut planned = usize::MAX;
    let mut next_tick_s = cell.time_s();
    let mut subtask_started_s = cell.time_s();
    let mut retreat_until: Option<f64> = None;
    let names = cell.controller.joint_names().to_vec();
    let start_s = cell.time_s();
    // Plans a sub-task as soon as it starts, so that `after_step` sees its path (the
    // recorder writes it to `/sim/expert/path` the step the sub-task is announced).
    let mut plan_new_subtask = |cell: &Cell, expert: &mut Expert, started_s: &mut f64| {
        let current = cell.progress.current;
        if current < cell.episode.subtasks.len() && planned != current {
            let tcp = base_from_tcp(&cell.sim.arm_positions_rad());
            let goal = cell.episode.subtasks[current].goal.clone();
            expert.plan_subtask(&cell.episode, &goal, &cell.sim.object_states(), &tcp);
            planned = current;
            *started_s = cell.time_s();
        }
    };
    plan_new_subtask(cell, &mut expert, &mut subtask_started_s);
    loop {
        let now = cell.time_s();
        let current = cell.progress.current;
        if cell.episode_done() && retreat_until.is_none() {
            retreat_until = Some(now + RETREAT_S);
            let tcp = base_from_tcp(&cell.sim.arm_positions_rad());
            let up = tcp.translation.vector + Vector3::new(0.0, 0.0, 0.1);
            let (q, _) = crate::expert::solve_ik(
                &nalgebra::Isometry3::from_parts(up.into(), tcp.rotation),
                &cell.sim.arm_positions_rad(),
            );
            cell.command_trajectory(&trajectory_to(&names, &q, &[0.0; 7], RETREAT_S))
                .map_err(|e| anyhow::anyhow!("the twin refused the expert's retreat: {e}"))?;
        }
        if let Some(until) = retreat_until {
            if now >= until {
                let success = cell.episode_succeeded();
                return Ok(ExpertOutcome {
                    success,
                    subtask_results: cell.progress.results.clone(),
                    duration_s: now - start_s,
                    failure: (!success)
                        .then(|| "a sub-task or the final state failed its success test".into()),
                });
            }
        }
        if cell.progress.results.iter().any(|ok| !ok) {
            let index = cell.progress.results.iter().position(|ok| !ok).unwrap_or(0);
            return Ok(ExpertOutcome {
                success: false,
                subtask_results: cell.progress.results.clone(),
                duration_s: now - start_s,
                failure: Some(format!(
                    "sub-task {index} ({}) failed",
                    cell.episode.subtasks[index].description
                )),
            });
        }
        if now - subtask_started_s > SUBTASK_TIMEOUT_S {
            return Ok(ExpertOutcome {
                success: false,
                subtask_results: cell.progress.results.clone(),
                duration_s: now - start_s,
                failure: Some(format!(
                    "sub-task {current} timed out after {SUBTASK_TIMEOUT_S} s"
                )),
            });
        }
        if retreat_until.is_none() && now + 1e-9 >= next_tick_s {
            next_tick_s += control_dt_s;
            expert.observe(&cell.sim.object_states(), &cell.sim.arm_positions_rad());
            let command = expert.tick(&cell.sim.arm_positions_rad());
            if let Some((q, dq)) = command.arm {
                cell.command_trajectory(&trajectory_to(&names, &q, &dq, control_dt_s))
                    .map_err(|e| {
                        anyhow::anyhow!("the twin refused the expert's trajectory: {e}")
                    })?;
            }
            if let Some(goal) = command.gripper {
                if let Err(outcome) = cell.command_gripper(goal) {
                    anyhow::bail!("the expert sent an invalid gripper goal: {}", outcome.error);
                }
            }
        }
        let events = cell.step();
        for e in &events {
            if matches!(e, CellEvent::GripperDone(_)) {
                expert.gripper_finished();
            }
        }
        plan_new_subtask(cell, &mut expert, &mut subtask_started_s);
        after_step(cell, &events, Some(&expert))?;
    }
}
