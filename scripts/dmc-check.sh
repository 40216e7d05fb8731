#!/usr/bin/env bash
# This project's tasks against dm_control itself: for each task, `ddpg-pixels trace` runs one
# episode (1000 env steps) under seeded uniform random actions, and scripts/dmc-check.py replays
# it in dm_control from the same model arrays and start state, comparing qpos, qvel,
# observations, rewards (limit 1e-3) and 64x64 frames of camera 0 (mean absolute difference
# under 2 per channel). A development check: it needs PyPI for its Python venv and is not part of CI.
#   scripts/dmc-check.sh [TASK...]        (default: every dm_control task of the registry)
#   VENV=DIR SEED=S QUALITY=dmc|cheap GL=egl|osmesa scripts/dmc-check.sh ...
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-/tmp/dmc-check-venv}"
SEED="${SEED:-1}"
QUALITY="${QUALITY:-dmc}"
GL="${GL:-egl}"
if ! "$VENV/bin/python" -c "import dm_control" 2> /dev/null; then
  python3 -m venv "$VENV"
  # dm_control 1.0.52 needs mujoco's 4.0.1 bindings: 4.1 renamed model fields it reads.
  "$VENV/bin/pip" install -q dm_control==1.0.52 mujoco==4.0.1
fi
scripts/setup-deps
cargo build --release --locked
BIN="$(realpath -m "${CARGO_TARGET_DIR:-target}")/release/ddpg-pixels"
TASKS=("$@")
[ ${#TASKS[@]} -gt 0 ] || TASKS=(cartpole_swingup cartpole_balance pendulum_swingup reacher_easy \
  reacher_hard finger_spin cheetah_run walker_walk ball_in_cup_catch)
OUT="$(mktemp -d /tmp/dmc-check.XXXXXX)"
dirs=()
for t in "${TASKS[@]}"; do
  "$BIN" trace "$t" --seed "$SEED" --quality "$QUALITY" --gl "$GL" --out "$OUT/$t" > /dev/null
  dirs+=("$OUT/$t")
done
MUJOCO_GL="$GL" "$VENV/bin/python" scripts/dmc-check.py "${dirs[@]}"
