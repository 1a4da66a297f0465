#!/usr/bin/env bash
# The test command: set up a fresh machine, build everything, run every test.
#
#   ./launch_scripts/test.sh
#
# Steps: setup.sh (idempotent) -> env.sh -> cargo fmt --check -> clippy -D warnings ->
# release build -> all tests (release) inside a private loopback-only network namespace
# (../shared/tools/netns-run), so no DDS traffic can reach a real interface -> the quick
# benchmarks against bench/baseline.json.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"

./launch_scripts/setup.sh
# shellcheck source=launch_scripts/env.sh
source launch_scripts/env.sh

netns_run="$TDP_SHARED/tools/netns-run"
if [[ ! -x "$netns_run" ]]; then
  echo "test.sh: $netns_run is missing; the shared folder must be beside the checkout (or set TDP_SHARED)" >&2
  exit 1
fi

step() { printf '\n== %s\n' "$*" >&2; }

step "cargo fmt --check"
cargo fmt --all -- --check
step "cargo clippy"
cargo clippy --workspace --all-targets --locked -- -D warnings
# Tests run against the release build, the one users deploy (and run.sh uses): the DDS
# tests stream camera-rate images between processes, and one optimised build is faster
# to make on a fresh machine than a debug build beside the release one.
step "cargo build --release"
cargo build --release --workspace --all-targets --locked
step "cargo test --release (inside netns-run)"
# --no-fail-fast: one failing test binary must not hide the others; the summary at the
# end lists every failed test (the full output stays in the log).
mkdir -p log
test_log="log/test-$(date +%Y%m%d-%H%M%S).log"
status=0
"$netns_run" cargo test --release --workspace --locked --offline --no-fail-fast "$@" 2>&1 | tee "$test_log" ||
  status=$?
if ((status != 0)); then
  step "FAILED (full output: $test_log)"
  grep -E '^test .* \.\.\. FAILED$|^error: test failed|^error: [0-9]+ targets? failed' "$test_log" >&2 ||
    echo "(no failed test named: see the log for a build or setup error)" >&2
  exit "$status"
fi
step "all tests passed"
# No performance regressions: every benchmark briefly, each figure as a ratio to its
# yardstick measured in the same run, against the committed bench/baseline.json (only the
# figures listed there are checked; README "Performance").
step "tdp bench all --quick (ratios against bench/baseline.json)"
"$netns_run" target/release/tdp bench all --quick --baseline bench/baseline.json \
  --out "log/bench-$(date +%Y%m%d-%H%M%S).json"
