#!/usr/bin/env bash
# The daemon measured end to end (bench/daemon_measure.cc): control latency on the standard
# scene, stream throughput with several chatty runs, and the daemon's cost against the
# offline runner; medians over --repeats repetitions, printed as tables.
# Usage: bench/daemon_measure.sh [--repeats N] [--only control|stream|cost] [--help]
# BUILD_DIR (default build) is configured in Release when it has no CMake cache yet.
set -euo pipefail
cd "$(dirname "$0")/.."
build=${BUILD_DIR:-build}
[ -f "$build/CMakeCache.txt" ] || cmake -S . -B "$build" -DCMAKE_BUILD_TYPE=Release > /dev/null
cmake --build "$build" -j "$(nproc)" --target shearcelld shearcell daemon_measure > /dev/null
exec "$build/bench/daemon_measure" --shearcelld "$build/server/shearcelld" \
  --shearcell "$build/client/shearcell" --examples examples "$@"
