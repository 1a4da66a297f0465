# A decomposition of an instruction into gripper-delimited sub-tasks.
std_msgs/Header header
# Unique id of this plan; SubTask and VoxelTrajectory refer to it.
string plan_id
# The instruction the plan answers, as received on /tdp/instruction.
string instruction
# Sub-task descriptions in execution order; each ends with a gripper close or open.
string[] subtasks
# Where the plan came from: "vlm", "replay" or "oracle".
string source
