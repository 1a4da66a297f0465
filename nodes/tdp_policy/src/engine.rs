//! The policy loop without DDS: messages in, messages to publish out. The node runs it
//! on its own thread; tests drive it directly with a manual clock.
//!
//! Timing (DESIGN "Timing on the robot"): a chunk is computed when a front frame
//! arrives at or after the planned observation time (replan_after_steps control steps
//! after the last chunk's observation), while the last chunk still executes. The
//! observation steps are aligned to that newest frame: step k uses the frames and joint
//! states nearest to `t - (n_obs - 1 - k) dt`. Each camera frame that can be part of
//! the next observation is encoded when it arrives, so only the newest frames' encoders
//! and the sampling are on the critical path.
//!
//! This file is the loop (inputs, timers, one chunk); beside it: `gate` (the checks
//! that need no inference, refusals), `observation` (histories, encoding, sampling),
//! `bad_inputs`, `messages` (chunk and markers) and `status`. Times are ROS time in
//! nanoseconds (`_ns`), from the node's clock.

mod bad_inputs;
mod gate;
mod messages;
mod observation;
mod status;

use std::time::Instant;

use tdp_geometry::fr3::JOINTS;
use tdp_geometry::{Cell, VoxelGrid};
use tdp_model::policy::{Camera, Policy};
use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::tdp_msgs::msg::{ActionChunk, PolicyStep, SubTask, VoxelTrajectory};
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_msgs::visualization_msgs::msg::MarkerArray;
use tdp_vision::decode_color;

use crate::command::{self, ChunkTiming, Refusal, Sent, StartState};
use crate::config::{ControllerStart, Validated};
use crate::gripper::{GripperCommander, GripperGoal};
use crate::inputs::{self, History, InputError, JointMap};
use bad_inputs::BadInputs;
use gate::Trouble;
use observation::Frame;
use status::push_recent;
pub use status::{Stats, RECENT};

/// What the loop consumes.
#[derive(Debug, Clone)]
pub enum Input {
    ArmState(JointState),
    GripperState(JointState),
    /// A policy image and when it reached the node (the latency is measured from there).
    Image(Camera, Image, Instant),
    Trajectory(VoxelTrajectory),
    SubTask(SubTask),
    Enable(bool),
    /// Whether anything subscribes to the arm's trajectory topic (the controller is
    /// active): the node reports each change.
    Controller(bool),
    /// A gripper goal's answer: `Ok` with franka_gripper's result, `Err` when it could not
    /// be sent or answered.
    GripperDone {
        goal: GripperGoal,
        result: Result<(bool, String), String>,
    },
}

/// What the loop wants published or sent.
#[derive(Debug, Clone)]
pub enum Output {
    Trajectory(JointTrajectory),
    Chunk(ActionChunk),
    Markers(MarkerArray),
    Gripper(GripperGoal),
    /// One JSON object (std_msgs/String on the status topic).
    Status(String),
    /// What became of one front image, after everything it caused (lockstep evaluation).
    Step(PolicyStep),
}

/// The ROS clock (system or sim time) in nanoseconds.
pub type Clock = Box<dyn Fn() -> i64 + Send>;

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("the checkpoint's {what} is {got}, this node needs {want}")]
    Mismatch {
        what: &'static str,
        got: String,
        want: String,
    },
    #[error("the checkpoint's config: {0}")]
    Config(String),
}

/// How far the local copy of /clock may lag the stamps of what the simulator publishes.
const CLOCK_LAG_NS: i64 = 50_000_000;
/// The most queued inputs read after a chunk's sampling (the node's queue holds 512).
const CATCH_UP_MAX: usize = 512;

pub struct Engine {
    v: Validated,
    policy: Policy,
    clock: Clock,
    dt_ns: i64,
    n_obs: usize,
    image_size: (u32, u32),
    grid: VoxelGrid,
    arm_map: JointMap,
    finger_map: JointMap,
    arm: History<[f64; JOINTS]>,
    gripper: History<f64>,
    frames: [History<Frame>; 2],
    /// Frames to encode when idle: (camera, stamp).
    to_encode: std::collections::VecDeque<(Camera, i64)>,
    /// Inputs whose newest message was bad: no command until a good one comes.
    bad_inputs: BadInputs,
    enabled: bool,
    trajectory: Option<(VoxelTrajectory, Vec<Cell>)>,
    subtask: Option<SubTask>,
    next_obs_ns: Option<i64>,
    /// A front frame that is due for a chunk, waiting for the wrist frame and the arm
    /// state of its instant (they travel on other topics and may arrive after it).
    waiting: Option<i64>,
    previous: Option<Sent>,
    hand: GripperCommander,
    /// The refusals since the last chunk sent (none while chunks flow).
    trouble: Option<Trouble>,
    /// The tick watchdog has counted the current outage or refused input (once each).
    input_trouble_flagged: bool,
    chunk_index: i64,
    last_status_ns: Option<i64>,
    /// Whether the controller subscribes to our trajectories (assumed until told).
    controller: bool,
    /// Where the controller holds the arm after dropping the running chunk (path
    /// tolerance), until the next chunk is sent.
    controller_hold: Option<[f64; JOINTS]>,
    /// The latest clock reading, to notice it going backwards.
    last_now_ns: i64,
    /// The last [`PolicyStep`] answer, sent again when a gripper result comes back.
    last_step: Option<PolicyStep>,
    /// Where the inputs that queued while a chunk was sampled are read before it is
    /// checked and sent (the node's input queue; none when a test drives the engine).
    queued: Option<QueuedInputs>,
    /// Inputs read from `queued` that are not states: handled next, in order.
    deferred: std::collections::VecDeque<Input>,
    pub stats: Stats,
}

/// Reads the next input already queued for the engine, without waiting.
pub type QueuedInputs = Box<dyn FnMut() -> Option<Input> + Send>;

impl Engine {
    pub fn new(v: Validated, policy: Policy, clock: Clock) -> Result<Self, EngineError> {
        let cfg = &policy.cfg;
        if cfg.dataset.arm_joints.len() != JOINTS || cfg.action_dim() != JOINTS as i64 + 1 {
            return Err(EngineError::Mismatch {
                what: "action size",
                got: format!("{} arm joints + gripper", cfg.dataset.arm_joints.len()),
                want: "7 arm joints + gripper".into(),
            });
        }
        let grid = cfg
            .dataset
            .validate()
            .map_err(|e| EngineError::Config(e.to_string()))?;
        let dt_ns = (1e9 / cfg.dataset.control_rate_hz).round() as i64;
        let keep_ns = (v.config.observation.history_s * 1e9) as i64;
        let image = cfg.dataset.policy_image;
        let n_obs = cfg.model.n_obs_steps;
        let enabled = v.config.enable.at_start;
        Ok(Self {
            arm_map: JointMap::new(&v.arm_joints),
            finger_map: JointMap::new(&v.config.joints.fingers),
            hand: GripperCommander::new(v.config.gripper),
            v,
            policy,
            clock,
            dt_ns,
            n_obs,
            image_size: (image.width_px, image.height_px),
            grid,
            arm: History::new(keep_ns),
            gripper: History::new(keep_ns),
            frames: [History::new(keep_ns), History::new(keep_ns)],
            to_encode: Default::default(),
            bad_inputs: BadInputs::default(),
            enabled,
            trajectory: None,
            subtask: None,
            next_obs_ns: None,
            waiting: None,
            previous: None,
            trouble: None,
            input_trouble_flagged: false,
            chunk_index: 0,
            last_status_ns: None,
            controller: true,
            controller_hold: None,
            last_now_ns: i64::MIN,
            last_step: None,
            queued: None,
            deferred: Default::default(),
            stats: Stats::default(),
        })
    }

    /// Reads `queued` after each chunk's sampling: the arm kept moving while the network
    /// ran (tens of ms on a CPU), and its states that arrived meanwhile are what the
    /// command must start from and what the watchdog must judge. Other inputs read there
    /// wait in [`Self::take_deferred`].
    pub fn read_queued_inputs_from(&mut self, queued: QueuedInputs) {
        self.queued = Some(queued);
    }

    /// An input read from the queue during a chunk that is still to be handled (before
    /// anything newer).
    pub fn take_deferred(&mut self) -> Option<Input> {
        self.deferred.pop_front()
    }

    /// Takes in the joint states that queued while a chunk was sampled; the rest waits.
    fn catch_up_on_states(&mut self) {
        let Some(queued) = self.queued.as_mut() else {
            return;
        };
        // Bounded: a stream cannot keep the chunk from going out.
        let mut inputs = Vec::new();
        while inputs.len() < CATCH_UP_MAX {
            match queued() {
                Some(input) => inputs.push(input),
                None => break,
            }
        }
        for input in inputs {
            match input {
                Input::ArmState(msg) => {
                    let r = self.on_arm(&msg);
                    self.input_result("arm joint state", r);
                }
                Input::GripperState(msg) => {
                    let r = self.on_gripper(&msg);
                    self.input_result("gripper joint state", r);
                }
                other => self.deferred.push_back(other),
            }
        }
    }

    pub fn enabled(&self) -> bool {
        self.enabled
    }

    pub fn needs_trajectory(&self) -> bool {
        self.policy.needs_trajectory()
    }

    pub fn dt_ns(&self) -> i64 {
        self.dt_ns
    }

    pub fn handle(&mut self, input: Input) -> Vec<Output> {
        self.notice_clock_jump();
        match input {
            Input::ArmState(msg) => {
                let r = self.on_arm(&msg);
                self.input_result("arm joint state", r);
                self.chunk_if_complete()
            }
            Input::GripperState(msg) => {
                let r = self.on_gripper(&msg);
                self.input_result("gripper joint state", r);
                self.chunk_if_complete()
            }
            Input::Image(camera, msg, received) => self.on_image(camera, &msg, received),
            Input::Trajectory(msg) => self.on_trajectory(msg),
            Input::SubTask(msg) => {
                self.subtask = Some(msg);
                Vec::new()
            }
            Input::Enable(on) => {
                if on != self.enabled {
                    tracing::info!("policy output {}", if on { "enabled" } else { "disabled" });
                }
                self.enabled = on;
                if !on {
                    self.hand.cancel_scheduled();
                }
                vec![Output::Status(self.status_json(self.now_ns()))]
            }
            // A preview sends the controller nothing: whether it listens does not matter.
            Input::Controller(_) if self.v.config.preview => Vec::new(),
            Input::Controller(present) => {
                if present != self.controller {
                    if present {
                        tracing::info!(
                            "{}: the controller subscribes again",
                            self.v.config.topics.joint_trajectory
                        );
                    }
                    self.controller = present;
                    if !present {
                        // What ran is gone with the controller; the next one starts afresh.
                        self.previous = None;
                        self.controller_hold = None;
                        self.refuse(self.no_controller());
                    }
                }
                vec![Output::Status(self.status_json(self.now_ns()))]
            }
            Input::GripperDone { goal, result } => {
                let newest_ns = self.frames[0].newest().map_or(0, |f| f.0);
                let now_ns = self.now_ns_at_frame(newest_ns);
                self.hand.on_done(now_ns, matches!(result, Ok((true, _))));
                self.stats.gripper_done += 1;
                let what = match goal {
                    GripperGoal::Grasp { .. } => "grasp",
                    GripperGoal::Move { .. } => "move",
                };
                match result {
                    Ok((true, _)) => tracing::info!("gripper {what} succeeded"),
                    Ok((false, error)) => {
                        self.stats.gripper_failures += 1;
                        tracing::warn!("gripper {what} failed: {error}");
                    }
                    Err(e) => {
                        self.stats.gripper_failures += 1;
                        tracing::warn!("gripper {what}: {e}");
                    }
                }
                // The newest answer again, now counting this result (the twin's lockstep
                // waits for it, so the next goal's timing does not depend on the load).
                self.last_step
                    .clone()
                    .map(|mut a| {
                        a.gripper_goals_done = self.stats.gripper_done;
                        self.last_step = Some(a.clone());
                        Output::Step(a)
                    })
                    .into_iter()
                    .collect()
            }
        }
    }

    /// Timers: due gripper goals, the image watchdog, the status once a second.
    pub fn tick(&mut self) -> Vec<Output> {
        self.notice_clock_jump();
        let now_ns = self.now_ns();
        let mut out: Vec<Output> = self.due_gripper_goal(now_ns).into_iter().collect();
        // A stream that stops, or whose messages are refused (a NaN joint state is never
        // kept, so no chunk completes), means no trigger: the watchdog still has to
        // notice, once per outage, and name the refused input rather than its staleness.
        if self.frames[0].newest().is_some() {
            match self.gate_inputs(now_ns) {
                Err(r) if !self.input_trouble_flagged => {
                    self.input_trouble_flagged = true;
                    self.refuse(r);
                }
                Err(_) => {}
                Ok(()) => self.input_trouble_flagged = false,
            }
        }
        self.remind_of_trouble(now_ns);
        if self
            .last_status_ns
            .is_none_or(|t_ns| now_ns - t_ns >= 1_000_000_000 || now_ns < t_ns)
        {
            self.last_status_ns = Some(now_ns);
            out.push(Output::Status(self.status_json(now_ns)));
        }
        out
    }

    /// The clock while handling the frame stamped `t`: not before it (the frame exists,
    /// so it is at least that late) when the clock lags it by a few ms. On a robot the clock is always ahead already; with
    /// sim time the local copy of /clock can lag the frame by a few ms, and in the
    /// twin's lockstep the world is paused at exactly `t`, which makes the safety checks
    /// that depend on the time (which points are ahead, how long to the first) the same
    /// on every run.
    fn now_ns_at_frame(&self, t_ns: i64) -> i64 {
        // Only a plausible lag is bridged: a frame far ahead is from another clock, which
        // the freshness checks must still see.
        let now_ns = self.now_ns();
        if t_ns > now_ns && t_ns - now_ns <= CLOCK_LAG_NS {
            t_ns
        } else {
            now_ns
        }
    }

    fn now_ns(&self) -> i64 {
        (self.clock)()
    }

    /// A clock that went back (sim time reset, a bag replay that looped) makes every
    /// stamp look like the future and every schedule far away: start over from the new
    /// time, once, and say so.
    fn notice_clock_jump(&mut self) {
        let now_ns = self.now_ns();
        let last_ns = std::mem::replace(&mut self.last_now_ns, now_ns);
        // 1 ms of slack: a sim clock copy may be re-read slightly out of order.
        if last_ns == i64::MIN || now_ns >= last_ns - 1_000_000 {
            return;
        }
        self.stats.clock_jumps += 1;
        self.arm.clear();
        self.gripper.clear();
        self.frames.iter_mut().for_each(History::clear);
        self.to_encode.clear();
        self.next_obs_ns = None;
        self.waiting = None;
        self.previous = None;
        self.controller_hold = None;
        self.last_status_ns = None;
        self.refuse(Refusal::ClockJumped {
            back_ms: (last_ns - now_ns) as f64 * 1e-6,
        });
    }

    fn input_result(&mut self, what: &'static str, r: Result<(), InputError>) {
        match r {
            Ok(()) => self.bad_inputs.good(what),
            Err(e) => self.input_refused(what, e.to_string()),
        }
    }

    /// `what`'s newest message was refused: counted, and no command until a good one.
    fn input_refused(&mut self, what: &'static str, reason: String) {
        *self.stats.input_errors.entry(what).or_default() += 1;
        self.bad_inputs.refuse(what, reason);
    }

    fn on_arm(&mut self, msg: &JointState) -> Result<(), InputError> {
        let stamp_ns = msg.header.stamp.to_ns();
        if stamp_ns == 0 {
            return Err(InputError::NoStamp {
                what: "arm joint state",
            });
        }
        let q = inputs::arm_positions(
            &mut self.arm_map,
            msg,
            self.v.config.safety.measured_margin_rad,
        )?;
        self.arm.push(stamp_ns, q);
        self.watch_path_tolerance(stamp_ns, &q);
        Ok(())
    }

    /// The controller's path check, as it does it: an arm that lags the running chunk
    /// by more than its tolerance makes it drop the chunk and hold where the arm was.
    /// The next chunk's spline starts from that hold.
    fn watch_path_tolerance(&mut self, stamp_ns: i64, q: &[f64; JOINTS]) {
        let Some(prev) = self.previous.as_ref() else {
            return;
        };
        let running = prev.start.map_or(prev.due_ns[0], |s| s.at_ns) <= stamp_ns
            && stamp_ns < *prev.due_ns.last().expect("sent chunks have points");
        if self.controller_hold.is_some() || !running {
            return;
        }
        let (desired, _) = prev.sample(stamp_ns);
        let lag = (0..JOINTS)
            .map(|j| (desired[j] - q[j]).abs())
            .fold(0.0, f64::max);
        if lag > self.v.config.command.controller_path_tolerance_rad {
            self.stats.path_aborts += 1;
            tracing::warn!(
                "the arm lags the trajectory by {lag:.3} rad: the controller drops it and holds (path tolerance); the next chunk starts there"
            );
            self.controller_hold = Some(*q);
        }
    }

    fn on_gripper(&mut self, msg: &JointState) -> Result<(), InputError> {
        let stamp_ns = msg.header.stamp.to_ns();
        if stamp_ns == 0 {
            return Err(InputError::NoStamp {
                what: "gripper joint state",
            });
        }
        let w = inputs::gripper_width(&mut self.finger_map, msg)?;
        self.hand.on_measured(w);
        self.gripper.push(stamp_ns, w);
        Ok(())
    }

    fn on_image(&mut self, camera: Camera, msg: &Image, arrived: Instant) -> Vec<Output> {
        let what = match camera {
            Camera::Front => "front image",
            Camera::Wrist => "wrist image",
        };
        let stamp_ns = msg.header.stamp.to_ns();
        let (w, h) = self.image_size;
        let decoded = if stamp_ns == 0 {
            Err("stamp is zero".to_string())
        } else if (msg.width, msg.height) != (w, h) {
            Err(format!(
                "{}x{}, the checkpoint was trained on {w}x{h} (camera_ingest's policy_image)",
                msg.width, msg.height
            ))
        } else {
            decode_color(msg).map_err(|e| e.to_string())
        };
        let rgb = match decoded {
            Ok(img) => {
                self.bad_inputs.good(what);
                img.into_raw()
            }
            Err(e) => {
                let why = format!("{what}: {e}");
                self.input_refused(what, e);
                return match camera {
                    Camera::Front => vec![self.step(stamp_ns, &[], Some((why, "bad_input")))],
                    Camera::Wrist => Vec::new(),
                };
            }
        };
        let cam = camera as usize;
        self.frames[cam].push(
            stamp_ns,
            Frame {
                rgb,
                features: None,
                arrived,
            },
        );
        if self.may_be_observed(camera, stamp_ns) {
            // Part of the next observation: encoded when the loop is idle, off the
            // critical path (and never ahead of newer inputs).
            self.to_encode.push_back((camera, stamp_ns));
        }
        // A front frame still waiting for its instant's inputs is answered when the next
        // front frame replaces it.
        let mut out: Vec<Output> = match camera {
            Camera::Front => self
                .waiting
                .take()
                .map(|t_ns| {
                    let why = (
                        "its wrist frame, arm state or gripper state never came".to_string(),
                        "no_observation",
                    );
                    self.step(t_ns, &[], Some(why))
                })
                .into_iter()
                .collect(),
            Camera::Wrist => Vec::new(),
        };
        match camera {
            Camera::Front if self.next_obs_ns.is_none_or(|n| stamp_ns >= n) => {
                // The wrist frame, arm and gripper state of this instant may still be on their way:
                // wait for them (until the next front frame) rather than refuse.
                self.waiting = Some(stamp_ns);
                out.extend(self.chunk_if_complete());
            }
            Camera::Wrist => out.extend(self.chunk_if_complete()),
            Camera::Front => {
                // Goals that fell due since the last tick go out with this frame, so
                // that what a frame caused is complete when it is answered.
                let now_ns = self.now_ns_at_frame(stamp_ns);
                out.extend(self.due_gripper_goal(now_ns));
                let step = self.step(stamp_ns, &out, None);
                out.push(step);
            }
        }
        out
    }

    /// The chunk of the waiting front frame once its wrist frame (the nearest, within
    /// tolerance, and no later one can be nearer), an arm state at or after it and its
    /// gripper state (the same rule) are here. On a robot the 1 kHz arm state is always
    /// ahead of a camera frame; in the twin all of them can carry the same stamp and
    /// race, and an observation that depended on which came first would make lockstep
    /// evaluations depend on the machine's load.
    fn chunk_if_complete(&mut self) -> Vec<Output> {
        let Some(t_ns) = self.waiting else {
            return Vec::new();
        };
        let wrist = self.frames[1]
            .nearest(t_ns, self.image_tolerance_ns())
            .is_some()
            && self.frames[1].nearest_is_settled(t_ns);
        let arm = self.arm.newest().is_some_and(|(s, _)| *s >= t_ns);
        // A gripper stream that has gone quiet is not waited for: the chunk refuses it
        // with its own reason.
        let gripper_tolerance_ns = (self.v.config.observation.gripper_tolerance_ms * 1e6) as i64;
        let gripper = self.gripper.nearest_is_settled(t_ns)
            || self
                .gripper
                .newest()
                .is_none_or(|(s, _)| t_ns - s > gripper_tolerance_ns);
        if !(wrist && arm && gripper) {
            return Vec::new();
        }
        self.waiting = None;
        self.chunk_and_step(t_ns)
    }

    /// [`Self::chunk`] for front frame `t`, then its [`PolicyStep`].
    fn chunk_and_step(&mut self, t_ns: i64) -> Vec<Output> {
        let refusals_before = self.stats.refusals.values().sum::<u64>();
        let mut out = self.chunk(t_ns);
        let refused = self.stats.refusals.values().sum::<u64>() > refusals_before;
        let refusal = refused.then(|| {
            (
                self.stats.last_refusal.clone().unwrap_or_default(),
                self.stats.last_refusal_kind.unwrap_or_default(),
            )
        });
        let step = self.step(t_ns, &out, refusal);
        out.push(step);
        out
    }

    /// The answer to front frame `stamp`, given what it caused (`out`) and, when nothing
    /// was commanded, why (text, kind).
    fn step(&mut self, stamp_ns: i64, out: &[Output], refusal: Option<(String, &str)>) -> Output {
        let commanded = out.iter().any(|o| matches!(o, Output::Trajectory(_)));
        let (refusal, refusal_kind) = match refusal {
            Some((text, kind)) if !commanded => (text, kind.to_string()),
            _ => (String::new(), String::new()),
        };
        let answer = PolicyStep {
            header: self.header(stamp_ns),
            ready: self.enabled && (self.trajectory.is_some() || !self.policy.needs_trajectory()),
            chunk_computed: out.iter().any(|o| matches!(o, Output::Chunk(_))),
            commanded,
            gripper_goals_sent: self.stats.gripper_goals,
            gripper_goals_done: self.stats.gripper_done,
            refusal,
            refusal_kind,
        };
        self.last_step = Some(answer.clone());
        Output::Step(answer)
    }

    /// A scheduled gripper goal that is due at `now` and may be sent.
    fn due_gripper_goal(&mut self, now_ns: i64) -> Option<Output> {
        self.hand.scheduled()?;
        match self.gate(now_ns) {
            Ok(()) => self.tick_gripper_now(now_ns),
            Err(r) => {
                self.hand.cancel_scheduled();
                self.refuse(r);
                None
            }
        }
    }

    fn on_trajectory(&mut self, msg: VoxelTrajectory) -> Vec<Output> {
        if !self.policy.needs_trajectory() {
            tracing::debug!("voxel trajectory ignored: plain DP checkpoint");
            return Vec::new();
        }
        // The checkpoint's dims first: nothing of a message with other dims is decoded.
        let dims_match = if msg.dims == self.grid.dims() {
            Ok(())
        } else {
            Err(format!(
                "dims {:?}, the checkpoint's grid is {:?}",
                msg.dims,
                self.grid.dims()
            ))
        };
        let result = dims_match
            .and_then(|()| VoxelGrid::from_message(&msg).map_err(|e| e.to_string()))
            .and_then(|(grid, cells)| {
                let (a, b) = (
                    grid.min_in_base() - self.grid.min_in_base(),
                    grid.max_in_base() - self.grid.max_in_base(),
                );
                if a.norm() > 1e-3 || b.norm() > 1e-3 {
                    return Err(format!(
                        "workspace {:?}..{:?} differs from the checkpoint's {:?}..{:?}",
                        grid.min_in_base(),
                        grid.max_in_base(),
                        self.grid.min_in_base(),
                        self.grid.max_in_base()
                    ));
                }
                if cells.is_empty() {
                    return Err("no voxels on the path".into());
                }
                self.policy
                    .set_trajectory(&cells)
                    .map_err(|e| e.to_string())?;
                Ok(cells)
            });
        match result {
            Ok(cells) => {
                tracing::info!(
                    "voxel trajectory for {}/{}: {} voxels",
                    msg.plan_id,
                    msg.subtask_index,
                    cells.len()
                );
                self.bad_inputs.good("voxel trajectory");
                self.trajectory = Some((msg, cells));
            }
            Err(e) => {
                // The old path belongs to another sub-task: drop it rather than follow it.
                self.input_refused("voxel trajectory", e);
                self.trajectory = None;
                self.policy.clear_trajectory();
            }
        }
        Vec::new()
    }

    /// One chunk for the observation ending at front frame `t`.
    fn chunk(&mut self, t_ns: i64) -> Vec<Output> {
        let mut out = Vec::new();
        let replan_ns = self.v.config.command.replan_after_steps as i64 * self.dt_ns;
        // A frame a little early still counts as the planned one (camera jitter).
        let slack_ns = self.image_tolerance_ns() / 4;
        let now_ns = self.now_ns_at_frame(t_ns);
        let prepared = self.gate(now_ns).or_else(|r| match r {
            // Disabled: still compute, as a preview on the chunk and marker topics (not
            // for a controller that is gone: nothing would follow them).
            Refusal::Disabled if self.controller => Ok(()),
            r => Err(r),
        });
        let steps = prepared.and_then(|()| {
            if self.policy.needs_trajectory() && self.trajectory.is_none() {
                return Err(Refusal::NoTrajectory);
            }
            self.steps(t_ns)
        });
        let steps = match steps {
            Ok(s) => s,
            Err(r) => {
                // Try again at the next control step.
                self.next_obs_ns = Some(t_ns + self.dt_ns - slack_ns);
                self.refuse(r);
                return out;
            }
        };
        let arrived = self.frames[0]
            .nearest(t_ns, 0)
            .map(|(_, f)| f.arrived)
            .unwrap_or_else(Instant::now);
        let started = Instant::now();
        let sampled = self.sample(&steps);
        let latency_ms = arrived.elapsed().as_secs_f64() * 1e3;
        push_recent(
            &mut self.stats.queued_ms,
            (started - arrived).as_secs_f64() * 1e3,
        );
        self.next_obs_ns = Some(t_ns + replan_ns - slack_ns);
        let rows = match sampled {
            Ok(rows) => rows,
            Err(r) => {
                self.refuse(r);
                return out;
            }
        };
        self.stats.chunks_computed += 1;
        push_recent(&mut self.stats.latency_ms, latency_ms);
        self.catch_up_on_states();
        let timing = ChunkTiming {
            obs_stamp_ns: t_ns,
            dt_ns: self.dt_ns,
            n_obs_steps: self.n_obs,
            first_executed: self.policy.cfg.model.n_obs_steps - 1,
            n_executed: self.policy.cfg.model.n_action_steps,
        };
        out.push(Output::Chunk(self.action_chunk(&rows, t_ns, latency_ms)));
        out.push(Output::Markers(self.markers(&rows, &timing, t_ns)));

        let min_latency_ns = (self.v.config.command.min_latency_ms * 1e6) as i64;
        let now_ns = self.now_ns_at_frame(t_ns);
        // When the command takes effect (later than now only in the twin's lockstep).
        let effective = now_ns.max(t_ns + min_latency_ns);
        let result = self.gate(now_ns).and_then(|()| {
            let measured = self.arm.newest().map(|x| x.1).ok_or(Refusal::Stale {
                what: "joint state",
                age_ms: f64::INFINITY,
                limit_ms: self.v.config.safety.joint_state_watchdog_ms,
            })?;
            let start = self.controller_start(effective, &measured);
            command::build(
                &rows,
                &timing,
                effective,
                &start,
                self.previous.as_ref(),
                &self.v.arm_joints,
                &self.v.config.command,
                &self.v.limits,
            )
        });
        match result {
            Ok(cmd) => {
                if let Some(t) = self.trouble.take() {
                    tracing::info!(
                        "sending chunks again, after {:.1} s of {} ({} refused)",
                        (self.now_ns() - t.since_ns) as f64 * 1e-9,
                        t.kind,
                        t.refusals
                    );
                }
                self.stats.chunks_sent += 1;
                self.stats.clamped_targets += cmd.clamped as u64;
                if let Some(seam) = cmd.seam {
                    push_recent(&mut self.stats.seams, seam);
                }
                if cmd.stretch > 1.0 {
                    self.stats.retimed += 1;
                }
                push_recent(&mut self.stats.stretches, cmd.stretch);
                // The gripper sees the rows sent (times as sent) and the one after them.
                let last_row = *cmd.rows.last().expect("a command has points");
                let widths: Vec<(i64, f64)> =
                    crate::gripper::rows_for_gripper(timing.first_executed, last_row, rows.len())
                        .map(|r| (cmd.due_ns(&timing, r), rows[r][JOINTS]))
                        .collect();
                if !self.v.config.preview {
                    self.hand.on_chunk(&widths, self.dt_ns);
                }
                self.previous = Some(cmd.sent);
                self.controller_hold = None;
                out.push(Output::Trajectory(cmd.trajectory));
                out.extend(self.tick_gripper_now(now_ns));
            }
            Err(r) => self.refuse(r),
        }
        out
    }

    /// Where the controller starts the spline to a new chunk at `now`: the running
    /// chunk's desired state (held at its last point once it ended) when the controller
    /// interpolates from the desired state and the arm follows it, else the measured one.
    fn controller_start(&self, now_ns: i64, measured: &[f64; JOINTS]) -> StartState {
        // An arm farther behind its reference has tripped the controller's path
        // tolerance, and the controller holds where the arm is.
        let tolerance = self.v.config.command.controller_path_tolerance_rad;
        let running = self
            .previous
            .as_ref()
            .map(|p| p.sample(now_ns))
            .filter(|(q, _)| (0..JOINTS).all(|j| (q[j] - measured[j]).abs() <= tolerance));
        let (q_rad, dq_rad_s) = match (self.v.config.command.controller_starts_from, running) {
            _ if self.controller_hold.is_some() => {
                (self.controller_hold.expect("checked"), [0.0; JOINTS])
            }
            (ControllerStart::Desired, Some((q, dq))) => (q, dq),
            // The velocity is the running chunk's (the arm tracks it).
            (ControllerStart::Measured, Some((_, dq))) => (*measured, dq),
            (_, None) => (*measured, [0.0; JOINTS]),
        };
        StartState {
            at_ns: now_ns,
            q_rad,
            dq_rad_s,
        }
    }

    fn tick_gripper_now(&mut self, now_ns: i64) -> Option<Output> {
        if self.v.config.preview {
            return None;
        }
        let goal = self.hand.due_goal(now_ns)?;
        self.stats.gripper_goals += 1;
        Some(Output::Gripper(goal))
    }
}
