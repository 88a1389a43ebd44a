#!/usr/bin/env bash
# Peak resident memory and cost per frame of each step on synthetic takes of several
# lengths (12 cameras, 240 Hz, 39 markers, 5 % ghosts, occlusion), and `process` on one
# core against two, side by side. Prints one JSON object per line.
#
#   tests/bench/memory.sh [SECONDS ...]        (default: 60 600)
#
# Needs a release build (cargo build --release) and GNU time (/usr/bin/time). A 600 s take
# is 1.6 GB of centroids; the work folder is removed at the end.
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN="${CAPTURE_SOLVER_BIN:-$PWD/target/release/capture-solver}"
[ -x "$BIN" ] || { echo "no binary at $BIN: run cargo build --release" >&2; exit 1; }
[ -x /usr/bin/time ] || { echo "GNU time (/usr/bin/time) is needed" >&2; exit 1; }
durations=("$@")
[ ${#durations[@]} -gt 0 ] || durations=(60 600)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# peak RSS (MiB) and wall seconds of a command, from GNU time
measure() {
  local log="$1"; shift
  /usr/bin/time -f "%M %e" -o "$log.time" "$@" > "$log" 2>&1
  read -r kb secs < "$log.time"
  echo "$(awk -v k="$kb" 'BEGIN{printf "%.1f", k/1024}') $secs"
}

"$BIN" demo --out "$work/demo" > "$work/demo.log" 2>&1
for secs in "${durations[@]}"; do
  scene="$work/scene-$secs.json"
  sed -e "s/\"duration_secs\": [0-9.]*/\"duration_secs\": $secs.0/" \
      -e 's/"rate_hz": [0-9.]*/"rate_hz": 240.0/' \
      -e 's/"cameras": [0-9]*/"cameras": 12/' datasets-synthetic/small-walk/scene.json > "$scene"
  frames=$((secs * 240))
  read -r rss wall < <(measure "$work/synth-$secs.log" "$BIN" synth --config "$scene" --out "$work/take-$secs")
  echo "{\"step\":\"synth\",\"take_secs\":$secs,\"frames\":$frames,\"peak_rss_mib\":$rss,\"wall_s\":$wall}"
  for cores in 1 2; do
    cpus=0; [ "$cores" = 2 ] && cpus=0,1
    rm -rf "$work/run-$secs"
    read -r rss wall < <(measure "$work/process-$secs-$cores.log" taskset -c "$cpus" "$BIN" process \
      --centroids "$work/take-$secs/centroids.cst" --rig "$work/take-$secs/rig.json" \
      --model "$work/demo/model.json" --skeleton "$work/demo/skeleton.json" \
      --config "$work/demo/settings.toml" --out "$work/run-$secs")
    us=$(awk -v w="$wall" -v f="$frames" -v c="$cores" 'BEGIN{printf "%.1f", w*1e6/f*c}')
    echo "{\"step\":\"process\",\"take_secs\":$secs,\"frames\":$frames,\"cores\":$cores,\"peak_rss_mib\":$rss,\"wall_s\":$wall,\"us_per_frame_per_core\":$us}"
  done
  rm -rf "$work/take-$secs" "$work/run-$secs"
done
