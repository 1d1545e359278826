#!/bin/bash
# A one-node Slurm cluster on localhost for the cluster tests (issue 15): installs munge,
# slurmctld, slurmd and slurm-client from Debian when missing, writes a slurm.conf for this
# machine (its CPUs, its memory less a margin, no accounting), starts munge, slurmctld and
# slurmd with pid files under a scratch dir, and waits until sinfo shows the node idle.
# Run as root. Idempotent: a cluster already up (node idle) is left as it is.
#   SLURM_SCRATCH  scratch dir for the config, state, spool, logs and pids (/tmp/shearcell-slurm)
#   SLURM_UP_TIMEOUT  seconds to wait for the node to be idle (120)
set -euo pipefail

scratch=${SLURM_SCRATCH:-/tmp/shearcell-slurm}
timeout=${SLURM_UP_TIMEOUT:-120}
start=$(date +%s.%N)

if [ "$(id -u)" -ne 0 ]; then
  echo "slurm-up.sh: run as root (it installs packages and starts daemons as SlurmUser=root)" >&2
  exit 1
fi

missing=""
for p in munge slurmctld slurmd slurm-client; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  echo "slurm-up.sh: installing$missing"
  # Another apt may hold the lock (a shared machine): wait for it rather than fail.
  env DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=600 install -y -q \
    --no-install-recommends $missing || {
    env DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=600 update -q &&
      env DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=600 install -y -q \
        --no-install-recommends $missing
  }
fi
installed=$(date +%s.%N)

# Slurm reads /etc/slurm/slurm.conf unless SLURM_CONF says otherwise; the clients run by the
# tests (sbatch, squeue, sinfo) must find it too, so it goes to the default place as well.
conf=/etc/slurm/slurm.conf
mkdir -p /etc/slurm "$scratch"/{state,spool,log,run}

if sinfo -h -N -o '%N %t' 2>/dev/null | grep -q '^localhost idle'; then
  echo "slurm-up.sh: already up (node localhost idle)"
  exit 0
fi

cpus=$(nproc)
mem_kb=$(awk '/^MemTotal:/ {print $2}' /proc/meminfo)
# RealMemory in MB, less 10% (at least 512 MB) so that slurmd, which sees less than MemTotal,
# does not drain the node for "Low RealMemory".
mem_mb=$((mem_kb / 1024))
margin=$((mem_mb / 10 > 512 ? mem_mb / 10 : 512))
real_mb=$((mem_mb - margin > 256 ? mem_mb - margin : 256))

cat > "$conf" <<CONF
# Written by tests/cluster/slurm-up.sh: one node, localhost, no accounting.
ClusterName=shearcell
SlurmctldHost=localhost
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$scratch/state
SlurmdSpoolDir=$scratch/spool
SlurmctldPidFile=$scratch/run/slurmctld.pid
SlurmdPidFile=$scratch/run/slurmd.pid
SlurmctldLogFile=$scratch/log/slurmctld.log
SlurmdLogFile=$scratch/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
# CR_CPU: each CPU takes a job; with CR_Core a job holds a whole core, so on a machine of one
# core with two threads (a common 2-vCPU VM) a single job would hold the whole node.
SelectTypeParameters=CR_CPU
ReturnToService=2
SchedulerType=sched/backfill
# Start a batch job at once, not after the default batch_sched_delay of up to 3 s: an 8-task
# array of 2 s tasks took 13.9 s instead of 10.4 s on this 2-CPU node (bench/slurm_array.sh).
SchedulerParameters=batch_sched_delay=0,sched_min_interval=0
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MpiDefault=none
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
MinJobAge=300
KillWait=10
Waittime=0
NodeName=localhost CPUs=$cpus RealMemory=$real_mb State=UNKNOWN
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP
CONF

# munge: a key if none, then the daemon (its own pid file under /run/munge).
if [ ! -s /etc/munge/munge.key ]; then
  if command -v mungekey >/dev/null; then mungekey --create --force >/dev/null
  else dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none; fi
  chown munge:munge /etc/munge/munge.key 2>/dev/null || true
  chmod 400 /etc/munge/munge.key
fi
mkdir -p /run/munge /var/log/munge /var/lib/munge
chown munge:munge /run/munge /var/log/munge /var/lib/munge 2>/dev/null || true
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
  if id munge >/dev/null 2>&1; then
    runuser -u munge -- /usr/sbin/munged --force
  else
    /usr/sbin/munged --force
  fi
  for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.1; done
fi
munge -n | unmunge >/dev/null || { echo "slurm-up.sh: munged does not answer" >&2; exit 1; }

pid_alive() { [ -s "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }
# -c: a clean start, no jobs from an earlier cluster in the state dir.
pid_alive "$scratch/run/slurmctld.pid" || /usr/sbin/slurmctld -c -f "$conf"
pid_alive "$scratch/run/slurmd.pid" || /usr/sbin/slurmd -f "$conf"

deadline=$(( $(date +%s) + timeout ))
until sinfo -h -N -o '%N %t' 2>/dev/null | grep -q '^localhost idle'; do
  if [ "$(date +%s)" -ge "$deadline" ]; then
    echo "slurm-up.sh: node localhost not idle after ${timeout} s; sinfo says:" >&2
    sinfo -N -l >&2 || true
    for f in "$scratch"/log/slurmctld.log "$scratch"/log/slurmd.log; do
      echo "--- last lines of $f" >&2; tail -n 30 "$f" >&2 2>/dev/null || true
    done
    exit 1
  fi
  sleep 0.5
done
end=$(date +%s.%N)
printf 'slurm-up.sh: node localhost idle (%s CPUs, RealMemory %s MB); install %.1f s, start %.1f s\n' \
  "$cpus" "$real_mb" "$(echo "$installed - $start" | bc)" "$(echo "$end - $installed" | bc)"
