#!/usr/bin/env bash
# This project's tasks against dm_control itself: for each task, `ddpg-pixels trace` runs one
# episode (1000 env steps) under seeded uniform random actions, and scripts/dmc-check.py replays
# it in dm_control from the same model arrays and start state, comparing qpos, qvel,
# observations, rewards (limit 1e-3) and 64x64 frames of camera 0 (mean absolute difference
# under 2 per channel). A development check: it needs PyPI for its Python venv and is not part of CI.
#   scripts/dmc-check.sh [TASK...]        (default: every dm_control task of the registry)
#   scripts/dmc-check.sh --rewarding      (sparse tasks from starts where their reward terms
#                                          are reached: pendulum upright, finger spinning,
#                                          ball in the cup, reacher's finger on its target)
#   ENGINE=3.17.0|4.0.1 VENV=DIR SEED=S QUALITY=dmc|cheap GL=egl|osmesa scripts/dmc-check.sh ...
# ENGINE is the mujoco build under dm_control: 3.17.0 (default), the one this project links, or
# 4.0.1, the one dm_control 1.0.52 asks for (4.1 renamed model fields it reads).
set -euo pipefail
cd "$(dirname "$0")/.."
ENGINE="${ENGINE:-3.17.0}"
VENV="${VENV:-/tmp/dmc-check-venv-$ENGINE}"
SEED="${SEED:-1}"
QUALITY="${QUALITY:-dmc}"
GL="${GL:-egl}"
if ! "$VENV/bin/python" -c "import dm_control, mujoco; assert mujoco.mj_versionString() == '$ENGINE'" 2> /dev/null; then
  python3 -m venv "$VENV"
  if [ "$ENGINE" = 4.0.1 ]; then
    "$VENV/bin/pip" install -q dm_control==1.0.52 mujoco==4.0.1
  else
    # dm_control 1.0.52 declares a newer mujoco: install it with its dependencies, then swap
    # the bindings for $ENGINE's (and the packages those need).
    "$VENV/bin/pip" install -q dm_control==1.0.52
    "$VENV/bin/pip" uninstall -q -y mujoco mujoco-core mujoco-studio mujoco-studio-wasm
    "$VENV/bin/pip" install -q --no-deps "mujoco==$ENGINE"
    "$VENV/bin/pip" install -q absl-py etils glfw numpy pyopengl websockets typing_extensions
  fi
fi
scripts/setup-deps
cargo build --release --locked
BIN="$(realpath -m "${CARGO_TARGET_DIR:-target}")/release/ddpg-pixels"
OUT="$(mktemp -d /tmp/dmc-check.XXXXXX)"
dirs=()
trace() { # trace TASK [FLAGS...]
  local t=$1; shift
  "$BIN" trace "$t" --seed "$SEED" --look "$QUALITY" --gl "$GL" --out "$OUT/$t" "$@" > /dev/null
  dirs+=("$OUT/$t")
}
if [ "${1:-}" = --rewarding ]; then
  trace pendulum_swingup --qpos 0
  trace finger_spin --qvel 0,0,-20
  trace ball_in_cup_catch --qpos 0,0,0,0.35 --qvel 0,0,0,0
  # The reacher's target is drawn at reset: find it from a first trace's start observation
  # (to_target = target - finger), then put the finger on it (two links of 0.12 m).
  "$BIN" trace reacher_easy --seed "$SEED" --steps 1 --frames 0 --gl "$GL" --out "$OUT/reacher_probe" > /dev/null
  qpos="$(python3 - "$OUT/reacher_probe/trace.json" <<'PY'
import json, math, sys
obs = json.load(open(sys.argv[1]))["start"]["obs"]
a, b, dx, dy = obs[0], obs[1], obs[2], obs[3]
L = 0.12
tx = L * math.cos(a) + L * math.cos(a + b) + dx
ty = L * math.sin(a) + L * math.sin(a + b) + dy
cb = max(-1.0, min(1.0, (tx * tx + ty * ty - 2 * L * L) / (2 * L * L)))
wb = math.acos(cb)
wa = math.atan2(ty, tx) - math.atan2(L * math.sin(wb), L + L * math.cos(wb))
print(f"{wa},{wb}")
PY
)"
  trace reacher_easy --qpos "$qpos" --qvel 0,0
else
  TASKS=("$@")
  [ ${#TASKS[@]} -gt 0 ] || TASKS=(cartpole_swingup cartpole_balance pendulum_swingup reacher_easy \
    reacher_hard finger_spin cheetah_run walker_walk ball_in_cup_catch)
  for t in "${TASKS[@]}"; do trace "$t"; done
fi
MUJOCO_GL="$GL" "$VENV/bin/python" scripts/dmc-check.py "${dirs[@]}"
