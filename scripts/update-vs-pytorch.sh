#!/usr/bin/env bash
# The pixel update, interleaved with PyTorch (this kind of VM drifts by up to 25% from minute to
# minute): ROUNDS rounds of `peer_pixel_bf16_cl_b{64,256}_t2` from benches/update.rs, each
# followed by shared/peers/torch_update.py (fp32, 2 threads) at the same batch size. Extra
# bench executables (e.g. one built at an earlier commit) run beside ours in every round.
# Usage: scripts/update-vs-pytorch.sh [ROUNDS] [PEER_PYTHON] [OTHER_BENCH_EXE...]
set -euo pipefail
rounds=${1:-3}
py=${2:-python3}
shift $(( $# < 2 ? $# : 2 ))
here="$(cd "$(dirname "$0")/.." && pwd)"
cd "$here"
ours=$(cargo bench --bench update --no-run 2>&1 | sed -n 's/.*Executable .*(\(.*\))/\1/p' | tail -1)
for r in $(seq 1 "$rounds"); do
  for b in 64 256; do
    for exe in "$ours" "$@"; do
      t=$("$exe" --bench "peer_pixel_bf16_cl_b${b}_t2" 2>&1 | grep 'time:' | head -1 | awk '{print $4, $5}')
      echo "round $r B=$b $(basename "$exe"): $t"
    done
    echo "round $r B=$b $("$py" "$here/../shared/peers/torch_update.py" 2 pixel "$b")"
  done
done
