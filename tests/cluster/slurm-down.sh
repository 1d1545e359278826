#!/bin/bash
# Stops what slurm-up.sh started (slurmd, slurmctld, munged) and removes its scratch state
# and the slurm.conf it wrote. Idempotent: what is not running is skipped. Run as root.
set -uo pipefail
scratch=${SLURM_SCRATCH:-/tmp/shearcell-slurm}

stop_pidfile() {  # $1 pid file, $2 name
  [ -s "$1" ] || return 0
  local pid; pid=$(cat "$1")
  if kill -0 "$pid" 2>/dev/null; then
    kill -TERM "$pid"
    for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -0 "$pid" 2>/dev/null && { echo "slurm-down.sh: $2 (pid $pid) ignores SIGTERM; SIGKILL"; kill -KILL "$pid"; }
  fi
  rm -f "$1"
}
stop_pidfile "$scratch/run/slurmd.pid" slurmd
stop_pidfile "$scratch/run/slurmctld.pid" slurmctld
stop_pidfile /run/munge/munged.pid munged
if grep -qs 'Written by tests/cluster/slurm-up.sh' /etc/slurm/slurm.conf; then rm -f /etc/slurm/slurm.conf; fi
rm -rf "$scratch"
echo "slurm-down.sh: stopped, $scratch removed"
