#!/usr/bin/env bash
# Measures the inference firmware (the `csp-embedded` binary, release, the target's default
# layout) and checks it against size-budget.toml:
#   flash = .vector_table + .text + .rodata + .data
#   RAM   = .data + .bss + .uninit + peak stack (stack painting, read from runs under QEMU with the
#           default bank and with the largest bank the firmware accepts, banks/capacity.bin)
# Section sizes come from the ELF section headers (readelf, from binutils).
# Usage: ./check-size.sh [TARGET] (default thumbv7em-none-eabihf; the firmware runs under the
# target's runner from .cargo/config.toml). A table `[flash.TARGET]` or `[ram.TARGET]` in
# size-budget.toml overrides the common budget for that target; the targets (hard limits) are
# the same for every core.
set -euo pipefail
cd "$(dirname "$0")"

target=${1:-thumbv7em-none-eabihf}
cargo build --release --bin csp-embedded --target "$target"
elf=target/$target/release/csp-embedded

# Size in bytes of section $2 of ELF $1 (0 when absent).
section() {
  local name type addr off size rest
  while read -r name type addr off size rest; do
    if [ "$name" = "$2" ]; then echo $((16#$size)); return; fi
  done < <(readelf -S -W "$1" | sed -nE 's/^ *\[ *[0-9]+\] +//p')
  echo 0
}

# Value of key $2 in table [$1] of size-budget.toml (empty when absent).
lookup() {
  awk -v t="[$1]" -v k="$2" '
    /^\[/ { in_t = ($0 == t) }
    in_t && $1 == k { gsub(/[^0-9]/, "", $3); print $3; exit }
  ' size-budget.toml
}

# Value of key $2 for this target: table [$1.TARGET] when it has the key, else [$1].
budget() {
  local v
  v=$(lookup "$1.$target" "$2")
  [ -n "$v" ] || v=$(lookup "$1" "$2")
  echo "$v"
}

vt=$(section "$elf" .vector_table)
text=$(section "$elf" .text)
rodata=$(section "$elf" .rodata)
data=$(section "$elf" .data)
bss=$(section "$elf" .bss)
uninit=$(section "$elf" .uninit)

run=$(cargo run --release --bin csp-embedded --target "$target" 2>/dev/null) || {
  echo "check-size: the firmware failed under QEMU:"; echo "$run"; exit 1; }
stack_default=$(sed -nE 's/.*stack_peak=([0-9]+).*/\1/p' <<<"$run")
if [ -z "$stack_default" ]; then echo "check-size: no stack_peak in: $run"; exit 1; fi
# The largest bank the firmware accepts (banks/capacity.bin: every policy slot used, the pools
# full; `make-firmware-bank --capacity` remakes it). Same bank type, so same sections; the stack
# is what may grow with a fuller bank.
cap_run=$(CSP_BANK=banks/capacity.bin cargo run --release --bin csp-embedded --target "$target" 2>/dev/null) || {
  echo "check-size: the firmware failed under QEMU with banks/capacity.bin:"; echo "$cap_run"; exit 1; }
stack_capacity=$(sed -nE 's/.*stack_peak=([0-9]+).*/\1/p' <<<"$cap_run")
if [ -z "$stack_capacity" ]; then echo "check-size: no stack_peak in: $cap_run"; exit 1; fi
stack=$(( stack_default > stack_capacity ? stack_default : stack_capacity ))
# Rebuild with the default bank, so the binary left behind is the one measured above.
cargo build --release --bin csp-embedded --target "$target" 2>/dev/null

flash=$((vt + text + rodata + data))
ram=$((data + bss + uninit + stack))
fb=$(budget flash budget_bytes); ft=$(budget flash target_bytes)
rb=$(budget ram budget_bytes); rt=$(budget ram target_bytes)

echo "inference firmware ($elf):"
echo "  flash: $flash bytes = .vector_table $vt + .text $text + .rodata $rodata + .data $data (budget $fb, target < $ft)"
echo "  RAM:   $ram bytes = .data $data + .bss $bss + .uninit $uninit + peak stack $stack (budget $rb, target < $rt)"
echo "         peak stack: default bank $stack_default bytes, largest accepted bank (banks/capacity.bin) $stack_capacity bytes"

fail=0
if [ "$flash" -gt "$fb" ]; then echo "check-size: flash $flash > budget $fb"; fail=1; fi
if [ "$ram" -gt "$rb" ]; then echo "check-size: RAM $ram > budget $rb"; fail=1; fi
if [ "$fb" -ge "$ft" ] || [ "$rb" -ge "$rt" ]; then echo "check-size: a budget is not below its target"; fail=1; fi
if [ "$fail" -ne 0 ]; then exit 1; fi
echo "check-size: within budget"
