#!/usr/bin/env bash
# fuzz/run.sh DIR TARGET [libFuzzer flags]: runs DIR/fuzz_TARGET (DIR: the fuzz build, with
# the seeds of fuzz/seeds.py) on its corpus, then prints what it did. Exit status 0 only when
# libFuzzer found nothing; a failing input is kept as DIR/crashes/TARGET/crash-<sha1> (or
# leak-, timeout-, oom-) and the log as DIR/logs/TARGET.log.
set -uo pipefail
dir=$1 target=$2
shift 2
mkdir -p "$dir/crashes/$target" "$dir/logs" "$dir/corpus/$target"
log=$dir/logs/$target.log
# Cheaper ASan bookkeeping per allocation (the readers allocate a lot): shorter malloc stacks,
# no fill of new blocks, a smaller quarantine. Detection stays; reports are less detailed.
export ASAN_OPTIONS=${ASAN_OPTIONS:-malloc_context_size=4:max_malloc_fill_size=0:quarantine_size_mb=16}
start=$(date +%s%N)
"$dir/fuzz_$target" "$dir/corpus/$target" "$dir/seeds/$target" -dict="$dir/shearcell.dict" \
  -artifact_prefix="$dir/crashes/$target/" -print_final_stats=1 -timeout=10 "$@" >"$log" 2>&1
status=$?
seconds=$(awk -v ns=$(($(date +%s%N) - start)) 'BEGIN { print ns / 1e9 }')
runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -n 1)
known=$(grep -c '^known defect' "$log")
files=$(find "$dir/corpus/$target" -type f | wc -l)
# One write per run, so that targets run side by side do not mix their lines.
report=$(
  printf '%-14s %10s inputs %7s exec/s %6.1f s  corpus %5d files' \
    "$target" "${runs:-?}" "${rate:-?}" "$seconds" "$files"
  [ "$known" -gt 0 ] && printf '  (known defect reported: %s)' \
    "$(grep '^known defect' "$log" | tail -n 1 | sed 's/:.*//')"
  echo
  if [ "$status" -ne 0 ]; then
    echo "$target FAILED (exit $status); its log: $log"
    grep -E 'INVARIANT BROKEN|ERROR: (AddressSanitizer|libFuzzer)|runtime error' "$log" | head -n 5
    find "$dir/crashes/$target" -type f | sed 's|^|  input kept: |'
  fi
)
echo "$report"
exit "$status"
