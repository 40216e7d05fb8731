#!/usr/bin/env bash
# PyTorch's own best CPU path for the peer update: shared/peers/torch_update.py rewritten to run
# under torch.autocast("cpu", bfloat16) with a channels-last encoder and input (the rest as
# is), so that our bf16 update can be compared with what PyTorch itself gets from bf16.
# Usage: scripts/torch-update-bf16.sh [PYTHON] [THREADS]   (PYTHON with torch==2.13.0)
set -euo pipefail
py=${1:-python3}
threads=${2:-2}
here="$(cd "$(dirname "$0")/.." && pwd)"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$py" - "$here/../shared/peers/torch_update.py" "$tmp/torch_update_bf16.py" <<'PY'
import sys
s = open(sys.argv[1]).read()
def sub(old, new):
    global s
    assert old in s, old
    s = s.replace(old, new, 1)
sub("    feat, h1, h2, shape = 50, 200, 200, (9, 64, 64)",
    "    enc = enc.to(memory_format=torch.channels_last)\n    feat, h1, h2, shape = 50, 200, 200, (9, 64, 64)")
sub('return o8.float().div_(255.0) if which == "pixel"',
    'return o8.float().div_(255.0).contiguous(memory_format=torch.channels_last) if which == "pixel"')
sub("def update():", 'def update():\n    with torch.autocast("cpu", dtype=torch.bfloat16):\n        return update_fp32()\ndef update_fp32():')
sub('print(f"pytorch {which}', 'print(f"pytorch autocast-bf16 channels-last {which}')
open(sys.argv[2], "w").write(s)
PY
for b in 64 256; do "$py" "$tmp/torch_update_bf16.py" "$threads" pixel "$b"; done
