# franka_sim: the MuJoCo twin of the FR3 + RealSense cell. Every key is shown with its
# default. On the wire it behaves like franka_ros2 + franka_gripper + two
# realsense2_camera nodes; ground truth is published under /sim/ only.
node:
  # Node name on the ROS graph.
  name: franka_sim
  # (the rest of the node section: see config/node.yaml)

# Task and episode: stack1, stack2, stack4, bowl1, bowl2, bowl3; same seed, same scene.
task: stack1
# Episode seed (`franka_sim --seed` overrides it).
seed: 0

# The MuJoCo simulation.
physics:
  # MuJoCo timestep [s]; joint states are published at most once per step.
  timestep_s: 0.001
  # Draw robosuite's visual meshes (slow); collision meshes are enough for the policy.
  visual_meshes: false
  # 1 = real time; the twin slows down uniformly (and says so) when the CPU can't keep up.
  real_time_factor: 1.0
  # Lockstep (evaluation, `tdp eval`): after each camera frame the world waits until
  # tdp_policy has answered it on topics.policy_step (and the JointTrajectory and gripper
  # goals it says it sent have arrived), so outcomes do not depend on how busy the CPU
  # is. A trajectory computed from the frame at time t takes effect at sim time
  # t + lockstep_latency_s (the inference latency charged, instead of the real one).
  # Before the policy is ready (enabled, with a voxel trajectory) the world stays at its
  # first frame. An answer missing for lockstep_timeout_s of wall time is logged and the
  # world goes on (that episode is then not deterministic).
  lockstep: false
  # Inference latency charged in lockstep [s].
  lockstep_latency_s: 0.07
  # Wall time a lockstep answer is waited for [s].
  lockstep_timeout_s: 20.0

# Publish rates [Hz].
rates:
  # franka_ros2's joint state broadcaster runs at the 1 kHz control rate.
  joint_states_hz: 1000.0
  # franka_gripper's shipped YAML.
  gripper_states_hz: 15.0
  # RealSense default (both cameras).
  camera_hz: 30.0
  # Ground truth (/sim/objects).
  ground_truth_hz: 10.0

# The simulated RealSense cameras.
cameras:
  # The front camera: colour, aligned depth and camera info.
  front:
    # Image width [px].
    width_px: 128
    # Image height [px].
    height_px: 128
    # Vertical field of view [deg] (D435 colour: ~42).
    fovy_deg: 42.0
    # Pose of the colour optical frame in fr3_link0 (x, y, z; quaternion x, y, z, w); the
    # same default as camera_ingest's T_base_camera: 1.3 m in front, 0.9 m up, looking
    # at (0.5, 0, 0).
    T_base_camera:
      # Position [m].
      translation_m: [1.3, 0.0, 0.9]
      # Orientation quaternion x, y, z, w (norm 1).
      rotation_xyzw: [-0.660948, -0.660948, 0.251292, 0.251292]
  # The wrist camera: colour and camera info.
  wrist:
    # Image width [px].
    width_px: 128
    # Image height [px].
    height_px: 128
    # Vertical field of view [deg].
    fovy_deg: 70.0
    # Where it sits on the hand, 6 cm off the approach axis: between_fingers (on the
    # fingers' free axis: it sees the held block and what is below it; policies place
    # twice as well with it, README "Results") | behind_finger (on their closing axis:
    # one finger fills the middle of the view; every dataset before session 17).
    mount: between_fingers
  # Gaussian noise on the published colour images (sigma on [0, 1]); 0 = off.
  noise_sigma: 0.0
  # Seed of the image noise.
  noise_seed: 0

# Robustness variations (Colosseum-style); the defaults are none.
variations:
  # Cube edge length range [min, max], within 0.02..0.06; equal bounds = fixed size [m].
  block_size_m: [0.04, 0.04]
  # Draw block colours from the palette at random instead of in palette order.
  random_block_colors: false
  # Each table RGB channel (on [0, 1]) moves by up to this much; 0 = off.
  table_color_jitter: 0.0
  # Blocks no sub-task touches, each of a colour no task block has (at most the palette's
  # 6 colours less the task's blocks: stack1 4, stack2 3, stack4 1, bowlN 6-N).
  distractor_blocks: 0

# The scripted expert of `tdp sim record` (the twin's own oracle paths never detour).
expert:
  # Recovery demonstrations: with detour_probability, a sub-task's approach point (above
  # the block to grasp, or above the place) is missed sideways by detour_m/2..detour_m,
  # and the expert then corrects to the exact pose before it descends. Policies drift a
  # few cm on the way down; demos that only ever arrive exactly never show the way back.
  # 0 = off (exact demos) [m].
  detour_m: 0.0
  detour_probability: 0.5
  # Off-centre grasps: each grasp is off the block's centre along the fingers' free axis
  # (they centre it only across their closing axis) by up to this much, uniformly, and at
  # most 35 % of the block's edge; the place then puts the block, not the hand, on its
  # target, as it always does. A policy's grasp lands a centimetre or two off there; exact
  # demos never show what to do about it. 0 = every grasp centred [m].
  grasp_offset_m: 0.0

# Prefix of the FR3 joint names (e.g. "left_" for left_fr3_joint1).
joint_prefix: ""

# The simulated fr3_arm_controller (joint trajectory controller).
controller:
  # Where fr3_arm_controller starts the spline to a new trajectory: desired (what it
  # commanded at that instant: franka_ros2's FR3 config, interpolate_from_desired_state
  # / open_loop_control) | measured (where the arm is: the ros2_controllers default).
  start_from: desired
  # The JTC's path constraint (constraints.<joint>.trajectory, 0.1 rad in
  # config/franka_ros2): an arm farther than this behind the running trajectory makes
  # the controller drop it and hold where the arm is. Wider than the robot's: the twin's
  # servos lag more than the FR3's torque loop (0.1 rad in a brisk 2 s move); tdp eval
  # tells tdp_policy this value. 0 = off (demo recording never checks it) [rad].
  path_tolerance_rad: 0.25

# The twin checks what its controller commands at every physics step (finite
# differences of the desired positions) against these and publishes the count on
# /sim/controller_audit: Franka's conservative FR3 set [rad, rad/s], half the FR3's
# 10 rad/s^2. Independent of tdp_policy's own gate.
audit:
  # Lowest joint positions [rad].
  q_min_rad: [-2.3476, -1.5454, -2.4937, -2.7714, -2.5100, 0.7773, -2.7045]
  # Highest joint positions [rad].
  q_max_rad: [2.3476, 1.5454, 2.4937, -0.4226, 2.5100, 4.2841, 2.7045]
  # Joint speed limits [rad/s].
  dq_max_rad_s: [2.0, 1.0, 1.5, 1.25, 3.0, 1.5, 3.0]
  # Joint acceleration limits [rad/s^2].
  ddq_max_rad_s2: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]
  # Relative slack: finite differences of a sampled spline.
  tolerance: 0.02

# Topic and action names, the same as the real drivers'.
topics:
  # Arm joint states (sensor_msgs/JointState).
  joint_states: /franka/joint_states
  # Finger joint states.
  gripper_joint_states: /franka_gripper/joint_states
  # JointTrajectory commands the simulated controller follows (subscribed).
  trajectory: /fr3_arm_controller/joint_trajectory
  # Prefix of the gripper's action servers (grasp, move, homing).
  gripper_actions: /franka_gripper
  # Front camera colour.
  front_color: /camera/camera/color/image_raw
  # Front camera depth, aligned to the colour image.
  front_depth: /camera/camera/aligned_depth_to_color/image_raw
  # Front camera intrinsics.
  front_camera_info: /camera/camera/color/camera_info
  # Wrist camera colour.
  wrist_color: /wrist_camera/wrist_camera/color/image_raw
  # Wrist camera intrinsics.
  wrist_camera_info: /wrist_camera/wrist_camera/color/camera_info
  # tdp_policy's answer per front image (lockstep only).
  policy_step: /tdp/policy/step
