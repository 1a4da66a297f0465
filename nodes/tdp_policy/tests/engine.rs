//! The policy loop without DDS: a real (tiny, random) network, inputs at the robot's
//! rates on a manual clock, and the safety rules checked on what comes out.

use std::path::Path;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;
use std::time::Instant;

use tch::nn::VarStore;
use tch::Device;
use tdp_geometry::fr3::READY_POSE_RAD;
use tdp_model::net::TdpNet;
use tdp_model::normalizer::{MinMax, Normalizer};
use tdp_model::policy::{Camera, Policy};
use tdp_model::{TdpConfig, Variant};
use tdp_msgs::sensor_msgs::msg::JointState;
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_policy::engine::{Engine, Input, Output};
use tdp_policy::gripper::GripperGoal;
use tdp_policy::synthetic::SyntheticRobot;
use tdp_policy::PolicyNodeConfig;

const MS: i64 = 1_000_000;

fn tiny(variant: Variant) -> TdpConfig {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tdp_model/tests/fixtures/tdp_tiny.yaml");
    let mut cfg = TdpConfig::load(&path).unwrap();
    cfg.model.variant = variant;
    cfg.inference.threads = 1;
    cfg
}

/// A random network whose actions stay within ±0.01 rad of the ready pose (the
/// normaliser's range), so its chunks are safe to send from there.
fn policy(variant: Variant) -> Policy {
    policy_with_widths(variant, [0.0, 0.08])
}

/// [`policy`] with the predicted gripper width inside `widths_m` [m] (equal ends: always
/// that width).
fn policy_with_widths(variant: Variant, widths_m: [f64; 2]) -> Policy {
    policy_from(tiny(variant), widths_m, false)
}

/// [`policy`] whose chunks depend on its images (at the tiny config's 28 px crop the
/// ResNet's last feature map is 1x1, and its keypoints are the same for every image),
/// with weights that do not come from libtorch's global generator, which the tests
/// running beside it draw from too. Its images' size [px].
fn policy_that_sees() -> (Policy, u32) {
    let mut cfg = tiny(Variant::Dp);
    cfg.dataset.policy_image.width_px = 96;
    cfg.dataset.policy_image.height_px = 96;
    cfg.model.crop_px = [84, 84];
    (policy_from(cfg, [0.0, 0.08], true), 96)
}

fn policy_from(cfg: TdpConfig, widths_m: [f64; 2], own_weights: bool) -> Policy {
    tch::manual_seed(3);
    let vs = VarStore::new(Device::Cpu);
    let net = TdpNet::new(&vs.root(), &cfg);
    if own_weights {
        let mut named: Vec<(String, tch::Tensor)> = vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        tch::no_grad(|| {
            for (k, (_, mut w)) in named.into_iter().enumerate() {
                let n = w.numel();
                let values: Vec<f32> = (0..n)
                    .map(|i| 0.3 * ((i * 7919 + k * 104_729) as f32 * 0.618).sin())
                    .collect();
                w.copy_(&tch::Tensor::from_slice(&values).reshape(w.size()));
            }
        });
    }
    let rows: Vec<Vec<f64>> = [(-0.01, widths_m[0]), (0.01, widths_m[1])]
        .iter()
        .map(|(d, width_m)| {
            let mut r: Vec<f64> = READY_POSE_RAD.iter().map(|q| q + d).collect();
            r.push(*width_m);
            r
        })
        .collect();
    let mm = MinMax::fit(rows.iter().map(|r| r.as_slice())).pinning_constants();
    let normalizer = Normalizer {
        state: mm.clone(),
        action: mm,
    };
    Policy::new(cfg, vs, net, normalizer).unwrap()
}

struct Rig {
    engine: Engine,
    robot: SyntheticRobot,
    clock: Arc<AtomicI64>,
    out: Vec<Output>,
}

/// The synthetic robot's arm state at `q`.
fn arm(robot: &SyntheticRobot, t: i64, q: [f64; 7]) -> JointState {
    let mut m = robot.arm_state(t);
    m.position = q.to_vec();
    m
}

impl Rig {
    fn new(variant: Variant, overrides: &[&str]) -> Self {
        Self::with_policy(policy(variant), overrides)
    }

    fn with_policy(policy: Policy, overrides: &[&str]) -> Self {
        let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        let v = PolicyNodeConfig::layered(None, &overrides)
            .unwrap()
            .validate()
            .unwrap();
        let clock = Arc::new(AtomicI64::new(0));
        let c = clock.clone();
        let engine = Engine::new(v, policy, Box::new(move || c.load(Ordering::Relaxed))).unwrap();
        Self {
            engine,
            robot: SyntheticRobot::new(32),
            clock,
            out: Vec::new(),
        }
    }

    fn feed(&mut self, input: Input) {
        let o = self.engine.handle(input);
        self.out.extend(o);
    }

    /// Runs the robot's streams from `from` to `to` ms: arm at 1 kHz (every 10 ms here,
    /// enough for the tolerances), gripper at 15 Hz, both cameras at 30 Hz.
    fn run(&mut self, from_ms: i64, to_ms: i64, cameras: bool, q: impl Fn(i64) -> [f64; 7]) {
        self.run_streams(from_ms, to_ms, cameras, Some(0), q);
    }

    /// [`Self::run`] with the arm's states stamped `arm_offset_ms` off the clock, or none.
    fn run_streams(
        &mut self,
        from_ms: i64,
        to_ms: i64,
        cameras: bool,
        arm_offset_ms: Option<i64>,
        q: impl Fn(i64) -> [f64; 7],
    ) {
        for t_ms in from_ms..to_ms {
            let t = t_ms * MS;
            self.clock.store(t, Ordering::Relaxed);
            if let Some(offset) = arm_offset_ms.filter(|_| t_ms % 10 == 0) {
                let m = arm(&self.robot, t + offset * MS, q(t_ms));
                self.feed(Input::ArmState(m));
            }
            if t_ms % 66 == 0 {
                let m = self.robot.gripper_state(t);
                self.feed(Input::GripperState(m));
            }
            if cameras && t_ms % 33 == 0 {
                let (w, f) = (self.robot.image(t), self.robot.image(t));
                self.feed(Input::Image(Camera::Wrist, w, Instant::now()));
                self.feed(Input::Image(Camera::Front, f, Instant::now()));
            }
            self.settle();
        }
    }

    /// What the node does when no input waits: the idle work, then the tick.
    fn settle(&mut self) {
        while self.engine.has_idle_work() {
            self.engine.idle_work();
        }
        let o = self.engine.tick();
        self.out.extend(o);
    }

    fn trajectories(&self) -> Vec<&JointTrajectory> {
        self.out
            .iter()
            .filter_map(|o| match o {
                Output::Trajectory(t) => Some(t),
                _ => None,
            })
            .collect()
    }

    fn take(&mut self) -> Vec<Output> {
        std::mem::take(&mut self.out)
    }
}

fn ready(_: i64) -> [f64; 7] {
    READY_POSE_RAD
}

/// Every rule DESIGN names, checked on a sent trajectory against the state it left from.
fn assert_safe(t: &JointTrajectory, limits: &tdp_policy::config::Limits) {
    assert_eq!(t.joint_names.len(), 7);
    assert!(!t.points.is_empty());
    let mut last = 0.0;
    for p in &t.points {
        let s = f64::from(p.time_from_start.sec) + f64::from(p.time_from_start.nanosec) * 1e-9;
        assert!(s > last, "time_from_start must strictly increase");
        last = s;
        assert_eq!(p.positions.len(), 7);
        assert_eq!(p.velocities.len(), 7);
        for j in 0..7 {
            assert!(p.positions[j].is_finite() && p.velocities[j].is_finite());
            assert!(p.positions[j] >= limits.q_min_rad[j] && p.positions[j] <= limits.q_max_rad[j]);
            assert!(p.velocities[j].abs() <= limits.dq_max_rad_s[j]);
        }
    }
    assert_eq!(
        t.points.last().unwrap().velocities,
        vec![0.0; 7],
        "zero end velocity"
    );
}

#[test]
fn chunks_go_out_at_the_replan_rate_and_obey_the_rules() {
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true"]);
    rig.run(0, 2_000, true, ready);
    let limits = PolicyNodeConfig::embedded().validate().unwrap().limits;
    let sent = rig.trajectories();
    // Observation history needs 0.1 s, then one chunk per 0.7 s: at ~0.13, 0.83, 1.55 s.
    assert_eq!(sent.len(), 3, "{:?}", rig.engine.stats);
    for t in &sent {
        assert_safe(t, &limits);
        assert_eq!(
            t.points.len(),
            8,
            "all 8 executed points are still ahead (no inference delay on the manual clock)"
        );
    }
    let stamps: Vec<i64> = sent
        .iter()
        .map(|t| i64::from(t.header.stamp.sec) * 1_000_000_000 + i64::from(t.header.stamp.nanosec))
        .collect();
    let gap = (stamps[2] - stamps[1]) as f64 * 1e-9;
    assert!((0.66..=0.73).contains(&gap), "replan every 7 steps: {gap}");
    let chunks = rig
        .out
        .iter()
        .filter_map(|o| match o {
            Output::Chunk(c) => Some(c),
            _ => None,
        })
        .collect::<Vec<_>>();
    assert_eq!(chunks.len(), 3);
    assert_eq!((chunks[0].horizon, chunks[0].executed), (12, 8));
    assert_eq!(chunks[0].positions.len(), 12 * 8);
    assert_eq!(chunks[0].conditioned_on, "none");
    assert!(rig
        .out
        .iter()
        .any(|o| matches!(o, Output::Markers(m) if m.markers.len() == 4)));
    // The second and third chunks overlap the running one by one point: a seam is measured.
    assert_eq!(rig.engine.stats.seams.len(), 2);
}

#[test]
fn stale_camera_stops_commands_and_they_resume_by_themselves() {
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true"]);
    rig.run(0, 1_000, true, ready);
    let before = rig.trajectories().len();
    assert!(before >= 2);
    rig.take();
    // The cameras stop for 1.5 s: nothing is sent, the watchdog counts it.
    rig.run(1_000, 2_500, false, ready);
    assert!(rig.trajectories().is_empty());
    assert!(rig
        .engine
        .stats
        .refusals
        .get("stale_image")
        .is_some_and(|n| *n >= 1));
    let status = rig
        .out
        .iter()
        .rev()
        .find_map(|o| match o {
            Output::Status(s) => Some(s.clone()),
            _ => None,
        })
        .unwrap();
    assert!(status.contains("\"state\":\"refusing\""), "{status}");
    rig.take();
    rig.run(2_500, 3_000, true, ready);
    assert!(
        !rig.trajectories().is_empty(),
        "recovers when frames come back"
    );
}

#[test]
fn a_nan_joint_state_sends_nothing_until_a_good_one() {
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true"]);
    let mut bad = READY_POSE_RAD;
    bad[3] = f64::NAN;
    // From 0.5 s on, the driver reports NaN for joint 4.
    rig.run(0, 500, true, ready);
    rig.take();
    rig.run(500, 1_500, true, move |t| {
        if t >= 500 {
            bad
        } else {
            READY_POSE_RAD
        }
    });
    assert!(rig.trajectories().is_empty());
    assert!(rig.engine.stats.input_errors["arm joint state"] > 0);
    assert!(rig
        .engine
        .stats
        .refusals
        .get("bad_input")
        .is_some_and(|n| *n > 0));
    rig.run(1_500, 2_500, true, ready);
    assert!(!rig.trajectories().is_empty());
}

#[test]
fn disabled_previews_chunks_but_sends_nothing() {
    let mut rig = Rig::new(Variant::Dp, &[]);
    rig.run(0, 1_000, true, ready);
    assert!(rig.trajectories().is_empty());
    assert!(
        rig.out.iter().any(|o| matches!(o, Output::Chunk(_))),
        "the preview still runs"
    );
    assert!(rig.engine.stats.refusals["disabled"] > 0);
    rig.feed(Input::Enable(true));
    rig.run(1_000, 2_000, true, ready);
    assert!(!rig.trajectories().is_empty());
}

#[test]
fn bad_images_and_trajectories_are_refused_with_reasons() {
    // TDP: nothing without a trajectory.
    let mut rig = Rig::new(Variant::Tdp, &["enable.at_start:=true"]);
    rig.run(0, 500, true, ready);
    assert!(rig.trajectories().is_empty());
    assert!(rig.engine.stats.refusals["no_trajectory"] > 0);
    // A trajectory of the wrong dims is refused, a good one accepted.
    let grid = tiny(Variant::Tdp).dataset.validate().unwrap();
    let cells = [
        tdp_geometry::Cell { i: 1, j: 2, k: 3 },
        tdp_geometry::Cell { i: 2, j: 2, k: 2 },
    ];
    let mut wrong = grid.to_message(&cells).unwrap();
    wrong.dims = [3, 3, 3];
    wrong.voxels = vec![0; 27];
    rig.feed(Input::Trajectory(wrong));
    assert!(rig
        .engine
        .stats
        .input_errors
        .contains_key("voxel trajectory"));
    let mut good = grid.to_message(&cells).unwrap();
    good.plan_id = "p7".into();
    good.subtask_index = 1;
    rig.feed(Input::Trajectory(good));
    rig.run(500, 1_500, true, ready);
    assert!(!rig.trajectories().is_empty());
    let chunk = rig.out.iter().rev().find_map(|o| match o {
        Output::Chunk(c) => Some(c),
        _ => None,
    });
    assert_eq!(chunk.unwrap().conditioned_on, "p7/1");
    // Images of the wrong size: refused, nothing sent, until good ones return.
    rig.take();
    let mut big = SyntheticRobot::new(48);
    for t_ms in (1_500..2_500).step_by(33) {
        let t = t_ms * MS;
        rig.clock.store(t, Ordering::Relaxed);
        rig.feed(Input::ArmState(rig.robot.arm_state(t)));
        rig.feed(Input::GripperState(rig.robot.gripper_state(t)));
        let w = rig.robot.image(t);
        rig.feed(Input::Image(Camera::Wrist, w, Instant::now()));
        rig.feed(Input::Image(Camera::Front, big.image(t), Instant::now()));
    }
    assert!(rig.trajectories().is_empty());
    assert!(rig.engine.stats.input_errors["front image"] > 0);
}

#[test]
fn joint_states_in_another_order_with_a_prefix_map_by_name() {
    let names: Vec<String> = (1..=7).map(|j| format!("left_fr3_joint{j}")).collect();
    let list = format!("joints.arm:=[{}]", names.join(", "));
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true", &list]);
    for t_ms in 0..1_000 {
        let t = t_ms * MS;
        rig.clock.store(t, Ordering::Relaxed);
        if t_ms % 10 == 0 {
            let mut m = rig.robot.arm_state(t);
            m.name = names.iter().rev().cloned().collect();
            m.position.reverse();
            rig.feed(Input::ArmState(m));
        }
        if t_ms % 66 == 0 {
            rig.feed(Input::GripperState(rig.robot.gripper_state(t)));
        }
        if t_ms % 33 == 0 {
            let (w, f) = (rig.robot.image(t), rig.robot.image(t));
            rig.feed(Input::Image(Camera::Wrist, w, Instant::now()));
            rig.feed(Input::Image(Camera::Front, f, Instant::now()));
        }
    }
    let sent = rig.trajectories();
    assert!(!sent.is_empty(), "{:?}", rig.engine.stats);
    assert_eq!(sent[0].joint_names, names, "commands use the robot's names");
    // Targets near the ready pose in the policy's order: joint 4 near -2.356.
    assert!((sent[0].points[0].positions[3] - READY_POSE_RAD[3]).abs() < 0.05);
}

#[test]
fn inputs_from_another_clock_are_refused() {
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true"]);
    // The node's clock is 10 s behind the stamps (sim time against the system clock).
    let offset = 10_000 * MS;
    for t_ms in 0..1_000 {
        let t = t_ms * MS;
        rig.clock.store(t, Ordering::Relaxed);
        if t_ms % 10 == 0 {
            rig.feed(Input::ArmState(rig.robot.arm_state(t + offset)));
        }
        if t_ms % 66 == 0 {
            rig.feed(Input::GripperState(rig.robot.gripper_state(t + offset)));
        }
        if t_ms % 33 == 0 {
            let (w, f) = (rig.robot.image(t + offset), rig.robot.image(t + offset));
            rig.feed(Input::Image(Camera::Wrist, w, Instant::now()));
            rig.feed(Input::Image(Camera::Front, f, Instant::now()));
        }
    }
    assert!(rig.trajectories().is_empty());
    assert!(rig
        .engine
        .stats
        .last_refusal
        .as_ref()
        .is_some_and(|r| r.contains("in the future")));
}

fn last_status(out: &[Output]) -> String {
    out.iter()
        .rev()
        .find_map(|o| match o {
            Output::Status(s) => Some(s.clone()),
            _ => None,
        })
        .expect("a status was published")
}

#[test]
fn a_controller_that_goes_away_stops_the_chunks_until_it_is_back() {
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true"]);
    rig.run(0, 1_000, true, ready);
    assert!(!rig.trajectories().is_empty());
    rig.take();
    // fr3_arm_controller deactivated: nothing subscribes to the trajectory topic.
    rig.feed(Input::Controller(false));
    let computed = rig.engine.stats.chunks_computed;
    rig.run(1_000, 2_500, true, ready);
    assert!(rig.trajectories().is_empty());
    assert_eq!(
        rig.engine.stats.chunks_computed, computed,
        "no inference for a controller that is gone"
    );
    assert!(rig.engine.stats.refusals["no_controller"] > 0);
    assert!(last_status(&rig.out).contains("\"state\":\"no_controller\""));
    rig.take();
    rig.feed(Input::Controller(true));
    rig.run(2_500, 3_500, true, ready);
    assert!(!rig.trajectories().is_empty(), "resumes by itself");
}

#[test]
fn a_clock_that_jumps_back_starts_over_instead_of_stalling() {
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true"]);
    rig.run(0, 3_000, true, ready);
    assert!(!rig.trajectories().is_empty());
    rig.take();
    // Sim time reset: the world starts again at 0.2 s. Within a second chunks flow again
    // (the old schedule waited for an observation 3 s ahead), the jump is counted once.
    rig.run(200, 1_200, true, ready);
    assert_eq!(rig.engine.stats.clock_jumps, 1);
    assert!(rig.engine.stats.refusals["clock_jumped"] == 1);
    let sent = rig.trajectories();
    assert!(!sent.is_empty(), "{:?}", rig.engine.stats);
    // ... and they are stamped on the new clock.
    assert!(sent.iter().all(|t| t.header.stamp.sec < 2));
    assert!(last_status(&rig.out).contains("\"clock_jumps\":1"));
}

#[test]
fn each_stream_has_its_own_watchdog_and_only_a_few_ms_of_future_stamps_pass() {
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true"]);
    // Arm states 5 ms ahead of our clock (a PTP-synchronised PC): fine.
    rig.run_streams(0, 1_000, true, Some(5), ready);
    assert!(!rig.trajectories().is_empty(), "{:?}", rig.engine.stats);
    assert!(last_status(&rig.out).contains("\"input_age_ms\""));
    rig.take();
    // The 1 kHz arm state stops while the cameras go on: nothing is sent, although the
    // images' 300 ms watchdog would still pass.
    rig.run_streams(1_000, 2_000, true, None, ready);
    assert!(rig.trajectories().is_empty());
    assert!(rig.engine.stats.refusals["stale_joint_state"] >= 1);
    rig.take();
    // Back, but 30 ms ahead: another clock.
    rig.run_streams(2_000, 3_000, true, Some(30), ready);
    assert!(rig.trajectories().is_empty());
    assert!(rig
        .engine
        .stats
        .last_refusal
        .as_ref()
        .is_some_and(|r| r.contains("in the future")));
    rig.take();
    rig.run_streams(3_000, 4_000, true, Some(0), ready);
    assert!(!rig.trajectories().is_empty(), "recovers by itself");
}

#[test]
fn a_preview_makes_every_command_without_enable_or_controller() {
    // Disabled (the robot config's default) and nothing listening on the controller's
    // topic: a preview still makes, and reports, every trajectory it would send.
    let mut rig = Rig::new(Variant::Dp, &["preview:=true"]);
    rig.feed(Input::Controller(false));
    rig.run(0, 2_000, true, ready);
    assert!(
        rig.trajectories().len() >= 2,
        "the would-be commands, for the preview topic"
    );
    let limits = PolicyNodeConfig::embedded().validate().unwrap().limits;
    for t in rig.trajectories() {
        assert_safe(t, &limits);
    }
    assert!(!rig.out.iter().any(|o| matches!(o, Output::Gripper(_))));
    assert_eq!(rig.engine.stats.refusals.get("disabled"), None);
    assert_eq!(rig.engine.stats.refusals.get("no_controller"), None);
    assert!(last_status(&rig.out).contains("\"state\":\"preview\""));
}

/// One way the robot's inputs or the operator can go wrong (issue 16's fault table).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    /// Both cameras stop.
    CamerasStop,
    /// The 1 kHz arm state stops (the cameras go on).
    ArmStateStops,
    /// The gripper's joint state stops.
    GripperStateStops,
    /// A NaN in every arm state.
    NanJointState,
    /// Arm states stamped 30 ms ahead of our clock (another clock).
    ArmStampsFromTheFuture,
    /// Front images of another size than the checkpoint's.
    WrongImageSize,
    /// The arm reads 0.4 rad away from the running chunk (a wrong joint map, a driver
    /// glitch): the controller drops the chunk and holds there, so every later chunk
    /// would start with a jump. Only a controller restart (it then holds where the arm
    /// is) ends it: the node does not guess the controller's state.
    ArmElsewhere,
    /// The operator disables the output.
    Disabled,
    /// fr3_arm_controller deactivated: nothing subscribes to the trajectories.
    ControllerGone,
    /// A crafted voxel trajectory (dims near 2^31), TDP.
    CraftedTrajectory,
}

impl Rig {
    /// The robot's streams from `from_ms` to `to_ms` with `fault` (if any) in them.
    fn run_with(&mut self, from_ms: i64, to_ms: i64, fault: Option<Fault>) {
        let mut other_size = SyntheticRobot::new(48);
        for t_ms in from_ms..to_ms {
            let t = t_ms * MS;
            self.clock.store(t, Ordering::Relaxed);
            if t_ms % 10 == 0 && fault != Some(Fault::ArmStateStops) {
                let mut q = READY_POSE_RAD;
                match fault {
                    Some(Fault::NanJointState) => q[3] = f64::NAN,
                    Some(Fault::ArmElsewhere) => q[0] += 0.4,
                    _ => {}
                }
                let ahead = if fault == Some(Fault::ArmStampsFromTheFuture) {
                    30 * MS
                } else {
                    0
                };
                let m = arm(&self.robot, t + ahead, q);
                self.feed(Input::ArmState(m));
            }
            if t_ms % 66 == 0 && fault != Some(Fault::GripperStateStops) {
                let m = self.robot.gripper_state(t);
                self.feed(Input::GripperState(m));
            }
            if t_ms % 33 == 0 && fault != Some(Fault::CamerasStop) {
                let w = self.robot.image(t);
                let f = if fault == Some(Fault::WrongImageSize) {
                    other_size.image(t)
                } else {
                    self.robot.image(t)
                };
                self.feed(Input::Image(Camera::Wrist, w, Instant::now()));
                self.feed(Input::Image(Camera::Front, f, Instant::now()));
            }
            self.settle();
        }
    }

    fn sent_anything(&self) -> bool {
        self.out
            .iter()
            .any(|o| matches!(o, Output::Trajectory(_) | Output::Gripper(_)))
    }
}

#[test]
fn fault_injection_table_nothing_is_sent_and_the_node_recovers_by_itself() {
    use Fault::*;
    // Fault -> the refusal it must be counted as. Each case: 1.5 s healthy, 1.5 s of the
    // fault (after the stream's watchdog nothing may be sent, the refusal is counted,
    // the status says why), then
    // the fault ends (the operator re-enables, the controller is back or restarted, a
    // good path is published) and commands flow again within 1.5 s, the node untouched.
    let table = [
        (CamerasStop, "stale_image"),
        (ArmStateStops, "stale_joint_state"),
        (GripperStateStops, "stale_gripper_state"),
        (NanJointState, "bad_input"),
        (ArmStampsFromTheFuture, "bad_input"),
        (WrongImageSize, "bad_input"),
        (ArmElsewhere, "too_far"),
        (Disabled, "disabled"),
        (ControllerGone, "no_controller"),
        (CraftedTrajectory, "bad_input"),
    ];
    let grid = tiny(Variant::Tdp).dataset.validate().unwrap();
    let cells = [
        tdp_geometry::Cell { i: 1, j: 2, k: 3 },
        tdp_geometry::Cell { i: 2, j: 2, k: 2 },
    ];
    let good_path = grid.to_message(&cells).unwrap();
    let limits = PolicyNodeConfig::embedded().validate().unwrap().limits;
    for (fault, kind) in table {
        let variant = if fault == CraftedTrajectory {
            Variant::Tdp
        } else {
            Variant::Dp
        };
        let mut rig = Rig::new(variant, &["enable.at_start:=true"]);
        if variant == Variant::Tdp {
            rig.feed(Input::Trajectory(good_path.clone()));
        }
        rig.run_with(0, 1_500, None);
        assert!(rig.sent_anything(), "{fault:?}: healthy first");
        rig.take();
        let before = rig.engine.stats.refusals.get(kind).copied().unwrap_or(0);
        match fault {
            Disabled => rig.feed(Input::Enable(false)),
            ControllerGone => rig.feed(Input::Controller(false)),
            CraftedTrajectory => {
                let mut crafted = good_path.clone();
                crafted.dims = [i32::MAX as u32, i32::MAX as u32, 2];
                rig.feed(Input::Trajectory(crafted));
            }
            _ => {}
        }
        // A stream that stops is trusted until its watchdog (300 ms for the gripper).
        let grace_ms = if fault == GripperStateStops { 350 } else { 0 };
        rig.run_with(1_500, 1_500 + grace_ms, Some(fault));
        let in_grace = rig.take();
        rig.run_with(1_500 + grace_ms, 3_000, Some(fault));
        assert!(!rig.sent_anything(), "{fault:?}: something was sent");
        rig.out.splice(0..0, in_grace);
        let after = rig.engine.stats.refusals.get(kind).copied().unwrap_or(0);
        assert!(
            after > before,
            "{fault:?}: not counted as {kind}: {:?}",
            rig.engine.stats.refusals
        );
        // The reason the operator reads names the fault, not a consequence of it (a NaN
        // joint state is never kept, so the state also goes stale).
        assert_eq!(
            rig.engine.stats.last_refusal_kind,
            Some(kind),
            "{fault:?}: {:?}",
            rig.engine.stats.last_refusal
        );
        let status = last_status(&rig.out);
        assert!(
            !status.contains("\"state\":\"running\""),
            "{fault:?}: {status}"
        );
        rig.take();
        match fault {
            Disabled => rig.feed(Input::Enable(true)),
            ControllerGone => rig.feed(Input::Controller(true)),
            ArmElsewhere => {
                rig.feed(Input::Controller(false));
                rig.feed(Input::Controller(true));
            }
            CraftedTrajectory => rig.feed(Input::Trajectory(good_path.clone())),
            _ => {}
        }
        rig.run_with(3_000, 4_500, None);
        let sent = rig.trajectories();
        assert!(
            !sent.is_empty(),
            "{fault:?}: did not recover by itself: {:?}",
            rig.engine.stats.last_refusal
        );
        for t in sent {
            assert_safe(t, &limits);
        }
    }
}

thread_local! {
    /// What this thread's engine logged (each test runs on its own thread).
    static LOG: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
}

struct ThreadLog;

impl std::io::Write for ThreadLog {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        LOG.with(|log| log.borrow_mut().extend_from_slice(buf));
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Logs into each thread's [`LOG`] from now on. One global subscriber: tracing caches
/// per call site whether anyone listens, so a thread-local one misses events while
/// other tests run.
fn capture_logs() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        tracing_subscriber::fmt()
            .with_ansi(false)
            .with_writer(|| ThreadLog)
            .init()
    });
}

/// The lines this thread logged since the last call.
fn logged_lines() -> Vec<String> {
    let bytes = LOG.with(|log| std::mem::take(&mut *log.borrow_mut()));
    String::from_utf8(bytes)
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect()
}

/// A policy that refuses every chunk the same way (shown a scene unlike its training
/// data, the network puts the first point far from the arm, and the still scene gives the
/// same answer again) says in its status for how long and how many in a row, and in its
/// log once when it starts, every 10 s while it lasts and once when it ends; the count
/// starts over once a chunk goes out.
#[test]
fn a_policy_whose_chunks_are_all_refused_says_for_how_long_and_how_many() {
    capture_logs();
    let status = |out: &[Output]| -> serde_json::Value {
        serde_json::from_str(&last_status(out)).expect("the status is JSON")
    };
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true"]);
    rig.run_with(0, 1_500, None);
    assert!(rig.sent_anything());
    let running = status(&rig.take());
    assert_eq!(running["state"], "running", "{running}");
    assert!(running["refused_in_a_row"].is_null(), "{running}");
    assert!(running["trouble_for_s"].is_null(), "{running}");

    rig.run_with(1_500, 23_500, Some(Fault::ArmElsewhere));
    let out = rig.take();
    assert!(!out.iter().any(|o| matches!(o, Output::Trajectory(_))));
    let stuck = status(&out);
    assert_eq!(stuck["state"], "refusing", "{stuck}");
    assert_eq!(stuck["trouble"], "too_far", "{stuck}");
    let in_a_row = stuck["refused_in_a_row"].as_u64().expect("a count");
    let refused = rig.engine.stats.refusals["too_far"];
    // One chunk per 0.8 s over the 21-22 s before that status, every one refused.
    assert!(
        (25..=refused).contains(&in_a_row),
        "{in_a_row} in a row, {refused} refused: {stuck}"
    );
    let for_s = stuck["trouble_for_s"].as_f64().expect("a duration");
    assert!((20.5..=22.0).contains(&for_s), "{stuck}");

    rig.feed(Input::Controller(false));
    rig.feed(Input::Controller(true));
    rig.run_with(23_500, 25_500, None);
    let out = rig.take();
    assert!(out.iter().any(|o| matches!(o, Output::Trajectory(_))));
    let again = status(&out);
    assert_eq!(again["state"], "running", "{again}");
    assert!(again["refused_in_a_row"].is_null(), "{again}");

    let lines = logged_lines();
    let count = |needle: &str| lines.iter().filter(|l| l.contains(needle)).count();
    assert_eq!(count("not sending: jump"), 1, "{lines:#?}");
    // At 10 s and 20 s of the 22 s.
    assert_eq!(count("still not sending after"), 2, "{lines:#?}");
    assert!(
        lines
            .iter()
            .any(|l| l.contains("still not sending after 20 s") && l.contains("jump: joint 1")),
        "{lines:#?}"
    );
    let back = lines.iter().rfind(|l| l.contains("sending chunks again"));
    assert!(
        back.is_some_and(|l| l.contains("sending chunks again, after 22.")),
        "{lines:#?}"
    );
}

fn gripper_goals(out: &[Output]) -> Vec<GripperGoal> {
    out.iter()
        .filter_map(|o| match o {
            Output::Gripper(g) => Some(*g),
            _ => None,
        })
        .collect()
}

/// Issue 16, item 5: a goal scheduled from one chunk must not fire after later chunks
/// were refused (the arm no longer does what that chunk planned around the goal), even
/// though the inputs are fresh when it falls due.
#[test]
fn a_refused_chunk_cancels_the_gripper_goal_an_earlier_chunk_scheduled() {
    // The network always predicts a closed hand; the hand is measured open. A failed
    // grasp at 0.4 s starts the 1.5 s hold, so the grasp the 0.83 s chunk schedules is
    // due at 1.9 s.
    let mut rig = Rig::with_policy(
        policy_with_widths(Variant::Dp, [0.02, 0.02]),
        &["enable.at_start:=true", "gripper.min_hold_s:=1.5"],
    );
    rig.run_with(0, 400, None);
    let first = gripper_goals(&rig.take());
    assert!(
        matches!(first[..], [GripperGoal::Grasp { .. }]),
        "the first chunk grasps at once: {first:?}"
    );
    rig.feed(Input::GripperDone {
        goal: first[0],
        result: Ok((false, "the fingers met nothing".into())),
    });
    rig.run_with(400, 1_500, None);
    assert!(
        gripper_goals(&rig.take()).is_empty(),
        "the retry waits for the hold"
    );
    // From 1.5 s the arm is measured 0.4 rad away: every chunk is refused (too far) while
    // the hold ends at 1.9 s.
    rig.run_with(1_500, 2_600, Some(Fault::ArmElsewhere));
    let during = rig.take();
    assert!(
        rig.engine
            .stats
            .refusals
            .get("too_far")
            .copied()
            .unwrap_or(0)
            > 0,
        "{:?}",
        rig.engine.stats.refusals
    );
    assert!(!during.iter().any(|o| matches!(o, Output::Trajectory(_))));
    assert_eq!(
        gripper_goals(&during),
        [],
        "a goal from before the refusals went out"
    );
    // Back where it should be (the controller restarted): the next chunk that wants the
    // hand closed sends the grasp, with that chunk.
    rig.feed(Input::Controller(false));
    rig.feed(Input::Controller(true));
    rig.run_with(2_600, 4_000, None);
    let after = rig.take();
    let goals = gripper_goals(&after);
    assert!(
        matches!(goals[..], [GripperGoal::Grasp { .. }]),
        "{goals:?} {:?}",
        rig.engine.stats
    );
    let first_goal = after
        .iter()
        .position(|o| matches!(o, Output::Gripper(_)))
        .unwrap();
    assert!(
        after[..first_goal]
            .iter()
            .any(|o| matches!(o, Output::Trajectory(_))),
        "the grasp follows a chunk that was sent"
    );
}

/// The twin stamps both cameras, the arm and (on every other frame) the gripper alike,
/// and which of them reaches the policy first (and whether it was encoded before the
/// next came) depends on the machine's load. The chunks must not: each observation pairs
/// the front frame with the wrist frame and gripper state of its instant, as the dataset
/// does, however they arrive.
#[test]
fn the_chunks_do_not_depend_on_which_input_of_an_instant_arrives_first() {
    #[derive(Clone, Copy, Debug, PartialEq)]
    enum Order {
        WristThenFront,
        WristEncodedThenFront,
        FrontEncodedThenWrist,
        GripperAfterTheFrames,
    }
    let chunks = |order: Order| -> Vec<Vec<f64>> {
        let (policy, image_px) = policy_that_sees();
        // Deterministic DDIM: the noise would come from the global generator too.
        let mut rig = Rig::with_policy(
            policy,
            &["enable.at_start:=true", "sampling.noise_scale:=0.0"],
        );
        rig.robot = SyntheticRobot::new(image_px);
        for t_ms in 0..1_600 {
            let t = t_ms * MS;
            rig.clock.store(t, Ordering::Relaxed);
            // The hand closes throughout, so each gripper state says something else.
            let gripper = (t_ms % 66 == 0).then(|| {
                let mut m = rig.robot.gripper_state(t);
                m.position = vec![0.04 - 0.02 * t_ms as f64 / 1_600.0; 2];
                Input::GripperState(m)
            });
            let gripper_late = order == Order::GripperAfterTheFrames && t_ms % 33 == 0;
            if let Some(m) = gripper.clone().filter(|_| !gripper_late) {
                rig.feed(m);
            }
            // The arm state of each instant first, as on a robot (1 kHz).
            if t_ms % 10 == 0 || t_ms % 33 == 0 {
                let m = arm(&rig.robot, t, READY_POSE_RAD);
                rig.feed(Input::ArmState(m));
            }
            if t_ms % 33 == 0 {
                let (w, f) = (rig.robot.image(t), rig.robot.image(t));
                let (w, f) = (
                    Input::Image(Camera::Wrist, w, Instant::now()),
                    Input::Image(Camera::Front, f, Instant::now()),
                );
                match order {
                    Order::WristThenFront | Order::GripperAfterTheFrames => {
                        rig.feed(w);
                        rig.feed(f);
                    }
                    Order::WristEncodedThenFront => {
                        rig.feed(w);
                        rig.settle();
                        rig.feed(f);
                    }
                    Order::FrontEncodedThenWrist => {
                        rig.feed(f);
                        rig.settle();
                        rig.feed(w);
                    }
                }
            }
            if let Some(m) = gripper.filter(|_| gripper_late) {
                rig.settle();
                rig.feed(m);
            }
            rig.settle();
        }
        rig.out
            .iter()
            .filter_map(|o| match o {
                Output::Chunk(c) => Some(c.positions.clone()),
                _ => None,
            })
            .collect()
    };
    let reference = chunks(Order::WristThenFront);
    assert_eq!(reference.len(), 3, "chunks at ~0.13, ~0.83 and ~1.55 s");
    for order in [
        Order::WristEncodedThenFront,
        Order::FrontEncodedThenWrist,
        Order::GripperAfterTheFrames,
    ] {
        assert!(
            chunks(order) == reference,
            "{order:?}: other chunks than with the wrist frame first"
        );
    }
}

/// Streams the robot's inputs until the first chunk is sampled; the sampling takes
/// `sampling_ms` (the clock jumps by that much when the engine reads its queue), during
/// which the arm publishes at 100 Hz and, when `states_arrive`, those states and one
/// sub-task message are waiting in the queue. What came out, the engine's stats, and the
/// inputs it deferred.
fn first_chunk_when_sampling_takes(
    sampling_ms: i64,
    states_arrive: bool,
) -> (Vec<Output>, tdp_policy::engine::Stats, Vec<Input>) {
    let mut rig = Rig::new(Variant::Dp, &["enable.at_start:=true"]);
    let offset = Arc::new(AtomicI64::new(0));
    let queue = Arc::new(std::sync::Mutex::new(std::collections::VecDeque::new()));
    let sampled = Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let (clock, offset, queue, sampled) = (
            rig.clock.clone(),
            offset.clone(),
            queue.clone(),
            sampled.clone(),
        );
        let robot = SyntheticRobot::new(32);
        rig.engine.read_queued_inputs_from(Box::new(move || {
            if !sampled.swap(true, Ordering::Relaxed) {
                let start = clock.fetch_add(sampling_ms * MS, Ordering::Relaxed);
                offset.fetch_add(sampling_ms * MS, Ordering::Relaxed);
                if states_arrive {
                    let mut q = queue.lock().unwrap();
                    for k in 1..=sampling_ms / 10 {
                        q.push_back(Input::ArmState(arm(
                            &robot,
                            start + k * 10 * MS,
                            READY_POSE_RAD,
                        )));
                    }
                    q.push_back(Input::SubTask(Default::default()));
                }
            }
            queue.lock().unwrap().pop_front()
        }));
    }
    for t_ms in 0..1_000 {
        let t = t_ms * MS + offset.load(Ordering::Relaxed);
        rig.clock.store(t, Ordering::Relaxed);
        if t_ms % 10 == 0 {
            let m = arm(&rig.robot, t, READY_POSE_RAD);
            rig.feed(Input::ArmState(m));
        }
        if t_ms % 66 == 0 {
            let m = rig.robot.gripper_state(t);
            rig.feed(Input::GripperState(m));
        }
        if t_ms % 33 == 0 {
            let (w, f) = (rig.robot.image(t), rig.robot.image(t));
            rig.feed(Input::Image(Camera::Wrist, w, Instant::now()));
            rig.feed(Input::Image(Camera::Front, f, Instant::now()));
        }
        if sampled.load(Ordering::Relaxed) {
            break;
        }
        rig.settle();
    }
    let deferred = std::iter::from_fn(|| rig.engine.take_deferred()).collect();
    (rig.take(), rig.engine.stats.clone(), deferred)
}

#[test]
fn a_chunk_that_takes_longer_than_the_joint_watchdog_starts_from_the_states_that_came_meanwhile() {
    // The joint-state watchdog is 50 ms; the sampling takes 80 (a large network on a slow
    // CPU). Without the states that queued meanwhile the newest one is 80 ms old and the
    // chunk is refused: that is what the engine did before it read its queue.
    let (out, stats, _) = first_chunk_when_sampling_takes(80, false);
    assert!(!out.iter().any(|o| matches!(o, Output::Trajectory(_))));
    assert_eq!(
        stats.last_refusal_kind,
        Some("stale_joint_state"),
        "{stats:?}"
    );
    // With them, the chunk goes out, and what is not a state waits its turn.
    let (out, stats, deferred) = first_chunk_when_sampling_takes(80, true);
    let sent: Vec<_> = out
        .iter()
        .filter_map(|o| match o {
            Output::Trajectory(t) => Some(t),
            _ => None,
        })
        .collect();
    assert_eq!(sent.len(), 1, "{stats:?}");
    assert_safe(
        sent[0],
        &PolicyNodeConfig::embedded().validate().unwrap().limits,
    );
    assert!(
        matches!(deferred.as_slice(), [Input::SubTask(_)]),
        "{deferred:?}"
    );
    // A short sampling needs nothing from the queue.
    let (out, _, _) = first_chunk_when_sampling_takes(5, false);
    assert!(out.iter().any(|o| matches!(o, Output::Trajectory(_))));
}
