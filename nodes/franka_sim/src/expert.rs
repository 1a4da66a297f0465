//! The scripted expert that records demonstrations: per sub-task a few TCP waypoints
//! (above the object, down, grasp; lift, above the target, down, release), followed at
//! 10 Hz through inverse kinematics, sending JointTrajectory messages and gripper goals
//! exactly as a policy would.

use nalgebra::{Isometry3, Matrix6x1, SMatrix, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tdp_geometry::fr3::{base_from_tcp, READY_POSE_RAD};

use crate::config::ExpertConfig;
use crate::gripper::{GripperGoal, MAX_WIDTH_M};
use crate::model::{FR3_Q_MAX_RAD, FR3_Q_MIN_RAD};
use crate::tasks::{Episode, ObjectKind, ObjectState, SubTaskGoal};

type Jacobian = SMatrix<f64, 6, 7>;

/// The TCP's orientation at the ready pose: pointing down; yaw is measured from it.
pub fn ready_tcp_rotation() -> UnitQuaternion<f64> {
    base_from_tcp(&READY_POSE_RAD).rotation
}

/// A top-down TCP pose at `p` turned by `yaw_rad` about the base z from the ready pose.
pub fn top_down_pose(p: Vector3<f64>, yaw_rad: f64) -> Isometry3<f64> {
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad);
    Isometry3::from_parts(Translation3::from(p), yaw * ready_tcp_rotation())
}

fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> Matrix6x1<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Matrix6x1::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

fn jacobian(q: &[f64; 7]) -> Jacobian {
    let base = base_from_tcp(q);
    let mut jac = Jacobian::zeros();
    let h = 1e-6;
    for j in 0..7 {
        let mut qh = *q;
        qh[j] += h;
        let e = pose_error(&base_from_tcp(&qh), &base) / h;
        jac.set_column(j, &e);
    }
    jac
}

/// Damped least-squares IK for a TCP pose, starting from `q_start`, with a small pull
/// toward the ready pose in the null space (keeps the elbow where a human would put it).
/// Returns the joint positions and the remaining position error [m].
pub fn solve_ik(target: &Isometry3<f64>, q_start: &[f64; 7]) -> ([f64; 7], f64) {
    let mut q = *q_start;
    let lambda2 = 1e-4;
    for _ in 0..50 {
        let current = base_from_tcp(&q);
        let e = pose_error(target, &current);
        if e.fixed_rows::<3>(0).norm() < 1e-4 && e.fixed_rows::<3>(3).norm() < 1e-3 {
            break;
        }
        let jac = jacobian(&q);
        let jjt = jac * jac.transpose() + SMatrix::<f64, 6, 6>::identity() * lambda2;
        let Some(inv) = jjt.try_inverse() else { break };
        let pinv = jac.transpose() * inv;
        let dq_task = pinv * e;
        let null = SMatrix::<f64, 7, 7>::identity() - pinv * jac;
        let to_ready = SMatrix::<f64, 7, 1>::from_fn(|j, _| 0.05 * (READY_POSE_RAD[j] - q[j]));
        let dq = dq_task + null * to_ready;
        for j in 0..7 {
            let margin = 0.05;
            q[j] = (q[j] + dq[j].clamp(-0.3, 0.3))
                .clamp(FR3_Q_MIN_RAD[j] + margin, FR3_Q_MAX_RAD[j] - margin);
        }
    }
    let err = (target.translation.vector - base_from_tcp(&q).translation.vector).norm();
    (q, err)
}

/// What the expert does in a sub-task step.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Move the TCP to this pose.
    Reach(Isometry3<f64>),
    /// Send a gripper goal and wait for its result.
    Gripper(GripperGoal),
}

/// The expert's commands for one control tick.
#[derive(Debug, Clone, Default)]
pub struct Command {
    /// Joint target for the end of this tick, with the velocity to pass through it.
    pub arm: Option<([f64; 7], [f64; 7])>,
    pub gripper: Option<GripperGoal>,
}

/// Expert speeds.
const TCP_SPEED_M_S: f64 = 0.18;
const TCP_SPEED_NEAR_M_S: f64 = 0.08;
const YAW_SPEED_RAD_S: f64 = 1.5;
const APPROACH_HEIGHT_M: f64 = 0.10;
const CARRY_HEIGHT_M: f64 = 0.16;
/// The place hover: this far above the release pose, re-aimed before the final descent [m].
const HOVER_M: f64 = 0.03;
/// Final descent speed onto the stack or into the bowl [m/s].
const TCP_SPEED_DESCENT_M_S: f64 = 0.04;
/// Released this far above resting height [m] (a short drop beats pushing on the stack).
const PLACE_CLEARANCE_M: f64 = 0.012;

/// The grasp closes with the TCP this far below the block's centre [m].
const GRASP_BELOW_CENTRE_M: f64 = 0.005;
/// How far below the TCP the open fingers reach, with margin [m].
const FINGER_REACH_M: f64 = 0.06;
/// An object this close sideways to the TCP is between or under the open fingers [m].
const STRADDLE_RADIUS_M: f64 = 0.06;

/// After a detour, the exact point above the block the expert corrects to before its
/// grasp descent [m above the block's centre].
const REAIM_ABOVE_GRASP_M: f64 = 0.05;

/// Recovery detours (`expert:` of config/franka_sim.yaml): approach points missed on
/// purpose, so that demonstrations also show the correction back to the exact pose.
#[derive(Debug, Clone)]
struct Detours {
    max_m: f64,
    probability: f64,
    rng: ChaCha8Rng,
}

impl Detours {
    /// This sub-task's sideways miss: none, or detour_m/2..detour_m in a random direction.
    fn draw(&mut self) -> Option<Vector3<f64>> {
        if !self.rng.gen_bool(self.probability) {
            return None;
        }
        let r = self.rng.gen_range(0.5 * self.max_m..=self.max_m);
        let a = self.rng.gen_range(0.0..std::f64::consts::TAU);
        Some(Vector3::new(r * a.cos(), r * a.sin(), 0.0))
    }
}

/// Off-centre grasps (`expert.grasp_offset_m`): the fingers centre a block across their
/// closing axis but not along the free one, so a policy's grasp ends a centimetre or two
/// off there and, placing the hand where the exact demos put it, drops the block beside
/// the stack. Demos that grasp off-centre on purpose (and place the block, not the hand,
/// as the expert always does) show what to do about it.
#[derive(Debug, Clone)]
struct GraspOffsets {
    max_m: f64,
    rng: ChaCha8Rng,
}

impl GraspOffsets {
    /// The grasp's offset along the free axis [m]: uniform in ±max_m, and never more than
    /// `MAX_GRASP_OFFSET_OF_SIZE` of the block's edge, so the fingers still hold it.
    fn draw(&mut self, block_size_m: f64) -> f64 {
        let max = self.max_m.min(MAX_GRASP_OFFSET_OF_SIZE * block_size_m);
        self.rng.gen_range(-max..=max)
    }
}

/// The largest off-centre grasp as a share of the block's edge (a 4 cm block: 1.4 cm).
const MAX_GRASP_OFFSET_OF_SIZE: f64 = 0.35;

/// The scripted expert's state.
#[derive(Debug, Clone)]
pub struct Expert {
    pub dt_s: f64,
    actions: Vec<Action>,
    next: usize,
    /// The reference TCP pose being tracked and the joint command sent last.
    reference: Option<(Vector3<f64>, f64)>,
    q_command: Option<[f64; 7]>,
    waiting_for_gripper: bool,
    /// The place poses to re-aim from the held block's measured in-hand offset just before
    /// they start (the block slips a little in the fingers while it is carried).
    refine: Vec<Refine>,
    /// None: exact demonstrations.
    detours: Option<Detours>,
    /// None: every grasp centred.
    grasp_offsets: Option<GraspOffsets>,
    /// The TCP pose the current sub-task was planned from (where its path starts).
    planned_from: Option<Isometry3<f64>>,
}

/// A place pose re-aimed by [`Expert::observe`] when the expert is about to move to it.
#[derive(Debug, Clone, Copy)]
struct Refine {
    action: usize,
    object: usize,
    block_target: Vector3<f64>,
    block_yaw: f64,
    /// Height of the TCP pose above the block's release pose [m].
    above_m: f64,
}

/// The gripper yaw for a cube at `yaw`: a face pair, within ±45° of the ready yaw.
fn grasp_yaw(yaw: f64) -> f64 {
    let quarter = std::f64::consts::FRAC_PI_2;
    yaw - (yaw / quarter).round() * quarter
}

/// The Panda hand seen from above: half its length along the fingers' axis (the TCP's
/// y), half its width across, and how far its housing's bottom sits above the TCP [m].
const HAND_HALF_LENGTH_M: f64 = 0.11;
const HAND_HALF_WIDTH_M: f64 = 0.04;
const HAND_BOTTOM_ABOVE_TCP_M: f64 = 0.05;

/// Of the two face pairs to grasp a cube by (`face_yaw`, from [`grasp_yaw`], and a
/// quarter turn from it), the one whose hand housing stays off the objects standing
/// taller than the housing's bottom will be (a tower beside the block): each candidate is
/// scored by how deep such objects reach into the housing's footprint.
fn clear_grasp_yaw(
    face_yaw: f64,
    at: Vector3<f64>,
    hand_bottom_z: f64,
    obstacles: impl Iterator<Item = (Vector3<f64>, f64, f64)> + Clone,
) -> f64 {
    let quarter = std::f64::consts::FRAC_PI_2;
    let other = if face_yaw > 0.0 {
        face_yaw - quarter
    } else {
        face_yaw + quarter
    };
    let finger_axis = ready_tcp_rotation() * Vector3::y();
    let intrusion = |yaw: f64| -> f64 {
        let a = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * finger_axis;
        let along = Vector3::new(a.x, a.y, 0.0).normalize();
        let across = Vector3::new(-along.y, along.x, 0.0);
        obstacles
            .clone()
            .filter(|(_, top_z, _)| *top_z > hand_bottom_z)
            .map(|(p, _, radius)| {
                let d = p - at;
                let l = HAND_HALF_LENGTH_M + radius - d.dot(&along).abs();
                let w = HAND_HALF_WIDTH_M + radius - d.dot(&across).abs();
                l.min(w).max(0.0)
            })
            .sum()
    };
    if intrusion(other) < intrusion(face_yaw) {
        other
    } else {
        face_yaw
    }
}

/// The yaw congruent to `face_yaw` modulo 90 degrees that is closest to `near`.
fn nearest_face_yaw(face_yaw: f64, near: f64) -> f64 {
    let quarter = std::f64::consts::FRAC_PI_2;
    face_yaw + ((near - face_yaw) / quarter).round() * quarter
}

/// The TCP pose (position, yaw) that puts a block held as `held` (with the hand at `tcp`)
/// at `block_target` with yaw `block_yaw`.
fn tcp_for_block(
    tcp: &Isometry3<f64>,
    held: &ObjectState,
    block_target: Vector3<f64>,
    block_yaw: f64,
) -> (Vector3<f64>, f64) {
    let tcp_yaw = yaw_of(&(tcp.rotation * ready_tcp_rotation().inverse()));
    let relative_yaw = yaw_of(&held.orientation) - tcp_yaw;
    let yaw = block_yaw - relative_yaw;
    let in_hand = tcp.rotation.inverse() * (held.position_m - tcp.translation.vector);
    let target_rotation = top_down_pose(Vector3::zeros(), yaw).rotation;
    (block_target - target_rotation * in_hand, yaw)
}

fn yaw_of(q: &UnitQuaternion<f64>) -> f64 {
    let r = q.to_rotation_matrix();
    r.matrix()[(1, 0)].atan2(r.matrix()[(0, 0)])
}

impl Expert {
    pub fn new(dt_s: f64) -> Self {
        Self {
            dt_s,
            actions: Vec::new(),
            next: 0,
            reference: None,
            q_command: None,
            waiting_for_gripper: false,
            refine: Vec::new(),
            detours: None,
            grasp_offsets: None,
            planned_from: None,
        }
    }

    /// The same expert taking the recovery detours and off-centre grasps `config` asks
    /// for, drawn from `seed` (the episode's: the same seed, the same demonstration).
    pub fn with_variations(mut self, config: ExpertConfig, seed: u64) -> Self {
        self.detours =
            (config.detour_m > 0.0 && config.detour_probability > 0.0).then(|| Detours {
                max_m: config.detour_m,
                probability: config.detour_probability,
                rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6465_746f_7572),
            });
        self.grasp_offsets = (config.grasp_offset_m > 0.0).then(|| GraspOffsets {
            max_m: config.grasp_offset_m,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6772_6173_705f_6f66),
        });
        self
    }

    fn draw_detour(&mut self) -> Option<Vector3<f64>> {
        self.detours.as_mut().and_then(Detours::draw)
    }

    /// Plans the actions of a sub-task from the current ground truth and TCP pose.
    pub fn plan_subtask(
        &mut self,
        episode: &Episode,
        goal: &SubTaskGoal,
        objects: &[ObjectState],
        tcp: &Isometry3<f64>,
    ) {
        let size_of = |i: usize| match episode.objects[i].kind {
            ObjectKind::Cube { half_size_m } => 2.0 * half_size_m,
            ObjectKind::Bowl { .. } => 0.0,
        };
        let here = tcp.translation.vector;
        let mut actions = Vec::new();
        self.refine.clear();
        self.planned_from = Some(*tcp);
        match *goal {
            SubTaskGoal::Grasp { object } => {
                let p = objects[object].position_m;
                // Other objects as (centre, top height, footprint radius).
                let obstacles = objects
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != object)
                    .map(|(i, o)| match episode.objects[i].kind {
                        ObjectKind::Cube { half_size_m } => (
                            o.position_m,
                            o.position_m.z + half_size_m,
                            half_size_m * std::f64::consts::SQRT_2,
                        ),
                        ObjectKind::Bowl { radius_m, height_m } => {
                            (o.position_m, o.position_m.z + height_m, radius_m)
                        }
                    });
                let yaw = clear_grasp_yaw(
                    grasp_yaw(yaw_of(&objects[object].orientation)),
                    p,
                    p.z - GRASP_BELOW_CENTRE_M + HAND_BOTTOM_ABOVE_TCP_M,
                    obstacles,
                );
                // The open fingers still straddle a block just released: rise clear of it
                // before moving sideways, or a finger sweeps it (and the tower) over.
                let straddled = objects.iter().any(|o| {
                    let d = o.position_m - here;
                    d.xy().norm() < STRADDLE_RADIUS_M && d.z < 0.0 && d.z > -FINGER_REACH_M
                });
                let from = if straddled {
                    here.z + FINGER_REACH_M
                } else {
                    here.z
                };
                let up = from.max(p.z + APPROACH_HEIGHT_M);
                actions.push(Action::Reach(top_down_pose(
                    Vector3::new(here.x, here.y, up),
                    yaw,
                )));
                // Off-centre along the fingers' free axis (the TCP's x; they close along
                // its y), when the config asks for it.
                let offset = match self.grasp_offsets.as_mut() {
                    Some(g) => g.draw(size_of(object)),
                    None => 0.0,
                };
                let p = p + top_down_pose(Vector3::zeros(), yaw).rotation * Vector3::x() * offset;
                let above = Vector3::new(p.x, p.y, p.z + APPROACH_HEIGHT_M);
                if let Some(miss) = self.draw_detour() {
                    actions.push(Action::Reach(top_down_pose(above + miss, yaw)));
                    actions.push(Action::Reach(top_down_pose(
                        Vector3::new(p.x, p.y, p.z + REAIM_ABOVE_GRASP_M),
                        yaw,
                    )));
                } else {
                    actions.push(Action::Reach(top_down_pose(above, yaw)));
                }
                actions.push(Action::Reach(top_down_pose(
                    Vector3::new(p.x, p.y, p.z - GRASP_BELOW_CENTRE_M),
                    yaw,
                )));
                actions.push(Action::Gripper(GripperGoal::Grasp {
                    width_m: size_of(object),
                    epsilon_inner_m: 0.01,
                    epsilon_outer_m: 0.01,
                    speed_m_s: 0.1,
                    force_n: 20.0,
                }));
            }
            SubTaskGoal::PlaceOn { object, on, level } => {
                let base = objects[on].position_m;
                let stack_top: f64 = (0..level).map(size_of).sum();
                let z = stack_top + size_of(object) / 2.0 + PLACE_CLEARANCE_M;
                let block_yaw = nearest_face_yaw(
                    yaw_of(&objects[on].orientation),
                    yaw_of(&objects[object].orientation),
                );
                self.place(
                    &mut actions,
                    tcp,
                    object,
                    &objects[object],
                    Vector3::new(base.x, base.y, z),
                    block_yaw,
                );
            }
            SubTaskGoal::PlaceIn { object, bowl } => {
                // Side by side in the bowl: each block its own spot on a small circle.
                let b = objects[bowl].position_m;
                let slot = object.saturating_sub(1) as f64;
                let n = episode.task.moved_blocks().max(1) as f64;
                let ring = if n > 1.0 { 0.03 } else { 0.0 };
                let a = slot * std::f64::consts::TAU / n;
                let target = Vector3::new(
                    b.x + ring * a.cos(),
                    b.y + ring * a.sin(),
                    b.z + 0.006 + size_of(object) / 2.0 + 0.02,
                );
                let block_yaw = yaw_of(&objects[object].orientation);
                self.place(
                    &mut actions,
                    tcp,
                    object,
                    &objects[object],
                    target,
                    block_yaw,
                );
            }
        }
        self.actions = actions;
        self.next = 0;
        self.waiting_for_gripper = false;
    }

    /// Carry the held block so that its centre ends at `block_target` with yaw
    /// `block_yaw`, compensating where it actually sits in the hand, then release. The
    /// hover above the target and the final descent are re-aimed from the block's
    /// measured in-hand pose just before each starts (see [`Expert::observe`]).
    fn place(
        &mut self,
        actions: &mut Vec<Action>,
        tcp: &Isometry3<f64>,
        object: usize,
        held: &ObjectState,
        block_target: Vector3<f64>,
        block_yaw: f64,
    ) {
        let tcp_yaw = yaw_of(&(tcp.rotation * ready_tcp_rotation().inverse()));
        let (target, yaw) = tcp_for_block(tcp, held, block_target, block_yaw);
        let here = tcp.translation.vector;
        let carry = CARRY_HEIGHT_M.max(target.z + APPROACH_HEIGHT_M);
        actions.push(Action::Reach(top_down_pose(
            Vector3::new(here.x, here.y, carry),
            tcp_yaw,
        )));
        // A detour misses the point above the target; the re-aimed hover below corrects it.
        let miss = self.draw_detour().unwrap_or_else(Vector3::zeros);
        actions.push(Action::Reach(top_down_pose(
            Vector3::new(target.x, target.y, carry) + miss,
            yaw,
        )));
        for above_m in [HOVER_M, 0.0] {
            self.refine.push(Refine {
                action: actions.len(),
                object,
                block_target,
                block_yaw,
                above_m,
            });
            actions.push(Action::Reach(top_down_pose(
                target + Vector3::new(0.0, 0.0, above_m),
                yaw,
            )));
        }
        actions.push(Action::Gripper(GripperGoal::Move {
            width_m: MAX_WIDTH_M,
            speed_m_s: 0.1,
        }));
    }

    /// Ground truth for the privileged expert: when the next action is a place pose still
    /// to be re-aimed, recomputes it from where the held block sits in the hand now.
    pub fn observe(&mut self, objects: &[ObjectState], q_measured: &[f64; 7]) {
        let Some(k) = self.refine.iter().position(|r| r.action == self.next) else {
            return;
        };
        let r = self.refine.remove(k);
        let Some(held) = objects.get(r.object) else {
            return;
        };
        let tcp = base_from_tcp(q_measured);
        let (target, yaw) = tcp_for_block(&tcp, held, r.block_target, r.block_yaw);
        self.actions[r.action] = Action::Reach(top_down_pose(
            target + Vector3::new(0.0, 0.0, r.above_m),
            yaw,
        ));
    }

    /// The TCP poses this sub-task will pass through (for `/sim/expert/path`), from where
    /// it was planned: a path starts where the gripper is, as a demonstration's executed
    /// path and a VLM's trajectory do (a sub-task after a grasp first rises; without its
    /// start, the path would begin a level above the gripper).
    pub fn planned_path(&self) -> Vec<Isometry3<f64>> {
        let reaches = self.actions.iter().filter_map(|a| match a {
            Action::Reach(p) => Some(*p),
            Action::Gripper(_) => None,
        });
        let mut path: Vec<Isometry3<f64>> = self.planned_from.into_iter().collect();
        for p in reaches {
            let moved = |q: &Isometry3<f64>| (q.translation.vector - p.translation.vector).norm();
            if path.last().is_none_or(|q| moved(q) > 1e-3) {
                path.push(p);
            }
        }
        path
    }

    /// Whether every action of the sub-task has been carried out.
    pub fn subtask_done(&self) -> bool {
        self.next >= self.actions.len() && !self.waiting_for_gripper
    }

    /// Tells the expert that its gripper goal finished.
    pub fn gripper_finished(&mut self) {
        if self.waiting_for_gripper {
            self.waiting_for_gripper = false;
            self.next += 1;
        }
    }

    /// One 10 Hz tick: the next joint target (or a gripper goal) given the measured joints.
    pub fn tick(&mut self, q_measured: &[f64; 7]) -> Command {
        let mut command = Command::default();
        let q_from = self.q_command.unwrap_or(*q_measured);
        let (mut p, mut yaw) = self.reference.unwrap_or_else(|| {
            let tcp = base_from_tcp(q_measured);
            (
                tcp.translation.vector,
                yaw_of(&(tcp.rotation * ready_tcp_rotation().inverse())),
            )
        });
        match self.actions.get(self.next) {
            None => {}
            Some(Action::Gripper(goal)) if !self.waiting_for_gripper => {
                self.waiting_for_gripper = true;
                command.gripper = Some(*goal);
            }
            Some(Action::Gripper(_)) => {}
            Some(Action::Reach(target)) => {
                let goal_p = target.translation.vector;
                let goal_yaw = yaw_of(&(target.rotation * ready_tcp_rotation().inverse()));
                let d = goal_p - p;
                // Slow down for the last few centimetres (contact, placing).
                let last_before_gripper =
                    matches!(self.actions.get(self.next + 1), Some(Action::Gripper(_)));
                let speed = if d.norm() < 0.04 && last_before_gripper {
                    TCP_SPEED_DESCENT_M_S
                } else if d.norm() < 0.04 {
                    TCP_SPEED_NEAR_M_S
                } else {
                    TCP_SPEED_M_S
                };
                let step = speed * self.dt_s;
                p = if d.norm() <= step {
                    goal_p
                } else {
                    p + d * (step / d.norm())
                };
                let dyaw = goal_yaw - yaw;
                let ystep = YAW_SPEED_RAD_S * self.dt_s;
                yaw = if dyaw.abs() <= ystep {
                    goal_yaw
                } else {
                    yaw + ystep * dyaw.signum()
                };
                if p == goal_p && yaw == goal_yaw {
                    self.next += 1;
                }
            }
        }
        self.reference = Some((p, yaw));
        let (q, _) = solve_ik(&top_down_pose(p, yaw), &q_from);
        let dq: [f64; 7] = std::array::from_fn(|j| (q[j] - q_from[j]) / self.dt_s);
        // Arrive at rest when the reference stops (gripper actions, sub-task end).
        let resting = !matches!(self.actions.get(self.next), Some(Action::Reach(_)));
        let dq = if resting { [0.0; 7] } else { dq };
        self.q_command = Some(q);
        command.arm = Some((q, dq));
        command
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ik_reaches_top_down_poses_across_the_workspace() {
        for &(x, y, z, yaw) in &[
            (0.5, 0.0, 0.02, 0.0),
            (0.38, -0.22, 0.05, 0.7),
            (0.66, 0.22, 0.2, -0.7),
            (0.6, 0.1, 0.1, 0.3),
        ] {
            let target = top_down_pose(Vector3::new(x, y, z), yaw);
            let (q, err) = solve_ik(&target, &READY_POSE_RAD);
            assert!(err < 1e-3, "({x}, {y}, {z}): {err} m");
            let r = base_from_tcp(&q).rotation.angle_to(&target.rotation);
            assert!(r < 1e-2, "orientation off by {r} rad");
        }
    }

    #[test]
    fn grasp_yaw_stays_within_45_degrees() {
        for k in -20..20 {
            let y = k as f64 * 0.2;
            let g = grasp_yaw(y);
            assert!(g.abs() <= std::f64::consts::FRAC_PI_4 + 1e-12);
            let quarter = std::f64::consts::FRAC_PI_2;
            let turns = (y - g) / quarter;
            assert!((turns - turns.round()).abs() < 1e-9);
        }
    }
}
