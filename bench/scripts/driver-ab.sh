#!/usr/bin/env bash
# The shipped Python driver against plant-sim, A B A B (BENCHMARKS.md, "An external driver").
#
#   A: flexjoint launch                      (plant-sim runs the joint)
#   B: flexjoint launch --external-plant -- target/py-iox/bin/python examples/python/plant.py
#
# Per round, from the run's reports: the plant side's tick latency (wake - tick) and, for the
# Python driver, its publish latency after the tick (its log line; plant-sim publishes right after
# its wake-up and does not time the send apart); the loop delay (command arrival - stamp of the
# sample it answers, the plant side's report); the controller's sensor age and late samples; the
# verdict. Both sides are pinned and SCHED_FIFO as the config says (plant on CPU 0 at 70).
#
# Usage: bench/scripts/driver-ab.sh [ROUNDS=3] [SECONDS=10]   (release build: target/release/flexjoint;
# the venv target/py-iox holds examples/python/requirements.txt: `cargo test --test driver` makes it)
# Run with nothing else on the machine (figures taken next to a build are not figures).
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds=${1:-3}
secs=${2:-10}
exe=$PWD/target/release/flexjoint
py=$PWD/target/py-iox/bin/python
work=$(mktemp -d /var/tmp/fj-dab.XXXXXX)
trap 'rm -rf "$work"' EXIT

printf '%-5s %-3s %-26s %-26s %-28s %-22s %5s %s\n' round arm "tick lat p50/p99/max us" "publish p50/p99/max us" "loop delay p50/p99/p99.9/max" "sensor age p50/p99 us" late verdict
for r in $(seq 1 "$rounds"); do
  for arm in A B; do
    inst="dab${r}${arm}$$"
    out="$work/$inst"
    if [ "$arm" = A ]; then
      "$exe" launch --instance "$inst" --duration "$secs" --out "$out" --json > "$work/report.json" 2> "$work/launch.err" || true
    else
      "$exe" launch --instance "$inst" --duration "$secs" --out "$out" --json --external-plant -- \
        "$py" examples/python/plant.py > "$work/report.json" 2> "$work/launch.err" || true
    fi
    python3 - "$work/report.json" "$out" "$arm" "$r" <<'PY'
import json, re, sys, os
j = json.load(open(sys.argv[1])); out = sys.argv[2]
p = json.load(open(os.path.join(out, "plant_report.json")))
us = lambda x, *k: "/".join(f"{x[q] / 1e3:.0f}" for q in k)
t, d, a = p["tick_latency"], p["loop_delay"], j["controller_timing"]["sensor_age"]
pub = "-"
log = os.path.join(out, "driver.log")
if os.path.exists(log):
    m = re.search(r"publish latency after the tick p50 ([\d.]+) us, p99 ([\d.]+) us, max ([\d.]+) us", open(log).read())
    pub = "/".join(f"{float(v):.0f}" for v in m.groups()) if m else "?"
print(f'{sys.argv[4]:<5} {sys.argv[3]:<3} {us(t, "p50_ns", "p99_ns", "max_ns"):<26} {pub:<26} '
      f'{us(d, "p50_ns", "p99_ns", "p999_ns", "max_ns"):<28} {us(a, "p50_ns", "p99_ns"):<22} '
      f'{j["controller_timing"]["late_samples"]:5d} {j["verdict"]["verdict"]}')
PY
  done
done
