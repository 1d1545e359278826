#!/bin/bash
# The ctest fixture of the cluster tests (tests/cluster/CMakeLists.txt): `fixture.sh up` brings
# the localhost Slurm cluster up for them, `fixture.sh down` stops it after, also when they
# failed. Where the cluster cannot be had it says why and exits 77 (ctest: SKIPPED), and so do
# the tests: not root, or Slurm not installed outside CI (CI=true installs it; slurm-up.sh as
# root does too). A cluster that was up before is left up by `down`.
set -uo pipefail
here=$(cd "$(dirname "$0")" && pwd)
scratch=${SLURM_SCRATCH:-/tmp/shearcell-slurm}
marker=/tmp/shearcell-slurm-started-by-ctest

skip_reason() {
  if [ "$(id -u)" -ne 0 ]; then echo "not root (slurm-up.sh starts munged, slurmctld, slurmd)"; return; fi
  if [ "${CI:-}" != true ] && ! command -v slurmctld >/dev/null; then
    echo "Slurm is not installed (CI=true installs it; or run tests/cluster/slurm-up.sh as root)"
    return
  fi
}

case "${1:-}" in
  up)
    reason=$(skip_reason)
    if [ -n "$reason" ]; then echo "SKIPPED: the Slurm cluster tests: $reason"; exit 77; fi
    if sinfo -h -N -o '%N %t' 2>/dev/null | grep -q '^localhost idle'; then
      echo "the Slurm cluster is already up: used, and left up after"
      exit 0
    fi
    touch "$marker"  # before: a half-started cluster is stopped by `down` too
    "$here/slurm-up.sh" || exit 1
    ;;
  down)
    if [ -f "$marker" ]; then
      rm -f "$marker"
      "$here/slurm-down.sh"
    else
      echo "no cluster started by the fixture: nothing to stop"
    fi
    ;;
  *) echo "usage: fixture.sh up|down" >&2; exit 2 ;;
esac
