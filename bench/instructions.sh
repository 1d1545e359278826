#!/bin/bash
# Instructions, data references and cache misses per particle-step of the standard scene's
# sheared packing, counted by valgrind's callgrind over the stepped loop only
# (bench/step_instructions.cc): a measure of the step's cost that does not move with the
# machine's load, for docs/performance.md's table per change.
#
#   bench/instructions.sh [--build DIR] [--march x86-64-v3] [--json FILE]
#                         [--configs "1000:gear3:off:2500 ..."]   grains:integrator:diagnostics:steps
#
# The core is built for a named -march (default x86-64-v3, AVX2) in its own build directory:
# -march=native would use AVX-512 where the CPU has it, which valgrind 3.19 does not decode,
# and one target makes counts comparable across machines. Instruction counts depend only on
# the binary; the cache misses are those of callgrind's simulated caches (the host's L1 and
# last-level sizes, printed), not of the hardware.
set -euo pipefail
cd "$(dirname "$0")/.."

BUILD=build-instructions
MARCH=x86-64-v3
JSON=""
CONFIGS="1000:gear3:off:2500 1000:velocity_verlet:off:2500 1000:gear3:on:2500 16000:gear3:off:300"
while [ $# -gt 0 ]; do
  case "$1" in
    --build) BUILD="$2"; shift 2 ;;
    --march) MARCH="$2"; shift 2 ;;
    --json) JSON="$2"; shift 2 ;;
    --configs) CONFIGS="$2"; shift 2 ;;
    -h|--help) sed -n '2,15p' "$0"; exit 0 ;;
    *) echo "bench/instructions.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
command -v valgrind > /dev/null || { echo "error: valgrind is not installed (Debian: valgrind)" >&2; exit 2; }

if ! { cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DSHEARCELL_MARCH="$MARCH" &&
       cmake --build "$BUILD" -j "$(nproc)" --target step_instructions; } > "$BUILD.log" 2>&1; then
  tail -30 "$BUILD.log" >&2
  echo "error: building step_instructions failed (log: $BUILD.log)" >&2
  exit 1
fi
BIN="$BUILD/bench/step_instructions"
CACHE="$BUILD/bench-cache"
"$BIN" --steps 1 --cache "$CACHE" > /dev/null  # prepares and caches the standard scene once

CPU=$(grep -m1 "model name" /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')
echo "CPU: $CPU"
echo "valgrind: $(valgrind --version); core: -march=$MARCH; commit $(git rev-parse --short HEAD 2>/dev/null || echo ?)$(git diff --quiet 2>/dev/null || echo ' (modified)')"
echo "simulated caches: callgrind's defaults for this host (L1 and last level)"
printf "%7s %-16s %-5s %7s %12s %12s %12s %12s\n" grains integrator diag steps "instr/p-st" "data/p-st" "D1miss/p-st" "LLmiss/p-st"

TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
ROWS=()
for config in $CONFIGS; do
  IFS=: read -r n integrator diag steps <<< "$config"
  valgrind --tool=callgrind --collect-atstart=no --cache-sim=yes \
    --callgrind-out-file="$TMP/callgrind.out" \
    "$BIN" --grains "$n" --steps "$steps" --integrator "$integrator" --diagnostics "$diag" \
    --cache "$CACHE" > "$TMP/out.json" 2> "$TMP/err"
  # callgrind's totals of the collected events: "Events : Ir Dr Dw I1mr D1mr D1mw ILmr DLmr DLmw"
  # and "Summary : ..." in the output file.
  events=$(grep '^events:' "$TMP/callgrind.out" | cut -d: -f2)
  summary=$(grep '^summary:' "$TMP/callgrind.out" | cut -d: -f2)
  row=$(/usr/bin/python3 - "$events" "$summary" "$n" "$steps" "$integrator" "$diag" <<'EOF'
import json, sys
events, summary = sys.argv[1].split(), [int(x) for x in sys.argv[2].split()]
e = dict(zip(events, summary))
n, steps = int(sys.argv[3]), int(sys.argv[4])
ps = n * steps
row = {"grains": n, "integrator": sys.argv[5], "diagnostics": sys.argv[6] == "on",
       "steps": steps,
       "instructions_per_particle_step": e["Ir"] / ps,
       "data_references_per_particle_step": (e.get("Dr", 0) + e.get("Dw", 0)) / ps,
       "d1_misses_per_particle_step": (e.get("D1mr", 0) + e.get("D1mw", 0)) / ps,
       "ll_misses_per_particle_step": (e.get("DLmr", 0) + e.get("DLmw", 0) + e.get("ILmr", 0)) / ps}
print(json.dumps(row))
EOF
)
  ROWS+=("$row")
  /usr/bin/python3 -c '
import json, sys
r = json.loads(sys.argv[1])
print("%7d %-16s %-5s %7d %12.1f %12.1f %12.3f %12.4f" % (r["grains"], r["integrator"],
      "on" if r["diagnostics"] else "off", r["steps"], r["instructions_per_particle_step"],
      r["data_references_per_particle_step"], r["d1_misses_per_particle_step"],
      r["ll_misses_per_particle_step"]))' "$row"
done
if [ -n "$JSON" ]; then
  printf '%s\n' "${ROWS[@]}" | /usr/bin/python3 -c '
import json, sys
rows = [json.loads(l) for l in sys.stdin if l.strip()]
json.dump({"cpu": sys.argv[1], "march": sys.argv[2], "rows": rows}, open(sys.argv[3], "w"), indent=1)' "$CPU" "$MARCH" "$JSON"
  echo "wrote $JSON"
fi
