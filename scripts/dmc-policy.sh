#!/usr/bin/env bash
# Trained policies in dm_control itself: for each run, `ddpg-pixels eval` and
# scripts/dmc-policy.py run the same policy file (checkpoints/latest, the end of training) for
# the same number of held-out episodes, ours in this project's env and theirs in dm_control
# 1.0.52, and one line per run gives both mean returns, their difference and its standard error.
# The episodes' start states are drawn by each env's own seeding, so the two means agree only
# within sampling error; a difference beyond 3 standard errors is reported as such and makes the
# script exit 1. A development check: it needs PyPI for its Python venv and is not part of CI.
#   scripts/dmc-policy.sh RUN...
#   EPISODES=N SEED=S LOOK=cheap|dmc VENV=DIR GL=egl|osmesa scripts/dmc-policy.sh RUN...
# Pixels are rendered in the look the policy file records; LOOK (cheap: shadowsize 0 and
# offsamples 0, what `look = auto` picks on a software renderer; or dmc) is for files
# written before the look was recorded, cheap if not given.
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES="${EPISODES:-20}"
SEED="${SEED:-1000}"
GL="${GL:-egl}"
VENV="${VENV:-/tmp/dmc-policy-venv}"
if [ "$#" -eq 0 ]; then
  sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//' >&2
  exit 2
fi
if ! "$VENV/bin/python" -c "import dm_control" 2> /dev/null; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q dm_control==1.0.52
fi
scripts/setup-deps
cargo build --release --locked
BIN="$(realpath -m "${CARGO_TARGET_DIR:-target}")/release/ddpg-pixels"
OUT="$(mktemp -d /tmp/dmc-policy.XXXXXX)"
status=0
for run in "$@"; do
  name="$(basename "$run")"
  "$BIN" eval "$run" --checkpoint latest --episodes "$EPISODES" --seed "$SEED" --json > "$OUT/$name.ours.json"
  MUJOCO_GL="$GL" "$VENV/bin/python" scripts/dmc-policy.py "$run/checkpoints/latest/policy.safetensors" \
    --episodes "$EPISODES" --seed "$SEED" ${LOOK:+--look "$LOOK"} --json > "$OUT/$name.dmc.json"
  python3 - "$name" "$OUT/$name.ours.json" "$OUT/$name.dmc.json" <<'PY' || status=1
import json, math, statistics, sys
name, ours, theirs = sys.argv[1], json.load(open(sys.argv[2])), json.load(open(sys.argv[3]))
a, b = ours["returns"], theirs["returns"]
se = math.sqrt(statistics.variance(a) / len(a) + statistics.variance(b) / len(b)) if len(a) > 1 else 0.0
d = statistics.mean(a) - statistics.mean(b)
far = se > 0 and abs(d) > 3 * se
print(f"{name} ({theirs['obs']}, {len(a)} episodes): ours {statistics.mean(a):.1f} +- {statistics.stdev(a):.1f}, "
      f"dm_control {statistics.mean(b):.1f} +- {statistics.stdev(b):.1f}; difference {d:+.1f} "
      f"(standard error {se:.1f}){': BEYOND 3 standard errors' if far else ''}")
sys.exit(1 if far else 0)
PY
done
echo "per-episode returns: $OUT"
exit "$status"
