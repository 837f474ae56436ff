#!/usr/bin/env bash
# Runs every test of the project: formatting and lints, the host workspace's tests (unit,
# property, Gymnasium parity, CLI, end-to-end), `csp grid slurm` on a one-node Slurm cluster
# started on this machine, the no_std builds of csp-core for every firmware
# target, and the firmware's on-target tests, cost report and size budget under QEMU on every
# core (Cortex-M0, M3, M4F, M7, M33 and RV32IMAC).
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/setup.sh

# A clean run gains nothing from incremental caches (~0.8 GB of disk); a caller may still set it.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"

echo "== format and lints"
cargo fmt --all -- --check
(cd csp-embedded && cargo fmt --all -- --check)
cargo clippy --workspace --all-targets -- -D warnings
# The API docs of the two libraries, with every intra-doc link resolved.
RUSTDOCFLAGS="-D warnings" cargo doc -q --no-deps -p csp-core -p csp-host

echo "== csp-core builds without std for Cortex-M0+, M3, M4F, M33 and RV32IMAC"
for t in thumbv6m-none-eabi thumbv7m-none-eabi thumbv7em-none-eabihf thumbv8m.main-none-eabihf \
    riscv32imac-unknown-none-elf; do
  cargo build -q -p csp-core --features plants --target "$t"
done
if cargo tree -p csp-core --features plants --target thumbv6m-none-eabi -e features,normal \
    | grep -q 'feature "std"'; then
  echo "csp-core pulls a std feature on thumbv6m-none-eabi:" >&2
  cargo tree -p csp-core --features plants --target thumbv6m-none-eabi -e features,normal >&2
  exit 1
fi

echo "== host tests"
cargo test --workspace

echo "== csp grid on a one-node Slurm cluster on this machine (scripts/slurm-local.sh)"
cargo test -p csp-host --test grid_slurm -- --ignored --nocapture

echo "== MuJoCo envs (feature mujoco): unit tests and Gymnasium parity"
bash scripts/setup-mujoco.sh
cargo clippy -p csp-host --all-targets --features mujoco -- -D warnings
cargo test -p csp-host --features mujoco --lib
cargo test -p csp-host --features mujoco --test mujoco_parity --test cli_env --test hostile

echo "== firmware under QEMU, every core"
bash csp-embedded/run-qemu-tests.sh

echo "== disk: $(du -sh target | cut -f1) in target/, $(df -h . | awk 'NR==2 {print $4}') left on the device"
