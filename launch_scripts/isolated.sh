#!/usr/bin/env bash
# Runs a command in a private network namespace with only loopback, so DDS discovery and
# data never reach a real interface: the twin publishes the real drivers' topic names,
# and a demo must never reach a robot's network.
#
#   ./launch_scripts/isolated.sh COMMAND [ARGS...]
#
# As root: `unshare --net`. Otherwise: a user namespace (`unshare --map-root-user
# --net`), where the kernel allows unprivileged ones. When neither works it stops with
# the reason; it never falls back to the real network. Already isolated (TDP_NETNS=1):
# the command just runs.
set -euo pipefail
if [[ "${TDP_NETNS:-}" == 1 ]]; then exec "$@"; fi
if [[ $# -eq 0 ]]; then
  echo "usage: isolated.sh COMMAND [ARGS...]" >&2
  exit 2
fi
command -v unshare >/dev/null || {
  echo "isolated.sh: 'unshare' is missing (Debian: apt-get install util-linux)" >&2
  exit 1
}
command -v ip >/dev/null || {
  echo "isolated.sh: 'ip' is missing (Debian: apt-get install iproute2)" >&2
  exit 1
}
flags=(--net --fork)
[[ $(id -u) -eq 0 ]] || flags=(--map-root-user "${flags[@]}")
if ! err=$(unshare "${flags[@]}" -- true 2>&1); then
  echo "isolated.sh: cannot create a private network namespace ($err)." >&2
  echo "  Run as root, or allow unprivileged user namespaces" >&2
  echo "  (sysctl kernel.unprivileged_userns_clone=1, or on Ubuntu 24.04" >&2
  echo "  kernel.apparmor_restrict_unprivileged_userns=0). Nothing was started." >&2
  exit 1
fi
# Loopback up and multicast-capable: RustDDS discovers over unicast, Cyclone DDS over
# multicast; both stay on lo.
exec unshare "${flags[@]}" -- bash -c '
  ip link set lo up
  ip link set lo multicast on 2>/dev/null || true
  ip route add 224.0.0.0/4 dev lo 2>/dev/null || true
  export TDP_NETNS=1
  exec "$@"' isolated.sh "$@"
