#!/usr/bin/env bash
# Measures on-device adaptation against the host export on a CSP run's test tasks:
#
#   bash scripts/device-adaptation.sh RUN OUT [N...]
#
# RUN is a CSP run folder, OUT a folder for the files; N... are the transition counts to adapt on
# (default 200 50 20). For the run it writes the adapter and the exported bank (csp export's
# default mask, best of 8 by the critics; its table also measures the threshold mask), the prior
# policy's bank (z at the prior), and then per test task: 200 transitions the prior policy logs
# on the task (`csp env rollout --bank prior.bin`), the bank `csp adapt` makes from the first N
# of them, and its return (`csp eval --bank`). The exported bank is evaluated by `csp eval --bank`
# with the same episodes. Prints one line per task and the means; writes results.csv.
#
# CSP selects: set CSP to the csp binary (default: target/release/csp).
set -euo pipefail
run="$1"
out="$2"
shift 2
counts=("${@:-200 50 20}")
# shellcheck disable=SC2206
counts=(${counts[*]})
csp="${CSP:-target/release/csp}"
episodes="${EPISODES:-10}"
env_id=$(sed -n 's/^env = "\(.*\)"/\1/p' "$run/config.toml")
seed=$(sed -n 's/^seed = \([0-9]*\)/\1/p' "$run/config.toml")
mkdir -p "$out"

"$csp" export "$run" --adapter "$out/adapter.bin" --out "$out/exported.bin" \
  --episodes "$episodes" --csv "$out/export.csv" > "$out/export.txt"
"$csp" adapt "$out/adapter.bin" --prior --env "$env_id" --out "$out/prior.bin" > /dev/null
"$csp" eval --bank "$out/exported.bin" --env "$env_id" --episodes "$episodes" --json \
  > "$out/exported-eval.json"

ntasks=$("$csp" envs --json | python3 -c "
import json, sys
e = [s for s in json.load(sys.stdin) if s['id'] == '$env_id'][0]
print(e['num_train_tasks'], e['num_train_tasks'] + e['num_test_tasks'])")
read -r first end <<<"$ntasks"

header="task,exported"
for n in "${counts[@]}"; do header="$header,adapted_$n,std_max_$n"; done
echo "$header" > "$out/results.csv"
for ((t = first; t < end; t++)); do
  "$csp" env rollout --env "$env_id" --seed "$seed" --task-index "$t" --bank "$out/prior.bin" \
    --steps 200 --transitions-out "$out/log-$t.json" > /dev/null
  exported=$(python3 -c "
import json
r = json.load(open('$out/exported-eval.json'))
print([p['mean_return'] for p in r['per_task'] if p['context'] == $t][0])")
  line="$t,$exported"
  for n in "${counts[@]}"; do
    std=$("$csp" adapt "$out/adapter.bin" --transitions "$out/log-$t.json" --max-transitions "$n" \
      --env "$env_id" --seed "$seed" --task-index "$t" --json --out "$out/adapted-$t-$n.bin" \
      | python3 -c "import json, sys; print(max(json.load(sys.stdin)['std']))")
    ret=$("$csp" eval --bank "$out/adapted-$t-$n.bin" --env "$env_id" --episodes "$episodes" \
      --json | python3 -c "import json, sys; print(json.load(sys.stdin)['mean_return'])")
    line="$line,$ret,$std"
  done
  echo "$line" | tee -a "$out/results.csv"
done
python3 - "$out/results.csv" <<'EOF'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
for k in rows[0]:
    if k != "task":
        print(f"mean {k}: {sum(float(r[k]) for r in rows) / len(rows):.2f}")
EOF
