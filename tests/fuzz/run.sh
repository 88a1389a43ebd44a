#!/usr/bin/env bash
# Runs the cargo-fuzz targets of fuzz/ (one per input format), each for a given time.
#   tests/fuzz/run.sh SECONDS [TARGET...]        every target when none is named
# Each target runs under `nice -n FUZZ_NICE` (10 unless set) with libFuzzer's
# -rss_limit_mb=1024 (a single allocation above 1 GB is a crash too), -timeout=10 (an input
# taking more than 10 s is a hang) and a per-target -max_len (see max_len below). Printed
# per target: executions, seconds, crashes found (and the crashing input, left in
# fuzz/artifacts/TARGET/); then one JSON line with every target's figures. The exit status
# is non-zero when any target found a crash, hang or oversized allocation.
#
# Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz --locked`).
# Environment: FUZZ_JOBS (targets run at once, default 1), FUZZ_NICE (niceness of the
# fuzzers, default 10; 19 on a shared machine), CARGO_TARGET_DIR (build folder,
# default fuzz/target), FUZZ_WORK (corpora, default $TMPDIR/capture-solver-fuzz),
# FUZZ_SKIP_BUILD (set: run the targets as last built).
#
# The corpus of a target starts from its committed seeds (fuzz/seeds/TARGET/), its
# committed crash inputs (fuzz/artifacts-replay/TARGET/) and the small files of the shared
# data (../shared/data, read in place and copied only into the working corpus outside the
# repository); what the fuzzer adds stays in FUZZ_WORK for the next run.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
secs="${1:?usage: tests/fuzz/run.sh SECONDS [TARGET...]}"
shift
case "$secs" in '' | *[!0-9]*) echo "fuzz: SECONDS must be a whole number, got '$secs'" >&2; exit 2 ;; esac
if ! cargo +nightly --version >/dev/null 2>&1; then
  echo "fuzz: the nightly toolchain is missing (rustup toolchain install nightly)" >&2
  exit 2
fi
if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
  echo "fuzz: cargo-fuzz is missing (cargo install cargo-fuzz --locked)" >&2
  exit 2
fi
all=$(sed -n 's/^name = "\([a-z0-9_]*\)"$/\1/p' "$root/fuzz/Cargo.toml" | grep -v '^capture-solver-fuzz$')
targets=("$@")
[ ${#targets[@]} -gt 0 ] || mapfile -t targets <<<"$all"
for t in "${targets[@]}"; do
  grep -qx "$t" <<<"$all" || { echo "fuzz: no target '$t' (targets: $(echo $all))" >&2; exit 2; }
done

export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$root/fuzz/target}"
work="${FUZZ_WORK:-${TMPDIR:-/tmp}/capture-solver-fuzz}"
jobs="${FUZZ_JOBS:-1}"
data="$root/../shared/data"
[ -d "$data" ] || echo "fuzz: shared data absent ($data): seeds from the repository only" >&2

echo "fuzz: building the targets (cargo +nightly fuzz build: release, address sanitizer)"
# One build of the library for every target.
# FUZZ_SKIP_BUILD=1 runs the binaries already built (an instrumented build of the library
# takes long on a small machine).
if [ -z "${FUZZ_SKIP_BUILD:-}" ]; then
  (cd "$root" && cargo +nightly fuzz build 2>&1 | tail -n 3) || { echo "fuzz: build failed" >&2; exit 2; }
fi
bin_dir="$CARGO_TARGET_DIR/x86_64-unknown-linux-gnu/release"

# Shared-data files (< 100 KB; .osim < 500 KB) that seed each target, by file name pattern.
shared_seeds() {
  local pattern size=100k
  case "$1" in
    c3d) pattern='*.c3d' ;;
    trc) pattern='*.trc' ;;
    bvh) pattern='*.bvh' ;;
    osim) pattern='*.osim' size=500k ;; # the smallest real model is 388 KB
    ik_setup_xml) pattern='*Setup_IK*.xml' ;;
    scale_setup_xml) pattern='*.xml' ;;
    mot) pattern='*.mot' ;;
    openpose_json) pattern='*_keypoints.json' ;;
    pose2sim_toml) pattern='Calib*.toml' ;;
    process_toml) pattern='Config.toml' ;;
    *) return 0 ;;
  esac
  [ -d "$data" ] || return 0
  # A few per pattern (the smallest), so that startup stays short.
  find "$data" -type f -iname "$pattern" -size "-$size" -printf '%s %p\n' | sort -n | head -n 12 | cut -d' ' -f2-
}

# libFuzzer's -max_len per target (the longest input it makes; a longer seed is cut to it on
# loading). Unset, libFuzzer takes the largest seed's length: for c3d (real takes up to
# 80 KB) and osim (real models of ~400 KB) every mutation then copies and parses a whole
# take or model, and executions per second fall by an order of magnitude. 64 KB keeps the
# header, parameter section and first frames of a C3D, and a whole small model
# (fuzz/seeds/osim); a cut seed still seeds truncated-input paths. Other targets: unset.
max_len() {
  case "$1" in
    c3d | osim) echo 65536 ;;
    *) echo 0 ;;
  esac
}

run_one() {
  local t="$1" corpus="$work/corpus/$t" artifacts="$root/fuzz/artifacts/$t/" log="$work/log/$t.log"
  mkdir -p "$corpus" "$artifacts" "$work/log"
  for d in "$root/fuzz/seeds/$t" "$root/fuzz/artifacts-replay/$t"; do
    [ -d "$d" ] && find "$d" -type f -exec cp -f {} "$corpus/" \;
  done
  while IFS= read -r f; do
    [ -n "$f" ] && cp -f "$f" "$corpus/shared-$(basename "$f" | tr ' ' '_')"
  done < <(shared_seeds "$t")
  local before after start status=0
  before=$(find "$artifacts" -type f | wc -l)
  start=$(date +%s.%N)
  nice -n "${FUZZ_NICE:-10}" "$bin_dir/$t" "$corpus" -max_total_time="$secs" -rss_limit_mb=1024 \
    -timeout=10 -max_len="$(max_len "$t")" -print_final_stats=1 -artifact_prefix="$artifacts" \
    >"$log" 2>&1 || status=$?
  local seconds execs crashes found
  seconds=$(echo "$(date +%s.%N) - $start" | bc)
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
  after=$(find "$artifacts" -type f | wc -l)
  crashes=$((after - before))
  [ "$status" -eq 0 ] || [ "$crashes" -gt 0 ] || crashes=1
  found=$(find "$artifacts" -type f -newer "$log.start" 2>/dev/null | head -n 1)
  printf '%-16s executions %10s   seconds %7.1f   crashes %d %s\n' "$t" "${execs:-?}" "$seconds" "$crashes" "$found"
  if [ "$crashes" -gt 0 ]; then
    grep -m 3 -E 'panicked|ERROR: libFuzzer|SUMMARY|out-of-memory|timeout' "$log" | sed 's/^/    /' || true
  fi
  printf '{"target":"%s","executions":%s,"seconds":%.1f,"crashes":%d,"input":"%s"}\n' \
    "$t" "${execs:-null}" "$seconds" "$crashes" "$found" >"$work/log/$t.json"
}

mkdir -p "$work/log"
echo "fuzz: ${#targets[@]} targets × ${secs} s, ${jobs} at a time; corpora in $work/corpus"
running=0
for t in "${targets[@]}"; do
  touch "$work/log/$t.log.start"
  run_one "$t" &
  running=$((running + 1))
  if [ "$running" -ge "$jobs" ]; then
    wait -n || true
    running=$((running - 1))
  fi
done
wait || true

summary=""
failed=0
for t in "${targets[@]}"; do
  line=$(cat "$work/log/$t.json" 2>/dev/null || echo "{\"target\":\"$t\",\"executions\":null,\"seconds\":null,\"crashes\":1,\"input\":\"no result\"}")
  summary="${summary:+$summary,}$line"
  grep -q '"crashes":0' <<<"$line" || failed=$((failed + 1))
done
echo "{\"seconds_per_target\":$secs,\"targets_with_crashes\":$failed,\"results\":[$summary]}"
[ "$failed" -eq 0 ]
