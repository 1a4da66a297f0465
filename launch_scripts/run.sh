#!/usr/bin/env bash
# The main job on embedded defaults (no API key, no robot): set up, build, and inspect
# the bundled sample recording with the `tdp` tool.
#
#   ./launch_scripts/run.sh [BAG]
#
# BAG defaults to bags/tdp_sample.mcap (what the nodes publish, 1 s, a few KB).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

./launch_scripts/setup.sh
# shellcheck source=launch_scripts/env.sh
source launch_scripts/env.sh
cargo build --release --locked -p tdp

bag="${1:-bags/tdp_sample.mcap}"
tdp="target/release/tdp"
"$tdp" bag info "$bag"
echo
"$tdp" bag echo "$bag" --topic /tdp/voxel_trajectory --limit 1
"$tdp" bag echo "$bag" --topic /franka/joint_states --limit 2 --json
