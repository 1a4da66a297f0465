#!/usr/bin/env bash
# The paper's experiments in the twin, on the CPU recipe (config/tdp_cpu.yaml): per task,
# record demos, train TDP and plain DP on the same data and compute, and evaluate both on
# the same held-out seeds. Every step resumes: a recording, run or evaluation that is
# already complete is kept, an interrupted training or evaluation continues where it stopped.
#
#   ./launch_scripts/experiments.sh [EXPERIMENT...]
#
# EXPERIMENT (default: dp-vs-tdp):
#   dp-vs-tdp     TASKS (default stack1): DP beside TDP with oracle trajectories
#   perturbed     TDP on stack1/stack2 with 1 and 2 cells of waypoint error (not a VLM)
#   noise         stack1 DP and TDP under camera noise sigma 0.08, 0.16, 0.32, 0.64
#   variations    stack1 DP and TDP under table colour, block colour, small/large blocks
#   recovery      stack1 DP and TDP trained on recovery demos (tdp sim record --detour-m
#                 DETOUR_M, default 0.06, half the sub-tasks), the dp-vs-tdp seeds
#   grasp-offset  stack1 DP and TDP trained on off-centre grasp demos (tdp sim record
#                 --grasp-offset-m GRASP_OFFSET_M, default 0.015), and the same with the
#                 wrist camera behind a finger and between the fingers (each run
#                 evaluated with its demos' mount), the dp-vs-tdp seeds
#   distractors   TASKS (default stack1): DP and TDP trained and evaluated on scenes with
#                 two distractor blocks and block colours drawn at random (RLBench's
#                 stacking scenes: the image alone does not say which block to pick),
#                 off-centre grasp demos (GRASP_OFFSET_M)
#   steps-curve   stack1 DP and TDP on the grasp-offset demos (wrist camera between the
#                 fingers), each training keeping its EMA network SNAPSHOTS (default 4)
#                 times along its STEPS (train.snapshot_every_steps); every snapshot
#                 evaluated on the dp-vs-tdp seeds: success against training steps from
#                 one training per variant (absolute rates, TDP beside DP); and per
#                 variant the snapshot `tdp eval select` takes on VAL_EPISODES (20)
#                 validation seeds from VAL_SEED (200000), with its test result
#                 (stack1-selected.md)
#
# Environment: TASKS, DEMOS (40), STEPS (training steps, 4000), EPISODES (evaluation
# episodes per run, 50), WRIST_MOUNT (between_fingers; behind_finger for the tables from
# before session 17), OUT (runs/experiments). Demos go to OUT/data/<task>_<DEMOS>..., runs
# to OUT/runs/<demos folder>[_<STEPS>steps]_<variant> (so another DEMOS or STEPS is a new
# run, never a resumed one), results to OUT/eval/<DEMOS>demos[_<STEPS>steps]/<experiment>/
# results.md; noise and variations also draw the robustness curve (Pick relative to clean,
# TDP beside DP: `tdp eval compare`) into that folder's robustness.png and .md.
# Wall time on a 2-core CPU: ~2 min recording, ~45 min per training, ~4 s of wall time
# per sim second evaluated (see README "Results" for the measured numbers).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

./launch_scripts/setup.sh
# shellcheck source=launch_scripts/env.sh
source launch_scripts/env.sh
cargo build --release --locked --workspace --bins

tasks="${TASKS:-stack1}"
demos="${DEMOS:-40}"
steps="${STEPS:-4000}"
episodes="${EPISODES:-50}"
out="${OUT:-runs/experiments}"
# The default length names nothing, so runs trained before STEPS was named keep theirs.
steps_tag=""
[[ "$steps" == 4000 ]] || steps_tag="_${steps}steps"
evals="$out/eval/${demos}demos$steps_tag"
# The twin's default; behind_finger reproduces the tables from before session 17.
wrist_mount="${WRIST_MOUNT:-between_fingers}"
config=config/tdp_cpu.yaml
tdp="$repo/target/release/tdp"
# The twin publishes the real drivers' topic names: evaluations run in a private
# loopback-only network namespace (isolated.sh stops with the reason if it cannot make one).
netns="$repo/launch_scripts/isolated.sh"
[[ -x "$TDP_SHARED/tools/netns-run" ]] && netns="$TDP_SHARED/tools/netns-run"

log() { printf '\n== %s\n' "$*" >&2; }

# The demos of TASK (seeds 0..DEMOS-1), recorded once; SUFFIX and the rest go to
# `tdp sim record` (e.g. _detour --detour-m 0.06), with the wrist camera at WRIST_MOUNT
# unless they name a --wrist-mount. Runs keep their demos' mount and `tdp eval` uses it.
data_of() {
  local task="$1" data="$out/data/$1_$demos${2:-}" mount="$wrist_mount" recorded
  shift $(($# < 2 ? $# : 2))
  local rest=()
  while (($#)); do
    if [[ "$1" == --wrist-mount && $# -ge 2 ]]; then
      mount="$2"
      shift 2
    else
      rest+=("$1")
      shift
    fi
  done
  if [[ ! -f "$data/summary.yaml" ]]; then
    log "recording $demos $task demos into $data (wrist camera $mount)"
    "$tdp" sim record --task "$task" --episodes "$demos" --seed 0 --out "$data" \
      --wrist-mount "$mount" "${rest[@]}" >&2
  fi
  # Summaries from before session 17 name no mount: theirs was behind_finger.
  recorded="$(sed -n 's/^wrist_mount: //p' "$data/summary.yaml")"
  if [[ "${recorded:-behind_finger}" != "$mount" ]]; then
    echo "experiments.sh: $data was recorded with the wrist camera ${recorded:-behind_finger}, not $mount: delete it, or set WRIST_MOUNT=${recorded:-behind_finger}" >&2
    exit 2
  fi
  echo "$data"
}

# A trained run of VARIANT on TASK (resumed if interrupted), on the demos of
# `data_of TASK SUFFIX ARGS...`; RUN_CONFIG and RUN_TAG (set for one call) train with
# another config into a run named apart.
run_of() {
  local task="$1" variant="$2" data run cfg="${RUN_CONFIG:-$config}"
  shift 2
  data="$(data_of "$task" "$@")"
  run="$out/runs/$(basename "$data")${steps_tag}${RUN_TAG:-}_$variant"
  log "training $variant on $task ($steps steps, $cfg) into $run"
  "$tdp" train --config "$cfg" --variant "$variant" --data "$data" --out "$run" --steps "$steps" >&2
  echo "$run"
}

eval_of() {
  local name="$1"
  shift
  if [[ -f "$evals/$name/results.json" ]]; then
    log "kept $evals/$name (results.json exists; delete it to evaluate again)"
    return
  fi
  log "evaluating $name"
  # --resume: an interrupted evaluation goes on where it stopped (same protocol only).
  "$netns" "$tdp" eval --episodes "$episodes" --out "$evals/$name" --resume "$@"
}

# Pick success relative to the first condition, TDP beside DP, on the seeds all share:
# EVALS/NAME/robustness.md and .png.
robustness_curve() {
  local name="$1" tdp_run="$2" dp_run="$3"
  shift 3
  "$tdp" eval compare --metric "Pick 1st" --name "$(basename "$tdp_run")=TDP" --name "$(basename "$dp_run")=DP" \
    --plot "$evals/$name/robustness.png" "$@" | tee "$evals/$name/robustness.md"
}

for experiment in "${@:-dp-vs-tdp}"; do
  case "$experiment" in
    dp-vs-tdp)
      for task in $tasks; do
        eval_of "dp-vs-tdp/$task" --task "$task" --run "$(run_of "$task" tdp)" --run "$(run_of "$task" dp)"
      done
      ;;
    perturbed)
      for task in stack1 stack2; do
        run="$(run_of "$task" tdp)"
        for cells in 1 2; do
          eval_of "perturbed/$task-$cells" --task "$task" --run "$run" --planner perturbed --perturb-cells "$cells"
        done
      done
      ;;
    noise)
      tdp_run="$(run_of stack1 tdp)" dp_run="$(run_of stack1 dp)"
      eval_of "dp-vs-tdp/stack1" --task stack1 --run "$tdp_run" --run "$dp_run"
      curve=("clean=$evals/dp-vs-tdp/stack1")
      for sigma in 0.08 0.16 0.32 0.64; do
        eval_of "noise/stack1-$sigma" --task stack1 --run "$tdp_run" --run "$dp_run" --noise "$sigma"
        curve+=("sigma $sigma=$evals/noise/stack1-$sigma")
      done
      robustness_curve noise "$tdp_run" "$dp_run" "${curve[@]}"
      ;;
    variations)
      tdp_run="$(run_of stack1 tdp)" dp_run="$(run_of stack1 dp)"
      eval_of "dp-vs-tdp/stack1" --task stack1 --run "$tdp_run" --run "$dp_run"
      curve=("none=$evals/dp-vs-tdp/stack1")
      for v in table-colour block-colour small-blocks large-blocks; do
        eval_of "variations/stack1-$v" --task stack1 --run "$tdp_run" --run "$dp_run" --variation "$v"
        curve+=("$v=$evals/variations/stack1-$v")
      done
      robustness_curve variations "$tdp_run" "$dp_run" "${curve[@]}"
      ;;
    recovery)
      detour=(_detour --detour-m "${DETOUR_M:-0.06}" --detour-probability 0.5)
      eval_of "recovery/stack1" --task stack1 --run "$(run_of stack1 tdp "${detour[@]}")" --run "$(run_of stack1 dp "${detour[@]}")"
      ;;
    grasp-offset)
      offset=(_go --grasp-offset-m "${GRASP_OFFSET_M:-0.015}" --wrist-mount behind_finger)
      eval_of "grasp-offset/stack1" --task stack1 --run "$(run_of stack1 tdp "${offset[@]}")" --run "$(run_of stack1 dp "${offset[@]}")"
      between=(_go_between --grasp-offset-m "${GRASP_OFFSET_M:-0.015}" --wrist-mount between_fingers)
      eval_of "grasp-offset/stack1-between" --task stack1 \
        --run "$(run_of stack1 tdp "${between[@]}")" --run "$(run_of stack1 dp "${between[@]}")"
      ;;
    distractors)
      scenes=(--variation block-colour --variation distractors)
      demos_args=(_distract --grasp-offset-m "${GRASP_OFFSET_M:-0.015}" "${scenes[@]}")
      for task in $tasks; do
        eval_of "distractors/$task" --task "$task" "${scenes[@]}" \
          --run "$(run_of "$task" tdp "${demos_args[@]}")" --run "$(run_of "$task" dp "${demos_args[@]}")"
      done
      ;;
    steps-curve)
      every=$((steps / ${SNAPSHOTS:-4}))
      snap_config="$out/tdp_cpu_snapshot_every_$every.yaml"
      mkdir -p "$out"
      sed "s/^  snapshot_every_steps: .*/  snapshot_every_steps: $every/" "$config" >"$snap_config"
      between=(_go_between --grasp-offset-m "${GRASP_OFFSET_M:-0.015}" --wrist-mount between_fingers)
      curve=() names=()
      selected="$evals/steps-curve/stack1-selected.md"
      mkdir -p "$(dirname "$selected")"
      : >"$selected"
      for variant in tdp dp; do
        run="$(RUN_CONFIG="$snap_config" RUN_TAG=_snapshots run_of stack1 "$variant" "${between[@]}")"
        for snap in "$run"/snapshots/step_*; do
          step="$(basename "$snap")"
          eval_of "steps-curve/stack1-$variant-$step" --task stack1 --run "$snap"
          # A label given twice holds both variants' evaluations of that step.
          curve+=("$((10#${step#step_})) steps=$evals/steps-curve/stack1-$variant-$step")
          names+=(--name "$(basename "$run")_$step=${variant^^}")
        done
        # The checkpoint a user would deploy without peeking at the test seeds: the
        # snapshot that completes most often on validation seeds, and its test result.
        validation="$evals/steps-curve/stack1-$variant-validation"
        if [[ ! -f "$validation/results.json" ]]; then
          "$netns" "$tdp" eval --task stack1 --run "$run"/snapshots/step_* --seed "${VAL_SEED:-200000}" \
            --episodes "${VAL_EPISODES:-20}" --resume --out "$validation"
        fi
        best="$("$tdp" eval select "$validation" 2>>"$selected")"
        step="${best##*_step_}"
        printf '\n%s selected on validation seeds: %s; on the test seeds: %s\n\n' "${variant^^}" "$best" \
          "$(grep -m1 "^| $best |" "$evals/steps-curve/stack1-$variant-step_$step/results.md")" >>"$selected"
      done
      cat "$selected"
      for metric in "Pick 1st" Complete; do
        "$tdp" eval compare --metric "$metric" --absolute "${names[@]}" \
          --plot "$evals/steps-curve/stack1-${metric// /_}.png" "${curve[@]}" |
          tee "$evals/steps-curve/stack1-${metric// /_}.md"
      done
      ;;
    *)
      echo "experiments.sh: unknown experiment '$experiment' (dp-vs-tdp, perturbed, noise, variations, recovery, grasp-offset, distractors, steps-curve)" >&2
      exit 2
      ;;
  esac
done
log "done: results under $evals/"
