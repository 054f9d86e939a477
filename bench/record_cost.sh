#!/usr/bin/env bash
# Recording's cost on the plant: `pvi run --config config/robotino.toml` with the recorder on
# (A) and off (B), alternated PAIRS times (the machine is noisy), each run in its own folder
# under OUT; prints the plant's tick lateness (jitter) and the query round trip of every run
# from its plant-summary.json. Usage: bench/record_cost.sh [PAIRS=2] [OUT=target/record-cost]
set -euo pipefail
pairs=${1:-2}
out=${2:-target/record-cost}
pvi=./target/release/pvi
mkdir -p "$out"
for i in $(seq 1 "$pairs"); do
  for arm in on off; do
    enabled=$([ "$arm" = on ] && echo true || echo false)
    dir="$out/$i-$arm"
    rm -rf "$dir"
    "$pvi" run --config config/robotino.toml --run-dir "$dir" --set record.enabled="$enabled" \
      > "$dir.log" 2>&1
    python3 - "$dir" "$arm" <<'PY'
import json, sys
d, arm = sys.argv[1], sys.argv[2]
p = json.load(open(f"{d}/plant-summary.json"))
us = lambda ns: ns / 1000
t, r = p["tick_lateness"], p["roundtrip"]
print(f"{d:28} recorder {arm:3}  tick lateness p50 {us(t['p50_ns']):7.1f} p99 {us(t['p99_ns']):7.1f} "
      f"max {us(t['max_ns']):7.1f} µs ({t['count']} ticks)  round trip p50 {us(r['p50_ns']):6.1f} "
      f"p99 {us(r['p99_ns']):6.1f} max {us(r['max_ns']):6.1f} µs ({r['count']} queries), "
      f"misses {p['deadline_misses']}, overruns {p['overruns']}")
PY
  done
done
