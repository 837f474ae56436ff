#!/usr/bin/env bash
# The main job's steps after training, for any CartPole policy bank (4 observations, 1 action,
# context values (force_mag, length)): print its formulas, compute its golden vectors on the host,
# then run the on-target tests and the inference app on the Cortex-M4F under QEMU. They hold for
# whatever formula a training finds: golden vectors record a documented evaluation error (a
# formula that overflows into NaN on an extreme observation) as the result the device must give.
#
# Usage: bash scripts/bank-to-device.sh BANK.bin OUT_DIR [ENV]
#   ENV (default cartpole-fl-ood) names the observations in the printed formulas.
#   Writes OUT_DIR/formulas.txt, bank.golden.rs, device-tests.txt, device-app.txt and summary.txt
#   (the device lines of the main job's summary).
#
# Uses target/release/csp and target/release/make-firmware-bank, built when missing;
# CSP_BIN and MAKE_FIRMWARE_BANK_BIN name other builds. Needs scripts/setup.sh's installs.
#
# The firmware links for QEMU's mps2-an386 capped to a realistic part (256 KiB flash, 64 KiB RAM)
# when the bank fits it; a bank that does not (a barely trained, dense one) is run with
# `--features mps2-full` (the board's whole memory) instead, and the summary says which.
set -euo pipefail
if [ $# -lt 2 ] || [ $# -gt 3 ]; then
  echo "usage: bash scripts/bank-to-device.sh BANK.bin OUT_DIR [ENV]" >&2
  exit 2
fi
root=$(cd "$(dirname "$0")/.." && pwd)
bank=$(realpath "$1")
mkdir -p "$2"
out=$(realpath "$2")
env_name=${3:-cartpole-fl-ood}
csp=${CSP_BIN:-$root/target/release/csp}
mfb=${MAKE_FIRMWARE_BANK_BIN:-$root/target/release/make-firmware-bank}
[ -x "$csp" ] || (cd "$root" && cargo build --release -p csp-host --bin csp)
[ -x "$mfb" ] || (cd "$root" && cargo build --release -p csp-tools --bin make-firmware-bank)

echo "== show: the compiled formulas (long lines cut at 300 characters; in full in $out/formulas.txt)"
"$csp" show "$bank" --env "$env_name" > "$out/formulas.txt"
cut -c1-300 "$out/formulas.txt"

echo "== golden vectors on the host -> $out/bank.golden.rs"
"$mfb" --golden-for "$bank" --out "$out/bank.golden.rs"

echo "== the bank on the device (QEMU, Cortex-M4F)"
export CSP_BANK="$bank" CSP_GOLDEN="$out/bank.golden.rs"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
cd "$root/csp-embedded"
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
    echo "bank-to-device: the firmware does not build" >&2
    exit 1
  fi
fi

echo "-- on-target tests"
cargo test --release ${features[@]+"${features[@]}"} --test on_target 2>&1 | tee "$out/device-tests.txt"
tests_line=$(grep -E "^[0-9]+ passed, [0-9]+ failed" "$out/device-tests.txt" || true)
case "$tests_line" in
  *" 0 failed"*) ;;
  *) echo "bank-to-device: the on-target tests failed" >&2; exit 1 ;;
esac

echo "-- inference app"
cargo run -q --release ${features[@]+"${features[@]}"} --bin csp-embedded | tee "$out/device-app.txt"
app_line=$(grep "contexts=" "$out/device-app.txt" || true)
{
  echo "formulas:  $out/formulas.txt"
  echo "golden:    $out/bank.golden.rs"
  echo "device:    $layout"
  echo "on-target: $tests_line (golden actions, errors and trajectories bit for bit; $out/device-tests.txt)"
  echo "app:       ${app_line#csp-embedded: } ($out/device-app.txt)"
  grep "^csp-embedded: context [0-9]" "$out/device-app.txt" | sed 's/^csp-embedded: /           /'
} > "$out/summary.txt"
