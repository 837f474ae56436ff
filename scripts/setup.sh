#!/usr/bin/env bash
# Installs what the builds and tests need on a fresh Debian machine: the bare-metal Rust targets
# (Cortex-M0, M3, M4F/M7, M33 and RV32IMAC), QEMU for the on-target tests (qemu-system-arm, and
# qemu-system-riscv32 from qemu-system-misc), and cmake with a C++ compiler for Box2D
# (lunarlander-g), and a Slurm cluster for the tests of `csp grid slurm` (scripts/slurm-local.sh:
# slurmctld, slurmd, munge, and slurmdbd on MariaDB, since sacct needs the accounting database).
# Idempotent: does nothing that is already done.
set -euo pipefail

targets=(thumbv6m-none-eabi thumbv7m-none-eabi thumbv7em-none-eabihf thumbv8m.main-none-eabihf
  riscv32imac-unknown-none-elf)
installed=$(rustup target list --installed)
for t in "${targets[@]}"; do
  grep -qx "$t" <<<"$installed" || rustup target add "$t"
done
rustup component list --installed | grep -q '^clippy' || rustup component add clippy
rustup component list --installed | grep -q '^rustfmt' || rustup component add rustfmt

apt_pkgs=()
command -v qemu-system-arm >/dev/null || apt_pkgs+=(qemu-system-arm)
command -v qemu-system-riscv32 >/dev/null || apt_pkgs+=(qemu-system-misc)
# Box2D (the wrapped2d crate of lunarlander-g) builds with cmake and a C++ compiler.
command -v cmake >/dev/null || apt_pkgs+=(cmake)
command -v c++ >/dev/null || apt_pkgs+=(g++)
# Slurm (22.05 on Debian 12): the tests start their own daemons with scripts/slurm-local.sh.
command -v slurmctld >/dev/null || apt_pkgs+=(slurmctld)
command -v slurmd >/dev/null || apt_pkgs+=(slurmd)
command -v slurmdbd >/dev/null || apt_pkgs+=(slurmdbd)
command -v sbatch >/dev/null || apt_pkgs+=(slurm-client)
command -v munged >/dev/null || apt_pkgs+=(munge)
command -v mariadbd >/dev/null || apt_pkgs+=(mariadb-server)
if [ ${#apt_pkgs[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO=sudo
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${apt_pkgs[@]}"
fi
