//! The DDS shell: an instruction starts a plan; each sub-task's trajectory is planned
//! from the newest top-down view and end-effector position; the gripper event that ends
//! a sub-task starts the next one. Planning runs as a task whose result comes back on a
//! bounded channel, so the loop keeps taking gripper and camera messages meanwhile.

use std::sync::Arc;
use std::time::Duration;

use futures::StreamExt;
use nalgebra::Point3;
use tdp_geometry::{fr3, JointMap};
use tdp_msgs::builtin_interfaces::msg::Time;
use tdp_msgs::sensor_msgs::msg::{Image, JointState};
use tdp_msgs::std_msgs::msg::{Header, String as RosString};
use tdp_msgs::tdp_msgs::msg::{SubTask, TaskPlan, VoxelTrajectory};
use tdp_msgs::visualization_msgs::msg::MarkerArray;
use tdp_node::{qos, NodeRuntime, RosClock, Shutdown};
use tdp_rosbag::QosProfile;

use crate::config::{Mode, Validated};
use crate::planner::{Backend, Plan, PlanError, Planner, Trajectory, View};
use crate::publish;
use crate::sequence::{GripperTracker, Progress, Sequence, Step};

enum Job {
    Plan(Result<Plan, PlanError>),
    /// The trajectory and the stamp of the observation it was planned from.
    Trajectory(usize, Result<(Trajectory, Time), PlanError>),
}

/// The newest inputs.
#[derive(Default)]
struct Latest {
    front: Option<Image>,
    topdown: Option<Image>,
    height: Option<Image>,
    ee_in_base: Option<Point3<f64>>,
}

impl Latest {
    fn view(&self) -> Result<(View, Time), String> {
        let (Some(img), Some(h)) = (&self.topdown, &self.height) else {
            return Err("no top-down view yet (is camera_ingest running?)".into());
        };
        let rgb = tdp_vision::decode_color(img).map_err(|e| format!("top-down image: {e}"))?;
        let height_m =
            tdp_vision::decode::decode_f32(h).map_err(|e| format!("top-down height: {e}"))?;
        if (h.width, h.height) != rgb.dimensions() {
            return Err(format!(
                "top-down image is {:?} but its height map {}x{}",
                rgb.dimensions(),
                h.width,
                h.height
            ));
        }
        Ok((View { rgb, height_m }, img.header.stamp.clone()))
    }

    fn ee(&self) -> Point3<f64> {
        self.ee_in_base.unwrap_or_else(|| {
            tracing::warn!("no arm joint states yet: planning from the FR3 ready pose");
            fr3::base_from_tcp(&fr3::READY_POSE_RAD) * Point3::origin()
        })
    }
}

struct Outputs {
    plan: ros2_client::Publisher<TaskPlan>,
    subtask: ros2_client::Publisher<SubTask>,
    trajectory: ros2_client::Publisher<VoxelTrajectory>,
    annotated: ros2_client::Publisher<Image>,
    markers: ros2_client::Publisher<MarkerArray>,
    status: ros2_client::Publisher<RosString>,
}

fn warn_on<E: std::fmt::Debug>(topic: &str, r: Result<(), E>) {
    if let Err(e) = r {
        tracing::warn!("publishing on {topic} failed: {e:?}");
    }
}

/// The node's state between messages.
struct Session {
    v: Validated,
    out: Outputs,
    planner: Arc<Planner>,
    jobs: tokio::sync::mpsc::Sender<(u64, Job)>,
    generation: u64,
    plan: Option<Plan>,
    sequence: Option<Sequence>,
    pending_instruction: Option<String>,
    /// A sub-task whose trajectory waits for the first top-down view.
    waiting_for_view: Option<usize>,
    latest: Latest,
    /// The node's ROS clock (sim time under `use_sim_time`): the plan's stamp.
    clock: RosClock,
}

impl Session {
    fn status(&self, state: &str, index: Option<usize>, message: &str) {
        let (id, count) = self
            .plan
            .as_ref()
            .map(|p| (p.plan_id.as_str(), p.subtasks.len()))
            .unwrap_or(("", 0));
        let text = publish::status_json(id, state, index, count, message);
        tracing::info!("plan status: {text}");
        warn_on(
            &self.v.config.topics.status,
            self.out.status.publish(RosString { data: text }),
        );
    }

    fn header(&self, stamp: Time) -> Header {
        Header {
            stamp,
            frame_id: self.v.config.base_frame.clone(),
        }
    }

    /// Starts planning the pending instruction once there is a front image.
    fn try_start(&mut self) {
        let Some(front) = &self.latest.front else {
            return;
        };
        let Some(instruction) = self.pending_instruction.take() else {
            return;
        };
        let image = match tdp_vision::decode_color(front) {
            Ok(i) => i,
            Err(e) => {
                self.plan = None;
                self.status("failed", None, &format!("front image: {e}"));
                return;
            }
        };
        self.generation += 1;
        self.waiting_for_view = None;
        self.plan = None;
        self.sequence = None;
        self.status("planning", None, &format!("decomposing \"{instruction}\""));
        let (planner, jobs, generation) =
            (self.planner.clone(), self.jobs.clone(), self.generation);
        tokio::spawn(async move {
            let result = planner.decompose(&instruction, &image).await;
            let _ = jobs.send((generation, Job::Plan(result))).await;
        });
    }

    fn plan_trajectory(&mut self, index: usize) {
        let Some(plan) = self.plan.clone() else {
            return;
        };
        if self.latest.topdown.is_none() || self.latest.height.is_none() {
            // Plan as soon as camera_ingest's view arrives.
            self.waiting_for_view = Some(index);
            self.status(
                "waiting",
                Some(index),
                "no top-down view yet (is camera_ingest running?)",
            );
            return;
        }
        self.waiting_for_view = None;
        let (view, stamp) = match self.latest.view() {
            Ok(v) => v,
            Err(e) => {
                self.fail(&format!("sub-task {}: {e}", index + 1));
                return;
            }
        };
        let ee = self.latest.ee();
        self.status(
            "planning",
            Some(index),
            &format!("trajectory for \"{}\"", plan.subtasks[index].description),
        );
        let (planner, jobs, generation) =
            (self.planner.clone(), self.jobs.clone(), self.generation);
        tokio::spawn(async move {
            let result = planner
                .trajectory(&plan, index, &view, &ee)
                .await
                .map(|t| (t, stamp));
            let _ = jobs
                .send((generation, Job::Trajectory(index, result)))
                .await;
        });
    }

    fn view_arrived(&mut self) {
        if let Some(index) = self.waiting_for_view {
            if self.latest.topdown.is_some() && self.latest.height.is_some() {
                self.plan_trajectory(index);
            }
        }
    }

    fn fail(&mut self, message: &str) {
        if let Some(s) = &mut self.sequence {
            s.fail(message.into());
        }
        tracing::error!("plan failed: {message}");
        self.status("failed", None, message);
    }

    fn on_job(&mut self, generation: u64, job: Job) {
        if generation != self.generation {
            return; // a newer instruction replaced this plan
        }
        match job {
            Job::Plan(Err(e)) => self.fail(&format!("decomposition: {e}")),
            Job::Plan(Ok(plan)) => {
                let header = self.header(self.clock.now());
                warn_on(
                    &self.v.config.topics.plan,
                    self.out.plan.publish(publish::task_plan(&plan, &header)),
                );
                self.sequence = Some(Sequence::new(
                    plan.subtasks.iter().map(|s| s.ends_with_gripper).collect(),
                ));
                self.plan = Some(plan);
                self.plan_trajectory(0);
            }
            Job::Trajectory(index, Err(e)) => {
                self.fail(&format!("sub-task {} trajectory: {e}", index + 1))
            }
            Job::Trajectory(index, Ok((t, stamp))) => self.publish_trajectory(index, t, stamp),
        }
    }

    fn publish_trajectory(&mut self, index: usize, t: Trajectory, stamp: Time) {
        let Some(plan) = self.plan.clone() else {
            return;
        };
        let header = self.header(stamp);
        let topics = self.v.config.topics.clone();
        let msg = match publish::voxel_trajectory(&self.v.grid, &plan.plan_id, &t, &header) {
            Ok(m) => m,
            Err(e) => return self.fail(&format!("sub-task {}: {e}", index + 1)),
        };
        if let Some(st) = publish::subtask(&plan, index, &header) {
            warn_on(&topics.subtask, self.out.subtask.publish(st));
        }
        warn_on(&topics.voxel_trajectory, self.out.trajectory.publish(msg));
        if let Some(p) = &t.prompt {
            warn_on(
                &topics.annotated,
                self.out
                    .annotated
                    .publish(publish::rgb_image(&p.annotated, &header)),
            );
        }
        warn_on(
            &topics.markers,
            self.out
                .markers
                .publish(publish::markers(&self.v.grid, &t.cells, &header)),
        );
        if let Some(s) = &mut self.sequence {
            s.ready(index);
        }
        let ids: Vec<String> = t
            .cells
            .iter()
            .map(|c| format!("{}/{}", self.v.grid.cell_id(c.i, c.j), c.k))
            .collect();
        self.status(
            "executing",
            Some(index),
            &format!(
                "\"{}\": {}",
                plan.subtasks[index].description,
                ids.join(" ")
            ),
        );
    }

    fn on_gripper_event(&mut self, event: crate::GripperEvent) {
        let Some(seq) = &mut self.sequence else {
            tracing::debug!("gripper {} with no plan", event.as_str());
            return;
        };
        match seq.on_gripper(event) {
            Step::Ignored(reason) => tracing::debug!("{reason}"),
            Step::Complete => {
                let n = seq.count();
                self.status(
                    "complete",
                    Some(n - 1),
                    &format!("gripper {}: all {n} sub-tasks done", event.as_str()),
                );
            }
            Step::Advance { finished, next } => {
                tracing::info!(
                    "sub-task {} ended (gripper {})",
                    finished + 1,
                    event.as_str()
                );
                self.plan_trajectory(next);
            }
        }
    }
}

/// Runs the node until shutdown.
pub async fn run(
    v: Validated,
    rosout: &tdp_node::logging::RosoutSink,
    shutdown: Shutdown,
) -> anyhow::Result<()> {
    if matches!(v.config.mode, Mode::Oracle | Mode::Perturbed) {
        return crate::oracle::run(v, rosout, shutdown).await;
    }
    let topics = v.config.topics.clone();
    let mut node = NodeRuntime::start_with_logging(v.config.node.clone(), Some(rosout))?;
    // Instructions are commands: reliable, every one arrives.
    let instruction =
        node.subscription::<RosString>(&topics.instruction, QosProfile::ros_default())?;
    let front = node.subscription::<Image>(&topics.front_color, QosProfile::sensor_data())?;
    // camera_ingest latches the view: we get the last one even if it came before us.
    let topdown = node.subscription::<Image>(&topics.topdown_image, qos::latched())?;
    let height = node.subscription::<Image>(&topics.topdown_height, qos::latched())?;
    let joints =
        node.subscription::<JointState>(&topics.joint_states, QosProfile::sensor_data())?;
    let gripper =
        node.subscription::<JointState>(&topics.gripper_joint_states, QosProfile::sensor_data())?;
    // Plan outputs are latched: a policy or viewer that starts later still gets them.
    let out = Outputs {
        plan: node.publisher(&topics.plan, qos::latched())?,
        subtask: node.publisher(&topics.subtask, qos::latched())?,
        trajectory: node.publisher(&topics.voxel_trajectory, qos::latched())?,
        annotated: node.publisher(&topics.annotated, qos::latched())?,
        markers: node.publisher(&topics.markers, qos::latched())?,
        status: node.publisher(&topics.status, qos::latched())?,
    };
    let backend = Backend::from_config(&v)?;
    tracing::info!(
        "vlm_planner ({}): {} -> {}, {}",
        backend.source(),
        topics.instruction,
        topics.plan,
        topics.voxel_trajectory
    );
    let (jobs, mut results) = tokio::sync::mpsc::channel(4);
    let mut gripper_events = GripperTracker::new(v.config.gripper);
    let mut arm_map = JointMap::new(&v.config.joints.arm);
    let mut finger_map = JointMap::new(&v.config.joints.fingers);
    let mut session = Session {
        planner: Arc::new(Planner::new(v.clone(), backend)),
        v,
        out,
        jobs,
        generation: 0,
        plan: None,
        sequence: None,
        pending_instruction: None,
        waiting_for_view: None,
        latest: Latest::default(),
        clock: node.clock(),
    };
    {
        let mut instruction_s = std::pin::pin!(instruction.async_stream());
        let mut front_s = std::pin::pin!(front.async_stream());
        let mut topdown_s = std::pin::pin!(topdown.async_stream());
        let mut height_s = std::pin::pin!(height.async_stream());
        let mut joints_s = std::pin::pin!(joints.async_stream());
        let mut gripper_s = std::pin::pin!(gripper.async_stream());
        let mut bad_input = tdp_node::logging::RateLimitedLog::new(Duration::from_secs(10));
        let mut follow_clock = std::pin::pin!(node.follow_clock());
        loop {
            tokio::select! {
                _ = shutdown.token.cancelled() => break,
                () = &mut follow_clock => break,
                Some((generation, job)) = results.recv() => session.on_job(generation, job),
                Some(m) = instruction_s.next() => match m {
                    Ok((msg, _)) => {
                        tracing::info!("instruction: \"{}\"", msg.data);
                        session.pending_instruction = Some(msg.data);
                        if session.latest.front.is_none() {
                            session.status("waiting", None, &format!("no front image on {} yet", topics.front_color));
                        }
                        session.try_start();
                    }
                    Err(e) => tracing::warn!("{}: {e:?}", topics.instruction),
                },
                Some(m) = front_s.next() => if let Ok((msg, _)) = m {
                    session.latest.front = Some(msg);
                    session.try_start();
                },
                Some(m) = topdown_s.next() => if let Ok((msg, _)) = m {
                    session.latest.topdown = Some(msg);
                    session.view_arrived();
                },
                Some(m) = height_s.next() => if let Ok((msg, _)) = m {
                    session.latest.height = Some(msg);
                    session.view_arrived();
                },
                Some(m) = joints_s.next() => if let Ok((msg, _)) = m {
                    match arm_map.positions(&msg) {
                        Ok(q) => {
                            let q: [f64; fr3::JOINTS] = std::array::from_fn(|j| q[j]);
                            session.latest.ee_in_base = Some(fr3::base_from_tcp(&q) * Point3::origin());
                        }
                        Err(e) => bad_input.log(&format!("{}: {e}; set joints.arm", topics.joint_states)),
                    }
                },
                Some(m) = gripper_s.next() => if let Ok((msg, _)) = m {
                    let width = finger_map.sum(&msg);
                    if let Err(e) = &width {
                        bad_input.log(&format!("{}: {e}; set joints.fingers", topics.gripper_joint_states));
                    }
                    if let Ok(w) = width {
                        // The driver's stamps (ROS or sim time); a driver that stamps
                        // nothing is sampled on arrival, on our clock.
                        let stamp_ns = if msg.header.stamp.is_zero() {
                            session.clock.now_ns()
                        } else {
                            msg.header.stamp.to_ns()
                        };
                        for event in gripper_events.update(w, stamp_ns) {
                            tracing::info!("gripper {} (width {w:.3} m)", event.kind.as_str());
                            session.on_gripper_event(event.kind);
                        }
                    }
                },
            }
            if let Some(Progress::Failed(_)) = session.sequence.as_ref().map(Sequence::progress) {
                // Stay up: a new instruction starts over.
                session.sequence = None;
            }
        }
    }
    drop((instruction, front, topdown, height, joints, gripper));
    drop(session);
    node.close().await;
    Ok(())
}
