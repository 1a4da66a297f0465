#!/usr/bin/env bash
# The main job: one VLM-TDP episode in the digital twin, on embedded defaults (no robot,
# no GPU, no API key). Sets up and builds on a fresh machine, then runs the real node set
# as separate processes over DDS -- franka_sim (the FR3 + RealSense twin), camera_ingest,
# vlm_planner, tdp_policy -- in a private loopback-only network namespace, with the
# CPU-recipe checkpoint on a held-out scene. At the end it prints the success per
# sub-task, the chunk latency and the paths of what it wrote: the episode's rosbag2
# MCAP, the planner's annotated image per sub-task and an animated GIF.
#
#   ./launch_scripts/run.sh [SEED]
#
# SEED: the scene (default 100024; demonstrations are recorded from seeds 0-99, so seeds
# from 100000 are scenes the policy never saw). Planner: the twin's oracle path; with
# OPENAI_API_KEY set (and VLM_BASE_URL for another server than config/vlm_planner.yaml's)
# the VLM plans instead. TDP_MODEL=DIR runs another `tdp train` run.
#
# The policy, models/stack1_tdp_cpu (3.7 MB), is in git; its config.yaml says how it was
# made. Without it (deleted to retrain), the first run makes it again from that recipe:
# 100 twin demos (~4 min) and ~20 min of training on 2 cores (resumable).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

seed="${1:-100024}"
model="${TDP_MODEL:-models/stack1_tdp_cpu}"
out="runs/main_job"

./launch_scripts/setup.sh
# shellcheck source=launch_scripts/env.sh
source launch_scripts/env.sh
cargo build --release --locked --workspace --bins

if [[ -z "${TDP_MODEL:-}" && ! -f "$model/ema.safetensors" ]]; then
  echo "== making the policy $model again from its recipe (~25 min on 2 cores, resumes if stopped)" >&2
  [[ -f "$model/config.yaml" ]] || git checkout -- "$model/config.yaml"
  data="data/stack1_100"
  [[ -f "$data/summary.yaml" ]] ||
    target/release/tdp sim record --task stack1 --episodes 100 --seed 0 --wrist-mount behind_finger --out "$data"
  target/release/tdp train --config "$model/config.yaml" --data "$data" --out runs/stack1_tdp_small --steps 4000
  target/release/tdp export runs/stack1_tdp_small --out "$model"
fi

if [[ -n "${OPENAI_API_KEY:-}" ]]; then
  planner=vlm
  planner_says="the VLM (${VLM_BASE_URL:-vlm.base_url of config/vlm_planner.yaml}) splits the instruction and draws each path"
else
  planner=oracle
  planner_says="oracle: the twin's expert path (no OPENAI_API_KEY set, so no VLM was asked)"
fi
# The twin publishes the real drivers' topic names: it must never reach a robot's network.
isolate=(launch_scripts/isolated.sh)
[[ -x "$TDP_SHARED/tools/netns-run" ]] && isolate=("$TDP_SHARED/tools/netns-run")

cat >&2 <<EOF

== VLM-TDP main job: task stack1 ("stack the green block on the red block"), scene seed $seed
   policy:  $model (trained on twin demonstrations of other seeds)
   planner: $planner_says
   Four nodes start in a private network namespace; the episode takes about a minute.

EOF
rm -rf "$out"
"${isolate[@]}" target/release/tdp eval --task stack1 --run "$model" --episodes 1 \
  --seed "$seed" --planner "$planner" --record --video --out "$out"

episode="$(find "$out" -mindepth 2 -maxdepth 2 -type d -name "episode_$seed" | head -n 1)"
echo
echo "== What it wrote ($episode/)"
echo "   episode.gif     front | wrist camera | top-down view with the voxel path (blue -> red) and the TCP trail (yellow)"
for plan in "$episode"/plan_*.png; do
  [[ -e "$plan" ]] && echo "   $(basename "$plan")      the planner's annotated top-down view with the sub-task's voxel path"
done
bag="$(find "$episode/episode" -name '*.mcap' 2>/dev/null | head -n 1)"
[[ -n "$bag" ]] && echo "   ${bag#"$episode"/}  rosbag2 MCAP of every topic (target/release/tdp bag info $bag)"
echo "   *.log           each node's log; result.json: the judged sub-tasks"
echo
echo "Next: README \"Train your own policy\", \"Run on the robot\", \"Replay a robot recording\"."
