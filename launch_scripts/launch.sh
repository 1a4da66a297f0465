#!/usr/bin/env bash
# Start VLM-TDP's nodes next to a running franka_ros2 + realsense2_camera (or, with --sim,
# next to the MuJoCo twin it starts too), like `ros2 launch`: every config is validated
# first, each node runs in the background with its log in one folder, signals reach
# every node, and one node dying stops the rest.
#
#   ./launch_scripts/launch.sh --checkpoint runs/stack1
#   ./launch_scripts/launch.sh --help
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

usage() {
  cat <<EOF
Usage: launch_scripts/launch.sh [OPTIONS] [-- TDP_POLICY_ARGS...]

Starts the VLM-TDP nodes, each as a background process logging to LOG_DIR/NODE.log:
  camera_ingest   RealSense colour + aligned depth -> /tdp/front/image, /tdp/wrist/image,
                  /tdp/topdown/{image,height}
  vlm_planner     /tdp/instruction -> /tdp/plan, /tdp/subtask, /tdp/voxel_trajectory
                  (not with --no-planner)
  tdp_policy      observations + voxel path -> /fr3_arm_controller/joint_trajectory and
                  franka_gripper goals; on the robot it sends nothing until
                  /tdp/policy/enable (std_msgs/Bool, latched) is true
  franka_sim      only with --sim: the MuJoCo twin, in place of the robot and cameras

Must already be running (not with --sim), on the same ROS_DOMAIN_ID:
  - franka_ros2: franka_bringup franka.launch.py with load_gripper:=true and
    controllers_yaml:=config/franka_ros2/fr3_arm_controller_{humble,jazzy}.yaml, and
    fr3_arm_controller active (ros2 run controller_manager spawner fr3_arm_controller)
  - realsense2_camera (realsense-ros >= 4.55 for camera_namespace), one launch per
    camera, each with serial_no:=_<serial>:
      front: align_depth.enable:=true              (topics /camera/camera/...)
      wrist: camera_namespace:=wrist_camera camera_name:=wrist_camera
             enable_depth:=false                   (topics /wrist_camera/wrist_camera/...)
    camera_name also names the TF frames (wrist_camera_link, ...): without it both
    cameras publish camera_link with different extrinsics on /tf_static
  - an OpenAI-compatible VLM server for vlm_planner's mode vlm (vlm.base_url)
  The commands are in README.md, "Running on the robot".

Options:
  --checkpoint RUN_DIR    the run directory \`tdp train --out\` wrote (config.yaml,
                          normalizer.json, ema.safetensors). Required unless the
                          policy config names one (checkpoint:; a config without the
                          key inherits config/tdp_policy.yaml's)
  --policy-config FILE    tdp_policy's config (default config/tdp_policy.yaml;
                          with --sim config/tdp_policy_sim.yaml)
  --ingest-config FILE    camera_ingest's config (default config/camera_ingest.yaml)
  --planner-config FILE   vlm_planner's config (default config/vlm_planner.yaml)
  --planner-mode MODE     vlm | replay | oracle: run the planner config with this mode
                          (oracle: the twin's ground truth, no VLM; needs --sim)
  --no-planner            do not start vlm_planner (a plain DP checkpoint, or a
                          planner running elsewhere)
  --sim                   also start franka_sim; every node follows its /clock
                          (node.use_sim_time: true; the ingest and planner configs are
                          copied to LOG_DIR/config/ with it set). Its topics are the
                          real drivers': never on a domain where a robot is running
  --sim-config FILE       franka_sim's config (default config/franka_sim.yaml)
  --task TASK             franka_sim's task (stack1|stack2|stack4|bowl1|bowl2|bowl3)
  --seed N                franka_sim's episode seed
  --domain-id N           export ROS_DOMAIN_ID=N (0-232) to every node
  --log-dir DIR           where the logs go (default log/launch-<UTC date-time>/ in
                          the repository; log/latest points at the newest)
  --bin-dir DIR           take the node binaries from DIR only (default:
                          target/release, then target/debug, then PATH)
  --grace SECONDS         how long nodes get to exit after a signal before SIGKILL
                          (default 10)
  --cpus NODE=CPUS        run NODE only on CPUS (taskset -c syntax: 2,3 or 2-5);
                          repeat per node. Keep tdp_policy (the heaviest: a whole
                          CPU per chunk) off the cores of franka_ros2's
                          ros2_control_node, whose 1 kHz loop must never wait
  --nice NODE=N           run NODE at niceness N (-20..19, absolute; below the
                          current one needs root or CAP_SYS_NICE); repeat per node.
                          e.g. --nice camera_ingest=5 lets the policy go first
  --dry-run               check binaries, checkpoint and configs, print the
                          commands, start nothing
  -h, --help              this text
  Anything after -- is appended to tdp_policy's command line.

Nodes run in the current directory (relative paths in configs are from there); the
checkpoint is passed to tdp_policy as an absolute --checkpoint. Ctrl-C (SIGINT) or
SIGTERM is forwarded once to every node; a second Ctrl-C makes them abort.

Exit status: 0 stopped by a signal and every node exited cleanly; 1 a node died (the
others are stopped) or had to be killed; 2 bad arguments or a failed check.
EOF
}

say() { printf 'launch.sh: %s\n' "$*" >&2; }
die() {
  say "$*"
  exit 2
}

# Absolute path of $1 against the caller's working directory.
abspath() {
  case "$1" in
    /*) printf '%s\n' "$1" ;;
    *) printf '%s/%s\n' "$PWD" "$1" ;;
  esac
}

checkpoint=""
policy_config=""
ingest_config=""
planner_config=""
planner_mode=""
sim_config=""
use_planner=1
sim=0
task=""
seed=""
domain_id=""
log_dir=""
bin_dir=""
grace_s=10
dry_run=0
policy_extra=()
declare -A cpus=()
declare -A niceness=()

while [[ $# -gt 0 ]]; do
  # --opt=value is --opt value.
  if [[ "$1" == --*=* ]]; then
    set -- "${1%%=*}" "${1#*=}" "${@:2}"
  fi
  opt="$1"
  case "$opt" in
    --checkpoint | --policy-config | --ingest-config | --planner-config | --planner-mode | \
      --sim-config | --task | --seed | --domain-id | --log-dir | --bin-dir | --grace | \
      --cpus | --nice)
      if [[ $# -lt 2 || -z "$2" ]]; then
        die "$opt needs a value (see --help)"
      fi
      value="$2"
      shift 2
      ;;
    *)
      value=""
      shift
      ;;
  esac
  case "$opt" in
    -h | --help)
      usage
      exit 0
      ;;
    --checkpoint) checkpoint="$(abspath "$value")" ;;
    --policy-config) policy_config="$(abspath "$value")" ;;
    --ingest-config) ingest_config="$(abspath "$value")" ;;
    --planner-config) planner_config="$(abspath "$value")" ;;
    --planner-mode) planner_mode="$value" ;;
    --sim-config) sim_config="$(abspath "$value")" ;;
    --task) task="$value" ;;
    --seed) seed="$value" ;;
    --domain-id) domain_id="$value" ;;
    --log-dir) log_dir="$(abspath "$value")" ;;
    --bin-dir) bin_dir="$(abspath "$value")" ;;
    --grace) grace_s="$value" ;;
    --cpus | --nice)
      [[ "$value" == ?*=?* ]] || die "$opt takes NODE=VALUE, not '$value' (see --help)"
      if [[ $opt == --cpus ]]; then cpus[${value%%=*}]="${value#*=}"; else niceness[${value%%=*}]="${value#*=}"; fi
      ;;
    --no-planner) use_planner=0 ;;
    --sim) sim=1 ;;
    --dry-run) dry_run=1 ;;
    --)
      policy_extra=("$@")
      break
      ;;
    *) die "unknown option '$opt' (see --help)" ;;
  esac
done

# --- arguments ----------------------------------------------------------------------
if [[ -n "$domain_id" ]]; then
  if [[ ! "$domain_id" =~ ^[0-9]+$ ]] || ((10#$domain_id > 232)); then
    die "--domain-id must be an integer 0-232, not '$domain_id'"
  fi
  export ROS_DOMAIN_ID=$((10#$domain_id))
fi
case "$planner_mode" in
  "" | vlm | replay) ;;
  oracle) [[ $sim == 1 ]] || die "--planner-mode oracle needs --sim (the twin's ground truth)" ;;
  *) die "--planner-mode must be vlm, replay or oracle, not '$planner_mode'" ;;
esac
if [[ $sim == 0 ]]; then
  [[ -z "$task$seed$sim_config" ]] || die "--task, --seed and --sim-config need --sim"
fi
if [[ -n "$seed" && ! "$seed" =~ ^[0-9]+$ ]]; then
  die "--seed must be a non-negative integer, not '$seed'"
fi
if [[ ! "$grace_s" =~ ^[0-9]+$ ]]; then
  die "--grace must be whole seconds, not '$grace_s'"
fi
if [[ $use_planner == 0 && -n "$planner_mode$planner_config" ]]; then
  die "--no-planner contradicts --planner-config/--planner-mode"
fi

if [[ -z "$policy_config" ]]; then
  if [[ $sim == 1 ]]; then
    policy_config="$repo/config/tdp_policy_sim.yaml"
  else
    policy_config="$repo/config/tdp_policy.yaml"
  fi
fi
# The twin's variants of the ingest/planner configs, where the repository has them.
default_config() {
  if [[ $sim == 1 && -f "$repo/config/$1_sim.yaml" ]]; then
    printf '%s\n' "$repo/config/$1_sim.yaml"
  else
    printf '%s\n' "$repo/config/$1.yaml"
  fi
}
[[ -n "$ingest_config" ]] || ingest_config="$(default_config camera_ingest)"
[[ -n "$planner_config" ]] || planner_config="$(default_config vlm_planner)"
[[ -n "$sim_config" ]] || sim_config="$repo/config/franka_sim.yaml"

configs=("$policy_config" "$ingest_config")
[[ $use_planner == 1 ]] && configs+=("$planner_config")
[[ $sim == 1 ]] && configs+=("$sim_config")
for f in "${configs[@]}"; do
  [[ -f "$f" && -r "$f" ]] || die "config $f does not exist or cannot be read"
done

# --- environment and binaries -------------------------------------------------------
# shellcheck source=launch_scripts/env.sh
source "$repo/launch_scripts/env.sh"

nodes=()
[[ $sim == 1 ]] && nodes+=(franka_sim)
nodes+=(camera_ingest)
[[ $use_planner == 1 ]] && nodes+=(vlm_planner)
nodes+=(tdp_policy)

find_bin() {
  local d
  if [[ -n "$bin_dir" ]]; then
    [[ -x "$bin_dir/$1" ]] && printf '%s\n' "$bin_dir/$1" && return 0
    return 1
  fi
  for d in "$repo/target/release" "$repo/target/debug"; do
    [[ -x "$d/$1" ]] && printf '%s\n' "$d/$1" && return 0
  done
  command -v "$1" 2>/dev/null
}

# --cpus and --nice: nodes this launch starts, CPUs that exist, niceness we may set.
for n in "${!cpus[@]}" "${!niceness[@]}"; do
  [[ " ${nodes[*]} " == *" $n "* ]] || die "--cpus/--nice name '$n', which this launch does not start (it starts: ${nodes[*]})"
done
for n in "${!cpus[@]}"; do
  list="${cpus[$n]}"
  [[ "$list" =~ ^[0-9]+(-[0-9]+)?(,[0-9]+(-[0-9]+)?)*$ ]] ||
    die "--cpus $n=$list: not a CPU list like 2,3 or 2-5"
  taskset -c "$list" true 2>/dev/null ||
    die "--cpus $n=$list: not CPUs this process may use (online: $(cat /sys/devices/system/cpu/online 2>/dev/null || nproc))"
done
for n in "${!niceness[@]}"; do
  level="${niceness[$n]}"
  [[ "$level" =~ ^-?[0-9]+$ ]] && ((level >= -20 && level <= 19)) ||
    die "--nice $n=$level: niceness is an integer -20..19"
  # nice -n is relative and only warns when it may not lower it: check it here.
  increment=$((level - $(nice)))
  [[ -z "$(nice -n "$increment" true 2>&1)" ]] ||
    die "--nice $n=$level: below the current niceness $(nice) needs root or CAP_SYS_NICE"
done

# Camera images are MB-sized samples in UDP fragments: with a small receive buffer the
# kernel drops fragments in bursts and reliable topics stall on repairs. RustDDS asks
# for 8 MiB; net.core.rmem_max caps what it gets.
rmem_wanted=$((8 * 1024 * 1024))
if rmem_max="$(cat /proc/sys/net/core/rmem_max 2>/dev/null)" && ((rmem_max < rmem_wanted)); then
  say "warning: net.core.rmem_max is $rmem_max bytes, less than the $rmem_wanted DDS asks for: 1280x720 camera frames (2.8 MB each) will lose fragments. Fix: sudo sysctl -w net.core.rmem_max=$rmem_wanted (to keep it: echo net.core.rmem_max=$rmem_wanted | sudo tee /etc/sysctl.d/60-tdp-dds.conf)"
fi

declare -A bin=()
missing=()
for n in "${nodes[@]}"; do
  if path="$(find_bin "$n")"; then
    bin[$n]="$path"
  else
    missing+=("$n")
  fi
done
if [[ ${#missing[@]} -gt 0 ]]; then
  where="target/release, target/debug or PATH"
  [[ -n "$bin_dir" ]] && where="$bin_dir"
  build="cargo build --release"
  for n in "${missing[@]}"; do
    say "$n: no executable in $where"
    if [[ ! -d "$repo/nodes/$n" ]]; then
      say "  ($n's crate nodes/$n is not in this checkout yet: that node has not arrived)"
    fi
    build+=" -p $n"
  done
  say "build them with:  source launch_scripts/env.sh && $build"
  exit 2
fi

# --- checkpoint ---------------------------------------------------------------------
# `checkpoint:` at the top level of a YAML file, unquoted, without a comment; empty if
# the key is missing or null.
config_checkpoint() {
  sed -n 's/^checkpoint:[[:space:]]*//p' "$1" | head -n 1 |
    sed -e 's/[[:space:]]*#.*$//' -e 's/^"\(.*\)"$/\1/' -e "s/^'\(.*\)'\$/\1/" -e 's/^null$//' -e 's/^~$//'
}
if [[ -z "$checkpoint" ]]; then
  from="$(config_checkpoint "$policy_config")"
  from_file="$policy_config"
  if [[ -z "$from" && "$policy_config" != "$repo/config/tdp_policy.yaml" && -f "$repo/config/tdp_policy.yaml" ]]; then
    # A layered config (like tdp_policy_sim.yaml) inherits the shipped default's.
    from="$(config_checkpoint "$repo/config/tdp_policy.yaml")"
    from_file="$repo/config/tdp_policy.yaml"
  fi
  [[ -n "$from" ]] || die "--checkpoint RUN_DIR is required: $policy_config names no checkpoint"
  checkpoint="$(abspath "$from")"
  say "checkpoint $checkpoint (from $from_file)"
fi
if [[ ! -d "$checkpoint" ]]; then
  die "checkpoint $checkpoint is not a directory: train one with \`tdp train --data DIR --out RUN_DIR\`"
fi
lacking=()
for f in config.yaml normalizer.json ema.safetensors; do
  [[ -f "$checkpoint/$f" ]] || lacking+=("$f")
done
if [[ ${#lacking[@]} -gt 0 ]]; then
  die "checkpoint $checkpoint lacks ${lacking[*]}: not a finished \`tdp train\` run"
fi

# --- log folder and the twin's config copies ----------------------------------------
if [[ $dry_run == 1 ]]; then
  log_dir="$(mktemp -d)"
  trap 'rm -rf "$log_dir"' EXIT
elif [[ -z "$log_dir" ]]; then
  log_dir="$repo/log/launch-$(date -u +%Y%m%d-%H%M%S)"
  [[ -e "$log_dir" ]] && log_dir+="-$$"
  mkdir -p "$log_dir"
  ln -sfn "$(basename "$log_dir")" "$repo/log/latest"
fi
mkdir -p "$log_dir"

# Copies config $1 to $2 with node.use_sim_time: true when $3 is 1 and with the
# top-level `mode:` set to $4 when it is not empty. Block-style `node:` only.
derive_config() {
  awk -v sim="$3" -v mode="$4" '
    function flush() { if (pending) { print "  use_sim_time: true"; pending = 0 } }
    BEGIN { in_node = 0; pending = 0; saw_node = 0; saw_mode = 0; bad = 0 }
    /^[^ \t#]/ {
      if (in_node) { flush(); in_node = 0 }
      if (sim == 1 && $0 ~ /^node:[ \t]*(#.*)?$/) {
        print; in_node = 1; pending = 1; saw_node = 1; next
      }
      if (sim == 1 && $0 ~ /^node:/) { bad = 1 }
      if (mode != "" && $0 ~ /^mode:/) { print "mode: " mode; saw_mode = 1; next }
      print; next
    }
    in_node && /^[ \t]+use_sim_time:/ { next }
    in_node && pending && /^[ \t]+[A-Za-z_]/ {
      match($0, /^[ \t]+/)
      print substr($0, 1, RLENGTH) "use_sim_time: true"
      pending = 0
    }
    { print }
    END {
      if (in_node) flush()
      if (sim == 1 && !saw_node) { print "node:"; print "  use_sim_time: true" }
      if (mode != "" && !saw_mode) print "mode: " mode
      if (bad) exit 3
    }' "$1" >"$2" || die "cannot derive $2 from $1 (write node: as a block, or set node.use_sim_time: true yourself)"
}
if [[ $sim == 1 || -n "$planner_mode" ]]; then
  mkdir -p "$log_dir/config"
fi
if [[ $sim == 1 ]]; then
  derive_config "$ingest_config" "$log_dir/config/camera_ingest.yaml" 1 ""
  ingest_config="$log_dir/config/camera_ingest.yaml"
  if ! grep -Eq '^[[:space:]]+use_sim_time:[[:space:]]*true' "$policy_config"; then
    say "warning: --sim, but $policy_config does not set node.use_sim_time: true"
  fi
fi
if [[ $use_planner == 1 && ($sim == 1 || -n "$planner_mode") ]]; then
  derive_config "$planner_config" "$log_dir/config/vlm_planner.yaml" "$sim" "$planner_mode"
  planner_config="$log_dir/config/vlm_planner.yaml"
fi

# --- command lines, checked ---------------------------------------------------------
declare -A cmd_str=()
node_cmd() {
  case "$1" in
    franka_sim)
      cmd=("${bin[franka_sim]}" --config "$sim_config")
      [[ -n "$task" ]] && cmd+=(--task "$task")
      [[ -n "$seed" ]] && cmd+=(--seed "$seed")
      ;;
    # The policy images the checkpoint was trained on (size and front region).
    camera_ingest) cmd=("${bin[camera_ingest]}" --config "$ingest_config" --policy-image-from "$checkpoint") ;;
    vlm_planner) cmd=("${bin[vlm_planner]}" --config "$planner_config") ;;
    tdp_policy)
      cmd=("${bin[tdp_policy]}" --config "$policy_config" --checkpoint "$checkpoint")
      cmd+=("${policy_extra[@]}")
      ;;
  esac
  # taskset and nice exec the node: its pid (and process group) stay the node's.
  [[ -z "${cpus[$1]:-}" ]] || cmd=(taskset -c "${cpus[$1]}" "${cmd[@]}")
  [[ -z "${niceness[$1]:-}" ]] || cmd=(nice -n "$((niceness[$1] - $(nice)))" "${cmd[@]}")
  return 0
}

for n in "${nodes[@]}"; do
  node_cmd "$n"
  printf -v "cmd_str[$n]" '%q ' "${cmd[@]}"
  if ! out="$("${cmd[@]}" --check 2>&1)"; then
    say "$n: the check failed: ${cmd_str[$n]}--check"
    printf '%s\n' "$out" | sed 's/^/    /' >&2
    exit 2
  fi
done

say "ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-<unset: 0>}"
if [[ $sim == 1 && "${TDP_NETNS:-}" != 1 ]]; then
  say "note: the twin publishes franka_ros2's and realsense's topic names; keep it off any domain a robot uses"
fi
if [[ $dry_run == 1 ]]; then
  for n in "${nodes[@]}"; do
    printf '%s\n' "${cmd_str[$n]% }"
  done
  say "dry run: all checks passed, nothing started"
  exit 0
fi

# --- run ------------------------------------------------------------------------------
pids=()
names=()
exited=()
reported=()
stop_signal=""

forwarded=0 # nodes [0, forwarded) got the first signal
forward() {
  local i
  forwarded=${#pids[@]}
  for i in "${!pids[@]}"; do
    # The node's process group (its own, see below), else the node alone.
    [[ -n "${exited[$i]:-}" ]] ||
      kill -s "$1" -- "-${pids[$i]}" 2>/dev/null || kill -s "$1" "${pids[$i]}" 2>/dev/null || true
  done
}
# shellcheck disable=SC2317  # called by the traps below
on_signal() {
  if [[ -z "$stop_signal" ]]; then
    say "got SIG$1: stopping the nodes (again to make them abort)"
    stop_signal="$1"
  fi
  forward "$1"
}
trap 'on_signal INT' INT
trap 'on_signal TERM' TERM
trap 'on_signal TERM' HUP

say "logs in $log_dir"
for n in "${nodes[@]}"; do
  [[ -z "$stop_signal" ]] || break
  node_cmd "$n"
  log="$log_dir/$n.log"
  printf '$ %s\n' "${cmd_str[$n]% }" >"$log"
  # Job control on: each node gets its own process group, so a Ctrl-C on the terminal
  # reaches only this script (which forwards it once) and SIGINT is not ignored.
  set -m
  "${cmd[@]}" </dev/null >>"$log" 2>&1 &
  pid=$!
  set +m
  pids+=("$pid")
  names+=("$n")
  printf '%-14s pid %-8s log %s\n' "$n" "$pid" "$log"
done
# A signal during the start-up: the node started after it has not heard of it yet.
if [[ -n "$stop_signal" ]]; then
  for ((i = forwarded; i < ${#pids[@]}; i++)); do
    kill -s "$stop_signal" -- "-${pids[$i]}" 2>/dev/null || true
  done
fi
if [[ -z "$stop_signal" ]]; then
  if [[ $sim == 0 ]]; then
    say "tdp_policy sends nothing until enabled:"
    say "  ros2 topic pub --once --qos-durability transient_local --qos-reliability reliable /tdp/policy/enable std_msgs/msg/Bool \"{data: true}\""
  fi
  say "running; Ctrl-C stops every node"
fi

# Reaps node $1 (an index) if it has exited; returns 0 when it had.
reap() {
  local i="$1" rc=0
  [[ -z "${exited[$i]:-}" ]] || return 1
  kill -0 "${pids[$i]}" 2>/dev/null && return 1
  wait "${pids[$i]}" || rc=$?
  exited[i]="$rc"
  return 0
}
alive() {
  local i count=0
  for i in "${!pids[@]}"; do
    [[ -n "${exited[$i]:-}" ]] || count=$((count + 1))
  done
  printf '%s\n' "$count"
}

failed=0
# Until a node exits or a signal comes.
while [[ -z "$stop_signal" ]]; do
  wait -n 2>/dev/null || true
  for i in "${!pids[@]}"; do
    if reap "$i" && [[ -z "$stop_signal" ]]; then
      say "${names[$i]} (pid ${pids[$i]}) exited with status ${exited[$i]}; last lines of its log:"
      tail -n 20 "$log_dir/${names[$i]}.log" | sed 's/^/    /' >&2
      reported[i]=1
      failed=1
    fi
  done
  if [[ $failed == 1 && -z "$stop_signal" ]]; then
    say "stopping the other nodes"
    stop_signal=INT
    forward INT
  fi
done

# Shutting down: give the nodes grace_s seconds, then kill what is left.
deadline=$((SECONDS + grace_s))
while [[ "$(alive)" -gt 0 && $SECONDS -lt $deadline ]]; do
  for i in "${!pids[@]}"; do reap "$i" || true; done
  [[ "$(alive)" -gt 0 ]] && sleep 0.1
done
for i in "${!pids[@]}"; do
  reap "$i" || true
  if [[ -z "${exited[$i]:-}" ]]; then
    say "${names[$i]} (pid ${pids[$i]}) did not stop within ${grace_s} s: SIGKILL"
    kill -s KILL -- "-${pids[$i]}" 2>/dev/null || kill -s KILL "${pids[$i]}" 2>/dev/null || true
    wait "${pids[$i]}" 2>/dev/null || true
    exited[i]=killed
    failed=1
  fi
done
for i in "${!pids[@]}"; do
  [[ -z "${reported[$i]:-}" ]] || continue
  case "${exited[$i]}" in
    0 | 130 | 143 | killed) ;; # clean, ended by the forwarded SIGINT/SIGTERM, or reported
    *)
      say "${names[$i]} exited with status ${exited[$i]}"
      failed=1
      ;;
  esac
done
if [[ $failed == 0 ]]; then
  say "all nodes stopped"
fi
exit "$failed"
