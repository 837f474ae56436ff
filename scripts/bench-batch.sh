#!/usr/bin/env bash
# The batch API's benchmarks, several times over, summarised: a shared or virtual machine's
# timings move by tens of per cent between runs, so one criterion run is not a figure to quote.
#
#   bash scripts/bench-batch.sh [RUNS] [FILTER]    # default 3 runs, every benchmark
#
# Runs `cargo bench -p csp-core --features std --bench batch` RUNS times (pinned to core 0 where
# `taskset` exists) and prints, per benchmark, the median and the lowest of the runs' median
# estimates (criterion's `estimates.json`), then the ratios the fleet targets are stated in.
# Writes the table as CSV to target/bench-batch.csv as well.
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${1:-3}"
filter="${2:-}"
pin=()
command -v taskset >/dev/null && pin=(taskset -c 0)
out=target/bench-batch.csv
tmp=$(mktemp)
trap 'rm -f "$tmp"' EXIT
for r in $(seq "$runs"); do
  echo "== run $r of $runs" >&2
  "${pin[@]}" cargo bench -q -p csp-core --features std --bench batch -- $filter >/dev/null 2>&1
  for f in target/criterion/batch_*/*/new/estimates.json; do
    bench=${f#target/criterion/batch_}
    bench=${bench%/new/estimates.json}
    python3 -c 'import json,sys; print(sys.argv[2], json.load(open(sys.argv[1]))["median"]["point_estimate"] / 1000)' \
      "$f" "$bench" >>"$tmp"
  done
done
python3 - "$tmp" "$out" "$runs" <<'EOF'
import collections, statistics, sys
rows = collections.defaultdict(list)
for line in open(sys.argv[1]):
    name, us = line.split()
    rows[name].append(float(us))
runs = int(sys.argv[3])
with open(sys.argv[2], "w") as f:
    f.write("bank,bench,median_us,lowest_us,runs\n")
    print(f"{'benchmark':45} {'median':>10} {'lowest':>10}   (µs, {runs} runs)")
    for name in sorted(rows):
        v = rows[name]
        bank, bench = name.split("/")
        f.write(f"{bank},{bench},{statistics.median(v):.3f},{min(v):.3f},{len(v)}\n")
        print(f"{name:45} {statistics.median(v):10.2f} {min(v):10.2f}")
med = {k: statistics.median(v) for k, v in rows.items()}
print()
for bank in sorted({k.split("/")[0] for k in med}):
    m, s, o = (med.get(f"{bank}/{b}") for b in ("mixed_fast", "fast", "sorted_fast"))
    if m and s and o:
        print(f"{bank:20} mixed / one context {m / s:.2f}x   mixed / sorted by context {m / o:.2f}x")
EOF
echo "CSV: $out" >&2
