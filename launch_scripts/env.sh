# Source this (like ROS's setup.bash) to get the environment VLM-TDP builds and runs in:
#
#   source launch_scripts/env.sh
#
# Sets the venv from launch_scripts/setup.sh first on PATH (torch-sys asks its python
# where libtorch is), LIBTORCH_USE_PYTORCH=1, libtorch on LD_LIBRARY_PATH, and the paths
# the tests use (TDP_ROOT, TDP_PYTHON, TDP_SHARED).

_tdp_here="${BASH_SOURCE[0]:-$0}"
TDP_ROOT="$(cd "$(dirname "$_tdp_here")/.." && pwd)"
export TDP_ROOT
export TDP_VENV="${TDP_VENV:-$TDP_ROOT/.venv}"
export TDP_PYTHON="$TDP_VENV/bin/python"
export TDP_SHARED="${TDP_SHARED:-$TDP_ROOT/../shared}"

if [[ ! -x "$TDP_PYTHON" ]]; then
  echo "env.sh: no venv at $TDP_VENV; run launch_scripts/setup.sh first" >&2
else
  case ":$PATH:" in
    *":$TDP_VENV/bin:"*) ;;
    *) export PATH="$TDP_VENV/bin:$PATH" ;;
  esac
  export LIBTORCH_USE_PYTORCH=1
  for _tdp_torch in "$TDP_VENV"/lib/python3*/site-packages/torch/lib; do
    if [[ -d "$_tdp_torch" ]]; then
      # Baked into our binaries as an rpath (nodes/rpath_build.rs).
      export TDP_TORCH_LIB_DIR="$_tdp_torch"
      case ":${LD_LIBRARY_PATH:-}:" in
        *":$_tdp_torch:"*) ;;
        *) export LD_LIBRARY_PATH="$_tdp_torch${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;;
      esac
    fi
  done
  unset _tdp_torch
fi
# The twin: MuJoCo's library (mujoco-rs links it from here; binaries get an rpath to it)
# and the Panda model files, both extracted by setup.sh.
export TDP_DEPS="${TDP_DEPS:-$TDP_ROOT/.deps}"
export MUJOCO_DYNAMIC_LINK_DIR="$TDP_DEPS/mujoco-3.17.0/lib"
case ":${LD_LIBRARY_PATH:-}:" in
  *":$MUJOCO_DYNAMIC_LINK_DIR:"*) ;;
  *) export LD_LIBRARY_PATH="$MUJOCO_DYNAMIC_LINK_DIR${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;;
esac
export TDP_PANDA_MODEL_DIR="${TDP_PANDA_MODEL_DIR:-$TDP_DEPS/robosuite-1.5.2}"
# OpenMP threads sleep instead of spinning while they wait: with 2 libtorch threads on a
# busy 2-core machine, spinning threads starve each other (training ran 30x slower).
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
# Headless rendering through EGL (Mesa's llvmpipe when there is no GPU).
export MUJOCO_GL="${MUJOCO_GL:-egl}"
unset _tdp_here
