# tdp_cpu: the CPU training recipe (40 demos in <= 45 min on 2 cores). The same keys as
# config/tdp.yaml (the paper-size network for GPU training); what differs says
# "(config/tdp.yaml: ...)". How it was found, and what it reaches on held-out seeds: README "Results".
#   tdp train --config config/tdp_cpu.yaml --data DEMOS --out RUN --steps N

# How a recorded demonstration becomes training samples.
dataset:
  # The driver topics a demonstration bag must hold.
  topics:
    # Arm joint states (sensor_msgs/JointState).
    arm_joint_states: /franka/joint_states
    # Finger joint states.
    gripper_joint_states: /franka_gripper/joint_states
    # Samples are aligned to this camera's frames.
    front_color: /camera/camera/color/image_raw
    # Only for the top-down view of `tdp dataset inspect`.
    front_depth: /camera/camera/aligned_depth_to_color/image_raw
    # Front camera intrinsics.
    front_camera_info: /camera/camera/color/camera_info
    # Wrist camera colour.
    wrist_color: /wrist_camera/wrist_camera/color/image_raw
  # Arm joints in the policy's order; the robot state is these + the gripper width.
  arm_joints: [fr3_joint1, fr3_joint2, fr3_joint3, fr3_joint4, fr3_joint5, fr3_joint6, fr3_joint7]
  # Gripper width = the sum of these (each finger is width/2) [m].
  finger_joints: [fr3_finger_joint1, fr3_finger_joint2]
  # Samples per second (the policy's control rate) [Hz].
  control_rate_hz: 10.0
  # A sample may be this far from the front frame it is aligned to [ms].
  frame_tolerance_ms: 40.0
  # Episodes with fewer samples are skipped (with the reason).
  min_samples: 12
  # Sub-tasks split where the gripper closes or opens.
  gripper:
    # Width change from the running extreme that counts as closing/opening [m].
    event_delta_m: 0.005
    # It must hold this long; shorter twitches are ignored [s].
    debounce_s: 0.3
    # The sub-task ends when the width changes less than this per step [m].
    settle_m: 0.001
  # The policy images (camera_ingest's policy_image: resize + centre crop) [px].
  policy_image:
    width_px: 64 # (config/tdp.yaml: 96)
    height_px: 64 # (config/tdp.yaml: 96)
    # Region of the front frame, [left, top, right, bottom] fractions, cropped before
    # resizing (camera_ingest's policy_image.front_roi).
    # The twin's front camera: the table where blocks spawn and the space above it.
    front_roi: [0.1875, 0.125, 0.8125, 0.75] # (config/tdp.yaml: [0.0, 0.0, 1.0, 1.0])
  # The voxel grid's box in the robot base frame [m] (same as camera_ingest's).
  workspace:
    # Corner nearest the robot, on its right, at the table surface [m].
    min_m: [0.2, -0.3, 0.0]
    # The opposite corner [m].
    max_m: [0.8, 0.3, 0.5]
    # Voxels per axis: rows (along x), columns (along -y), levels (along z).
    dims: [6, 6, 6]

# The network.
model:
  # tdp (conditioned on the sub-task's voxel trajectory) | dp (no trajectory input).
  variant: tdp
  # Observation steps (t-1, t), predicted actions T, executed actions.
  n_obs_steps: 2
  # Predicted actions per chunk (T).
  horizon: 12
  # Executed actions per chunk.
  n_action_steps: 8
  # absolute: each action row is the joint targets + gripper width | relative: their
  # offsets from the current measured state, so a chunk starts where the arm is (the
  # chunk published is absolute either way). Absolute grasps far more often: 49/50
  # against 35/50 on 200 stack1 demos, the same completions (README "Results").
  actions: absolute
  # Crop of the 96x96 policy image: random while training, centre at inference [px].
  crop_px: [58, 58] # (config/tdp.yaml: [84, 84])
  # ResNet-18 per camera (GroupNorm with channels/16 groups); 64 = the standard widths.
  resnet_width: 16 # (config/tdp.yaml: 64)
  # Spatial-softmax keypoints, then Linear(2*keypoints, image_feature_dim) + ReLU.
  keypoints: 32
  # Image feature length per camera.
  image_feature_dim: 64
  # Voxel trajectory (order values scaled to [0, 1]) -> 3 x Conv3d -> Linear.
  trajectory:
    # Output channels of the three Conv3d layers.
    channels: [16, 32, 32]
    # Length of the trajectory feature.
    feature_dim: 64
  # Conditional 1-D U-Net with FiLM. 64/128/256 meets the 2-core CPU budget (one chunk
  # p50 <= 100 ms, `tdp bench policy`); 128/256/512 takes ~4x longer per DDIM step there,
  # 256/512/1024 is the paper's size for GPU training.
  unet:
    # Channels per U-Net level.
    down_dims: [64, 128, 256]
    # Conv1d kernel size.
    kernel_size: 5
    # GroupNorm groups.
    n_groups: 8
    # Size of the sinusoidal diffusion-step embedding.
    step_embed_dim: 128

# The noise schedule and the sampler.
diffusion:
  # DDPM training steps (squaredcos_cap_v2 betas, epsilon prediction, x0 clipped).
  train_steps: 100
  # ddim | ddpm (all train_steps).
  sampler: ddim
  # DDIM steps per chunk (must divide train_steps).
  inference_steps: 10

# Training (`tdp train`).
train:
  # Windows per batch.
  batch_size: 64
  # AdamW, cosine schedule with linear warm-up, stepped per batch.
  lr: 1.0e-3 # (config/tdp.yaml: 1.0e-4 (a small network and few steps))
  # AdamW betas.
  betas: [0.95, 0.999]
  # AdamW weight decay.
  weight_decay: 1.0e-6
  warmup_steps: 200 # (config/tdp.yaml: 500)
  # EMA of the weights (what is evaluated and deployed).
  ema_power: 0.75
  # EMA decay = 1 - (1 + step)^-ema_power, clamped to [0, ema_max_decay].
  ema_max_decay: 0.9999
  # Share of episodes held out for the validation loss.
  val_fraction: 0.1
  # Validation loss every this many steps (config/tdp.yaml: 200).
  val_every_steps: 500
  # Checkpoint every this many steps (and always at the end).
  checkpoint_every_steps: 500
  # Keep the EMA network every this many steps in RUN/snapshots/step_NNNNNN/, each a
  # run `tdp eval --run` takes (success against training steps); 0 = off.
  snapshot_every_steps: 0
  # Gaussian noise augmentation on the images: per window and camera, sigma uniform in
  # [0, this] on [0, 1] intensities, clamped as a camera clamps; 0 = off.
  image_noise_max_sigma: 0.0
  # Share of windows (per camera) noised at all; the rest stay clean.
  image_noise_probability: 1.0
  # Colour jitter per window and camera: brightness offset up to +-this on [0, 1], and
  # contrast factor in [1 - this, 1 + this] about the image's mean; 0 = off.
  color_jitter_brightness: 0.0
  color_jitter_contrast: 0.0
  # Trajectory augmentation (TDP): a sample's whole voxel path moves by up to this many
  # cells per axis, staying on the grid, so the network follows the path as a guide and
  # finds the object in the images, as it must when a planner is off by a cell. 0 = off.
  trajectory_shift_cells: 1 # (config/tdp.yaml: 0)
  # Share of samples shifted.
  trajectory_shift_probability: 0.5
  # Trajectory dropout (TDP): share of samples trained with an empty voxel grid (no
  # path), so the images alone must carry the task; validation always sees the path.
  trajectory_dropout_probability: 0.0
  # Trajectory jitter (TDP): each sample's path voxelised from its TCP path moved by up
  # to this per axis [m], so a block near a cell face gets either neighbouring cell and
  # the last centimetres come from the cameras. 0 = off. Session 29: TDP completes
  # stack1 0.69 with it, 0.58 without, over four snapshots (README "Results").
  trajectory_jitter_m: 0.03 # (config/tdp.yaml: 0.0)
  # Seeds the weights, window order, crops and noise.
  seed: 0
  # libtorch threads.
  threads: 2

# Running the trained policy.
inference:
  # libtorch threads for the policy. 1 by default: on a 2-core PC shared with the other
  # nodes, two OpenMP threads wait on each other and p99 latency explodes.
  threads: 1
  # Inpaint the first executed row: while denoising, its arm joints are held at the
  # measured state, so a chunk starts where the arm is and the rest agrees with it
  # (instead of a jump the safety check refuses, again and again while the scene is still).
  inpaint_current_state: false
