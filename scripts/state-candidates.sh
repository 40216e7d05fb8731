#!/usr/bin/env bash
# Record the state candidates' finished runs in results/state-candidates/ (compare.md, curves.csv
# and a plot per task), beside the default's runs of the same tasks and seeds (results/tasks/ and,
# for cartpole_swingup, results/earlier/).
#   scripts/state-candidates.sh RUN_FOLDER...   e.g. runs/state-ln runs/state-ln-utd2
# Each RUN_FOLDER is a sweep's `out` folder; its complete runs are read. Candidate runs recorded
# earlier whose run directories are not among these stay in the report, from the saved
# curves.csv. The saved curves.csv keeps only the candidates' rows, so that a report that
# includes it beside results/tasks/curves.csv counts the default's runs once.
# BIN=path/to/ddpg-pixels picks the binary (default target/release/ddpg-pixels). The report
# judges every candidate against the state default (`compare --baseline "state / default"`).
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -gt 0 ] || { echo "usage: $0 RUN_FOLDER..." >&2; exit 2; }
BIN="${BIN:-target/release/ddpg-pixels}"
OUT=results/state-candidates
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

runs=()
for folder in "$@"; do
  [ -d "$folder" ] || { echo "$folder: no such folder" >&2; exit 2; }
  for d in "$folder"/*/; do
    [ -f "$d/summary.json" ] && runs+=("${d%/}")
  done
done
[ ${#runs[@]} -gt 0 ] || { echo "no complete runs under $*" >&2; exit 1; }

# The live runs' rows, to know which saved rows they replace.
"$BIN" compare "${runs[@]}" --out "$tmp/live" > /dev/null

# csv_rows MODE IN OUT [LIVE]: `saved` keeps IN's rows of runs that are not in LIVE (a run is
# its task, setting, seed and directory name); `candidates` keeps IN's rows of state settings
# other than the default's; `cartpole` keeps the state default's seeds 1-3 of IN, a curves.csv
# written before compare had a task column, and gives them cartpole_swingup's.
csv_rows() {
  python3 - "$@" <<'EOF'
import csv, sys
mode, src, dst = sys.argv[1:4]
def setting(r):  # "task: obs / preset (...)" or, with one task, "obs / preset (...)"
    g = r["group"]
    return g.split(": ", 1)[1] if ": " in g else g
def key(r):
    return (r["task"], setting(r), r["seed"], r["run"])
with open(src, newline="") as f:
    reader = csv.DictReader(f)
    fields, rows = list(reader.fieldnames), list(reader)
if mode == "cartpole":
    kept = [r for r in rows if r["group"] == "state / default" and r["seed"] in ("1", "2", "3")]
    for r in kept:
        r["group"], r["task"] = "cartpole_swingup: state / default", "cartpole_swingup"
    if "task" not in fields:
        fields.append("task")
elif mode == "saved":
    with open(sys.argv[4], newline="") as f:
        live = {key(r) for r in csv.DictReader(f)}
    kept = [r for r in rows if key(r) not in live]
else:
    kept = [r for r in rows if setting(r).startswith("state / default (")]
with open(dst, "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    w.writerows(kept)
print(f"{dst}: {len(kept)} of {len(rows)} rows", file=sys.stderr)
EOF
}

# The default's cartpole_swingup runs from state, seeds 1-3.
csv_rows cartpole results/earlier/curves.csv "$tmp/cartpole.csv"

include=(--include "$tmp/cartpole.csv")
if [ -f "$OUT/curves.csv" ]; then
  csv_rows saved "$OUT/curves.csv" "$tmp/saved.csv" "$tmp/live/curves.csv"
  include+=(--include "$tmp/saved.csv")
fi
mkdir -p "$OUT"
"$BIN" compare "${runs[@]}" "${include[@]}" --include results/tasks/curves.csv \
  --baseline "state / default" --out "$tmp/report"
csv_rows candidates "$tmp/report/curves.csv" "$tmp/candidates.csv"
rm -f "$OUT"/compare*.png
cp "$tmp/report/compare.md" "$tmp/report"/compare*.png "$OUT/"
cp "$tmp/candidates.csv" "$OUT/curves.csv"
