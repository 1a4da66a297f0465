# An end-effector path sketched on the workspace grid (header.frame_id = robot base).
std_msgs/Header header
string plan_id
uint32 subtask_index
# Grid size (M rows, N columns, K levels), 6 x 6 x 6 by default.
uint32[3] dims
# The box the grid covers, in the base frame [m].
geometry_msgs/Point workspace_min
geometry_msgs/Point workspace_max
# M*N*K cells, index (i*N + j)*K + k for row i, column j, level k;
# value = visiting order 1, 2, 3, ...; 0 = not on the path.
uint8[] voxels
# The ordered flat indices of the path.
uint32[] waypoints
# "vlm", "replay", "oracle" or "demonstration".
string source
