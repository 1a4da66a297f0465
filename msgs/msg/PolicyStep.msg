# What tdp_policy did with one front image, published once per image after everything it
# caused was sent: for lockstep evaluation (the twin waits for it) and for debugging with
# `ros2 topic echo`. header.stamp = the front image's stamp.
std_msgs/Header header
# Enabled, with a voxel trajectory when the checkpoint needs one.
bool ready
# A chunk was computed from the observation ending at this image.
bool chunk_computed
# A JointTrajectory stamped header.stamp was published.
bool commanded
# franka_gripper goals sent, and goals whose result came back, since the node started
# (cumulative; the answer is published again when a result comes back).
uint64 gripper_goals_sent
uint64 gripper_goals_done
# Why nothing was commanded ("" when commanded, or when this image triggered no chunk),
# and the refusal's kind as /tdp/policy/status counts it (e.g. "too_fast").
string refusal
string refusal_kind
