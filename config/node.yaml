# The `node:` section every VLM-TDP node config has, with every default.
# (Node configs embed it; `tdp` commands use the same settings with their own names.)
node:
  # Node name on the ROS graph. Default: the program's own name (e.g. tdp_policy).
  name: tdp_node
  # Namespace for relative topic names ("/" or e.g. "/cell1").
  namespace: /
  # DDS domain 0-232. null = $ROS_DOMAIN_ID from the environment, else 0.
  domain_id: null
  # Follow /clock (rosgraph_msgs/Clock, e.g. from `tdp bag play --clock` or franka_sim)
  # instead of the system clock.
  use_sim_time: false
  # Also publish log records (INFO and above) on /rosout.
  rosout: true
  # Topic remapping: the name the node uses -> the name on the graph.
  # e.g.  /franka/joint_states: /fr3/joint_states
  remap: {}
  # QoS per graph topic: a preset (sensor_data = best effort, volatile, keep last 5;
  # reliable / default = reliable, volatile, keep last 10; latched = reliable,
  # transient local, keep last 1) or explicit fields over `default`:
  #   /camera/camera/color/image_raw: {reliability: best_effort, depth: 2}
  #   fields: reliability (reliable|best_effort), durability (volatile|transient_local),
  #           history (keep_last|keep_all), depth (>= 1)
  qos: {}
  # How services and actions (franka_gripper's grasp/move) lay out requests and replies
  # on DDS; RMWs differ. auto = as RMW_IMPLEMENTATION says (unset: Fast DDS, the ROS 2
  # default); or enhanced (rmw_fastrtps_cpp), cyclone (rmw_cyclonedds_cpp), basic
  # (rmw_connextdds). Set it to what franka_ros2 runs with.
  request_reply: auto
