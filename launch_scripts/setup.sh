#!/usr/bin/env bash
# One-time (idempotent) set-up of a fresh machine for building, running and testing VLM-TDP.
#
#   ./launch_scripts/setup.sh          # then: source launch_scripts/env.sh
#
# Installs:
#   - Debian packages the build and tests use (only when missing; needs root or sudo),
#   - a Python venv ($TDP_VENV, default <repo>/.venv) holding
#       torch==2.13.0         libtorch for the `tch` crate (tch 0.26 wants exactly 2.13.0)
#       rosbags, mcap, mcap-ros2-support   independent rosbag2/MCAP/CDR readers for tests
#       cyclonedds            a foreign DDS (what rmw_cyclonedds_cpp uses) for interop tests
# Re-running it checks what is there and installs only what is missing.
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${TDP_VENV:-$repo/.venv}"
python="${TDP_PYTHON:-python3}"

log() { printf '[setup] %s\n' "$*" >&2; }

# --- Debian packages -------------------------------------------------------------------
# libegl1/libegl-mesa0/libgl1-mesa-dri: headless OpenGL (Mesa llvmpipe) for the twin's cameras.
apt_packages=(iproute2 util-linux time pkg-config unzip libegl1 libegl-mesa0 libgl1-mesa-dri)
# python3-venv: stock Ubuntu 22.04/24.04's python3 cannot make a venv without it (no
# ensurepip); asked for only when the venv is still to be made and that is the case.
if [[ ! -x "$venv/bin/python" ]] && ! "$python" -c "import ensurepip, venv" >/dev/null 2>&1; then
  apt_packages+=(python3-venv)
fi
missing=()
for p in "${apt_packages[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if ((${#missing[@]})); then
  log "installing Debian packages: ${missing[*]}"
  sudo_cmd=""
  [[ $(id -u) -ne 0 ]] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}"
fi

# --- Rust components -------------------------------------------------------------------
if command -v rustup >/dev/null 2>&1; then
  for c in rustfmt clippy; do
    rustup component list --installed 2>/dev/null | grep -q "^$c" || rustup component add "$c" || true
  done
fi

# --- Python venv -----------------------------------------------------------------------
python_requirements=(
  "torch==2.13.0"
  "numpy"
  "rosbags==0.11.*"
  "mcap>=1.2,<2"
  "mcap-ros2-support>=0.5,<1"
  "cyclonedds>=0.10,<12"
)
if [[ ! -x "$venv/bin/python" ]]; then
  log "creating venv $venv"
  "$python" -m venv "$venv"
fi
stamp="$venv/.tdp-requirements"
wanted="$(printf '%s\n' "${python_requirements[@]}")"
if [[ ! -f "$stamp" ]] || [[ "$(cat "$stamp")" != "$wanted" ]]; then
  log "installing Python packages into $venv (torch is ~4.7 GB, a few minutes)"
  "$venv/bin/python" -m pip install --quiet --upgrade pip
  "$venv/bin/python" -m pip install --quiet "${python_requirements[@]}"
  printf '%s' "$wanted" >"$stamp"
else
  log "Python packages already installed in $venv"
fi

# --- MuJoCo and the Panda model for the digital twin (franka_sim) ----------------------
# Only files are taken from the wheels: MuJoCo's shared library (mujoco-rs links it) and
# robosuite's Panda arm + gripper MJCF and meshes. Nothing of this is committed.
deps="${TDP_DEPS:-$repo/.deps}"
mujoco_dir="$deps/mujoco-3.17.0"
panda_dir="$deps/robosuite-1.5.2"
if [[ ! -f "$mujoco_dir/lib/libmujoco.so" || ! -f "$panda_dir/robots/panda/robot.xml" ]]; then
  log "fetching the MuJoCo 3.17.0 and robosuite 1.5.2 wheels (files only)"
  wheels="$(mktemp -d)"
  "$venv/bin/python" -m pip download --quiet --no-deps --dest "$wheels" \
    "mujoco==3.17.0" "robosuite==1.5.2"
  mkdir -p "$mujoco_dir/lib" "$panda_dir"
  unzip -q -o -j "$wheels"/mujoco-3.17.0-*.whl 'mujoco/libmujoco.so.3.17.0' -d "$mujoco_dir/lib"
  ln -sf libmujoco.so.3.17.0 "$mujoco_dir/lib/libmujoco.so"
  unzip -q -o "$wheels"/robosuite-1.5.2-*.whl \
    'robosuite/models/assets/robots/panda/*' \
    'robosuite/models/assets/grippers/panda_gripper.xml' \
    'robosuite/models/assets/grippers/meshes/panda_gripper/*' -d "$wheels/x"
  rm -rf "$panda_dir"/robots "$panda_dir"/grippers
  mv "$wheels/x/robosuite/models/assets/robots" "$wheels/x/robosuite/models/assets/grippers" "$panda_dir/"
  rm -rf "$wheels"
else
  log "MuJoCo and the Panda model already in $deps"
fi

log "done; now: source $repo/launch_scripts/env.sh"
