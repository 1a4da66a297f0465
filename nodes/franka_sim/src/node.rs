//! The `franka_sim` node: the twin on DDS, with the real drivers' topics and actions.
//!
//! MuJoCo and its GL contexts live on one thread (they are not `Send`); it steps the
//! cell in real time (or uniformly slower when the CPU can't keep up, publishing sim
//! time on `/clock`) and hands finished messages to the async side, which owns the DDS
//! publishers, the trajectory subscription and the three franka_gripper action servers.

use std::sync::mpsc as std_mpsc;
use std::time::{Duration, Instant};

use futures::StreamExt;
use ros2_client::action::{AsyncActionServer, GoalEndStatus};
use ros2_client::{ActionTypeName, Message};
use tdp_msgs::franka_msgs::action::{
    GraspFeedback, GraspGoal, GraspResult, HomingGoal, HomingResult, MoveGoal, MoveResult,
};
use tdp_msgs::geometry_msgs::msg::PoseArray;
use tdp_msgs::rosgraph_msgs::msg::Clock;
use tdp_msgs::sensor_msgs::msg::{CameraInfo, Image, JointState};
use tdp_msgs::std_msgs::msg::String as RosString;
use tdp_msgs::tdp_msgs::msg::{PolicyStep, SubTask};
use tdp_msgs::tf2_msgs::msg::TFMessage;
use tdp_msgs::trajectory_msgs::msg::JointTrajectory;
use tdp_node::{NodeRuntime, Shutdown};
use tdp_rosbag::QosProfile;
use tokio::sync::{mpsc, oneshot};

use crate::audit::ExecutionAudit;
use crate::cell::{fr3_joint_names, Cell, CellEvent};
use crate::config::SimConfig;
use crate::driver::{self, Period, FRONT_OPTICAL_FRAME, WRIST_OPTICAL_FRAME};
use crate::gripper::{GripperGoal, GripperOutcome};
use crate::lockstep::Lockstep;
use crate::sim::Sim;
use crate::tasks::Episode;

/// What the sim thread hands to DDS.
#[derive(Clone)]
enum Outgoing {
    JointStates(JointState),
    Gripper(JointState),
    Front(Image, Option<Image>, CameraInfo),
    Wrist(Image, CameraInfo),
    Clock(Clock),
    Objects(TFMessage),
    SubTask(SubTask, PoseArray),
    Result(RosString),
    Audit(RosString),
}

/// What DDS hands to the sim thread.
enum Incoming {
    Trajectory(JointTrajectory),
    Gripper(GripperGoal, oneshot::Sender<GripperOutcome>),
    /// tdp_policy's answer to a camera frame (lockstep).
    Step(PolicyStep),
    Stop,
}

type GoalReply = (GripperGoal, oneshot::Sender<GripperOutcome>);

/// Starts a gripper goal on the cell; its reply is kept until the goal is done.
fn start_goal(
    cell: &mut Cell,
    (goal, reply): GoalReply,
    waiting: &mut Vec<(u64, oneshot::Sender<GripperOutcome>)>,
) {
    match cell.command_gripper(goal) {
        Ok(id) => waiting.push((id, reply)),
        Err(outcome) => {
            tracing::warn!("gripper goal aborted: {}", outcome.error);
            let _ = reply.send(outcome);
        }
    }
}

/// The sim thread's messages for the DDS side, through a bounded queue. Camera frames are
/// dropped when the DDS side is behind (the next frame is newer; lockstep sends its
/// frame again); everything else waits for room, so the sim slows down rather than
/// losing a state, a result or the clock.
struct ToDds {
    tx: mpsc::Sender<Outgoing>,
    dropped_frames: u64,
    log: tdp_node::logging::RateLimitedLog,
}

/// Half a second of 1 kHz joint states, with the frames beside.
const TO_DDS_QUEUE: usize = 512;

impl ToDds {
    fn new(tx: mpsc::Sender<Outgoing>) -> Self {
        Self {
            tx,
            dropped_frames: 0,
            log: tdp_node::logging::RateLimitedLog::new(Duration::from_secs(10)),
        }
    }

    fn send(&mut self, m: Outgoing) {
        if matches!(m, Outgoing::Front(..) | Outgoing::Wrist(..)) {
            if let Err(mpsc::error::TrySendError::Full(_)) = self.tx.try_send(m) {
                self.dropped_frames += 1;
                self.log.log(&format!(
                    "DDS publishing is behind: dropped a camera frame ({} so far)",
                    self.dropped_frames
                ));
            }
        } else {
            // Closed: the node is shutting down; the sim thread hears it on `incoming`.
            let _ = self.tx.blocking_send(m);
        }
    }
}

/// The sim thread: builds the cell, then steps it forever, paced to real time.
fn sim_thread(
    config: SimConfig,
    incoming: std_mpsc::Receiver<Incoming>,
    out: mpsc::Sender<Outgoing>,
) -> anyhow::Result<()> {
    let mut out = ToDds::new(out);
    let task = config.task_kind()?;
    let episode = Episode::generate(task, config.seed, &config.variations);
    let spec = config.scene(&episode);
    let mut cell = Cell::new(
        Sim::new(&spec)?,
        episode,
        fr3_joint_names(&config.joint_prefix),
    );
    cell.controller.set_start_from(config.controller.start_from);
    let tolerance = config.controller.path_tolerance_rad;
    cell.controller
        .set_path_tolerance((tolerance > 0.0).then_some(tolerance));
    cell.audit = Some(ExecutionAudit::new(config.audit.clone()));
    let mut audit_period = Period::new(1.0);
    tracing::info!("{}: {}", cell.episode.task, cell.episode.instruction);
    let names = cell.controller.joint_names().to_vec();
    let rtf = config.physics.real_time_factor;
    let (mut joints, mut gripper) = (
        Period::new(config.rates.joint_states_hz),
        Period::new(config.rates.gripper_states_hz),
    );
    let (mut cameras, mut truth) = (
        Period::new(config.rates.camera_hz),
        Period::new(config.rates.ground_truth_hz),
    );
    let mut clock = Period::new(config.rates.joint_states_hz.min(250.0));
    // The cameras' sensor noise, as `tdp sim record` adds it (front, then wrist).
    let mut noise = (config.cameras.noise_sigma > 0.0).then(|| {
        tdp_vision::GaussianNoise::new(config.cameras.noise_sigma, config.cameras.noise_seed)
    });
    let mut announced = usize::MAX;
    let mut waiting: Vec<(u64, oneshot::Sender<GripperOutcome>)> = Vec::new();
    let plan_id = format!("sim-{}-{}", cell.episode.task, cell.episode.seed);
    let started = Instant::now();
    let mut report = Instant::now();
    let (mut report_sim, mut report_wall) = (0.0, 0.0);
    let mut lockstep = config.physics.lockstep.then(|| {
        tracing::info!(
            "lockstep: each camera frame waits for {}; trajectories take effect {:.0} ms after their observation",
            config.topics.policy_step,
            config.physics.lockstep_latency_s * 1e3
        );
        Lockstep::<GoalReply>::new(
            config.physics.lockstep_latency_s,
            Duration::from_secs_f64(config.physics.lockstep_timeout_s),
        )
    });
    // Lockstep trajectories waiting for their sim time, in order.
    let mut scheduled: Vec<(f64, JointTrajectory)> = Vec::new();
    // The last frame's messages, sent again while the policy is not ready (lockstep;
    // empty once it is).
    let mut last_frame: Vec<Outgoing> = Vec::new();
    let front = config.cameras.front.clone();
    let wrist = config.cameras.wrist.clone();
    loop {
        // Commands first.
        loop {
            let msg = match incoming.try_recv() {
                Ok(m) => m,
                Err(std_mpsc::TryRecvError::Empty) => break,
                Err(std_mpsc::TryRecvError::Disconnected) => return Ok(()),
            };
            match (msg, &mut lockstep) {
                (Incoming::Stop, _) => return Ok(()),
                (Incoming::Gripper(goal, reply), Some(l)) => l.on_goal((goal, reply)),
                (Incoming::Gripper(goal, reply), None) => {
                    start_goal(&mut cell, (goal, reply), &mut waiting)
                }
                (Incoming::Trajectory(t), Some(l)) => l.on_trajectory(t),
                (Incoming::Trajectory(t), None) => {
                    // ros2_controllers logs and keeps the current trajectory (the robot holds).
                    if let Err(e) = cell.command_trajectory(&t) {
                        tracing::warn!("rejected trajectory: {e}");
                    }
                }
                (Incoming::Step(a), Some(l)) => l.on_answer(a),
                (Incoming::Step(_), None) => {}
            }
        }
        if let Some(l) = &mut lockstep {
            match l.hold_for_results() {
                Ok(true) => {
                    std::thread::sleep(Duration::from_micros(200));
                    continue;
                }
                Ok(false) => {}
                Err(why) => tracing::warn!("lockstep timeout ({} so far): {why}; the world goes on, this episode is not deterministic", l.timeouts),
            }
        }
        if let Some(l) = lockstep.as_mut().filter(|l| l.waiting()) {
            if l.resend_due() {
                for m in &last_frame {
                    out.send(m.clone());
                }
            }
            let Some(release) = l.poll() else {
                std::thread::sleep(Duration::from_micros(200));
                continue;
            };
            if let Some(why) = release.timed_out {
                tracing::warn!("lockstep timeout ({} so far): {why}; the world goes on, this episode is not deterministic", l.timeouts);
            }
            for goal in l.take_goals() {
                start_goal(&mut cell, goal, &mut waiting);
            }
            scheduled.extend(release.trajectory);
        }
        while scheduled
            .first()
            .is_some_and(|(at, _)| *at <= cell.time_s() + 1e-9)
        {
            let (_, t) = scheduled.remove(0);
            if let Err(e) = cell.command_trajectory(&t) {
                tracing::warn!("rejected trajectory: {e}");
            }
        }
        for e in cell.step() {
            match e {
                CellEvent::GripperDone(o) => {
                    if let Some(l) = &mut lockstep {
                        l.on_goal_done();
                    }
                    tracing::info!(
                        "gripper goal {} done: success {} {}",
                        o.goal_id,
                        o.success,
                        o.error
                    );
                    if let Some(i) = waiting.iter().position(|(id, _)| *id == o.goal_id) {
                        let _ = waiting.swap_remove(i).1.send(o);
                    }
                }
                CellEvent::SubTaskEnded { index, success } => {
                    tracing::info!(
                        "sub-task {index} ended: {}",
                        if success { "success" } else { "failure" }
                    );
                    // The audit first: whoever ends the episode on this result has it.
                    if let Some(a) = &cell.audit {
                        out.send(Outgoing::Audit(driver::audit_message(&a.report)));
                    }
                    out.send(Outgoing::Result(driver::subtask_result(
                        index,
                        success,
                        cell.time_s(),
                    )));
                }
            }
        }
        let now = cell.time_s();
        let t_ns = (now * 1e9).round() as u64;
        if joints.due(now) {
            out.send(Outgoing::JointStates(driver::arm_joint_state(
                &cell.sim, &names, t_ns,
            )));
        }
        if gripper.due(now) {
            out.send(Outgoing::Gripper(driver::gripper_joint_state(
                &cell.sim,
                &config.joint_prefix,
                t_ns,
            )));
        }
        if let (true, Some(a)) = (audit_period.due(now), &cell.audit) {
            out.send(Outgoing::Audit(driver::audit_message(&a.report)));
        }
        if clock.due(now) {
            out.send(Outgoing::Clock(Clock {
                clock: tdp_msgs::builtin_interfaces::msg::Time::from_ns(t_ns as i64),
            }));
        }
        if cameras.due(now) {
            let mut f = cell.sim.render_front()?;
            let mut w = cell.sim.render_wrist()?;
            if let Some(noise) = noise.as_mut() {
                noise.apply(&mut f.rgb);
                noise.apply(&mut w.rgb);
            }
            let (color, depth) = driver::images(&f, FRONT_OPTICAL_FRAME, t_ns);
            let info = driver::camera_info(
                front.width_px,
                front.height_px,
                front.fovy_deg,
                FRONT_OPTICAL_FRAME,
                t_ns,
            );
            let front_msg = Outgoing::Front(color, depth, info);
            let (color, _) = driver::images(&w, WRIST_OPTICAL_FRAME, t_ns);
            let info = driver::camera_info(
                wrist.width_px,
                wrist.height_px,
                wrist.fovy_deg,
                WRIST_OPTICAL_FRAME,
                t_ns,
            );
            let wrist_msg = Outgoing::Wrist(color, info);
            if let Some(l) = &mut lockstep {
                // Kept (with this instant's state) only while the frame may be sent again:
                // until the policy is ready, not for every frame of the episode.
                last_frame = if l.ready() {
                    Vec::new()
                } else {
                    vec![
                        Outgoing::JointStates(driver::arm_joint_state(&cell.sim, &names, t_ns)),
                        Outgoing::Gripper(driver::gripper_joint_state(
                            &cell.sim,
                            &config.joint_prefix,
                            t_ns,
                        )),
                        Outgoing::Clock(Clock {
                            clock: tdp_msgs::builtin_interfaces::msg::Time::from_ns(t_ns as i64),
                        }),
                        front_msg.clone(),
                        wrist_msg.clone(),
                    ]
                };
                l.frame_sent(t_ns as i64, now);
            }
            out.send(front_msg);
            out.send(wrist_msg);
        }
        if truth.due(now) {
            out.send(Outgoing::Objects(driver::object_transforms(&cell, t_ns)));
        }
        let current = cell.progress.current;
        if current != announced && current < cell.episode.subtasks.len() {
            announced = current;
            // The path an expert would take from here: the oracle planner's ground truth.
            let mut expert = crate::expert::Expert::new(0.1);
            let tcp = tdp_geometry::fr3::base_from_tcp(&cell.sim.arm_positions_rad());
            let goal = &cell.episode.subtasks[current].goal;
            expert.plan_subtask(&cell.episode, goal, &cell.sim.object_states(), &tcp);
            out.send(Outgoing::SubTask(
                driver::subtask(&cell, &plan_id, t_ns),
                driver::pose_array(&expert.planned_path(), t_ns),
            ));
        }
        // Pace: sim time may not run ahead of wall time × real-time factor.
        let wall = started.elapsed().as_secs_f64();
        let ahead = now / rtf - wall;
        if ahead > 0.0 && lockstep.is_none() {
            std::thread::sleep(Duration::from_secs_f64(ahead));
        }
        if report.elapsed() > Duration::from_secs(10) {
            let rate = (now - report_sim) / (wall - report_wall).max(1e-9);
            if rate < 0.95 * rtf && lockstep.is_none() {
                tracing::warn!("running at {rate:.2}x real time (asked for {rtf}x): the CPU can't keep up; sim time on /clock stays correct");
            }
            report = Instant::now();
            (report_sim, report_wall) = (now, wall);
        }
    }
}

/// Serves one franka_gripper action (`<base>/<name>`): every goal is accepted and run on
/// the twin in order; its result is franka's (`success`, `error`), with the goal
/// succeeded or aborted accordingly.
fn serve_gripper_action<G, R>(
    rt: &mut NodeRuntime,
    base: &str,
    name: &'static str,
    type_name: &str,
    to_sim: std_mpsc::Sender<Incoming>,
    convert: fn(&G) -> GripperGoal,
    result: fn(&GripperOutcome) -> R,
) -> anyhow::Result<tokio::task::JoinHandle<()>>
where
    G: Message + Clone + Send + Sync + 'static,
    R: Message + Clone + Send + Sync + 'static,
{
    let full = format!("{}/{name}", base.trim_end_matches('/'));
    let server = rt
        .action_server::<G, R, GraspFeedback>(&full, &ActionTypeName::new("franka_msgs", type_name))
        .map_err(|e| anyhow::anyhow!("creating the {full} action server: {e}"))?;
    let server = AsyncActionServer::new(server);
    Ok(tokio::spawn(async move {
        loop {
            let handle = match server.receive_new_goal().await {
                Ok(h) => h,
                Err(e) => {
                    tracing::warn!("{full}: bad goal request: {e:?}");
                    continue;
                }
            };
            let Some(goal) = server.get_new_goal(handle.clone()) else {
                continue;
            };
            let Ok(accepted) = server.accept_goal(handle).await else {
                continue;
            };
            let Ok(executing) = server.start_executing_goal(accepted).await else {
                continue;
            };
            let (reply, outcome) = oneshot::channel();
            if to_sim
                .send(Incoming::Gripper(convert(&goal), reply))
                .is_err()
            {
                break;
            }
            let Ok(outcome) = outcome.await else { break };
            let status = if outcome.success {
                GoalEndStatus::Succeeded
            } else {
                GoalEndStatus::Aborted
            };
            if !outcome.success {
                tracing::warn!("{full}: {}", outcome.error);
            }
            if let Err(e) = server
                .send_result_response(executing, status, result(&outcome))
                .await
            {
                tracing::warn!("{full}: result not delivered: {e:?}");
            }
        }
    }))
}

/// Hands every message of `sub` to the sim thread as `wrap(msg)`; undecodable ones are
/// logged and dropped.
fn forward<M>(
    sub: ros2_client::Subscription<M>,
    to_sim: std_mpsc::Sender<Incoming>,
    wrap: fn(M) -> Incoming,
) -> tokio::task::JoinHandle<()>
where
    M: Message + Send + Sync + 'static,
{
    tokio::spawn(async move {
        let stream = sub.async_stream();
        futures::pin_mut!(stream);
        while let Some(item) = stream.next().await {
            match item {
                Ok((msg, _)) => {
                    if to_sim.send(wrap(msg)).is_err() {
                        break;
                    }
                }
                Err(e) => {
                    tracing::warn!("undecodable {} dropped: {e:?}", std::any::type_name::<M>())
                }
            }
        }
    })
}

/// Runs the node until SIGINT/SIGTERM.
pub async fn run(
    config: SimConfig,
    rosout: &tdp_node::logging::RosoutSink,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    let mut rt = NodeRuntime::start_with_logging(config.node.clone(), Some(rosout))?;
    let t = config.topics.clone();
    let reliable = QosProfile::ros_default();
    let latched = tdp_node::qos::latched();
    let pub_joints = rt.publisher::<JointState>(&t.joint_states, reliable)?;
    let pub_gripper = rt.publisher::<JointState>(&t.gripper_joint_states, reliable)?;
    let pub_front = rt.publisher::<Image>(&t.front_color, reliable)?;
    let pub_depth = rt.publisher::<Image>(&t.front_depth, reliable)?;
    let pub_front_info = rt.publisher::<CameraInfo>(&t.front_camera_info, reliable)?;
    let pub_wrist = rt.publisher::<Image>(&t.wrist_color, reliable)?;
    let pub_wrist_info = rt.publisher::<CameraInfo>(&t.wrist_camera_info, reliable)?;
    let pub_tf_static = rt.publisher::<TFMessage>("/tf_static", latched)?;
    let pub_clock = rt.publisher::<Clock>("/clock", reliable)?;
    let pub_objects = rt.publisher::<TFMessage>("/sim/objects", reliable)?;
    let pub_subtask = rt.publisher::<SubTask>("/sim/subtask", latched)?;
    let pub_path = rt.publisher::<PoseArray>("/sim/expert/path", latched)?;
    let pub_result = rt.publisher::<RosString>("/sim/subtask_result", reliable)?;
    let pub_audit = rt.publisher::<RosString>("/sim/controller_audit", latched)?;
    let trajectories = rt.subscription::<JointTrajectory>(&t.trajectory, reliable)?;

    let base_from_front = config
        .cameras
        .front
        .base_from_camera
        .to_isometry()
        .map_err(anyhow::Error::msg)?;
    // Bounded: a start-up that hangs here (seen once on a loaded machine, before the
    // scene was built) is an error that says where, not a node that never starts.
    let tf_static = pub_tf_static.async_publish(driver::static_transforms(
        &base_from_front,
        config.cameras.wrist.mount,
        0,
    ));
    tokio::time::timeout(Duration::from_secs(10), tf_static)
        .await
        .map_err(|_| anyhow::anyhow!("publishing /tf_static did not finish within 10 s"))?
        .map_err(|e| anyhow::anyhow!("publishing /tf_static: {e:?}"))?;
    tracing::debug!("publishers up, /tf_static sent; building the scene");

    let (to_sim, from_dds) = std_mpsc::channel::<Incoming>();
    let (to_dds, mut from_sim) = mpsc::channel::<Outgoing>(TO_DDS_QUEUE);
    let sim_config = config.clone();
    let sim = std::thread::Builder::new()
        .name("mujoco".into())
        .spawn(move || sim_thread(sim_config, from_dds, to_dds))?;

    let base = t.gripper_actions.clone();
    let grasp_task = serve_gripper_action::<GraspGoal, GraspResult>(
        &mut rt,
        &base,
        "grasp",
        "Grasp",
        to_sim.clone(),
        |g| GripperGoal::Grasp {
            width_m: g.width,
            epsilon_inner_m: g.epsilon.inner,
            epsilon_outer_m: g.epsilon.outer,
            speed_m_s: g.speed,
            force_n: g.force,
        },
        |o| GraspResult {
            success: o.success,
            error: o.error.clone(),
        },
    )?;
    let move_task = serve_gripper_action::<MoveGoal, MoveResult>(
        &mut rt,
        &base,
        "move",
        "Move",
        to_sim.clone(),
        |g| GripperGoal::Move {
            width_m: g.width,
            speed_m_s: g.speed,
        },
        |o| MoveResult {
            success: o.success,
            error: o.error.clone(),
        },
    )?;
    let homing_task = serve_gripper_action::<HomingGoal, HomingResult>(
        &mut rt,
        &base,
        "homing",
        "Homing",
        to_sim.clone(),
        |_| GripperGoal::Homing,
        |o| HomingResult {
            success: o.success,
            error: o.error.clone(),
        },
    )?;

    let step_task = if config.physics.lockstep {
        let steps = rt.subscription::<PolicyStep>(&t.policy_step, reliable)?;
        Some(forward(steps, to_sim.clone(), Incoming::Step))
    } else {
        None
    };
    let traj_task = forward(trajectories, to_sim.clone(), Incoming::Trajectory);

    let publish = async {
        while let Some(m) = from_sim.recv().await {
            let r = match m {
                Outgoing::JointStates(j) => pub_joints
                    .async_publish(j)
                    .await
                    .map_err(|e| format!("{e:?}")),
                Outgoing::Gripper(j) => pub_gripper
                    .async_publish(j)
                    .await
                    .map_err(|e| format!("{e:?}")),
                Outgoing::Front(c, d, i) => {
                    let _ = pub_front
                        .async_publish(c)
                        .await
                        .map_err(|e| format!("{e:?}"));
                    if let Some(d) = d {
                        let _ = pub_depth
                            .async_publish(d)
                            .await
                            .map_err(|e| format!("{e:?}"));
                    }
                    pub_front_info
                        .async_publish(i)
                        .await
                        .map_err(|e| format!("{e:?}"))
                }
                Outgoing::Wrist(c, i) => {
                    let _ = pub_wrist
                        .async_publish(c)
                        .await
                        .map_err(|e| format!("{e:?}"));
                    pub_wrist_info
                        .async_publish(i)
                        .await
                        .map_err(|e| format!("{e:?}"))
                }
                Outgoing::Clock(c) => pub_clock
                    .async_publish(c)
                    .await
                    .map_err(|e| format!("{e:?}")),
                Outgoing::Objects(o) => pub_objects
                    .async_publish(o)
                    .await
                    .map_err(|e| format!("{e:?}")),
                Outgoing::SubTask(s, p) => {
                    let _ = pub_path
                        .async_publish(p)
                        .await
                        .map_err(|e| format!("{e:?}"));
                    pub_subtask
                        .async_publish(s)
                        .await
                        .map_err(|e| format!("{e:?}"))
                }
                Outgoing::Audit(r) => pub_audit
                    .async_publish(r)
                    .await
                    .map_err(|e| format!("{e:?}")),
                Outgoing::Result(r) => pub_result
                    .async_publish(r)
                    .await
                    .map_err(|e| format!("{e:?}")),
            };
            if let Err(e) = r {
                tracing::debug!("publish failed: {e:?}");
            }
        }
    };
    tokio::select! {
        _ = shutdown.token.cancelled() => tracing::info!("shutting down"),
        _ = publish => tracing::error!("the simulation thread stopped"),
    }
    // Closed first, so a sim thread waiting for room in it wakes up and hears the stop.
    drop(from_sim);
    let _ = to_sim.send(Incoming::Stop);
    // Every task holding a DDS entity ends (and drops it) before the node closes, so
    // RustDDS removes each from a participant that is still there.
    let tasks: Vec<_> = [
        Some(traj_task),
        step_task,
        Some(grasp_task),
        Some(move_task),
        Some(homing_task),
    ]
    .into_iter()
    .flatten()
    .collect();
    for t in &tasks {
        t.abort();
    }
    for t in tasks {
        let _ = t.await;
    }
    // The sim thread stops at its next step; joined off the async workers, bounded.
    let joined = tokio::time::timeout(
        Duration::from_secs(5),
        tokio::task::spawn_blocking(move || sim.join()),
    )
    .await;
    match joined {
        Ok(Ok(Ok(Err(e)))) => tracing::error!("simulation failed: {e:#}"),
        Ok(Ok(Err(_))) | Ok(Err(_)) => tracing::error!("simulation thread panicked"),
        Err(_) => tracing::warn!("the simulation thread did not stop within 5 s"),
        Ok(Ok(Ok(Ok(())))) => {}
    }
    rt.close().await;
    Ok(())
}
