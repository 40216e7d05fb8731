#!/usr/bin/env bash
# Reproduce the learning results in the README: default preset from pixels and from state,
# seeds 1-3, 100k env steps each, the paper preset (1 seed each), the pixel runs with one update
# per agent step (seeds 1-3, and seed 1 in fp32), then the comparison table, plot and per-seed
# curves in results/. Long: about 20-45 min per pixel run on 2 CPU cores, hours for all.
#   scripts/results.sh [SEEDS...]     (default: 1 2 3)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup-deps
cargo build --release --locked
BIN=${CARGO_TARGET_DIR:-target}/release/ddpg-pixels
SEEDS=("${@:-1 2 3}")
mkdir -p runs results
export OMP_WAIT_POLICY=PASSIVE
for s in ${SEEDS[@]}; do
  for obs in pixels state; do
    d=runs/cartpole_swingup_${obs}_default_seed$s
    [ -f "$d/summary.json" ] || $BIN train cartpole_swingup --obs $obs --seed $s --out "$d" --force --quiet
  done
done
for obs in pixels state; do
  d=runs/cartpole_swingup_${obs}_paper_seed1
  [ -f "$d/summary.json" ] || $BIN train cartpole_swingup --obs $obs --preset paper --seed 1 --out "$d" --force --quiet
done
# One update per agent step (the pixel default until 2026-12-13), seeds as above: what two
# updates per agent step gained.
for s in ${SEEDS[@]}; do
  d=runs/cartpole_swingup_pixels_default_ups1_seed$s
  [ -f "$d/summary.json" ] || $BIN train cartpole_swingup --seed $s --set updates_per_step=1 --out "$d" --force --quiet
done
# bf16 vs fp32 (issue 8): the one-update-per-step pixel run of seed 1 in fp32.
d=runs/cartpole_swingup_pixels_default_ups1_fp32_seed1
[ -f "$d/summary.json" ] || $BIN train cartpole_swingup --seed 1 --set updates_per_step=1 --set agent.precision=fp32 --out "$d" --force --quiet
$BIN compare runs/cartpole_swingup_*_seed* --at 50000,100000 \
  --anchor results/anchors/drqv2_cartpole_swingup.csv --out results
