#!/usr/bin/env bash
# The pixel update, interleaved with PyTorch (this kind of VM drifts by up to 25% from minute to
# minute): ROUNDS rounds of `peer_pixel_<PRECISION>_b{64,256}_t<THREADS>` from benches/update.rs,
# each followed by shared/peers/torch_update.py (fp32, THREADS threads) at the same batch size.
# Extra bench executables (e.g. one built at an earlier commit) run beside ours in every round.
# Usage: [PRECISION=bf16_cl|bf16|fp32_cl|fp32] [THREADS=1|2] \
#        scripts/update-vs-pytorch.sh [ROUNDS] [PEER_PYTHON] [OTHER_BENCH_EXE...]
# PRECISION defaults to bf16_cl (what `auto` picks on CPUs with avx512_bf16 or AMX; on others it
# picks fp32_cl), THREADS to 2.
set -euo pipefail
rounds=${1:-3}
py=${2:-python3}
shift $(( $# < 2 ? $# : 2 ))
precision=${PRECISION:-bf16_cl}
threads=${THREADS:-2}
case "$precision" in bf16_cl | bf16 | fp32_cl | fp32) ;; *)
  echo "PRECISION must be bf16_cl, bf16, fp32_cl or fp32, not '$precision'" >&2; exit 2 ;;
esac
case "$threads" in 1 | 2) ;; *) echo "THREADS must be 1 or 2, not '$threads'" >&2; exit 2 ;; esac
here="$(cd "$(dirname "$0")/.." && pwd)"
cd "$here"
ours=$(cargo bench --bench update --no-run 2>&1 | sed -n 's/.*Executable .*(\(.*\))/\1/p' | tail -1)
for r in $(seq 1 "$rounds"); do
  for b in 64 256; do
    for exe in "$ours" "$@"; do
      t=$("$exe" --bench "peer_pixel_${precision}_b${b}_t${threads}\$" 2>&1 | grep 'time:' | head -1 | awk '{print $4, $5}')
      echo "round $r B=$b $(basename "$exe") $precision: $t"
    done
    echo "round $r B=$b $("$py" "$here/../shared/peers/torch_update.py" "$threads" pixel "$b")"
  done
done
