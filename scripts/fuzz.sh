#!/usr/bin/env bash
# Fuzzes policy-bank and adapter decoding (and what runs on whatever decodes) with libFuzzer
# (cargo fuzz), seeded with the real banks and adapters the repository holds. Not part of
# `scripts/test.sh` (it needs nightly Rust); the stable regression tests
# `csp-core/tests/fuzz_regressions.rs` and `csp-core/tests/adapter.rs` replay every finding on
# each test run.
#
#   bash scripts/fuzz.sh [RUNS]      # default 10,000,000 executions
#
# A crash is saved by libFuzzer under fuzz/artifacts/TARGET/; copy it to fuzz/regressions/TARGET/
# (committed) so the regression test replays it on every test run.
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${1:-10000000}"

if ! rustup toolchain list | grep -q '^nightly'; then
  rustup toolchain install nightly --profile minimal
fi
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked

# Two targets: `blob` takes whole blobs (frame and checksum included); `payload` takes the payload
# of a correctly framed blob, so mutations get past the checksum into the record decoder.
mkdir -p fuzz/corpus/blob fuzz/corpus/payload
for b in csp-embedded/banks/*.bin fuzz/regressions/blob/* runs/*/bank.bin; do
  [ -f "$b" ] || continue
  case "$b" in */adapter-*.bin) continue ;; esac # adapters seed the adapter targets
  # Named by their path: every run's bank is called bank.bin.
  name=$(tr '/' '_' <<<"$b")
  cp "$b" "fuzz/corpus/blob/$name"
  # The payload target's seeds: the same banks without their 16-byte frame.
  tail -c +17 "$b" > "fuzz/corpus/payload/$name.payload"
done
cp fuzz/regressions/payload/* fuzz/corpus/payload/ 2>/dev/null || true

# The adapter targets' seeds: every adapter a run folder holds (`csp export RUN --adapter
# runs/NAME/adapter.bin`), whole and without its frame.
mkdir -p fuzz/corpus/adapter fuzz/corpus/adapter_payload
for a in csp-embedded/banks/adapter-*.bin runs/*/adapter.bin fuzz/regressions/adapter/*; do
  [ -f "$a" ] || continue
  name=$(tr '/' '_' <<<"$a")
  cp "$a" "fuzz/corpus/adapter/$name"
  tail -c +17 "$a" > "fuzz/corpus/adapter_payload/$name.payload"
done
cp fuzz/regressions/adapter-payload/* fuzz/corpus/adapter_payload/ 2>/dev/null || true

cd fuzz
for target in blob payload; do
  echo "== fuzz target $target: $runs executions"
  # -max_len covers the largest committed bank with room to grow.
  cargo +nightly fuzz run "$target" --release "corpus/$target" -- \
    -runs="$runs" -max_len=8192 -print_final_stats=1 -rss_limit_mb=4096
done
# An adapter at CartPole's quick sizes is about 350 KB; the fuzzer mostly mutates its header, so
# a smaller limit keeps each execution short while covering every header field.
for target in adapter adapter_payload; do
  echo "== fuzz target $target: $runs executions"
  cargo +nightly fuzz run "$target" --release "corpus/$target" -- \
    -runs="$runs" -max_len=65536 -print_final_stats=1 -rss_limit_mb=4096
done
