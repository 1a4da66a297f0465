#!/usr/bin/env bash
# Replay a robot recording: check a checkpoint on yesterday's session before it drives the
# robot, or replay bags in CI. The bag's robot and camera topics play (with /clock)
# through camera_ingest, the planner and tdp_policy in preview mode: the same gate,
# limits and retiming, but no publisher on the arm controller's topic and no gripper
# goals. What it would have commanded (/tdp/policy/preview/joint_trajectory,
# /tdp/action_chunk, markers, its answers per image) is recorded into a new bag, and a
# summary says how many chunks it computed, their latency and every refusal with its
# reason. Sets up and builds on a fresh machine, like run.sh.
#
#   ./launch_scripts/replay.sh BAG [--checkpoint RUN] [--out DIR] [--planner MODE] ...
#
# BAG: a rosbag2 directory or .mcap with franka_ros2's and both RealSense cameras'
# topics (`tdp bag record` or `ros2 bag record` on the robot PC, `tdp sim record`,
# `tdp eval --record`). --checkpoint defaults to the main job's models/stack1_tdp_cpu.
# The plan: the one recorded with the session (/tdp/voxel_trajectory), else the twin's
# ground truth (a twin episode's BAG.sim.mcap), else --planner vlm|replay. Every option:
# `target/release/tdp replay --help`.
#
# It runs in a private loopback-only network namespace: a bag holds the real drivers'
# topic names, and played on the lab network it would feed a running robot's graph.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

if [[ $# -lt 1 || "$1" == -h || "$1" == --help ]]; then
  sed -n '2,22p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
  [[ $# -lt 1 ]] && exit 2 || exit 0
fi
args=("$@")
[[ " $* " == *" --checkpoint "* ]] || args+=(--checkpoint "$repo/models/stack1_tdp_cpu")

# Set-up and build in the repository; the replay in the caller's directory (relative
# paths in the arguments are the caller's).
(cd "$repo" && ./launch_scripts/setup.sh)
# shellcheck source=launch_scripts/env.sh
source "$repo/launch_scripts/env.sh"
(cd "$repo" && cargo build --release --locked --workspace --bins)

isolate=("$repo/launch_scripts/isolated.sh")
[[ -x "$TDP_SHARED/tools/netns-run" ]] && isolate=("$TDP_SHARED/tools/netns-run")
exec "${isolate[@]}" "$repo/target/release/tdp" replay "${args[@]}"
