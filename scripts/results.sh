#!/usr/bin/env bash
# Reproduce the learning results table: the default preset from pixels and from state on
# cartpole_swingup, seeds 1-5, 100k env steps each, two runs at a time with one libtorch thread
# each, then `ddpg-pixels compare` into results/ (table, plot with DrQ-v2's published curve,
# per-seed curves). Complete runs are skipped and stopped ones resumed, so it can be rerun.
# Long: 30-60 min per pixel run and 10-20 min per state run on 2 CPU cores.
#   scripts/results.sh [SEED...]      (default: 1 2 3 4 5)
#   RUNS=DIR scripts/results.sh       (run directories under DIR, default runs/)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-deps
cargo build --release --locked
BIN="$(realpath -m "${CARGO_TARGET_DIR:-target}")/release/ddpg-pixels"
RUNS="${RUNS:-runs}"
SEEDS=("$@")
[ ${#SEEDS[@]} -gt 0 ] || SEEDS=(1 2 3 4 5)
mkdir -p "$RUNS" results
export OMP_WAIT_POLICY=PASSIVE

one() { # one OBS SEED: train, resume or skip one run
  local d="$RUNS/cartpole_swingup_$1_default_seed$2"
  if [ -f "$d/summary.json" ]; then
    echo "skip $d (complete)"
  elif [ -f "$d/checkpoints/latest/trainer.json" ]; then
    "$BIN" train --resume "$d" --quiet > "$d/results.log" 2>&1 || echo "FAILED: $d (see $d/results.log)"
  else
    mkdir -p "$d"
    "$BIN" train cartpole_swingup --obs "$1" --seed "$2" --set threads=1 --out "$d" --force \
      --quiet > "$d.log" 2>&1 || echo "FAILED: $d (see $d.log)"
  fi
}
export -f one
export BIN RUNS
for s in "${SEEDS[@]}"; do echo "pixels $s"; done > "$RUNS/.queue"
for s in "${SEEDS[@]}"; do echo "state $s"; done >> "$RUNS/.queue"
xargs -P 2 -L 1 bash -c 'one "$0" "$1"' < "$RUNS/.queue"

dirs=()
for obs in pixels state; do
  for s in "${SEEDS[@]}"; do dirs+=("$RUNS/cartpole_swingup_${obs}_default_seed$s"); done
done
"$BIN" compare "${dirs[@]}" --at 20000,50000,100000 \
  --anchor results/anchors/drqv2_cartpole_swingup.csv --out results
