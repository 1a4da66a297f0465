# camera_ingest: RealSense frames -> policy images and the planner's top-down view.
# Every key is shown with its default.
node:
  # Node name on the ROS graph.
  name: camera_ingest
  # (the rest of the node section: see config/node.yaml)

# Topic names, as realsense2_camera publishes them and as the other nodes read ours.
topics:
  # Inputs (realsense2_camera defaults; front camera needs align_depth.enable:=true).
  front_color: /camera/camera/color/image_raw
  # Front camera depth, aligned to the colour image.
  front_depth: /camera/camera/aligned_depth_to_color/image_raw
  # Front camera intrinsics.
  front_camera_info: /camera/camera/color/camera_info
  # Wrist camera colour.
  wrist_color: /wrist_camera/wrist_camera/color/image_raw
  # Static transforms (latched); the front camera's pose comes from here when they chain
  # fr3_link0 to the colour image's frame_id, else from T_base_camera below.
  tf_static: /tf_static
  # Outputs.
  front_image: /tdp/front/image
  # The wrist camera's policy image (rgb8).
  wrist_image: /tdp/wrist/image
  # The planner's top-down view, rgb8 (latched).
  topdown_image: /tdp/topdown/image
  # Its height map, 32FC1 [m above the table] (latched).
  topdown_height: /tdp/topdown/height

# The policy's input size (aspect-preserving resize, then centre crop) [px].
policy_image:
  width_px: 96
  height_px: 96
  # Region of the front frame the policy sees: [left, top, right, bottom] as fractions of
  # the frame, cropped before resizing (the wrist image is always the whole frame). It
  # must be the one the checkpoint was trained with (`tdp eval` passes it on).
  front_roi: [0.0, 0.0, 1.0, 1.0]

# Gaussian noise on the policy images for robustness experiments (sigma on intensities
# in [0, 1]; the paper uses 0.08, 0.16, 0.32, 0.64). 0 = off. Same seed, same noise.
noise:
  # Sigma on the front image (0 = off).
  front_sigma: 0.0
  # Sigma on the wrist image (0 = off).
  wrist_sigma: 0.0
  # Seed of the noise.
  seed: 0

# Colour and depth of one RealSense frameset carry the same stamp; other drivers may
# need a tolerance [ms].
pairing_tolerance_ms: 0.0

# The top-down view for the planner, over the workspace box below.
topdown:
  # Width of the top-down view [px].
  width_px: 300
  # Height of the top-down view [px].
  height_px: 300
  # Views per second (0 = only on the first frame pair).
  rate_hz: 1.0

# The box the voxel grid covers (robot base frame fr3_link0) [m]; shared with the planner.
workspace:
  # Corner nearest the robot, on its right, at the table surface [m].
  min_m: [0.2, -0.3, 0.0]
  # The opposite corner [m].
  max_m: [0.8, 0.3, 0.5]
  # Voxels per axis: rows (along x), columns (along -y), levels (along z).
  dims: [6, 6, 6]

# Pose of the front camera's optical frame in the robot base frame (ROS's T_base_camera),
# used while /tf_static does not give it:
# translation [m] and rotation quaternion x, y, z, w. The default looks from 1.3 m in front
# of the robot, 0.9 m up, at the table centre (0.5, 0, 0).
T_base_camera:
  # Position of the optical frame in fr3_link0 [m].
  translation_m: [1.3, 0.0, 0.9]
  # Orientation quaternion x, y, z, w (norm 1).
  rotation_xyzw: [-0.660948, -0.660948, 0.251292, 0.251292]
