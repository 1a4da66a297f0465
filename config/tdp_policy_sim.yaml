# tdp_policy against the twin (franka_sim): layered over config/tdp_policy.yaml, so only
# what differs is here. The twin publishes /clock, so the policy follows sim time (the
# chunks' stamps are the sim camera stamps), and it runs enabled from the start.

node:
  use_sim_time: true

enable:
  at_start: true
