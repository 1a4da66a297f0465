# vlm_planner: instruction -> gripper-delimited sub-tasks -> a voxel trajectory per sub-task.
# Every key is shown with its default.
node:
  # Node name on the ROS graph.
  name: vlm_planner
  # (the rest of the node section: see config/node.yaml)

# Topic names: what the planner reads and what it publishes.
topics:
  # Inputs.
  instruction: /tdp/instruction            # std_msgs/String: a new instruction starts a new plan
  front_color: /camera/camera/color/image_raw  # sensor_msgs/Image: the decomposition's image
  topdown_image: /tdp/topdown/image        # sensor_msgs/Image rgb8 from camera_ingest
  topdown_height: /tdp/topdown/height      # sensor_msgs/Image 32FC1 [m above the table]
  joint_states: /franka/joint_states       # where the end effector is (forward kinematics)
  gripper_joint_states: /franka_gripper/joint_states  # gripper events end sub-tasks
  sim_subtask: /sim/subtask                # oracle mode: the twin's current sub-task
  sim_expert_path: /sim/expert/path        # oracle mode: the twin's expert TCP waypoints
  # Outputs (plan, sub-task and trajectory latched: a policy that starts later gets them).
  plan: /tdp/plan                          # tdp_msgs/TaskPlan
  subtask: /tdp/subtask                    # tdp_msgs/SubTask
  voxel_trajectory: /tdp/voxel_trajectory  # tdp_msgs/VoxelTrajectory
  annotated: /tdp/planner/annotated        # sensor_msgs/Image: the prompt image sent to the VLM
  markers: /tdp/planner/markers            # visualization_msgs/MarkerArray (RViz, Foxglove)
  status: /tdp/planner/status              # std_msgs/String, one JSON object per change

# Where answers come from: vlm (an OpenAI-compatible server), replay (answers recorded
# earlier with cache.record, no server needed), oracle (the twin's ground truth on
# topics.sim_subtask / topics.sim_expert_path; `tdp plan --mode oracle` reads a demo bag)
# or perturbed (the oracle with waypoint errors, see perturb: below; a stand-in for an
# imprecise VLM in the twin, published with source "perturbed").
mode: vlm

# Mode perturbed: every waypoint of the oracle's path after the first (where the gripper
# is) moves `cells` cells along one axis, axis and direction drawn from seed + plan id +
# sub-task index (towards the inside where the other way leaves the grid).
perturb:
  # How far each waypoint moves [cells].
  cells: 1
  # With the plan id and sub-task index, picks the axis and direction.
  seed: 0

# The VLM client (an OpenAI-compatible Chat Completions server).
vlm:
  # Chat Completions base URL (the part before /chat/completions). vLLM's default is
  # shown; OpenAI's is https://api.openai.com/v1, Ollama http://localhost:11434/v1.
  base_url: http://localhost:8000/v1
  # Name of an environment variable that, when set and not empty, replaces base_url (so
  # one command can point at another server without a config file).
  base_url_env: VLM_BASE_URL
  # Model name sent with each request.
  model: gpt-4o
  # Name of the environment variable holding the API key (the key itself is never in a
  # file, a log or a bag). Unset or empty: no Authorization header (local servers).
  api_key_env: OPENAI_API_KEY
  # Sampling temperature (0 to 2).
  temperature: 0.0
  # Answers per request (> 1: self-consistency vote). Ollama ignores n; use 1 there.
  n: 1
  # Upper bound on answer tokens per request.
  max_tokens: 1024
  # Per request, connect to last byte [s].
  timeout_s: 60.0
  # Send response_format json_schema (strict). Servers that reject it: false (the prompt
  # still asks for the same JSON, and the answer is validated the same way).
  response_format: true
  # Image detail for the VLM: low, high or auto.
  image_detail: high
  # Retries after the first attempt on timeouts, connection errors, 429 (not
  # insufficient_quota) and 5xx; never on 400/401/403/404.
  max_retries: 2
  # Exponential backoff with jitter between attempts [s]: initial * 2^attempt, at most max,
  # times a random factor in [0.5, 1]. A retry-after header from the server wins.
  backoff_initial_s: 0.5
  # Upper bound on the backoff [s].
  backoff_max_s: 8.0
  # A retry-after longer than this is not waited for: the request fails [s].
  retry_after_max_s: 60.0

# Recorded answers (modes vlm and replay).
cache:
  # mode vlm: store every request/response pair under the request's content hash in dir.
  record: false
  # mode replay reads the answers from here and fails loudly on a request not recorded.
  dir: vlm_cache

# The prompt templates.
prompts:
  # Prompt templates (plain text, sent as written); null = the shipped
  # config/vlm_planner_decompose.txt and config/vlm_planner_trajectory.txt (embedded).
  # Placeholders filled in:
  #   decompose:  {instruction} (required), {max_subtasks}
  #   trajectory: {subtask}, {start_cell}, {start_level} (required), {subtask_number},
  #               {subtask_count}, {ends_with_gripper}, {plan}, {columns}, {rows},
  #               {levels}, {top_level}, {level_legend}, {heights}, {cell_ids},
  #               {max_waypoints}
  decompose: null
  # The per-sub-task trajectory template (null = the shipped one).
  trajectory: null

# The images sent to the VLM.
annotation:
  # The top-down view is scaled to this square size before the grid is drawn, so cell
  # ids stay readable after the VLM's own resizing (768 px = GPT-4o's high-detail side) [px].
  size_px: 768
  # Height of the cell-id text [px] (a multiple of 8 reads best; the bitmap font is 8 px).
  label_height_px: 32
  # Width of the front camera image sent with the decomposition request [px].
  front_width_px: 640

# Checks on the VLM's answers.
validation:
  # Most sub-tasks a decomposition may have.
  max_subtasks: 12
  # Most (cell, level) waypoints a trajectory answer may have.
  max_waypoints: 30
  # Consecutive waypoints further apart than 1 cell (Chebyshev distance) but at most this
  # far are joined by interpolated cells; further apart is refused as a jump [cells].
  max_gap_cells: 2
  # The first waypoint must lie within this many cells of the end effector's cell; the
  # end effector's cell is put first when they differ [cells].
  start_tolerance_cells: 1
  # Consecutive sub-tasks must alternate close / open (a gripper cannot close twice),
  # starting with close from an open gripper.
  require_alternating: true

# The robot's joint names.
joints:
  # The robot's names of the FR3's 7 arm joints in kinematic order (the end effector's
  # position is their forward kinematics); mapped by name, so another order or a prefix
  # (left_fr3_joint1, ...) only needs this list.
  arm: [fr3_joint1, fr3_joint2, fr3_joint3, fr3_joint4, fr3_joint5, fr3_joint6, fr3_joint7]
  # Gripper width = the sum of these (each finger is width/2) [m].
  fingers: [fr3_finger_joint1, fr3_finger_joint2]

# When a sub-task ends: the gripper closes or opens. The same detector and keys as the
# dataset's (config/tdp.yaml dataset.gripper and control_rate_hz), so the planner moves to
# the next sub-task at the sample where training split the demonstrations.
gripper:
  # The width must move this far from its running extreme (max for close, min for open) [m] ...
  event_delta_m: 0.005
  # ... and hold it this long; shorter twitches are ignored [s].
  debounce_s: 0.3
  # The sub-task ends when the width changes less than this per sample [m].
  settle_m: 0.001
  # The summed finger width is sampled at this rate, as the dataset does [Hz].
  sample_rate_hz: 10.0

# The frame of everything published (the workspace box is in it).
base_frame: fr3_link0

# The box the voxel grid covers (robot base frame) [m]; the same as camera_ingest's.
workspace:
  # Corner nearest the robot, on its right, at the table surface [m].
  min_m: [0.2, -0.3, 0.0]
  # The opposite corner [m].
  max_m: [0.8, 0.3, 0.5]
  # Voxels per axis: rows (along x), columns (along -y), levels (along z).
  dims: [6, 6, 6]
