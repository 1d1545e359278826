#!/usr/bin/env bash
# shearcell against LAMMPS on the same prepared plane-shear state, one core each.
#
# Usage: bench/vs_lammps.sh [--grains N] [--steps S] [--repeats R] [--scene FILE]
#                           [--physics] [--physics-strain X] [--keep DIR]
#   --scene FILE        scene to prepare (default examples/standard.json: 1000 grains, L = 40 d,
#                       I_g = 0.1, P = 1, mu = 0.4, e = 0.1, kappa = 1e4)
#   --grains N          override grains.count (L stays the scene's, so H grows with N)
#   --steps S           time steps of each timing run (default 50000: a shear strain of 1.4
#                       in the standard scene)
#   --repeats R         timing runs of each code, interleaved, alternating which goes first
#                       (default 3)
#   --physics           also run both codes over a shear strain X (default 5) and compare mu*
#                       (wall shear stress / wall pressure) and nu (solid fraction) averaged
#                       from strain 2 on, for LAMMPS as given (gran/hooke/history, free wall)
#                       and three variants: shearcell's per-pair damping (pair granular,
#                       tsuji), a wall damped as shearcell's pressure control, and both
#   --physics-strain X  length of the physics runs, in shear strain (default 5, more than 2)
#   --keep DIR          write the scene files and logs to DIR and keep them (default: a
#                       temporary directory, removed at the end)
# Environment: BUILD_DIR (default build, as the Makefile), JOBS (build jobs, default nproc).
#
# The preparation (the scene's own protocol) runs once, in bench/lammps_scene; its final state
# is written as a LAMMPS data file and input and as a shearcell checkpoint, so every run of
# either code starts from the same grains, velocities and wall. Throughput = flowing grains x
# steps / seconds of the stepping loop only: LAMMPS's own "Loop time of", shearcell's timed
# Simulation::step() loop. Both run pinned to core 0 (taskset, when present) with
# OMP_NUM_THREADS=1. What the LAMMPS input does and how its model differs:
# docs/vs_lammps.md. The default invocation takes about 25 s here (preparation 5 s, build
# excluded); --physics adds about 2 min, --physics-strain 20 about 5 min.
set -euo pipefail
cd "$(dirname "$0")/.."

scene=examples/standard.json
grains=0
steps=50000
repeats=3
physics=0
physics_strain=5
keep=
usage() { awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0"; }
while [ $# -gt 0 ]; do
  case "$1" in
    --scene) scene=$2; shift 2 ;;
    --grains) grains=$2; shift 2 ;;
    --steps) steps=$2; shift 2 ;;
    --repeats) repeats=$2; shift 2 ;;
    --physics) physics=1; shift ;;
    --physics-strain) physics_strain=$2; shift 2 ;;
    --keep) keep=$2; shift 2 ;;
    -h | --help) usage; exit 0 ;;
    *) echo "vs_lammps.sh: unknown option $1" >&2; usage >&2; exit 2 ;;
  esac
done
for n in "$grains" "$steps" "$repeats"; do
  [[ "$n" =~ ^[0-9]+$ ]] || { echo "vs_lammps.sh: not a whole number: $n" >&2; exit 2; }
done
if [ "$repeats" -lt 1 ] || [ "$steps" -lt 1 ]; then
  echo "vs_lammps.sh: --steps and --repeats must be >= 1" >&2
  exit 2
fi
[ -f "$scene" ] || { echo "vs_lammps.sh: no scene file $scene" >&2; exit 2; }
if ! awk -v x="$physics_strain" 'BEGIN { exit !(x + 0 > 2) }'; then
  echo "vs_lammps.sh: --physics-strain must exceed the burn-in strain 2, got $physics_strain" >&2
  exit 2
fi

# LAMMPS from Debian (GRANULAR and RIGID are in its build).
if ! command -v lmp > /dev/null; then
  sudo=
  if [ "$(id -u)" -ne 0 ] && command -v sudo > /dev/null; then sudo=sudo; fi
  echo "installing lammps" >&2
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -q
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends lammps
fi

# The project's build dependencies and build directory, as `make build`, but only this tool.
build_dir=${BUILD_DIR:-build}
make -s deps
[ -f "$build_dir/CMakeCache.txt" ] || cmake -S . -B "$build_dir" -DCMAKE_BUILD_TYPE=Release > /dev/null
cmake --build "$build_dir" --target lammps_scene -j "${JOBS:-$(nproc)}" > /dev/null
tool=$(cd "$build_dir/bench" && pwd)/lammps_scene

if [ -n "$keep" ]; then
  mkdir -p "$keep"
  work=$(cd "$keep" && pwd)
else
  work=$(mktemp -d)
  trap 'rm -rf "$work"' EXIT
fi
export OMP_NUM_THREADS=1
pin=() where="not pinned (no taskset)"
command -v taskset > /dev/null && pin=(taskset -c 0) where="pinned to core 0"

# value KEY FILE [FIELD]: the value of a "key value [error]" line of lammps_scene's output.
value() { awk -v k="$1" -v f="${3:-2}" '$1 == k { print $f; exit }' "$2"; }
median() { printf '%s\n' "$@" | sort -g | awk '{ a[NR] = $1 } END { print (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2 }'; }

echo "preparing $scene$([ "$grains" -gt 0 ] && echo " with $grains grains") in $work"
"$tool" prepare --scene "$scene" --dir "$work" --grains "$grains" --steps "$steps" \
  --physics-strain "$physics_strain" > "$work/prepare.txt"
# shellcheck disable=SC1091
. "$work/prepared.env"
printf 'prepared in %.1f s (%s steps): %s flowing grains, H = %.3f d, V = %.4f, dt = %.4g (%s tau_c), %s integrator in shearcell\n' \
  "$PREPARE_SECONDS" "$PREPARE_STEPS" "$FLOWING" "$HEIGHT0" "$WALL_VELOCITY" "$DT" "$TIME_STEP_TAU_C" "$INTEGRATOR"

lammps() {  # lammps NAME: in.NAME.lammps -> log.NAME, summary NAME.txt
  (cd "$work" && "${pin[@]}" lmp -in "in.$1.lammps" -log "log.$1" -screen none) ||
    { echo "LAMMPS failed; see $work/log.$1" >&2; tail -5 "$work/log.$1" >&2; exit 1; }
  "$tool" log --dir "$work" --log "$work/log.$1" --burn-in "${2:-0}" > "$work/$1.txt"
}
shearcell() {  # shearcell NAME STEPS [SAMPLE_EVERY BURN_IN]
  "${pin[@]}" "$tool" run --dir "$work" --steps "$2" --sample-every "${3:-0}" --burn-in "${4:-0}" > "$work/$1.txt"
}

echo
echo "timing: $steps steps from the shear start, $repeats repeats, $where, OMP_NUM_THREADS=1"
lammps_rates=() shearcell_rates=() ratios=()
for r in $(seq "$repeats"); do
  if [ $((r % 2)) -eq 1 ]; then lammps timing; shearcell timing_shearcell "$steps"
  else shearcell timing_shearcell "$steps"; lammps timing; fi
  l=$(value particle_steps_per_second "$work/timing.txt")
  s=$(value particle_steps_per_second "$work/timing_shearcell.txt")
  lammps_rates+=("$l") shearcell_rates+=("$s")
  ratios+=("$(awk -v s="$s" -v l="$l" 'BEGIN { print s / l }')")
  breakdown=$(awk '$1 ~ /^percent_/ { sub("percent_", "", $1); printf "%s %s%%  ", $1, $2 }' "$work/timing.txt")
  printf '  repeat %d: LAMMPS %.4g p-steps/s (%.3f s, %s neighbour builds)  shearcell %.4g p-steps/s (%.3f s, %s builds)  ratio %.3f\n' \
    "$r" "$l" "$(value loop_seconds "$work/timing.txt")" "$(value neighbor_builds "$work/timing.txt")" \
    "$s" "$(value loop_seconds "$work/timing_shearcell.txt")" "$(value neighbor_builds "$work/timing_shearcell.txt")" \
    "${ratios[-1]}"
  printf '            LAMMPS breakdown: %s\n' "$breakdown"
done
spread() { printf '%s\n' "$@" | sort -g | awk 'NR == 1 { lo = $1 } { hi = $1 } END { printf "%.4g-%.4g", lo, hi }'; }
printf 'median  LAMMPS %.4g p-steps/s (range %s)   shearcell %.4g p-steps/s (range %s)\n' \
  "$(median "${lammps_rates[@]}")" "$(spread "${lammps_rates[@]}")" \
  "$(median "${shearcell_rates[@]}")" "$(spread "${shearcell_rates[@]}")"
printf 'median ratio shearcell/LAMMPS (paired repeats) %.3f (range %s)\n' "$(median "${ratios[@]}")" "$(spread "${ratios[@]}")"

if [ "$physics" -eq 1 ]; then
  echo
  echo "physics: shear strain $physics_strain ($PHYSICS_STEPS steps), averages from step $BURN_IN_STEPS, a sample every $SAMPLE_EVERY steps"
  shearcell physics_shearcell "$PHYSICS_STEPS" "$SAMPLE_EVERY" "$BURN_IN_STEPS"
  for v in physics physics_tsuji physics_damped physics_tsuji_damped; do lammps "$v" "$BURN_IN_STEPS"; done
  printf '  %-36s %-17s %-17s %-8s %-8s %-8s %s\n' run "mu* (+- err)" "nu (+- err)" "P_w" "H" "I" "p-steps/s"
  row() {
    printf '  %-36s %.4f +- %.4f  %.4f +- %.4f  %-8.4f %-8.3f %-8.4f %.4g\n' "$1" \
      "$(value mu "$2")" "$(value mu "$2" 3)" "$(value nu "$2")" "$(value nu "$2" 3)" \
      "$(value wall_pressure "$2")" "$(value height "$2")" "$(value inertial_number "$2")" \
      "$(value particle_steps_per_second "$2")"
  }
  row "shearcell ($INTEGRATOR)" "$work/physics_shearcell.txt"
  row "LAMMPS gran/hooke/history" "$work/physics.txt"
  row "LAMMPS granular tsuji (e per pair)" "$work/physics_tsuji.txt"
  row "LAMMPS hooke/history, damped wall" "$work/physics_damped.txt"
  row "LAMMPS tsuji, damped wall" "$work/physics_tsuji_damped.txt"
  echo "  (err: standard error of the mean from 8 blocks; P_w should average to P = $PRESSURE)"
  f=$work/physics_shearcell.txt
  printf '  on shearcell'"'"'s contacts: %.1f%% sliding; sum |N^v| / sum N^e = %.3f; LAMMPS'"'"'s limit mu |N| over mu N^e on sliding contacts: %.3f (higher on %.1f%% of them); %.1f%% of all contacts have |T| > mu |N|\n' \
    "$(awk '$1 == "sliding_fraction" { print 100 * $2 }' "$f")" "$(value viscous_over_elastic "$f")" \
    "$(value sliding_limit_ratio "$f")" "$(awk '$1 == "sliding_with_higher_lammps_limit" { print 100 * $2 }' "$f")" \
    "$(awk '$1 == "contacts_over_lammps_limit" { print 100 * $2 }' "$f")"
fi
echo
echo "restitution of some pairs under LAMMPS's gran/hooke/history damping (shearcell: $(printf %g "$RESTITUTION") for every pair):"
awk '/^lammps_restitution/ { printf "  %s %s", $2, $3 } END { print "" }' "$work/prepare.txt"
