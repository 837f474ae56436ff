#!/usr/bin/env bash
# CI entry point of the firmware crate: installs what it needs (qemu-system-arm and
# qemu-system-riscv32, the Rust targets, readelf), builds the firmware for both memory layouts,
# runs the on-target tests under QEMU on mps2-an386 and netduinoplus2, checks that a corrupt bank
# is rejected cleanly, prints the cost report, and checks the size budget; then does the same on
# every other core: Cortex-M0 (microbit), M3 (mps2-an385), M7 (mps2-an500), M33 (mps2-an505) and
# RV32IMAC (virt). Run from anywhere: `bash csp-embedded/run-qemu-tests.sh`.
set -euo pipefail
cd "$(dirname "$0")"

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }
apt_updated=0
apt_install() {
  if [ "$apt_updated" = 0 ]; then as_root apt-get update -qq; apt_updated=1; fi
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@"
}
command -v qemu-system-arm >/dev/null || apt_install qemu-system-arm
command -v qemu-system-riscv32 >/dev/null || apt_install qemu-system-misc
command -v readelf >/dev/null || apt_install binutils
# The default core (Cortex-M4F, also run as the M7) and the others, each with its QEMU board.
CORES=(thumbv6m-none-eabi thumbv7m-none-eabi thumbv8m.main-none-eabihf riscv32imac-unknown-none-elf)
if command -v rustup >/dev/null; then
  installed=$(rustup target list --installed)
  for t in thumbv7em-none-eabihf "${CORES[@]}"; do
    grep -qx "$t" <<<"$installed" || rustup target add "$t"
  done
fi
qemu-system-arm --version | head -1
qemu-system-riscv32 --version | head -1

NETDUINO="timeout 60 qemu-system-arm -cpu cortex-m4 -machine netduinoplus2 -nographic -semihosting-config enable=on,target=native -icount shift=0 -kernel"
# The Cortex-M7 runs the M4F's very binaries (thumbv7em-none-eabihf) on mps2-an500.
AN500="timeout 60 qemu-system-arm -machine mps2-an500 -nographic -semihosting-config enable=on,target=native -icount shift=0 -kernel"

# Features of the on-target tests on target $1: on the micro:bit, the every-operator and the
# trained banks' tests need its 32 KiB variant (the hand-made bank's fit its 16 KiB).
test_features() { if [ "$1" = thumbv6m-none-eabi ]; then echo --features mps2-full; fi; }

echo "== lint"
cargo fmt --check
cargo clippy --all-targets -- -D warnings
cargo clippy --all-targets --features mps2-full -- -D warnings
cargo clippy --all-targets --features stm32f405 -- -D warnings
cargo clippy --all-targets --features stm32f405,adapter -- -D warnings
for t in "${CORES[@]}"; do
  cargo clippy --all-targets --features mps2-full --target "$t" -- -D warnings
done

echo "== build: mps2-an386 layout (256 KiB flash / 64 KiB RAM) and STM32F405 layout (1 MiB / 128 KiB)"
cargo build --release --features stm32f405
cargo build --release

echo "== a corrupt or incompatible bank is reported and ends with exit code 2"
bad=target/bad-banks
mkdir -p "$bad"
python_free_patch() { # copy $1 to $2 and overwrite byte at offset $3 with the octal escape $4
  cp "$1" "$2"; printf "$4" | dd of="$2" bs=1 seek="$3" conv=notrunc status=none; }
python_free_patch banks/handmade.bin "$bad/checksum.bin" 40 '\377'
python_free_patch banks/handmade.bin "$bad/version.bin" 4 '\002'
head -c 100 banks/handmade.bin > "$bad/truncated.bin"
for b in checksum version truncated; do
  set +e
  out=$(CSP_BANK="$bad/$b.bin" cargo run -q --release 2>/dev/null)
  rc=$?
  set -e
  echo "$b: exit $rc: $out"
  if [ "$rc" != 2 ] || ! grep -q "bank rejected" <<<"$out"; then
    echo "run-qemu-tests: a $b-corrupted bank was not rejected cleanly"; exit 1
  fi
done

echo "== inference firmware on mps2-an386 and on netduinoplus2 (STM32F405)"
cargo run -q --release
CARGO_TARGET_THUMBV7EM_NONE_EABIHF_RUNNER="$NETDUINO" cargo run -q --release --features stm32f405

echo "== on-target tests on mps2-an386 (dev and release), default bank: the trained, exported one"
cargo test
cargo test --release
echo "== on-target tests on netduinoplus2 (STM32F405 layout)"
CARGO_TARGET_THUMBV7EM_NONE_EABIHF_RUNNER="$NETDUINO" cargo test --release --features stm32f405
echo "== adaptation on the device (banks/adapter-cartpole.bin): netduinoplus2 (STM32F405 layout) and"
echo "   mps2-an386 (its whole memory): prior policy, transitions from the plant, adapt, balance"
CARGO_TARGET_THUMBV7EM_NONE_EABIHF_RUNNER="$NETDUINO" cargo test --release --features stm32f405,adapter --test adapt_on_target
cargo test --release --features mps2-full,adapter --test adapt_on_target
echo "== on-target tests with the hand-made bank (banks/handmade.bin: dense networks, coefficients, must balance)"
CSP_BANK=banks/handmade.bin cargo test --release
CSP_BANK=banks/handmade.bin cargo run --release

echo "== on-target tests with the every-operator bank (banks/operators.bin: sin, cos, exp, log, div, mul;"
echo "   golden vectors with NonFiniteObservation and NonFiniteAction errors, one closed loop ending in NaN)"
CSP_BANK=banks/operators.bin cargo test --release
CSP_BANK=banks/operators.bin cargo run --release

echo "== cost report (instructions per action; timings are reported, never asserted)"
# The report compares against the hand-made bank's dense network and hand-written floor.
CSP_BANK=banks/handmade.bin cargo run -q --profile bench-report --features mps2-full --bin report

echo "== size check"
./check-size.sh

echo "== Cortex-M7 (mps2-an500): the M4F's binaries, on-target tests with the three banks and cost report"
CARGO_TARGET_THUMBV7EM_NONE_EABIHF_RUNNER="$AN500" cargo test -q --release
CARGO_TARGET_THUMBV7EM_NONE_EABIHF_RUNNER="$AN500" CSP_BANK=banks/handmade.bin cargo test -q --release
CARGO_TARGET_THUMBV7EM_NONE_EABIHF_RUNNER="$AN500" CSP_BANK=banks/operators.bin cargo test -q --release
CARGO_TARGET_THUMBV7EM_NONE_EABIHF_RUNNER="$AN500" CSP_BANK=banks/handmade.bin \
  cargo run -q --profile bench-report --features mps2-full --bin report

# Every other core: the same firmware, the same on-target tests with the same banks (the golden
# vectors do not change with the target: soft float gives the FPU's bits), the cost report and
# the size check, each under its QEMU board (.cargo/config.toml). The every-operator bank checks
# sin, cos, exp and log in soft float on the M0, M3 and RV32IMAC.
for t in "${CORES[@]}"; do
  echo "== $t: on-target tests with the three banks, inference firmware, cost report, size check"
  CSP_BANK=banks/handmade.bin cargo test -q --release --target "$t"
  # shellcheck disable=SC2046 # test_features prints zero or two words
  CSP_BANK=banks/operators.bin cargo test -q --release --target "$t" $(test_features "$t")
  # shellcheck disable=SC2046
  cargo test -q --release --target "$t" $(test_features "$t")
  cargo run -q --release --target "$t"
  CSP_BANK=banks/handmade.bin cargo run -q --profile bench-report --features mps2-full --bin report --target "$t"
  ./check-size.sh "$t"
done
echo "== firmware stage: ${SECONDS} s"
