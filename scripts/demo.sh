#!/usr/bin/env bash
# From a trained agent to a deployable artifact, in one command from a fresh clone:
#   1. install what the firmware needs (scripts/setup.sh: Rust targets, qemu-system-arm);
#   2. build the host tools (release);
#   3. train CSP on cartpole-fl-ood with the quick preset, seed 0, into runs/demo-csp-s0;
#   4. export its test tasks as a policy bank (runs/demo-csp-s0/bank.bin, returns in export.csv);
#   5-7. scripts/bank-to-device.sh: print the compiled formulas (csp show; in full in
#      formulas.txt), compute the bank's golden vectors on the host (make-firmware-bank
#      --golden-for), and run the bank on the Cortex-M4F under QEMU: the on-target tests (golden
#      actions, errors and closed-loop trajectories bit for bit, context switching, corrupt blobs)
#      and the inference app (one closed-loop episode per context);
#   8. print a summary.
#
# The formulas a training finds differ by CPU (burn's matrix kernels are chosen per CPU, so the
# training path differs); the steps after training hold for any bank.
#
# Usage: bash scripts/demo.sh
#
# DEMO_SET="key=value ..." passes extra `--set key=value` options to `csp train` (space
# separated; `csp train --help`), for example a smoke test that trains for seconds:
#   DEMO_SET="schedule.num_iterations=2 schedule.num_train_steps_per_itr=20 collect.num_initial_steps=200 collect.num_steps_prior=100
#     collect.num_extra_rl_steps_posterior=100 eval.num_steps_per_eval=200 sac.q_hidden=32,32 encoder.hidden=32,32
#     csp.context_hidden=16 csp.std_hidden=16" bash scripts/demo.sh
#
# The firmware links for QEMU's mps2-an386 capped to a realistic part when the bank fits it, and
# with the board's whole memory otherwise (scripts/bank-to-device.sh; the summary says which).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
t0=$(date +%s)
run=runs/demo-csp-s0
csp=target/release/csp

sets=()
for kv in ${DEMO_SET:-}; do sets+=(--set "$kv"); done

echo "== setup"
bash scripts/setup.sh

echo "== build (release): csp, make-firmware-bank"
cargo build --release -p csp-host --bin csp
cargo build --release -p csp-tools --bin make-firmware-bank

echo "== train: CSP on cartpole-fl-ood, preset quick, seed 0 -> $run ${DEMO_SET:+(DEMO_SET: $DEMO_SET)}"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
"$csp" train --env cartpole-fl-ood --policy csp --preset quick --seed 0 --out "$run" --force \
  ${sets[@]+"${sets[@]}"} | tee "$log"
train_line=$(tail -n 1 "$log")

echo "== export: the test tasks -> $run/bank.bin"
"$csp" export "$run" --tasks test --out "$run/bank.bin" --csv "$run/export.csv" | tee "$log"
export_line=$(grep -m1 "of the full agent's return" "$log" || true)

# The steps after training hold for any bank, whatever formula the training found.
bash scripts/bank-to-device.sh "$run/bank.bin" "$run" cartpole-fl-ood
cd "$root"

echo
echo "== summary"
echo "run:       $run (config.toml, metrics.csv, curve.png, checkpoint.bin)"
echo "training:  $train_line"
echo "export:    $run/bank.bin ($(wc -c <"$run/bank.bin") bytes); ${export_line:-see $run/export.csv}"
cat "$run/summary.txt"
echo "time:      $(($(date +%s) - t0)) s"
