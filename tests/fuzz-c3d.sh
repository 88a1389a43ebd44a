#!/usr/bin/env bash
# Fuzzes the C3D reader (capture-solver/fuzz, target c3d_read) for a bounded time.
#   tests/fuzz-c3d.sh [SECONDS]      default 60
# Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`). The corpus starts
# from the small shared C3D samples (read in place, copied only to a temporary corpus
# folder outside the repository). Exit status is non-zero when the fuzzer finds a crash;
# the crashing input is left in capture-solver/fuzz/artifacts/c3d_read/.
set -euo pipefail
secs="${1:-60}"
root="$(cd "$(dirname "$0")/.." && pwd)"
if ! cargo +nightly --version >/dev/null 2>&1; then
  echo "fuzz-c3d: the nightly toolchain is missing (rustup toolchain install nightly)" >&2
  exit 2
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "fuzz-c3d: cargo-fuzz is missing (cargo install cargo-fuzz)" >&2
  exit 2
fi
corpus="${C3D_FUZZ_CORPUS:-${TMPDIR:-/tmp}/capture-solver-c3d-corpus}"
mkdir -p "$corpus"
samples="$root/../shared/data/c3d-samples"
if [ -d "$samples" ]; then
  find "$samples" -iname '*.c3d' -size -200k -print0 | while IFS= read -r -d '' f; do
    cp "$f" "$corpus/$(basename "$f" | tr ' ' '_')"
  done
else
  echo "fuzz-c3d: shared data absent ($samples): starting from an empty corpus" >&2
fi
cd "$root/capture-solver"
exec cargo +nightly fuzz run \
  --target-dir "${CARGO_TARGET_DIR:-$root/capture-solver/fuzz/target}" \
  c3d_read "$corpus" -- -max_total_time="$secs" -rss_limit_mb=2048 -max_len=1048576 -timeout=10
