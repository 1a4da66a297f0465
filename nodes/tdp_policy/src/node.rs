//! The DDS shell around [`Engine`]: subscriptions feed the engine's thread, its outputs
//! are published here, gripper goals go to franka_gripper's actions one at a time.
//!
//! The engine (and the network) live on a thread of their own, so inference never
//! stalls DDS; messages that arrive while a chunk is sampled wait in its queue.

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Duration;

use futures::StreamExt;
use ros2_client::action::ActionClient;
use ros2_client::ActionTypeName;
use tdp_model::policy::{Camera, Policy};
use tdp_msgs::franka_msgs::action::{GraspFeedback, GraspGoal, GraspResult, MoveGoal, MoveResult};
use tdp_msgs::franka_msgs::msg::GraspEpsilon;
use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::{Bool, String as RosString};
use tdp_msgs::tdp_msgs::msg::{ActionChunk, PolicyStep, SubTask, VoxelTrajectory};
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_msgs::visualization_msgs::msg::MarkerArray;
use tdp_node::{qos, NodeRuntime, RosClock, Shutdown};
use tdp_rosbag::QosProfile;
use tokio::sync::mpsc as tmpsc;

use crate::config::Validated;
use crate::engine::{Clock, Engine, Input, Output};
use crate::gripper::GripperGoal;

/// How often the engine thread runs its timers, and retries a missing checkpoint.
const TICK: Duration = Duration::from_millis(5);
/// How often the node checks that the controller still subscribes to its trajectories,
/// how long it must be missing to count as gone, and how long discovery may take at start.
const CONTROLLER_CHECK: Duration = Duration::from_millis(250);
const CONTROLLER_GONE_AFTER: Duration = Duration::from_secs(2);
const CONTROLLER_STARTUP_GRACE: Duration = Duration::from_secs(15);
const CHECKPOINT_RETRY: Duration = Duration::from_secs(5);

/// The engine's thread: loads the checkpoint (retrying until it can), then runs inputs
/// and timers. Until the checkpoint loads, inputs are dropped and the status says why.
fn engine_thread(
    v: Validated,
    checkpoint: PathBuf,
    clock: RosClock,
    inputs: mpsc::Receiver<Input>,
    outputs: tmpsc::Sender<Output>,
) {
    let mut engine: Option<Engine> = None;
    // Shared with the engine, which reads the states that queued during a chunk.
    let inputs = std::sync::Arc::new(std::sync::Mutex::new(inputs));
    // Latched inputs (trajectory, sub-task, enable) arrive once: keep the newest of each
    // until the engine exists. Streams are only worth their newest values.
    let mut pending: Vec<Input> = Vec::new();
    let keep = |pending: &mut Vec<Input>, input: Input| {
        let same = |a: &Input, b: &Input| std::mem::discriminant(a) == std::mem::discriminant(b);
        match input {
            Input::Trajectory(_)
            | Input::SubTask(_)
            | Input::Enable(_)
            | Input::GripperDone { .. } => {
                pending.retain(|p| !same(p, &input));
                pending.push(input);
            }
            _ => {}
        }
    };
    let mut last_error = String::new();
    let mut next_try = std::time::Instant::now();
    loop {
        if engine.is_none() && std::time::Instant::now() >= next_try {
            next_try = std::time::Instant::now() + CHECKPOINT_RETRY;
            let c = clock.clone();
            let loaded = Policy::load(&checkpoint, tch::Device::Cpu)
                .map_err(|e| e.to_string())
                .and_then(|p| {
                    let clock: Clock = Box::new(move || c.now_ns());
                    Engine::new(v.clone(), p, clock).map_err(|e| e.to_string())
                });
            match loaded {
                Ok(mut e) => {
                    // What queued while loading: latched inputs kept, stale streams dropped.
                    for input in lock(&inputs).try_iter() {
                        keep(&mut pending, input);
                    }
                    let queued = inputs.clone();
                    e.read_queued_inputs_from(Box::new(move || lock(&queued).try_recv().ok()));
                    for input in pending.drain(..) {
                        let _ = e.handle(input);
                    }
                    tracing::info!(
                        "checkpoint {} loaded ({}; control at {} ms)",
                        checkpoint.display(),
                        if e.needs_trajectory() { "TDP" } else { "DP" },
                        e.dt_ns() / 1_000_000
                    );
                    engine = Some(e);
                }
                Err(e) => {
                    let message = format!(
                        "cannot load the checkpoint {}: {e} (set `checkpoint:` or --checkpoint to a `tdp train` run directory; retrying every {} s)",
                        checkpoint.display(),
                        CHECKPOINT_RETRY.as_secs()
                    );
                    if message != last_error {
                        tracing::error!("{message}");
                        last_error = message.clone();
                    }
                    let status = serde_json::json!({
                        "stamp_ns": clock.now_ns(),
                        "state": "no_checkpoint",
                        "enabled": false,
                        "last_refusal": message,
                    });
                    if outputs
                        .blocking_send(Output::Status(status.to_string()))
                        .is_err()
                    {
                        return;
                    }
                }
            }
        }
        // Inputs first; frame encoding waits for a moment with none queued.
        // What a chunk read from the queue comes before anything newer.
        let deferred = engine.as_mut().and_then(Engine::take_deferred);
        let idle_work = engine.as_ref().is_some_and(Engine::has_idle_work);
        let received = if let Some(input) = deferred {
            Ok(input)
        } else if idle_work {
            lock(&inputs).try_recv().map_err(|e| match e {
                mpsc::TryRecvError::Empty => mpsc::RecvTimeoutError::Timeout,
                mpsc::TryRecvError::Disconnected => mpsc::RecvTimeoutError::Disconnected,
            })
        } else {
            lock(&inputs).recv_timeout(TICK)
        };
        let produced = match (&mut engine, received) {
            (_, Err(mpsc::RecvTimeoutError::Disconnected)) => return,
            (Some(e), Ok(input)) => {
                let mut out = e.handle(input);
                out.extend(e.tick());
                out
            }
            (Some(e), Err(mpsc::RecvTimeoutError::Timeout)) => {
                e.idle_work();
                e.tick()
            }
            (None, Ok(input)) => {
                keep(&mut pending, input);
                Vec::new()
            }
            (None, Err(mpsc::RecvTimeoutError::Timeout)) => Vec::new(),
        };
        // Waits when the DDS side is behind: a command is never dropped here.
        for o in produced {
            if outputs.blocking_send(o).is_err() {
                return;
            }
        }
    }
}

/// The input queue; only this thread locks it (the engine reads it from here too).
fn lock(
    inputs: &std::sync::Mutex<mpsc::Receiver<Input>>,
) -> std::sync::MutexGuard<'_, mpsc::Receiver<Input>> {
    inputs
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The engine's input queue: half a second of 1 kHz joint states and the frames beside.
const INPUT_QUEUE: usize = 512;
/// The engine's output queue (a chunk makes a handful of outputs).
const OUTPUT_QUEUE: usize = 64;

/// What a stream sample or a one-off input meets when the engine's queue is full.
///
/// Streams (joint states, images) are worth only their newest values: dropped, and
/// counted. Everything else (latched topics, enable, controller, gripper results) must
/// arrive: it waits in `backlog`, in order, handed over as room appears.
struct HandOver {
    tx: mpsc::SyncSender<Input>,
    backlog: std::collections::VecDeque<Input>,
    dropped: u64,
    log: tdp_node::logging::RateLimitedLog,
}

impl HandOver {
    fn new(tx: mpsc::SyncSender<Input>) -> Self {
        Self {
            tx,
            backlog: std::collections::VecDeque::new(),
            dropped: 0,
            log: tdp_node::logging::RateLimitedLog::new(Duration::from_secs(10)),
        }
    }

    /// Queues `input`; `Err` once the engine is gone.
    fn send(&mut self, input: Input) -> Result<(), ()> {
        self.flush()?;
        let stream = matches!(
            input,
            Input::ArmState(_) | Input::GripperState(_) | Input::Image(..)
        );
        if !stream && !self.backlog.is_empty() {
            self.backlog.push_back(input);
            return Ok(());
        }
        match self.tx.try_send(input) {
            Ok(()) => Ok(()),
            Err(mpsc::TrySendError::Disconnected(_)) => Err(()),
            Err(mpsc::TrySendError::Full(_)) if stream => {
                self.dropped += 1;
                self.log.log(&format!(
                    "the engine is behind: dropped a joint state or frame ({} so far)",
                    self.dropped
                ));
                Ok(())
            }
            Err(mpsc::TrySendError::Full(input)) => {
                self.backlog.push_back(input);
                Ok(())
            }
        }
    }

    /// Hands over what waits in the backlog, as far as there is room.
    fn flush(&mut self) -> Result<(), ()> {
        while let Some(input) = self.backlog.pop_front() {
            match self.tx.try_send(input) {
                Ok(()) => {}
                Err(mpsc::TrySendError::Full(input)) => {
                    self.backlog.push_front(input);
                    break;
                }
                Err(mpsc::TrySendError::Disconnected(_)) => return Err(()),
            }
        }
        Ok(())
    }
}

type Grasp = ActionClient<GraspGoal, GraspResult, GraspFeedback>;
type Move = ActionClient<MoveGoal, MoveResult, GraspFeedback>;

/// Resolves when `enabled` turns false.
async fn disabled(enabled: &mut tokio::sync::watch::Receiver<bool>) {
    if enabled.wait_for(|on| !*on).await.is_err() {
        std::future::pending::<()>().await;
    }
}

/// Sends one goal and waits for its result (franka_gripper never preempts, so the
/// engine sends the next only after this answers). A disable while the goal runs
/// cancels it.
async fn call<G, R, F>(
    client: &ActionClient<G, R, F>,
    goal: G,
    what: &str,
    enabled: &mut tokio::sync::watch::Receiver<bool>,
) -> Result<R, String>
where
    G: ros2_client::Message + Clone + 'static,
    R: ros2_client::Message + Clone + 'static,
    F: ros2_client::Message,
{
    const ANSWER: Duration = Duration::from_secs(5);
    const RESULT: Duration = Duration::from_secs(30);
    let (id, response) = tokio::time::timeout(ANSWER, client.async_send_goal(goal))
        .await
        .map_err(|_| format!("no answer to the {what} goal from franka_gripper"))?
        .map_err(|e| format!("{what} goal: {e:?}"))?;
    if !response.accepted {
        return Err(format!("{what} goal rejected"));
    }
    let result = tokio::select! {
        r = tokio::time::timeout(RESULT, client.async_request_result(id)) => r,
        () = disabled(enabled) => {
            let cancel = client.async_cancel_goal(id, ros2_client::builtin_interfaces::Time::ZERO);
            let answer = tokio::time::timeout(ANSWER, cancel).await;
            tracing::info!("{what} goal cancelled: the policy was disabled ({answer:?})");
            return Err(format!("{what} goal cancelled: the policy was disabled"));
        }
    };
    let (_, result) = result
        .map_err(|_| format!("no {what} result from franka_gripper"))?
        .map_err(|e| format!("{what} result: {e:?}"))?;
    Ok(result)
}

async fn run_goal(
    grasp: &Grasp,
    moves: &Move,
    goal: GripperGoal,
    enabled: &mut tokio::sync::watch::Receiver<bool>,
) -> Result<(bool, String), String> {
    match goal {
        GripperGoal::Grasp {
            width_m,
            epsilon_inner_m,
            epsilon_outer_m,
            speed_m_s,
            force_n,
        } => {
            let g = GraspGoal {
                width: width_m,
                epsilon: GraspEpsilon {
                    inner: epsilon_inner_m,
                    outer: epsilon_outer_m,
                },
                speed: speed_m_s,
                force: force_n,
            };
            call(grasp, g, "grasp", enabled)
                .await
                .map(|r| (r.success, r.error))
        }
        GripperGoal::Move { width_m, speed_m_s } => {
            let g = MoveGoal {
                width: width_m,
                speed: speed_m_s,
            };
            call(moves, g, "move", enabled)
                .await
                .map(|r| (r.success, r.error))
        }
    }
}

pub async fn run(
    v: Validated,
    rosout: &tdp_node::logging::RosoutSink,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let topics = v.config.topics.clone();
    let mut node = NodeRuntime::start_with_logging(v.config.node.clone(), Some(rosout))?;
    let front = node.subscription::<Image>(&topics.front_image, QosProfile::sensor_data())?;
    let wrist = node.subscription::<Image>(&topics.wrist_image, QosProfile::sensor_data())?;
    let arm =
        node.subscription::<JointState>(&topics.arm_joint_states, QosProfile::sensor_data())?;
    let fingers =
        node.subscription::<JointState>(&topics.gripper_joint_states, QosProfile::sensor_data())?;
    let trajectory =
        node.subscription::<VoxelTrajectory>(&topics.voxel_trajectory, qos::latched())?;
    let subtask = node.subscription::<SubTask>(&topics.subtask, qos::latched())?;
    let enable = node.subscription::<Bool>(&topics.enable, qos::latched())?;
    // A preview has no publisher on the controller's topic at all.
    let preview = v.config.preview;
    let trajectory_topic = if preview {
        &topics.preview_trajectory
    } else {
        &topics.joint_trajectory
    };
    let trajectory_pub =
        node.publisher::<JointTrajectory>(trajectory_topic, QosProfile::ros_default())?;
    let chunk_pub =
        node.publisher::<ActionChunk>(&topics.action_chunk, QosProfile::ros_default())?;
    let markers_pub = node.publisher::<MarkerArray>(&topics.markers, QosProfile::ros_default())?;
    let status_pub = node.publisher::<RosString>(&topics.status, qos::latched())?;
    let step_pub = node.publisher::<PolicyStep>(&topics.step, QosProfile::ros_default())?;

    // A preview has no gripper action clients either: it cannot move the robot.
    let clients = if preview {
        None
    } else {
        let grasp_name = v.config.node.resolve_topic(&v.config.gripper_actions.grasp);
        let grasp: Grasp = node
            .action_client(&grasp_name, &ActionTypeName::new("franka_msgs", "Grasp"))
            .map_err(|e| anyhow::anyhow!("grasp action client {grasp_name}: {e}"))?;
        let move_name = v.config.node.resolve_topic(&v.config.gripper_actions.move_);
        let moves: Move = node
            .action_client(&move_name, &ActionTypeName::new("franka_msgs", "Move"))
            .map_err(|e| anyhow::anyhow!("move action client {move_name}: {e}"))?;
        Some((grasp, moves))
    };

    // The engine judges ages and schedules on the node's ROS clock.
    let clock = node.clock();
    let (in_tx, in_rx) = mpsc::sync_channel::<Input>(INPUT_QUEUE);
    let (out_tx, mut out_rx) = tmpsc::channel::<Output>(OUTPUT_QUEUE);
    let mut hand_over = HandOver::new(in_tx);
    let checkpoint = v.config.checkpoint.clone();
    let engine = {
        let v = v.clone();
        std::thread::Builder::new()
            .name("tdp_policy engine".into())
            .spawn(move || engine_thread(v, checkpoint, clock, in_rx, out_tx))?
    };
    tracing::info!(
        "tdp_policy: {} + {} + {} -> {} (output {})",
        topics.front_image,
        topics.wrist_image,
        topics.arm_joint_states,
        trajectory_topic,
        if preview {
            "a preview: it never commands the robot"
        } else if v.config.enable.at_start {
            "enabled at start"
        } else {
            "disabled at start"
        }
    );

    // Enable, as the operator set it last: set here on arrival and checked again at
    // publish time, so a chunk or gripper goal the engine made before a disable reached
    // it is never sent.
    let (enabled_tx, enabled_rx) = tokio::sync::watch::channel(v.config.enable.at_start);
    let mut controller_present: Option<bool> = None;
    let mut dropped_after_disable = 0u64;

    // The streams and the gripper task borrow what they use; they end with this block.
    {
        // Gripper goals, one at a time (the engine sends the next after the answer),
        // answered back into the engine through the loop below.
        let (goal_tx, mut goal_rx) = tmpsc::channel::<GripperGoal>(2);
        let (done_tx, mut done_rx) = tmpsc::channel::<Input>(2);
        let gripper_task = {
            let mut enabled_rx = enabled_rx.clone();
            async move {
                while let Some(goal) = goal_rx.recv().await {
                    let Some((grasp, moves)) = &clients else {
                        continue; // a preview: the engine makes none, and none goes out
                    };
                    let result = run_goal(grasp, moves, goal, &mut enabled_rx).await;
                    if done_tx
                        .send(Input::GripperDone { goal, result })
                        .await
                        .is_err()
                    {
                        break;
                    }
                }
            }
        };
        let mut retry = tokio::time::interval(Duration::from_millis(2));
        retry.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut gripper_task = std::pin::pin!(gripper_task);
        let mut front_s = std::pin::pin!(front.async_stream());
        let mut wrist_s = std::pin::pin!(wrist.async_stream());
        let mut arm_s = std::pin::pin!(arm.async_stream());
        let mut fingers_s = std::pin::pin!(fingers.async_stream());
        let mut trajectory_s = std::pin::pin!(trajectory.async_stream());
        let mut subtask_s = std::pin::pin!(subtask.async_stream());
        let mut enable_s = std::pin::pin!(enable.async_stream());
        // Under sim time the node's clock moves while this runs.
        let mut follow_clock = std::pin::pin!(node.follow_clock());
        let mut controller_check = tokio::time::interval(CONTROLLER_CHECK);
        controller_check.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        // Discovery takes a moment: a missing controller counts after this.
        let started = std::time::Instant::now();
        // The publisher's subscriber count is known once one has matched. ros2-client
        // tells the wait of a match through an 8-event channel that drops events when
        // full (a start-up burst of discovery on a loaded PC): the wait is armed again
        // at every check until it resolves, and each arming reads the match table.
        let mut first_match = std::pin::pin!(trajectory_pub.wait_for_subscription(&node.node));
        let mut matched_once = false;
        let mut absent_since: Option<std::time::Instant> = None;
        // Undecodable samples: once per 10 s per topic.
        let mut bad_samples = tdp_node::logging::RateLimitedLogs::new(Duration::from_secs(10));
        let mut warn = |topic: &str, e: &dyn std::fmt::Debug| {
            bad_samples.log(topic, &format!("{topic}: {e:?}"))
        };
        loop {
            // Biased: outputs first (commands are due), then states before images, so a
            // joint state and the camera frame of the same instant that are both waiting
            // reach the engine in that order.
            let input = tokio::select! {
                biased;
                _ = shutdown.token.cancelled() => break,
                _ = &mut gripper_task => break,
                _ = retry.tick(), if !hand_over.backlog.is_empty() => {
                    if hand_over.flush().is_err() {
                        tracing::error!("the engine thread stopped");
                        break;
                    }
                    continue;
                }
                Some(done) = done_rx.recv() => done,
                () = &mut follow_clock => break,
                () = &mut first_match, if !matched_once => {
                    matched_once = true;
                    continue;
                }
                _ = controller_check.tick(), if !preview => {
                    if !matched_once {
                        first_match.set(trajectory_pub.wait_for_subscription(&node.node));
                    }
                    let present =
                        matched_once && trajectory_pub.get_subscription_count(&node.node) > 0;
                    if present {
                        absent_since = None;
                    } else {
                        absent_since.get_or_insert_with(std::time::Instant::now);
                    }
                    // Absent only once it stays so (discovery on a loaded PC takes a
                    // while, a lease may lapse for a moment), and never before the
                    // start-up grace.
                    let gone = absent_since.is_some_and(|t| t.elapsed() >= CONTROLLER_GONE_AFTER)
                        && started.elapsed() >= CONTROLLER_STARTUP_GRACE;
                    let settled = present || gone;
                    if settled && controller_present != Some(present) {
                        if !present {
                            tracing::warn!("nothing subscribes to {}: no chunks until fr3_arm_controller is active", topics.joint_trajectory);
                        }
                        controller_present = Some(present);
                        Input::Controller(present)
                    } else {
                        continue;
                    }
                }
                Some(o) = out_rx.recv() => {
                    if preview && matches!(o, Output::Gripper(_)) {
                        tracing::error!("a gripper goal in preview mode was not sent (a bug: please report)");
                        continue;
                    }
                    let commands_robot = !preview && matches!(o, Output::Trajectory(_) | Output::Gripper(_));
                    if commands_robot && !*enabled_tx.borrow() {
                        dropped_after_disable += 1;
                        tracing::info!("dropped a command made before the disable arrived ({dropped_after_disable} so far)");
                        continue;
                    }
                    let r = match o {
                        Output::Trajectory(m) => trajectory_pub.publish(m).map_err(|e| format!("{e:?}")),
                        Output::Chunk(m) => chunk_pub.publish(m).map_err(|e| format!("{e:?}")),
                        Output::Markers(m) => markers_pub.publish(m).map_err(|e| format!("{e:?}")),
                        Output::Status(s) => status_pub.publish(RosString { data: s }).map_err(|e| format!("{e:?}")),
                        Output::Step(m) => step_pub.publish(m).map_err(|e| format!("{e:?}")),
                        Output::Gripper(g) => match goal_tx.try_send(g) {
                            Ok(()) => Ok(()),
                            // Never dropped silently: the engine hears the goal failed.
                            Err(e) => {
                                let goal = e.into_inner();
                                let result = Err("the gripper goal queue is full (a goal is still running)".to_string());
                                if hand_over.send(Input::GripperDone { goal, result }).is_err() {
                                    break;
                                }
                                Err("gripper goal not sent: one is still running".to_string())
                            }
                        },
                    };
                    if let Err(e) = r {
                        tracing::warn!("publish failed: {e}");
                    }
                    continue;
                }
                Some(m) = arm_s.next() => match m {
                    Ok((msg, _)) => Input::ArmState(msg),
                    Err(e) => { warn(&topics.arm_joint_states, &e); continue }
                },
                Some(m) = fingers_s.next() => match m {
                    Ok((msg, _)) => Input::GripperState(msg),
                    Err(e) => { warn(&topics.gripper_joint_states, &e); continue }
                },
                Some(m) = trajectory_s.next() => match m {
                    Ok((msg, _)) => Input::Trajectory(msg),
                    Err(e) => { warn(&topics.voxel_trajectory, &e); continue }
                },
                Some(m) = subtask_s.next() => match m {
                    Ok((msg, _)) => Input::SubTask(msg),
                    Err(e) => { warn(&topics.subtask, &e); continue }
                },
                Some(m) = enable_s.next() => match m {
                    Ok((msg, info)) => {
                        let _ = enabled_tx.send(msg.data);
                        tracing::info!(
                            "{} {:?} from publisher {:?}",
                            topics.enable,
                            msg.data,
                            info.publisher_gid()
                        );
                        Input::Enable(msg.data)
                    }
                    Err(e) => { warn(&topics.enable, &e); continue }
                },
                Some(m) = front_s.next() => match m {
                    Ok((msg, _)) => Input::Image(Camera::Front, msg, std::time::Instant::now()),
                    Err(e) => { warn(&topics.front_image, &e); continue }
                },
                Some(m) = wrist_s.next() => match m {
                    Ok((msg, _)) => Input::Image(Camera::Wrist, msg, std::time::Instant::now()),
                    Err(e) => { warn(&topics.wrist_image, &e); continue }
                },
            };
            if hand_over.send(input).is_err() {
                tracing::error!("the engine thread stopped");
                break;
            }
        }
    }
    drop(hand_over);
    // The engine ends when its input closes (after at most one inference); bounded, so a
    // wedged libtorch call cannot keep the node from leaving the graph.
    if tokio::time::timeout(
        Duration::from_secs(5),
        tokio::task::spawn_blocking(move || engine.join()),
    )
    .await
    .is_err()
    {
        tracing::warn!("the engine thread did not stop within 5 s");
    }
    drop((
        front,
        wrist,
        arm,
        fingers,
        trajectory,
        subtask,
        enable,
        trajectory_pub,
        chunk_pub,
        markers_pub,
        status_pub,
        step_pub,
    ));
    node.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds(rx: &mpsc::Receiver<Input>) -> Vec<String> {
        rx.try_iter()
            .map(|i| match i {
                Input::ArmState(_) => "state".to_string(),
                Input::Enable(on) => format!("enable {on}"),
                other => format!("{other:?}").chars().take(12).collect(),
            })
            .collect()
    }

    #[test]
    fn a_full_engine_queue_drops_stale_streams_but_keeps_every_one_off_input_in_order() {
        let (tx, rx) = mpsc::sync_channel(2);
        let mut hand = HandOver::new(tx);
        let state = || Input::ArmState(JointState::default());
        hand.send(state()).unwrap();
        hand.send(state()).unwrap();
        // Full: a state is dropped, the enables wait, in order.
        hand.send(state()).unwrap();
        hand.send(Input::Enable(false)).unwrap();
        hand.send(Input::Enable(true)).unwrap();
        assert_eq!(hand.dropped, 1);
        assert_eq!(hand.backlog.len(), 2);
        assert_eq!(kinds(&rx), ["state", "state"]);
        // The next input hands the backlog over first; the queue is full again, so this
        // stream sample is the one dropped.
        hand.send(state()).unwrap();
        assert_eq!(hand.dropped, 2);
        assert_eq!(kinds(&rx), ["enable false", "enable true"]);
        assert!(hand.backlog.is_empty());
        hand.send(state()).unwrap();
        hand.send(Input::Enable(false)).unwrap();
        assert_eq!(kinds(&rx), ["state", "enable false"]);
        drop(rx);
        assert!(
            hand.send(Input::Enable(true)).is_err(),
            "the engine is gone"
        );
    }
}
