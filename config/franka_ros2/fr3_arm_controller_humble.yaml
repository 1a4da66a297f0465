# franka_ros2 (humble branch, v2.3+) controllers file for VLM-TDP: everything
# franka_bringup's franka.launch.py needs (the two broadcasters it spawns) plus
# fr3_arm_controller, a JointTrajectoryController on the effort interface tuned for the
# chunks tdp_policy streams (8 points, 0.1 s apart, positions + velocities, each message
# replacing the running one, header.stamp = observation time).
#
# Parameter names are those of ros2_controllers' humble branch (joint_trajectory_controller
# 2.24.0 or newer; older releases ignore allow_nonzero_velocity_at_trajectory_end). For
# Jazzy use fr3_arm_controller_jazzy.yaml: the two distros differ (open_loop_control vs
# interpolate_from_desired_state, state_publish_rate only here).
#
# Use (it replaces franka_bringup's own controllers.yaml, so the example controllers are
# not declared):
#   ros2 launch franka_bringup franka.launch.py robot_type:=fr3 robot_ip:=<FCI IP> \
#     load_gripper:=true controllers_yaml:=$PWD/config/franka_ros2/fr3_arm_controller_humble.yaml
#   ros2 run controller_manager spawner fr3_arm_controller
# Check: `ros2 control list_controllers` shows fr3_arm_controller active; the command topic
# is /fr3_arm_controller/joint_trajectory (/NS/... with namespace:=NS; remap it in
# config/tdp_policy.yaml then).
#
# `/**:` (any namespace) as in franka_bringup's files, so namespace:=NS works too; one
# `/**:` map holds all three nodes (YAML keys must be unique).

/**:
  controller_manager:
    ros__parameters:
      update_rate: 1000  # [Hz] Franka's control loop
      thread_priority: 98

      joint_state_broadcaster:
        type: joint_state_broadcaster/JointStateBroadcaster

      franka_robot_state_broadcaster:
        type: franka_robot_state_broadcaster/FrankaRobotStateBroadcaster
        state_interfaces:
          robot_state

      fr3_arm_controller:
        type: joint_trajectory_controller/JointTrajectoryController

  franka_robot_state_broadcaster:
    ros__parameters:
      convenience_publish_rate: 1000  # [Hz] as franka_bringup ships it

  fr3_arm_controller:
    ros__parameters:
      # All 7 joints, in this order; tdp_policy names all of them in every message.
      joints:
        - fr3_joint1
        - fr3_joint2
        - fr3_joint3
        - fr3_joint4
        - fr3_joint5
        - fr3_joint6
        - fr3_joint7
      # Effort, as Franka recommends: libfranka rate-limits torque commands, while raw
      # position/velocity commands trip the discontinuity reflexes. The controller turns
      # the position + velocity error into torque with the PD gains below (Franka adds
      # gravity compensation itself).
      command_interfaces:
        - effort
      state_interfaces:
        - position
        - velocity
      # Franka's gains for this controller (franka_fr3_moveit_config), [Nm/rad], [Nm s/rad].
      gains:
        fr3_joint1: {p: 600.0, i: 0.0, d: 30.0}
        fr3_joint2: {p: 600.0, i: 0.0, d: 30.0}
        fr3_joint3: {p: 600.0, i: 0.0, d: 30.0}
        fr3_joint4: {p: 600.0, i: 0.0, d: 30.0}
        fr3_joint5: {p: 250.0, i: 0.0, d: 10.0}
        fr3_joint6: {p: 150.0, i: 0.0, d: 10.0}
        fr3_joint7: {p: 50.0, i: 0.0, d: 5.0}
      # Positions + velocities in every point -> cubic splines between them.
      interpolation_method: splines
      # A chunk that does not name all 7 joints is rejected (ours always does).
      allow_partial_joints_goal: false
      # Where a new chunk's spline starts (from now to its first point, which is always in
      # the future: tdp_policy drops the points inference made late).
      #   false: from the measured position and velocity. At every hand-over (10 Hz) the
      #          reference jumps back to where the arm is, the PD error and so the torque
      #          step to zero and build up again: a 10 Hz torque ripple, and the arm never
      #          quite catches up with the policy's path.
      #   true:  from the last commanded (desired) state, so the reference stays continuous
      #          in position and velocity across chunks and the torque stays smooth.
      #          tdp_policy already makes the new chunk continue the running one (one point
      #          of overlap, blended), so this is the matching choice. The reference cannot
      #          run away: every chunk holds absolute targets computed from the measured
      #          state, and the trajectory tolerances below stop the arm if it lags.
      # On this effort interface the PD loop stays on either way (humble disables feedback
      # for open_loop_control only with a velocity-only command interface, despite the
      # parameter's description). Read on activation only: restart the controller to change.
      open_loop_control: true
      # Humble accepts a last point with non-zero velocity by default (and warns that the
      # default will change). false = reject it, like Jazzy: tdp_policy ends every chunk at
      # zero velocity (command.end_velocity: zero in config/tdp_policy.yaml). Set true only
      # with command.end_velocity: continue; past the end the controller keeps that velocity
      # as the reference against a fixed position, so the arm settles past the last target.
      allow_nonzero_velocity_at_trajectory_end: false
      # Seconds after the end of the last chunk before the controller drops it and holds the
      # measured position. 0 = off: when tdp_policy stops sending (disabled, watchdog,
      # safety refusal) the arm finishes the last chunk and holds its last target. Must be
      # larger than constraints.goal_time to take effect.
      cmd_timeout: 0.0
      # /fr3_arm_controller/controller_state rate (control_msgs/JointTrajectoryControllerState) [Hz].
      state_publish_rate: 100.0
      # Only for the follow_joint_trajectory action (MoveIt); tdp_policy uses the topic [Hz].
      action_monitor_rate: 20.0
      constraints:
        # At the end of a chunk the arm counts as stopped below this joint speed [rad/s].
        stopped_velocity_tolerance: 0.05
        # If the arm is not within the goal tolerance (and stopped) this long after the last
        # point, the controller holds the measured position instead [s]. Only reached when
        # chunks stop coming: a running stream replaces each chunk before its end.
        goal_time: 0.5
        # Per joint [rad]: trajectory = largest |desired - measured| while moving; beyond
        # it the controller stops the chunk and holds the measured position (a blocked or
        # colliding arm; 0.1 rad is 60 Nm of PD torque on joints 1-4). goal = at the end.
        # The next chunk that arrives starts again. 0 would disable the check.
        fr3_joint1: {trajectory: 0.1, goal: 0.05}
        fr3_joint2: {trajectory: 0.1, goal: 0.05}
        fr3_joint3: {trajectory: 0.1, goal: 0.05}
        fr3_joint4: {trajectory: 0.1, goal: 0.05}
        fr3_joint5: {trajectory: 0.1, goal: 0.05}
        fr3_joint6: {trajectory: 0.1, goal: 0.05}
        fr3_joint7: {trajectory: 0.1, goal: 0.05}
