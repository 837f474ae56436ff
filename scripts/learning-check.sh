#!/usr/bin/env bash
# The learning check of an environment: trains CSP with the quick preset and compares the test
# return it reaches with a uniformly random policy's on the same test tasks (`csp env random`).
#
# Usage: bash scripts/learning-check.sh ENV [SEED]   (e.g. hopper-params 0)
#        LEARN_SET="key=value ..."                    extra `--set` options for `csp train`
#        CSP_BIN=path/to/csp                          use this binary instead of building one
#
# Writes runs/learn-ENV-sSEED (the run), runs/learn-ENV-sSEED/random.json (the baseline) and
# appends one row to docs/results/learning-check.csv:
#   env,seed,iterations,random_return,first_test_return,best_test_return,final_test_return,wall_seconds
# The MuJoCo envs are built with `--features mujoco` (after scripts/setup-mujoco.sh). Takes
# minutes per env on 2 cores (docs/results/README.md, section 3, lists the measured times); not
# part of the CI.
set -euo pipefail
cd "$(dirname "$0")/.."
env=${1:?usage: bash scripts/learning-check.sh ENV [SEED]}
seed=${2:-0}
run=runs/learn-$env-s$seed
out=docs/results/learning-check.csv

features=()
case $env in
inverted-double-pendulum-params | hopper-params | walker2d-params | cheetah-vel-ood)
  [ -n "${CSP_BIN:-}" ] || bash scripts/setup-mujoco.sh
  features=(--features mujoco)
  ;;
esac
if [ -n "${CSP_BIN:-}" ]; then
  csp=$CSP_BIN
else
  bash scripts/setup.sh
  cargo build --release -p csp-host --bin csp "${features[@]}"
  csp=target/release/csp
fi

sets=()
for kv in ${LEARN_SET:-}; do sets+=(--set "$kv"); done

"$csp" train --env "$env" --policy csp --preset quick --seed "$seed" --out "$run" --force "${sets[@]}"
"$csp" env random --env "$env" --seed "$seed" --json >"$run/random.json"

random=$(sed -E 's/.*"mean":([^,}]*).*/\1/' "$run/random.json")
# metrics.csv: the test return is column 4 (empty on iterations without an evaluation).
summary=$(awk -F, 'NR > 1 && $4 != "" {
    if (n == 0) first = $4
    if (n == 0 || $4 + 0 > best) best = $4 + 0
    last = $4; n++
  }
  NR > 1 { its = $1 + 1; wall = $3 }
  END { printf "%d,%s,%s,%s,%s", its, first, best, last, wall }' "$run/metrics.csv")

mkdir -p "$(dirname "$out")"
[ -f "$out" ] || echo "env,seed,iterations,random_return,first_test_return,best_test_return,final_test_return,wall_seconds" >"$out"
echo "$env,$seed,${summary%%,*},$random,${summary#*,}" >>"$out"
echo "== $env seed $seed: random $random; iterations,first,best,final,wall = $summary"
