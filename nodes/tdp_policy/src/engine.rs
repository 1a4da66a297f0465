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

use std::collections::BTreeMap;
use std::time::Instant;

use serde_json::json;
use tch::Tensor;
use tdp_geometry::fr3::{self, JOINTS};
use tdp_geometry::{markers, Cell, VoxelGrid};
use tdp_model::policy::{Camera, ObsFeatures, Policy};
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::{ColorRGBA, Header};
use tdp_msgs::tdp_msgs::msg::{ActionChunk, PolicyStep, SubTask, VoxelTrajectory};
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_msgs::visualization_msgs::msg::MarkerArray;
use tdp_vision::decode_color;

use crate::command::{self, ChunkTiming, Refusal, Seam, Sent, StartState};
use crate::config::{ControllerStart, Validated};
use crate::gripper::{GripperCommander, GripperGoal, Hand};
use crate::inputs::{self, History, InputError, JointMap};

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

struct Frame {
    rgb: Vec<u8>,
    features: Option<Tensor>,
    /// When the frame reached us (wall clock), for the arrival → chunk latency.
    arrived: Instant,
}

/// Counts and latest values for the status topic.
#[derive(Debug, Default, Clone)]
pub struct Stats {
    pub chunks_computed: u64,
    pub chunks_sent: u64,
    pub refusals: BTreeMap<&'static str, u64>,
    pub input_errors: BTreeMap<&'static str, u64>,
    pub last_refusal: Option<String>,
    pub last_refusal_kind: Option<&'static str>,
    pub clamped_targets: u64,
    pub gripper_goals: u64,
    /// Goals whose result came back.
    pub gripper_done: u64,
    pub gripper_failures: u64,
    /// The last [`RECENT`] chunks' newest-frame arrival → chunk ready [ms], and its
    /// parts: waiting in the queue before the chunk started, encoding frames not encoded
    /// on arrival.
    pub latency_ms: Vec<f64>,
    pub queued_ms: Vec<f64>,
    pub encode_ms: Vec<f64>,
    /// Seams of the last [`RECENT`] sent chunks.
    pub seams: Vec<Seam>,
    /// Chunks slowed down to keep the executed spline inside the limits, and the
    /// stretch of the last [`RECENT`] sent chunks (1 = as predicted).
    pub retimed: u64,
    pub stretches: Vec<f64>,
    /// Times the ROS clock went backwards.
    pub clock_jumps: u64,
    /// Chunks the controller dropped because the arm lagged them (path tolerance).
    pub path_aborts: u64,
}

/// How far the local copy of /clock may lag the stamps of what the simulator publishes.
const CLOCK_LAG_NS: i64 = 50_000_000;

/// How many recent values [`Stats`] keeps (a node runs for days).
pub const RECENT: usize = 1000;

fn push_recent<T>(v: &mut Vec<T>, x: T) {
    if v.len() >= RECENT {
        v.remove(0);
    }
    v.push(x);
}

/// Per-observation-step inputs found in the histories.
struct Step {
    front: i64,
    wrist: i64,
    state: [f64; JOINTS + 1],
}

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
    bad_inputs: BTreeMap<&'static str, String>,
    enabled: bool,
    trajectory: Option<(VoxelTrajectory, Vec<Cell>)>,
    subtask: Option<SubTask>,
    next_obs_ns: Option<i64>,
    /// A front frame that is due for a chunk, waiting for the wrist frame and the arm
    /// state of its instant (they travel on other topics and may arrive after it).
    waiting: Option<i64>,
    previous: Option<Sent>,
    hand: GripperCommander,
    trouble: Option<&'static str>,
    stale_flagged: bool,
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
    pub stats: Stats,
}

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
            bad_inputs: BTreeMap::new(),
            enabled,
            trajectory: None,
            subtask: None,
            next_obs_ns: None,
            waiting: None,
            previous: None,
            trouble: None,
            stale_flagged: false,
            chunk_index: 0,
            last_status_ns: None,
            controller: true,
            controller_hold: None,
            last_now_ns: i64::MIN,
            last_step: None,
            stats: Stats::default(),
        })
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
                Vec::new()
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
                vec![Output::Status(self.status_json(self.now()))]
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
                vec![Output::Status(self.status_json(self.now()))]
            }
            Input::GripperDone { goal, result } => {
                let newest = self.frames[0].newest().map_or(0, |f| f.0);
                let now = self.now_at_frame(newest);
                self.hand.on_done(now, matches!(result, Ok((true, _))));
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
        let now = self.now();
        let mut out: Vec<Output> = self.due_gripper_goal(now).into_iter().collect();
        // A stream that stops means no trigger (or a chunk waiting for its wrist frame):
        // the watchdog still has to notice, once per outage.
        if self.frames[0].newest().is_some() {
            match self.fresh(now) {
                Err(r) if !self.stale_flagged => {
                    self.stale_flagged = true;
                    self.refuse(r);
                }
                Err(_) => {}
                Ok(()) => self.stale_flagged = false,
            }
        }
        if self
            .last_status_ns
            .is_none_or(|t| now - t >= 1_000_000_000 || now < t)
        {
            self.last_status_ns = Some(now);
            out.push(Output::Status(self.status_json(now)));
        }
        out
    }

    /// The clock while handling the frame stamped `t`: not before it (the frame exists,
    /// so it is at least that late) when the clock lags it by a few ms. On a robot the clock is always ahead already; with
    /// sim time the local copy of /clock can lag the frame by a few ms, and in the
    /// twin's lockstep the world is paused at exactly `t`, which makes the safety checks
    /// that depend on the time (which points are ahead, how long to the first) the same
    /// on every run.
    fn now_at_frame(&self, t: i64) -> i64 {
        // Only a plausible lag is bridged: a frame far ahead is from another clock, which
        // the freshness checks must still see.
        let now = self.now();
        if t > now && t - now <= CLOCK_LAG_NS {
            t
        } else {
            now
        }
    }

    fn now(&self) -> i64 {
        (self.clock)()
    }

    /// How far ahead of our clock an input's stamp may be: a few ms on a robot (clocks
    /// synchronised); with use_sim_time our copy of /clock lags what the simulator
    /// stamps by up to [`CLOCK_LAG_NS`] (its publishing period, delivery, a loaded CPU).
    fn max_future_ms(&self) -> f64 {
        let configured = self.v.config.safety.max_future_ms;
        if self.v.config.node.use_sim_time {
            configured.max(CLOCK_LAG_NS as f64 * 1e-6)
        } else {
            configured
        }
    }

    /// A clock that went back (sim time reset, a bag replay that looped) makes every
    /// stamp look like the future and every schedule far away: start over from the new
    /// time, once, and say so.
    fn notice_clock_jump(&mut self) {
        let now = self.now();
        let last = std::mem::replace(&mut self.last_now_ns, now);
        // 1 ms of slack: a sim clock copy may be re-read slightly out of order.
        if last == i64::MIN || now >= last - 1_000_000 {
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
            back_ms: (last - now) as f64 * 1e-6,
        });
    }

    fn no_controller(&self) -> Refusal {
        Refusal::NoController {
            topic: self.v.config.topics.joint_trajectory.clone(),
        }
    }

    fn input_result(&mut self, what: &'static str, r: Result<(), InputError>) {
        match r {
            Ok(()) => {
                if self.bad_inputs.remove(what).is_some() {
                    tracing::info!("{what}: good again");
                }
            }
            Err(e) => {
                *self.stats.input_errors.entry(what).or_default() += 1;
                let msg = e.to_string();
                if self.bad_inputs.get(what) != Some(&msg) {
                    tracing::error!("{what} refused: {msg}");
                }
                self.bad_inputs.insert(what, msg);
            }
        }
    }

    fn on_arm(&mut self, msg: &JointState) -> Result<(), InputError> {
        let stamp = msg.header.stamp.to_ns();
        if stamp == 0 {
            return Err(InputError::NoStamp {
                what: "arm joint state",
            });
        }
        let q = inputs::arm_positions(
            &mut self.arm_map,
            msg,
            self.v.config.safety.measured_margin_rad,
        )?;
        self.arm.push(stamp, q);
        self.watch_path_tolerance(stamp, &q);
        Ok(())
    }

    /// The controller's path check, as it does it: an arm that lags the running chunk
    /// by more than its tolerance makes it drop the chunk and hold where the arm was.
    /// The next chunk's spline starts from that hold.
    fn watch_path_tolerance(&mut self, stamp: i64, q: &[f64; JOINTS]) {
        let Some(prev) = self.previous.as_ref() else {
            return;
        };
        let running = prev.start.map_or(prev.due_ns[0], |s| s.at_ns) <= stamp
            && stamp < *prev.due_ns.last().expect("sent chunks have points");
        if self.controller_hold.is_some() || !running {
            return;
        }
        let (desired, _) = prev.sample(stamp);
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
        let stamp = msg.header.stamp.to_ns();
        if stamp == 0 {
            return Err(InputError::NoStamp {
                what: "gripper joint state",
            });
        }
        let w = inputs::gripper_width(&mut self.finger_map, msg)?;
        self.hand.on_measured(w);
        self.gripper.push(stamp, w);
        Ok(())
    }

    fn on_image(&mut self, camera: Camera, msg: &Image, arrived: Instant) -> Vec<Output> {
        let what = match camera {
            Camera::Front => "front image",
            Camera::Wrist => "wrist image",
        };
        let stamp = msg.header.stamp.to_ns();
        let (w, h) = self.image_size;
        let decoded = if stamp == 0 {
            Err(format!("{what} stamp is zero"))
        } else if (msg.width, msg.height) != (w, h) {
            Err(format!(
                "{what} is {}x{}, the checkpoint was trained on {w}x{h} (camera_ingest's policy_image)",
                msg.width, msg.height
            ))
        } else {
            decode_color(msg).map_err(|e| format!("{what}: {e}"))
        };
        let rgb = match decoded {
            Ok(img) => {
                if self.bad_inputs.remove(what).is_some() {
                    tracing::info!("{what}: good again");
                }
                img.into_raw()
            }
            Err(e) => {
                *self.stats.input_errors.entry(what).or_default() += 1;
                if self.bad_inputs.get(what) != Some(&e) {
                    tracing::error!("{e}");
                }
                self.bad_inputs.insert(what, e.clone());
                return match camera {
                    Camera::Front => vec![self.step(stamp, &[], Some((e, "bad_input")))],
                    Camera::Wrist => Vec::new(),
                };
            }
        };
        let cam = camera as usize;
        self.frames[cam].push(
            stamp,
            Frame {
                rgb,
                features: None,
                arrived,
            },
        );
        if self.may_be_observed(camera, stamp) {
            // Part of the next observation: encoded when the loop is idle, off the
            // critical path (and never ahead of newer inputs).
            self.to_encode.push_back((camera, stamp));
        }
        // A front frame still waiting for its instant's inputs is answered when the next
        // front frame replaces it.
        let mut out: Vec<Output> = match camera {
            Camera::Front => self
                .waiting
                .take()
                .map(|t| {
                    let why = (
                        "its wrist frame or arm state never came".to_string(),
                        "no_observation",
                    );
                    self.step(t, &[], Some(why))
                })
                .into_iter()
                .collect(),
            Camera::Wrist => Vec::new(),
        };
        match camera {
            Camera::Front if self.next_obs_ns.is_none_or(|n| stamp >= n) => {
                // The wrist frame and arm state of this instant may still be on their way:
                // wait for them (until the next front frame) rather than refuse.
                self.waiting = Some(stamp);
                out.extend(self.chunk_if_complete());
            }
            Camera::Wrist => out.extend(self.chunk_if_complete()),
            Camera::Front => {
                // Goals that fell due since the last tick go out with this frame, so
                // that what a frame caused is complete when it is answered.
                let now = self.now_at_frame(stamp);
                out.extend(self.due_gripper_goal(now));
                let step = self.step(stamp, &out, None);
                out.push(step);
            }
        }
        out
    }

    /// The chunk of the waiting front frame once its wrist frame (within tolerance) and an
    /// arm state at or after it are here. On a robot the 1 kHz arm state is always ahead
    /// of a camera frame; in the twin both carry the same stamp and race.
    fn chunk_if_complete(&mut self) -> Vec<Output> {
        let Some(t) = self.waiting else {
            return Vec::new();
        };
        let wrist = self.frames[1]
            .nearest(t, self.image_tolerance_ns())
            .is_some();
        let arm = self.arm.newest().is_some_and(|(s, _)| *s >= t);
        if !(wrist && arm) {
            return Vec::new();
        }
        self.waiting = None;
        self.chunk_and_step(t)
    }

    /// [`Self::chunk`] for front frame `t`, then its [`PolicyStep`].
    fn chunk_and_step(&mut self, t: i64) -> Vec<Output> {
        let refusals_before = self.stats.refusals.values().sum::<u64>();
        let mut out = self.chunk(t);
        let refused = self.stats.refusals.values().sum::<u64>() > refusals_before;
        let refusal = refused.then(|| {
            (
                self.stats.last_refusal.clone().unwrap_or_default(),
                self.stats.last_refusal_kind.unwrap_or_default(),
            )
        });
        let step = self.step(t, &out, refusal);
        out.push(step);
        out
    }

    /// The answer to front frame `stamp`, given what it caused (`out`) and, when nothing
    /// was commanded, why (text, kind).
    fn step(&mut self, stamp: i64, out: &[Output], refusal: Option<(String, &str)>) -> Output {
        let commanded = out.iter().any(|o| matches!(o, Output::Trajectory(_)));
        let (refusal, refusal_kind) = match refusal {
            Some((text, kind)) if !commanded => (text, kind.to_string()),
            _ => (String::new(), String::new()),
        };
        let answer = PolicyStep {
            header: self.header(stamp),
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
    fn due_gripper_goal(&mut self, now: i64) -> Option<Output> {
        self.hand.scheduled()?;
        match self.gate(now) {
            Ok(()) => self.tick_gripper_now(now),
            Err(r) => {
                self.hand.cancel_scheduled();
                self.refuse(r);
                None
            }
        }
    }

    /// Whether a frame can be one of the next chunk's observation steps other than the
    /// newest front frame (which triggers the chunk and is encoded then): only those are
    /// encoded on arrival, so a waiting or refusing policy spends no CPU on frames.
    fn may_be_observed(&self, camera: Camera, stamp: i64) -> bool {
        let Some(next) = self.next_obs_ns else {
            return false;
        };
        let now = self.now();
        if now - stamp > (self.v.config.safety.watchdog_ms * 1e6) as i64
            || self.gate_inputs(now).is_err()
        {
            return false;
        }
        // Older steps: the frame nearest to their time, which is within half the
        // tolerance (a 30 Hz camera has one there); the newest wrist frames.
        let tol = self.image_tolerance_ns();
        let older_steps =
            (1..self.n_obs as i64).any(|k| (stamp - (next - k * self.dt_ns)).abs() <= tol / 2);
        older_steps || (camera == Camera::Wrist && stamp >= next - tol)
    }

    /// Whether [`Self::idle_work`] has frames to encode.
    pub fn has_idle_work(&self) -> bool {
        !self.to_encode.is_empty()
    }

    /// Encodes one frame that may be part of the next observation; the node calls this
    /// when no input is waiting.
    pub fn idle_work(&mut self) {
        while let Some((camera, stamp)) = self.to_encode.pop_front() {
            if !self.may_be_observed(camera, stamp) {
                continue;
            }
            if let Err(e) = self.encode(camera, stamp) {
                tracing::error!("encoding a {} frame: {e}", camera.name());
            }
            return;
        }
    }

    fn image_tolerance_ns(&self) -> i64 {
        (self.v.config.observation.image_tolerance_ms * 1e6) as i64
    }

    fn encode(&mut self, camera: Camera, stamp: i64) -> Result<(), String> {
        let (w, h) = self.image_size;
        let Some(frame) = self.frames[camera as usize].get_mut(stamp) else {
            return Err("frame no longer in the history".into());
        };
        if frame.features.is_none() {
            let f = self
                .policy
                .encode_camera(camera, &frame.rgb, w, h)
                .map_err(|e| e.to_string())?;
            frame.features = Some(f);
        }
        Ok(())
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
                self.bad_inputs.remove("voxel trajectory");
                self.trajectory = Some((msg, cells));
            }
            Err(e) => {
                // The old path belongs to another sub-task: drop it rather than follow it.
                tracing::error!(
                    "voxel trajectory refused ({e}); no commands until a valid one arrives"
                );
                *self
                    .stats
                    .input_errors
                    .entry("voxel trajectory")
                    .or_default() += 1;
                self.bad_inputs.insert("voxel trajectory", e);
                self.trajectory = None;
                self.policy.clear_trajectory();
            }
        }
        Vec::new()
    }

    /// Safety checks that need no inference: enabled, fresh and good inputs.
    fn gate(&self, now: i64) -> Result<(), Refusal> {
        self.gate_inputs(now)?;
        // A preview commands nothing: the operator's gate and the controller do not apply.
        if self.v.config.preview {
            return Ok(());
        }
        if !self.enabled {
            return Err(Refusal::Disabled);
        }
        if !self.controller {
            return Err(self.no_controller());
        }
        Ok(())
    }

    /// Fresh and good inputs.
    fn gate_inputs(&self, now: i64) -> Result<(), Refusal> {
        if let Some((what, e)) = self.bad_inputs.iter().next() {
            return Err(Refusal::BadInput(format!("{what}: {e}")));
        }
        self.fresh(now)
    }

    /// Each stream's newest stamp and its watchdog [ms].
    fn newest_stamps(&self) -> [(&'static str, Option<i64>, f64); 4] {
        let s = &self.v.config.safety;
        [
            ("image", self.frames[0].newest().map(|x| x.0), s.watchdog_ms),
            (
                "wrist image",
                self.frames[1].newest().map(|x| x.0),
                s.watchdog_ms,
            ),
            (
                "joint state",
                self.arm.newest().map(|x| x.0),
                s.joint_state_watchdog_ms,
            ),
            (
                "gripper state",
                self.gripper.newest().map(|x| x.0),
                s.gripper_state_watchdog_ms,
            ),
        ]
    }

    fn fresh(&self, now: i64) -> Result<(), Refusal> {
        let future_ms = self.max_future_ms();
        if now <= 0 {
            return Err(Refusal::BadInput(
                "no ROS time yet (use_sim_time is set and nothing arrived on /clock)".into(),
            ));
        }
        for (what, stamp, limit_ms) in self.newest_stamps() {
            let age_ms = stamp.map_or(f64::INFINITY, |s| (now - s) as f64 * 1e-6);
            // A stamp from the future means the clocks differ (sim time against the
            // system clock, an unsynchronised PC): freshness cannot be judged.
            if age_ms < -future_ms {
                return Err(Refusal::BadInput(format!(
                    "{what} is stamped {:.0} ms in the future: its clock and ours differ (use_sim_time? chrony/PTP?)",
                    -age_ms
                )));
            }
            if age_ms > limit_ms {
                return Err(Refusal::Stale {
                    what,
                    age_ms,
                    limit_ms,
                });
            }
        }
        Ok(())
    }

    fn steps(&self, t: i64) -> Result<Vec<Step>, Refusal> {
        let obs = &self.v.config.observation;
        let tol = |ms: f64| (ms * 1e6) as i64;
        (0..self.n_obs)
            .map(|k| {
                let back = (self.n_obs - 1 - k) as i64 * self.dt_ns;
                let at = t - back;
                let missing = |what| Refusal::NoObservation {
                    what,
                    at_ms: back as f64 * 1e-6,
                };
                let front = self.frames[0]
                    .nearest(at, tol(obs.image_tolerance_ms))
                    .ok_or(missing("front image"))?;
                // The wrist frame of the same instant often arrives with the front one;
                // one already encoded, still within tolerance, keeps it off the
                // critical path (the dataset pairs frames with the same tolerance).
                let wrist = self.frames[1]
                    .nearest_where(at, tol(obs.image_tolerance_ms), |f| f.features.is_some())
                    .or_else(|| self.frames[1].nearest(at, tol(obs.image_tolerance_ms)))
                    .ok_or(missing("wrist image"))?;
                let arm = self
                    .arm
                    .nearest(at, tol(obs.joint_tolerance_ms))
                    .ok_or(missing("arm joint state"))?;
                let width = self
                    .gripper
                    .nearest(at, tol(obs.gripper_tolerance_ms))
                    .ok_or(missing("gripper state"))?;
                let mut state = [0.0; JOINTS + 1];
                state[..JOINTS].copy_from_slice(&arm.1);
                state[JOINTS] = width.1;
                Ok(Step {
                    front: front.0,
                    wrist: wrist.0,
                    state,
                })
            })
            .collect()
    }

    /// One chunk for the observation ending at front frame `t`.
    fn chunk(&mut self, t: i64) -> Vec<Output> {
        let mut out = Vec::new();
        let replan_ns = self.v.config.command.replan_after_steps as i64 * self.dt_ns;
        // A frame a little early still counts as the planned one (camera jitter).
        let slack_ns = self.image_tolerance_ns() / 4;
        let now = self.now_at_frame(t);
        let prepared = self.gate(now).or_else(|r| match r {
            // Disabled: still compute, as a preview on the chunk and marker topics (not
            // for a controller that is gone: nothing would follow them).
            Refusal::Disabled if self.controller => Ok(()),
            r => Err(r),
        });
        let steps = prepared.and_then(|()| {
            if self.policy.needs_trajectory() && self.trajectory.is_none() {
                return Err(Refusal::NoTrajectory);
            }
            self.steps(t)
        });
        let steps = match steps {
            Ok(s) => s,
            Err(r) => {
                // Try again at the next control step.
                self.next_obs_ns = Some(t + self.dt_ns - slack_ns);
                self.refuse(r);
                return out;
            }
        };
        let arrived = self.frames[0]
            .nearest(t, 0)
            .map(|(_, f)| f.arrived)
            .unwrap_or_else(Instant::now);
        let started = Instant::now();
        let sampled = self.sample(&steps);
        let latency_ms = arrived.elapsed().as_secs_f64() * 1e3;
        push_recent(
            &mut self.stats.queued_ms,
            (started - arrived).as_secs_f64() * 1e3,
        );
        self.next_obs_ns = Some(t + replan_ns - slack_ns);
        let rows = match sampled {
            Ok(rows) => rows,
            Err(r) => {
                self.refuse(r);
                return out;
            }
        };
        self.stats.chunks_computed += 1;
        push_recent(&mut self.stats.latency_ms, latency_ms);
        let timing = ChunkTiming {
            obs_stamp_ns: t,
            dt_ns: self.dt_ns,
            n_obs_steps: self.n_obs,
            first_executed: self.policy.cfg.model.n_obs_steps - 1,
            n_executed: self.policy.cfg.model.n_action_steps,
        };
        out.push(Output::Chunk(self.action_chunk(&rows, t, latency_ms)));
        out.push(Output::Markers(self.markers(&rows, &timing, t)));

        let min_latency_ns = (self.v.config.command.min_latency_ms * 1e6) as i64;
        let now = self.now_at_frame(t);
        // When the command takes effect (later than now only in the twin's lockstep).
        let effective = now.max(t + min_latency_ns);
        let result = self.gate(now).and_then(|()| {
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
                if let Some(kind) = self.trouble.take() {
                    tracing::info!("sending chunks again (after {kind})");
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
                // The gripper: the executed rows and the one after the last (a goal goes
                // out one step before its crossing, so with the last point sent at the
                // latest, never while the arm holds with nothing commanded); times as sent.
                let last_row = *cmd.rows.last().expect("a command has points");
                let widths: Vec<(i64, f64)> = (timing.first_executed
                    ..(last_row + 2).min(rows.len()))
                    .map(|r| (cmd.due_ns(&timing, r), rows[r][JOINTS]))
                    .collect();
                if !self.v.config.preview {
                    self.hand.on_chunk(&widths, self.dt_ns);
                }
                self.previous = Some(cmd.sent);
                self.controller_hold = None;
                out.push(Output::Trajectory(cmd.trajectory));
                out.extend(self.tick_gripper_now(now));
            }
            Err(r) => self.refuse(r),
        }
        out
    }

    /// Where the controller starts the spline to a new chunk at `now`: the running
    /// chunk's desired state (held at its last point once it ended) when the controller
    /// interpolates from the desired state and the arm follows it, else the measured one.
    fn controller_start(&self, now: i64, measured: &[f64; JOINTS]) -> StartState {
        // An arm farther behind its reference has tripped the controller's path
        // tolerance, and the controller holds where the arm is.
        let tolerance = self.v.config.command.controller_path_tolerance_rad;
        let running = self
            .previous
            .as_ref()
            .map(|p| p.sample(now))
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
            at_ns: now,
            q_rad,
            dq_rad_s,
        }
    }

    fn tick_gripper_now(&mut self, now: i64) -> Option<Output> {
        if self.v.config.preview {
            return None;
        }
        let goal = self.hand.due_goal(now)?;
        self.stats.gripper_goals += 1;
        Some(Output::Gripper(goal))
    }

    fn sample(&mut self, steps: &[Step]) -> Result<Vec<Vec<f64>>, Refusal> {
        let started = Instant::now();
        for (k, s) in steps.iter().enumerate() {
            for (camera, stamp) in [(Camera::Front, s.front), (Camera::Wrist, s.wrist)] {
                let ready = self.frames[camera as usize]
                    .nearest(stamp, 0)
                    .is_some_and(|(_, f)| f.features.is_some());
                if !ready {
                    tracing::debug!("encoding {} frame {stamp} of step {k} on the critical path (next was {:?})", camera.name(), self.next_obs_ns);
                }
                self.encode(camera, stamp).map_err(Refusal::Inference)?;
            }
        }
        push_recent(
            &mut self.stats.encode_ms,
            started.elapsed().as_secs_f64() * 1e3,
        );
        let features = |cam: usize, stamp: i64| -> Result<Tensor, Refusal> {
            self.frames[cam]
                .nearest(stamp, 0)
                .and_then(|(_, f)| f.features.as_ref().map(Tensor::shallow_clone))
                .ok_or_else(|| Refusal::Inference("encoded frame missing".into()))
        };
        let obs = steps
            .iter()
            .map(|s| {
                Ok(ObsFeatures {
                    front: features(0, s.front)?,
                    wrist: features(1, s.wrist)?,
                })
            })
            .collect::<Result<Vec<_>, Refusal>>()?;
        let states: Vec<&[f64]> = steps.iter().map(|s| &s.state[..]).collect();
        let noise = self
            .policy
            .noise(self.v.config.sampling.seed + self.chunk_index)
            * self.v.config.sampling.noise_scale;
        self.chunk_index += 1;
        let chunk = self
            .policy
            .sample(&obs, &states, &noise)
            .map_err(|e| Refusal::Inference(e.to_string()))?;
        Ok(chunk.actions)
    }

    fn refuse(&mut self, r: Refusal) {
        // A goal scheduled from an earlier chunk must not outlive a refusal: the arm no
        // longer does what that chunk planned around it.
        self.hand.cancel_scheduled();
        let kind = r.kind();
        *self.stats.refusals.entry(kind).or_default() += 1;
        let text = r.to_string();
        // Once per episode of trouble, and "disabled" is the operator's choice, not trouble.
        if self.trouble != Some(kind) {
            if kind == "disabled" {
                tracing::info!("not sending: {text}");
            } else {
                tracing::warn!("not sending: {text}");
            }
            self.trouble = Some(kind);
        }
        self.stats.last_refusal = Some(text);
        self.stats.last_refusal_kind = Some(kind);
    }

    fn conditioned_on(&self) -> String {
        if !self.policy.needs_trajectory() {
            return "none".into();
        }
        match &self.trajectory {
            Some((t, _)) => format!("{}/{}", t.plan_id, t.subtask_index),
            None => "none".into(),
        }
    }

    fn header(&self, t: i64) -> Header {
        Header {
            stamp: Time::from_ns(t),
            frame_id: self.v.config.joints.base_frame.clone(),
        }
    }

    fn action_chunk(&self, rows: &[Vec<f64>], t: i64, latency_ms: f64) -> ActionChunk {
        ActionChunk {
            header: self.header(t),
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
    fn markers(&self, rows: &[Vec<f64>], timing: &ChunkTiming, t: i64) -> MarkerArray {
        let header = self.header(t);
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

    fn status_json(&self, now: i64) -> String {
        let state = if self.v.config.preview {
            "preview"
        } else if !self.enabled {
            "disabled"
        } else if !self.controller {
            "no_controller"
        } else if self.trouble.is_some() {
            "refusing"
        } else if self.stats.chunks_sent == 0 {
            "waiting"
        } else {
            "running"
        };
        let median = |v: &[f64]| {
            let mut s: Vec<f64> = v.iter().rev().take(100).copied().collect();
            s.sort_by(f64::total_cmp);
            s.get(s.len() / 2).copied()
        };
        let seam = self.stats.seams.last();
        json!({
            "stamp_ns": now,
            "state": state,
            "enabled": self.enabled,
            "trouble": self.trouble,
            "last_refusal": self.stats.last_refusal,
            "chunks_computed": self.stats.chunks_computed,
            "chunks_sent": self.stats.chunks_sent,
            "refusals": self.stats.refusals,
            "input_errors": self.stats.input_errors,
            "clamped_targets": self.stats.clamped_targets,
            "latency_ms_median": median(&self.stats.latency_ms),
            "queued_ms_median": median(&self.stats.queued_ms),
            "encode_ms_median": median(&self.stats.encode_ms),
            "seam_position_rad": seam.map(|s| s.position_rad),
            "seam_velocity_rad_s": seam.map(|s| s.velocity_rad_s),
            "retimed_chunks": self.stats.retimed,
            "stretch_last": self.stats.stretches.last(),
            "stretch_max": self.stats.stretches.iter().rev().take(100).copied().reduce(f64::max),
            "clock_jumps": self.stats.clock_jumps,
            "path_aborts": self.stats.path_aborts,
            // Each stream's newest stamp against our clock (negative: ahead of it).
            "input_age_ms": self
                .newest_stamps()
                .iter()
                .map(|(what, stamp, _)| (what.to_string(), stamp.map(|s| (now - s) as f64 * 1e-6)))
                .collect::<BTreeMap<String, Option<f64>>>(),
            "conditioned_on": self.conditioned_on(),
            "subtask": self.subtask.as_ref().map(|s| format!("{}/{}: {}", s.plan_id, s.index, s.description)),
            "gripper": match (self.hand.in_flight(), self.hand.commanded()) {
                (true, _) => "goal running",
                (false, Some(Hand::Open)) => "open",
                (false, Some(Hand::Closed)) => "closed",
                (false, None) => "unknown",
            },
            "gripper_goals": self.stats.gripper_goals,
            "gripper_failures": self.stats.gripper_failures,
        })
        .to_string()
    }
}
