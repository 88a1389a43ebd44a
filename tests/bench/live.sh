#!/usr/bin/env bash
# `live` on loopback at 240 Hz with 12 cameras: a synthetic take (39 markers, 5 % ghosts,
# occlusion) replayed by `live-send` at its rate over TCP, labelled with the demo's model,
# solved with its skeleton, read by `live-subscribe`. Prints one JSON object: latency
# percentiles (receive → written to the subscriber, µs), frames dropped, and the counts.
#
#   tests/bench/live.sh [SECONDS]        (default: 60)
#   LIVE_BEHIND_SECS=0.25 tests/bench/live.sh 30   (the labelling look-behind; default 0.05, as `live`)
#
# Needs a release build (cargo build --release). The work folder is removed at the end.
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN="${CAPTURE_SOLVER_BIN:-$PWD/target/release/capture-solver}"
[ -x "$BIN" ] || { echo "no binary at $BIN: run cargo build --release" >&2; exit 1; }
secs="${1:-60}"
work=$(mktemp -d)
live_pid=""
sub_pid=""
cleanup() {
  [ -n "$live_pid" ] && kill "$live_pid" 2>/dev/null || true
  [ -n "$sub_pid" ] && kill "$sub_pid" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

"$BIN" demo --out "$work/demo" > "$work/demo.log" 2>&1
scene="$work/scene.json"
sed -e "s/\"duration_secs\": [0-9.]*/\"duration_secs\": $secs.0/" \
    -e 's/"rate_hz": [0-9.]*/"rate_hz": 240.0/' \
    -e 's/"cameras": [0-9]*/"cameras": 12/' datasets-synthetic/small-walk/scene.json > "$scene"
"$BIN" synth --config "$scene" --out "$work/take" > "$work/synth.log" 2>&1

"$BIN" live --listen 127.0.0.1:0 --publish 127.0.0.1:0 --rig "$work/take/rig.json" \
  --model "$work/demo/model.json" --skeleton "$work/demo/skeleton.json" \
  --config "$work/demo/settings.toml" --sigma-px 0.2 --behind-secs "${LIVE_BEHIND_SECS:-0.05}" \
  --stats "$work/live.json" \
  > "$work/live.log" 2>&1 &
live_pid=$!
for _ in $(seq 100); do
  grep -q "publishing on" "$work/live.log" 2>/dev/null && break
  sleep 0.1
done
line=$(head -n 1 "$work/live.log")
input=$(echo "$line" | awk '{print $8}' | tr -d ',')
publish=$(echo "$line" | awk '{print $NF}')
"$BIN" live-subscribe --from "$publish" > "$work/sub.json" &
sub_pid=$!
sleep 0.3
"$BIN" live-send --take "$work/take/centroids.cst" --to "$input" > "$work/send.json"
wait "$live_pid"; live_pid=""
wait "$sub_pid"; sub_pid=""
/usr/bin/env python3 - "$work/live.json" "$work/sub.json" "$work/send.json" "$secs" <<'PY'
import json, sys
live, sub, send = (json.load(open(p)) for p in sys.argv[1:4])
print(json.dumps({
    "bench": "live", "take_secs": float(sys.argv[4]), "rate_hz": live["rate_hz"],
    "behind_secs": live["behind_secs"],
    "cameras": live["cameras"], "frames_sent": send["frames_sent"],
    "frames_received": live["frames_received"], "frames_published": live["frames_published"],
    "frames_dropped": live["frames_dropped"], "subscriber_frames": sub["frames"],
    "subscriber_out_of_order": sub["out_of_order"], "latency_us": live["latency_us"],
    "processing_us": live["processing_us"], "sender_late_max_us": send["late_max_us"],
}))
PY
