# The sub-task being executed now.
std_msgs/Header header
string plan_id
# 0-based position in the plan, and the plan's length.
uint32 index
uint32 count
string description
# The gripper event that ends this sub-task: "close" or "open".
string ends_with_gripper
