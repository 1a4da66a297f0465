# tdp_policy against the twin (franka_sim): layered over config/tdp_policy.yaml, so only
# what differs is here. The twin publishes /clock, so the policy follows sim time (the
# chunks' stamps are the sim camera stamps), and it runs enabled from the start.

# The ROS node (every key: config/node.yaml).
node:
  # Follow the twin's /clock.
  use_sim_time: true

# The operator's gate (topics.enable).
enable:
  # Send chunks from the start, without waiting for topics.enable.
  at_start: true
