#!/bin/bash
# A headless sweep on the localhost Slurm cluster (fixture.sh up): `sweep --emit-slurm-array
# --submit` of four tiny points, sbatch's array waited for with squeue, every task COMPLETED
# with exit 0 (scontrol: no accounting here, so no sacct), `sweep --collect` tabulates them all
# SUCCEEDED, and the tables are byte for byte those of the same tasks run here one after
# another without Slurm. Exit 77 (SKIPPED) where there is no cluster to use.
#   test_slurm_array.sh SHEARCELL_BINARY SCRATCH_DIR
set -euo pipefail
cli=$1
dir=$2
timeout=${SLURM_TEST_TIMEOUT:-120}

if [ "$(id -u)" -ne 0 ]; then echo "SKIPPED: not root: no localhost Slurm cluster"; exit 77; fi
if ! command -v sbatch >/dev/null; then echo "SKIPPED: Slurm is not installed"; exit 77; fi
if ! sinfo -h -N -o '%N %t' 2>/dev/null | grep -Eq '^localhost (idle|mix|alloc)'; then
  if [ "${CI:-}" = true ]; then echo "FAIL: CI, but the Slurm cluster is not up (fixture.sh up)"; exit 1; fi
  echo "SKIPPED: the localhost Slurm cluster is not up (tests/cluster/slurm-up.sh)"; exit 77
fi
fail() { echo "FAIL: $*"; exit 1; }

rm -rf "$dir"; mkdir -p "$dir"
cat > "$dir/sweep.json" <<JSON
{"name": "slurm-test",
 "base": {"grains": {"count": 100}, "cell": {"length": 10}, "preparation": {"window": 1},
          "run": {"shear_strain": 0.5, "sample_every_strain": 0.05}},
 "grid": {"control.inertial_number": [0.05, 0.1, 0.2, 0.4]}}
JSON

start=$(date +%s.%N)
emitted=$("$cli" sweep "$dir/sweep.json" --emit-slurm-array "$dir/array" --submit -o json) ||
  fail "emit --submit: $emitted"
job=$(printf '%s' "$emitted" | sed -n 's/.*"job_id": *"\([0-9]*\)".*/\1/p')
[ -n "$job" ] || fail "no job id in: $emitted"
echo "submitted array job $job"
deadline=$(( $(date +%s) + timeout ))
while [ -n "$(squeue -h -j "$job" -o %i 2>/dev/null)" ]; do
  if [ "$(date +%s)" -ge "$deadline" ]; then
    squeue -j "$job" || true; scancel "$job" || true
    fail "job $job not done after $timeout s"
  fi
  sleep 0.5
done
end=$(date +%s.%N)
printf 'array job %s done in %.1f s\n' "$job" "$(echo "$end - $start" | bc)"

# One line per task: JobState and ExitCode (kept by slurmctld for MinJobAge = 300 s).
states=$(scontrol -o show job "$job" | grep -o 'ArrayTaskId=[0-9]* .*' |
         sed -E 's/ArrayTaskId=([0-9]+) .*JobState=([A-Z_]+) .*ExitCode=([0-9:]+) .*/\1 \2 \3/' | sort -n)
echo "$states"
[ "$(printf '%s\n' "$states" | grep -c ' COMPLETED 0:0$')" -eq 4 ] ||
  { for f in "$dir"/array/logs/*; do echo "--- $f"; cat "$f"; done; fail "not all 4 tasks COMPLETED with exit 0"; }
[ "$(ls "$dir"/array/logs | wc -l)" -eq 4 ] || fail "expected 4 task logs in $dir/array/logs"

collected=$("$cli" sweep "$dir/sweep.json" --collect "$dir/array" 2>&1) || fail "collect: $collected"
[ "$(grep -c ',SUCCEEDED,' "$dir/array/results.csv")" -eq 4 ] || fail "not 4 SUCCEEDED rows: $(cat "$dir/array/results.csv")"
grep -q 'mu_min = ' "$dir/array/results.md" || fail "no fit in results.md"

# The same tasks here, one after another, without Slurm: the same tables.
mkdir -p "$dir/local"
sed "s|$dir/array|$dir/local|g" "$dir/array/sweep.sbatch" > "$dir/local/sweep.sbatch"
for k in 0 1 2 3; do
  SLURM_ARRAY_TASK_ID=$k bash "$dir/local/sweep.sbatch" >/dev/null 2>&1 || fail "local task $k"
done
"$cli" sweep "$dir/sweep.json" --collect "$dir/local" >/dev/null 2>&1 || fail "local collect"
cmp "$dir/array/results.csv" "$dir/local/results.csv" || fail "results.csv differ: Slurm vs local"
cmp "$dir/array/results.md" "$dir/local/results.md" || fail "results.md differ: Slurm vs local"
echo "PASS: 4 tasks COMPLETED, collected, the same tables as run locally"
rm -rf "$dir"
