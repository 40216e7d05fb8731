#!/usr/bin/env bash
# Side-by-side speed: the Python peers (dm_control + PyTorch) and ddpg-pixels, same machine,
# same hour. Run it on a quiet machine (pause training runs with `kill -STOP PID`, resume with
# `kill -CONT PID`); the learner and end-to-end tables of docs/benchmarks.md come from its output.
#
# Usage: scripts/speed-vs-peers.sh [PEERS_DIR] [PEER_PYTHON]
#   PEERS_DIR    the peers' scripts (default ../shared/peers)
#   PEER_PYTHON  a python with torch==2.13.0 and dm_control==1.0.52
#                (PEERS_DIR/setup-peers.sh makes one; default /tmp/peer-venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
peers=${1:-../shared/peers}
py=${2:-/tmp/peer-venv/bin/python}
[ -f "$peers/torch_update.py" ] || { echo "no peers in $peers" >&2; exit 2; }
[ -x "$py" ] || { echo "no peer python at $py (run $peers/setup-peers.sh)" >&2; exit 2; }
out=${CARGO_TARGET_DIR:-target}
echo "## $(date -u) | $(lscpu | sed -n 's/^Model name: *//p') | $(nproc) cores | load: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "## env: dm_control (64x64 render per agent step) and ddpg-pixels (cargo bench --bench env)"
MUJOCO_GL=egl "$py" "$peers/dmc_env_fps.py" --fast-visuals
MUJOCO_GL=egl "$py" "$peers/dmc_env_fps.py" --steps 300
cargo bench --bench env -- 'pixels64_agent_step|render64' 2>&1 | grep -E "^env|time:|thrpt:" | grep -v "%"
echo "## PyTorch update (torch_update.py THREADS KIND BATCH)"
for args in "2 pixel 64" "2 pixel 256" "1 pixel 64" "2 lowdim 64" "1 lowdim 64"; do
  "$py" "$peers/torch_update.py" $args
done
echo "## ddpg-pixels update (cargo bench --bench update)"
cargo bench --bench update -- 'matmul2048|peer_pixel|peer_state_fp32|default_pixel_b64' 2>&1 |
  grep -E "^(update|matmul)|time:|thrpt:" | grep -v "%"
echo "## Python loop end to end"
MUJOCO_GL=egl "$py" "$peers/torch_dmc_loop.py" --agent-steps 1500 --repeat 8 --batch 64 --threads 2
cargo build --release -q
run=$(mktemp -d)
# One update of batch 64 per agent step is the Python loop's work per step; the default does one
# of batch 256.
for batch in 64 256; do
  echo "## ddpg-pixels end to end (default preset, one update of batch $batch per agent step," \
    "12k env steps, 2 threads)"
  "$out/release/ddpg-pixels" train cartpole_swingup --out "$run/e2e$batch" --quiet --steps 12000 \
    --set threads=2 --set eval_episodes=2 --set video_every=0 --set agent.batch_size=$batch
  cat "$run/e2e$batch/summary.json"
done
rm -rf "$run"
echo "## load after: $(cut -d' ' -f1-3 /proc/loadavg)"
