#!/bin/bash
# The throughput of a headless sweep on the localhost Slurm cluster (issue 15): N short
# standard runs (examples/standard.json, seeds 1..N, run.shear_strain STRAIN) as one Slurm job
# array on this node, against the same N tasks run one after another here, in the same
# invocation, REPEATS times alternating which goes first. The issue wants the array in at
# most 0.6 of the sequential time on the 2-CPU node. Needs root and the cluster
# (tests/cluster/slurm-up.sh; started here when it is down, and stopped after).
# Each line also gives the CPU share each run got (its cpu_seconds over its wall_seconds, from
# summary.json): on a node shared with other work two runs at once get less than one alone.
# NICE=-10 runs both modes at that nice value (slurmd reniced: its tasks inherit it) so that
# other work on a shared machine takes less from them.
#   bench/slurm_array.sh [BUILD_DIR]     env: RUNS (8), STRAIN (2), REPEATS (1), NICE, OUT
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
build=${1:-$repo/build}
cli=$build/client/shearcell
runs=${RUNS:-8}
strain=${STRAIN:-2}
repeats=${REPEATS:-1}
out=${OUT:-$build/bench/slurm_array}
[ -x "$cli" ] || { echo "no $cli: build first (make tools)" >&2; exit 1; }

started_cluster=
if ! sinfo -h -N -o '%N %t' 2>/dev/null | grep -q '^localhost idle'; then
  "$repo/tests/cluster/slurm-up.sh"
  started_cluster=1
fi
cleanup() { [ -z "$started_cluster" ] || "$repo/tests/cluster/slurm-down.sh"; }
trap cleanup EXIT

rm -rf "$out"; mkdir -p "$out"
seeds=$(seq -s, 1 "$runs")
cat > "$out/sweep.json" <<JSON
{"name": "slurm-bench", "base": "$repo/examples/standard.json",
 "set": {"run.shear_strain": $strain},
 "grid": {"seed": [$seeds]}}
JSON
now() { date +%s.%N; }
nice_cmd=()
if [ -n "${NICE:-}" ]; then
  nice_cmd=(nice -n "$NICE")
  renice -n "$NICE" -p "$(cat "${SLURM_SCRATCH:-/tmp/shearcell-slurm}/run/slurmd.pid")" >/dev/null
fi
# "CPU share per run": the mean of cpu_seconds / wall_seconds over the runs under $1.
share() {
  /usr/bin/python3 -c 'import glob, json, sys
s = [json.load(open(f)) for f in glob.glob(sys.argv[1] + "/points/*/summary.json")]
print("%.2f" % (sum(x["cpu_seconds"] / x["wall_seconds"] for x in s) / len(s)))' "$1"
}

array() {  # $1 directory
  local t0 job; t0=$(now)
  job=$("$cli" sweep "$out/sweep.json" --emit-slurm-array "$1" --submit 2>/dev/null)
  while [ -n "$(squeue -h -j "$job" -o %i 2>/dev/null)" ]; do sleep 0.2; done
  local done_tasks
  done_tasks=$(scontrol -o show job "$job" | grep -c 'JobState=COMPLETED .*ExitCode=0:0')
  [ "$done_tasks" -eq "$runs" ] || { echo "array job $job: $done_tasks of $runs COMPLETED" >&2; exit 1; }
  echo "$(now) - $t0" | bc
}
sequential() {  # $1 directory
  local t0; t0=$(now)
  "$cli" sweep "$out/sweep.json" --emit-slurm-array "$1" >/dev/null 2>&1
  for k in $(seq 0 $((runs - 1))); do
    SLURM_ARRAY_TASK_ID=$k "${nice_cmd[@]}" bash "$1/sweep.sbatch" >/dev/null 2>&1
  done
  echo "$(now) - $t0" | bc
}

echo "cpu:$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2-) x $(nproc); $runs runs of the standard scene to strain $strain; load average $(cut -d' ' -f1-3 /proc/loadavg)${NICE:+; nice $NICE}"
for r in $(seq 1 "$repeats"); do
  if [ $((r % 2)) -eq 1 ]; then
    s=$(sequential "$out/seq-$r"); a=$(array "$out/array-$r")
  else
    a=$(array "$out/array-$r"); s=$(sequential "$out/seq-$r")
  fi
  "$cli" sweep "$out/sweep.json" --collect "$out/array-$r" >/dev/null 2>&1 || { echo "collect array-$r failed" >&2; exit 1; }
  "$cli" sweep "$out/sweep.json" --collect "$out/seq-$r" >/dev/null 2>&1 || { echo "collect seq-$r failed" >&2; exit 1; }
  same=$(cmp -s "$out/array-$r/results.csv" "$out/seq-$r/results.csv" && echo same || echo DIFFERENT)
  printf 'repeat %d: sequential %.1f s, Slurm array %.1f s, ratio %.3f (tables %s); CPU share per run: sequential %s, array %s\n' \
    "$r" "$s" "$a" "$(echo "$a / $s" | bc -l)" "$same" "$(share "$out/seq-$r")" "$(share "$out/array-$r")"
done
