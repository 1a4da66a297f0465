# The main job's policy, models/stack1_tdp_cpu (in git: 1.8 M parameters, 3.7 MB as
# float16): the CPU recipe config/tdp_cpu.yaml with a narrower network -- ResNet width 8,
# a 32/64/128 U-Net with kernel 3, step embedding 64 -- trained on 100 twin demos with
# 1 thread (30 min beside another training on 2 cores). Reproduce it:
#   tdp sim record --task stack1 --episodes 100 --seed 0 --wrist-mount behind_finger --out data/stack1_100
#   tdp train --config models/stack1_tdp_cpu/config.yaml --data data/stack1_100 --out runs/stack1_tdp_small --steps 4000
#   tdp export runs/stack1_tdp_small --out models/stack1_tdp_cpu
# What it reaches on held-out scenes: README "Results".

dataset:
  topics:
    arm_joint_states: /franka/joint_states
    gripper_joint_states: /franka_gripper/joint_states
    # Samples are aligned to this camera's frames.
    front_color: /camera/camera/color/image_raw
    # Only for the top-down view of `tdp dataset inspect`.
    front_depth: /camera/camera/aligned_depth_to_color/image_raw
    front_camera_info: /camera/camera/color/camera_info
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
    min_m: [0.2, -0.3, 0.0]
    max_m: [0.8, 0.3, 0.5]
    dims: [6, 6, 6]

model:
  # tdp (conditioned on the sub-task's voxel trajectory) | dp (no trajectory input).
  variant: tdp
  # Observation steps (t-1, t), predicted actions T, executed actions.
  n_obs_steps: 2
  horizon: 12
  n_action_steps: 8
  # absolute: each action row is the joint targets + gripper width | relative: their
  # offsets from the current measured state, so a chunk starts where the arm is (the
  # chunk published is absolute either way).
  actions: relative # (config/tdp.yaml: absolute)
  # Crop of the 96x96 policy image: random while training, centre at inference [px].
  crop_px: [58, 58] # (config/tdp.yaml: [84, 84])
  # ResNet-18 per camera (GroupNorm with channels/16 groups); 64 = the standard widths.
  resnet_width: 8
  # Spatial-softmax keypoints, then Linear(2*keypoints, image_feature_dim) + ReLU.
  keypoints: 32
  image_feature_dim: 64
  # Voxel trajectory (order values scaled to [0, 1]) -> 3 x Conv3d -> Linear.
  trajectory:
    channels: [16, 32, 32]
    feature_dim: 64
  # Conditional 1-D U-Net with FiLM. 64/128/256 meets the 2-core CPU budget (one chunk
  # p50 <= 100 ms, `tdp bench policy`); 128/256/512 takes ~4x longer per DDIM step there,
  # 256/512/1024 is the paper's size for GPU training.
  unet:
    down_dims: [32, 64, 128]
    kernel_size: 3
    n_groups: 8
    step_embed_dim: 64

diffusion:
  # DDPM training steps (squaredcos_cap_v2 betas, epsilon prediction, x0 clipped).
  train_steps: 100
  # ddim | ddpm (all train_steps).
  sampler: ddim
  # DDIM steps per chunk (must divide train_steps).
  inference_steps: 10

train:
  batch_size: 64
  # AdamW, cosine schedule with linear warm-up, stepped per batch.
  lr: 1.0e-3 # (config/tdp.yaml: 1.0e-4 (a small network and few steps))
  betas: [0.95, 0.999]
  weight_decay: 1.0e-6
  warmup_steps: 200 # (config/tdp.yaml: 500)
  # EMA of the weights (what is evaluated and deployed).
  ema_power: 0.75
  ema_max_decay: 0.9999
  # Share of episodes held out for the validation loss.
  val_fraction: 0.1
  val_every_steps: 500
  checkpoint_every_steps: 500
  # Gaussian noise augmentation on the images (sigma on [0, 1]; 0 = off).
  image_noise_sigma: 0.0
  # Trajectory augmentation (TDP): a sample's whole voxel path moves by up to this many
  # cells per axis, staying on the grid, so the network follows the path as a guide and
  # finds the object in the images, as it must when a planner is off by a cell. 0 = off.
  trajectory_shift_cells: 1 # (config/tdp.yaml: 0)
  # Share of samples shifted.
  trajectory_shift_probability: 0.5
  seed: 0
  # libtorch threads.
  threads: 1

inference:
  # libtorch threads for the policy. 1 by default: on a 2-core PC shared with the other
  # nodes, two OpenMP threads wait on each other and p99 latency explodes.
  threads: 1
