# One policy prediction (header.stamp = time of the observation it was computed from).
std_msgs/Header header
string[] joint_names
# Predicted steps T and executed steps N.
uint32 horizon
uint32 executed
# Time between steps [s].
float64 dt
# horizon x (joints + 1), row-major; the last column is the gripper command [m].
float64[] positions
float64 inference_ms
# plan_id/subtask the chunk was conditioned on, or "none" for plain DP.
string conditioned_on
