# tdp_policy on the real robot: observations -> safe JointTrajectory chunks and gripper
# goals. Every key is shown with its default. The sizes of the network, the control rate
# (dt) and the voxel grid come from the checkpoint's own config, not from here.
# config/tdp_policy_sim.yaml is the twin's variant (sim time, enabled at start).

# The ROS node (every key: config/node.yaml).
node:
  # Node name on the ROS graph.
  name: tdp_policy
  # Namespace for relative topic names.
  namespace: /
  # Follow /clock instead of the system clock (the twin's config turns it on).
  use_sim_time: false
  # Also publish log records on /rosout.
  rosout: true

# The run directory `tdp train` wrote (config.yaml, normalizer, EMA weights); relative
# paths are from the working directory. `tdp_policy --checkpoint DIR` overrides it.
checkpoint: runs/stack1

# Inputs (front_image to enable), then outputs (joint_trajectory to step).
topics:
  front_image: /tdp/front/image              # camera_ingest's policy images (rgb8)
  # camera_ingest's wrist policy image.
  wrist_image: /tdp/wrist/image
  arm_joint_states: /franka/joint_states     # 1 kHz, franka_ros2's broadcaster
  # Finger joint states (franka_gripper).
  gripper_joint_states: /franka_gripper/joint_states
  voxel_trajectory: /tdp/voxel_trajectory    # latched, from vlm_planner (TDP only)
  subtask: /tdp/subtask                      # latched; names what a chunk is conditioned on
  enable: /tdp/policy/enable                 # std_msgs/Bool, latched: the operator's gate
  # Output: the checked chunks as trajectory_msgs/JointTrajectory, to fr3_arm_controller.
  joint_trajectory: /fr3_arm_controller/joint_trajectory
  preview_trajectory: /tdp/policy/preview/joint_trajectory  # with preview: true, instead
  # tdp_msgs/ActionChunk: the predicted chunk (all rows, with the gripper column).
  action_chunk: /tdp/action_chunk
  # visualization_msgs/MarkerArray: predicted TCP path and voxel trajectory (RViz).
  markers: /tdp/policy/markers
  status: /tdp/policy/status                 # std_msgs/String, one JSON object per second
  step: /tdp/policy/step                     # tdp_msgs/PolicyStep: what each front image caused

# franka_gripper's actions (franka_msgs/action/Grasp and Move).
gripper_actions:
  # Closes the gripper.
  grasp: /franka_gripper/grasp
  # Opens the gripper.
  move: /franka_gripper/move

# Joint names and the frame of what is published.
joints:
  # The robot's names of the policy's 7 arm joints, in the policy's order (the order of
  # the checkpoint's dataset.arm_joints); joint states are mapped by name, so another
  # order or a prefix (left_fr3_joint1, ...) only needs this list.
  arm: [fr3_joint1, fr3_joint2, fr3_joint3, fr3_joint4, fr3_joint5, fr3_joint6, fr3_joint7]
  # Gripper width = the sum of these (each finger is width/2) [m].
  fingers: [fr3_finger_joint1, fr3_finger_joint2]
  # frame_id of the published chunks and markers.
  base_frame: fr3_link0

# How each observation step is assembled from the input streams.
observation:
  # An observation step's image/joint state may be this far from its ideal time [ms].
  image_tolerance_ms: 40.0
  # The same for the arm joint state [ms].
  joint_tolerance_ms: 20.0
  # The same for the gripper joint state [ms].
  gripper_tolerance_ms: 150.0
  # How much of each input stream is kept to build the history [s].
  history_s: 1.0

# Checks on the inputs and on every chunk before it is sent.
safety:
  # Nothing is sent when the newest image (either camera, 30 Hz) is older than this (the
  # controller then finishes the last chunk and holds) [ms].
  watchdog_ms: 300.0
  # ... or the newest arm joint state (1 kHz from franka_ros2) [ms].
  joint_state_watchdog_ms: 50.0
  # ... or the newest gripper joint state (franka_gripper: 15 Hz) [ms].
  gripper_state_watchdog_ms: 300.0
  # An input stamped further ahead of our clock than this comes from another clock
  # (sim time against the system clock, an unsynchronised PC): refused [ms].
  max_future_ms: 20.0
  # Targets are clamped to these (Franka's conservative FR3 set) [rad].
  q_min_rad: [-2.3476, -1.5454, -2.4937, -2.7714, -2.5100, 0.7773, -2.7045]
  # Upper joint limits (q_min_rad: the lower ones) [rad].
  q_max_rad: [2.3476, 1.5454, 2.4937, -0.4226, 2.5100, 4.2841, 2.7045]
  # The spline the controller executes (cubic through the points with the velocities
  # sent, from where it starts) stays below these; a chunk that would not is slowed
  # down (command.max_time_stretch) or refused [rad/s].
  dq_max_rad_s: [2.0, 1.0, 1.5, 1.25, 3.0, 1.5, 3.0]
  # ... and these (half the FR3's 10 rad/s^2) [rad/s^2].
  ddq_max_rad_s2: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
  # A point farther than this from the one before it (the first: from where the
  # controller starts) is refused, however slowly it could be reached: the prediction
  # is wrong, not just fast [rad].
  max_step_rad: 0.25
  # Targets at most this far past q_min/q_max are clamped (with no velocity further
  # out); farther is refused [rad].
  max_clamp_rad: 0.05
  # Measured joint states outside the FR3 hardware limits by more than this are bad
  # input (a wrong joint map, a broken driver) [rad].
  measured_margin_rad: 0.05

# The operator's gate (topics.enable).
enable:
  # Whether chunks are sent before anything is published on topics.enable. Off on the
  # robot: an operator enables with
  #   ros2 topic pub --once --qos-durability transient_local --qos-reliability reliable \
  #     /tdp/policy/enable std_msgs/msg/Bool "{data: true}"
  at_start: false

# Preview (launch_scripts/replay.sh, a new checkpoint beside a running session): the
# node never commands the robot. Every chunk goes through the same gate, limits and
# retiming, and the JointTrajectory it would send is published on
# topics.preview_trajectory instead of topics.joint_trajectory; no gripper goals are
# sent; topics.enable is ignored, and no controller needs to be listening.
preview: false

# How a chunk becomes the JointTrajectory sent to the controller.
command:
  # The next chunk is computed from the first front frame this many control steps after
  # the last chunk's observation, while the last chunk still runs (executed steps - 1
  # keeps one point of overlap, so the arm never stops between chunks).
  replan_after_steps: 7
  # Points due sooner than this after the chunk is ready are not sent: reaching a point
  # in a few ms takes accelerations no arm has; the controller goes to the next [ms].
  min_lead_ms: 50.0
  # Velocity at the last point: zero (what Jazzy's JTC accepts by default) | continue
  # (the chunk's own velocity; needs allow_nonzero_velocity_at_trajectory_end: true).
  end_velocity: zero
  # Blend the new chunk's points that overlap the running one (linear cross-fade), so
  # the hand-over does not jump.
  blend_overlap: true
  # A chunk whose executed spline breaks a velocity or acceleration limit runs up to
  # this many times slower (time_from_start stretched from now); beyond, it is refused.
  max_time_stretch: 3.0
  # Where fr3_arm_controller starts the spline to a new trajectory: desired (the
  # running trajectory's desired state: franka_ros2's FR3 config,
  # interpolate_from_desired_state / open_loop_control) | measured.
  controller_starts_from: desired
  # The controller's path tolerance (constraints.<joint>.trajectory in
  # config/franka_ros2): an arm farther behind its reference makes it hold where the
  # arm is, so the next spline starts from the measured state [rad].
  controller_path_tolerance_rad: 0.1
  # A chunk is built as if it became ready at least this long after its observation.
  # 0 on a robot (the clock says when it is ready); the twin's lockstep holds its world
  # at the frame and applies the command this much later (tdp eval sets it) [ms].
  min_latency_ms: 0.0

# Gripper goals from the predicted width channel.
gripper:
  # The predicted width channel crossing below close_below_m sends a grasp; above
  # open_above_m a move to open (hysteresis in between) [m].
  close_below_m: 0.06
  # The opening threshold [m].
  open_above_m: 0.07
  # After a goal has finished, the hand keeps that state at least this long (a noisy
  # prediction near the threshold must not make it chatter) [s].
  min_hold_s: 1.0
  # The Grasp goal that closes the hand.
  grasp:
    # Target width [m].
    width_m: 0.04
    # franka_gripper: success when width - inner < measured < width + outer.
    epsilon_inner_m: 0.04
    # Outer tolerance [m].
    epsilon_outer_m: 0.04
    # Closing speed [m/s].
    speed_m_s: 0.1
    # Grasp force, at most 70 (the Franka Hand's continuous force) [N].
    force_n: 20.0
  # The Move goal that opens the hand.
  open:
    # Target width [m].
    width_m: 0.08
    # Opening speed [m/s].
    speed_m_s: 0.1

# Diffusion sampling at inference.
sampling:
  # Seed of the diffusion noise (chunk i uses seed + i): runs are reproducible.
  seed: 0
  # Scale of the initial DDIM noise: 1 samples the learned distribution (Diffusion
  # Policy's default); 0 starts every chunk from the mean, deterministic and less varied
  # (`tdp eval offline --noise-scale` shows what it does to the action error).
  noise_scale: 1.0
