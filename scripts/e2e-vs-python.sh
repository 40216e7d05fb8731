#!/usr/bin/env bash
# End to end, interleaved (this kind of VM drifts by up to 25% from minute to minute): ROUNDS
# rounds of the Python loop (shared/peers/torch_dmc_loop.py: repeat 8, B=64, 2 threads), ours
# with one update of batch 64 per agent step (the Python loop's work per step), and ours with
# the default (one update of batch 256), each ours `train cartpole_swingup --steps 12000
# --set threads=2` with the default evaluation and video. Prints env steps/s over the whole
# wall-clock and without evaluation.
# Usage: scripts/e2e-vs-python.sh [ROUNDS] [PEER_PYTHON]   (PEER_PYTHON: torch 2.13.0 + dm_control)
set -euo pipefail
rounds=${1:-2}
py=${2:-python3}
here="$(cd "$(dirname "$0")/.." && pwd)"
peers="$here/../shared/peers"
cd "$here"
cargo build --release -q
bin="$here/target/release/ddpg-pixels"
run=$(mktemp -d)
trap 'rm -rf "$run"' EXIT
summary() {
  "$py" -c "
import json, sys
s = json.load(open(sys.argv[1] + '/summary.json')); t = s['timers']
print(sys.argv[2], 'env steps/s %.1f' % s['env_steps_per_second'],
      '| without evaluation %.1f' % (s['steps'] / (s['wall_seconds'] - t['eval'])),
      '| updates/s %.2f' % s['updates_per_second'])" "$1" "$2"
}
for r in $(seq 1 "$rounds"); do
  echo "round $r python: $(MUJOCO_GL=egl "$py" "$peers/torch_dmc_loop.py" --agent-steps 1500 \
    --repeat 8 --batch 64 --threads 2 2>&1 | tail -1)"
  for batch in 64 256; do
    "$bin" train cartpole_swingup --steps 12000 --out "$run/b$batch" --force --quiet \
      --set threads=2 --set agent.batch_size=$batch > "$run/b$batch.log" 2>&1
    summary "$run/b$batch" "round $r ours, one update of batch $batch per agent step:"
  done
done
