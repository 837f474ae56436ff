#!/usr/bin/env bash
# From a trained agent to a deployable artifact, in one command from a fresh clone:
#   1. install what the firmware needs (scripts/setup.sh: Rust targets, qemu-system-arm);
#   2. build the host tools (release);
#   3. train CSP on cartpole-fl-ood with the quick preset, seed 0, into runs/demo-csp-s0;
#   4. export its test tasks as a policy bank (runs/demo-csp-s0/bank.bin, returns in export.csv)
#      and print the compiled formulas (csp show; in full in formulas.txt);
#   5. compute the bank's golden vectors on the host (make-firmware-bank --golden-for);
#   6. run the bank on the Cortex-M4F under QEMU: the on-target tests (golden actions and
#      closed-loop trajectories bit for bit, context switching, corrupt blobs) and the inference
#      app (one closed-loop episode per context);
#   7. print a summary.
#
# Usage: bash scripts/demo.sh
#
# DEMO_SET="key=value ..." passes extra `--set key=value` options to `csp train` (space
# separated; `csp train --help`), for example a smoke test that trains for seconds:
#   DEMO_SET="num_iterations=2 num_train_steps_per_itr=20 num_initial_steps=200 num_steps_prior=100
#     num_extra_rl_steps_posterior=100 num_steps_per_eval=200 q_hidden=32,32 encoder_hidden=32,32
#     csp_context_hidden=16 csp_std_hidden=16" bash scripts/demo.sh
#
# The firmware links for QEMU's mps2-an386 capped to a realistic part (256 KiB flash, 64 KiB RAM)
# when the bank fits it; a bank that does not (a barely trained, dense one) is run with
# `--features mps2-full` (the board's whole memory) instead, and the summary says which.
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
cargo build --release -p csp-tests --bin make-firmware-bank

echo "== train: CSP on cartpole-fl-ood, preset quick, seed 0 -> $run ${DEMO_SET:+(DEMO_SET: $DEMO_SET)}"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
"$csp" train --env cartpole-fl-ood --policy csp --preset quick --seed 0 --out "$run" --force \
  ${sets[@]+"${sets[@]}"} | tee "$log"
train_line=$(tail -n 1 "$log")

echo "== export: the test tasks -> $run/bank.bin"
"$csp" export "$run" --tasks test --out "$run/bank.bin" --csv "$run/export.csv" | tee "$log"
export_line=$(grep -m1 "of the full agent's return" "$log" || true)

echo "== show: the compiled formulas (long lines cut at 300 characters; in full in $run/formulas.txt)"
"$csp" show "$run/bank.bin" --env cartpole-fl-ood > "$run/formulas.txt"
cut -c1-300 "$run/formulas.txt"

echo "== golden vectors on the host -> $run/bank.golden.rs"
target/release/make-firmware-bank --golden-for "$run/bank.bin" --out "$run/bank.golden.rs" \
  | tee "$log"

echo "== the bank on the device (QEMU, Cortex-M4F)"
export CSP_BANK="$root/$run/bank.bin" CSP_GOLDEN="$root/$run/bank.golden.rs"
cd csp-embedded
features=()
layout="mps2-an386 capped to 256 KiB flash / 64 KiB RAM"
if ! cargo test --release --no-run >"$log" 2>&1; then
  if grep -qE "does not fit|overflowed|will not fit" "$log"; then
    echo "the bank does not fit the capped part; building for mps2-an386's whole memory"
    grep -E "does not fit|overflowed|will not fit" "$log" | head -n 3
    features=(--features mps2-full)
    layout="mps2-an386 whole memory (4 MiB / 4 MiB): the bank does not fit the capped part"
  else
    cat "$log"
    echo "demo: the firmware does not build" >&2
    exit 1
  fi
fi

echo "-- on-target tests"
cargo test --release ${features[@]+"${features[@]}"} --test on_target 2>&1 \
  | tee "$root/$run/device-tests.txt"
tests_line=$(grep -E "^[0-9]+ passed, [0-9]+ failed" "$root/$run/device-tests.txt" || true)
case "$tests_line" in
  *" 0 failed"*) ;;
  *) echo "demo: the on-target tests failed" >&2; exit 1 ;;
esac

echo "-- inference app"
cargo run -q --release ${features[@]+"${features[@]}"} --bin csp-embedded \
  | tee "$root/$run/device-app.txt"
app_line=$(grep "contexts=" "$root/$run/device-app.txt" || true)
cd "$root"

echo
echo "== summary"
echo "run:       $run (config.toml, metrics.csv, curve.png, checkpoint.bin)"
echo "training:  $train_line"
echo "export:    $run/bank.bin ($(wc -c <"$run/bank.bin") bytes); ${export_line:-see $run/export.csv}"
echo "formulas:  $run/formulas.txt"
echo "golden:    $run/bank.golden.rs"
echo "device:    $layout"
echo "on-target: $tests_line (golden actions and trajectories bit for bit; $run/device-tests.txt)"
echo "app:       ${app_line#csp-embedded: } ($run/device-app.txt)"
grep "^csp-embedded: context [0-9]" "$run/device-app.txt" | sed 's/^csp-embedded: /           /'
echo "time:      $(($(date +%s) - t0)) s"
