#!/usr/bin/env bash
# The Panda's controller cycle with the Cartesian impedance against the torque loops alone, A B A B
# (BENCHMARKS.md, "Impedance on the Panda").
#
#   A: config/panda.toml under gravity compensation alone (the torque loops, gravity predicted off
#      the path; no step, no impedance)
#   B: config/panda.toml as shipped (Cartesian impedance at the flange: tip pose, Jacobian, 6 x 7
#      products and the null space, in the sample-to-command path)
#
# Per round, from `launch --json`: the controller's execution time (wake-up to command published)
# p50/p99/p99.9/max, its wake-up latency p99.9, missed periods, the verdict.
#
# Usage: bench/scripts/impedance-ab.sh [ROUNDS=3] [SECONDS=10]   (release build: target/release/flexjoint)
# Run with nothing else on the machine (figures taken next to a build are not figures).
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds=${1:-3}
secs=${2:-10}
exe=$PWD/target/release/flexjoint
work=$(mktemp -d /var/tmp/fj-imp.XXXXXX)
trap 'rm -rf "$work"' EXIT
printf 'base = "%s"\n[scenario]\narm_scenario = "gravity-comp"\ntip_move_m = []\n' "$PWD/config/panda.toml" > "$work/gravity.toml"

printf '%-5s %-3s %-34s %-14s %-7s %s\n' round arm "exec p50/p99/p99.9/max us" "wake p99.9 us" missed verdict
for r in $(seq 1 "$rounds"); do
  for arm in A B; do
    inst="imp${r}${arm}$$"
    cfg=$work/gravity.toml
    [ "$arm" = B ] && cfg=$PWD/config/panda.toml
    "$exe" launch --config "$cfg" --instance "$inst" --duration "$secs" --out "$work/$inst" --json > "$work/report.json" 2> "$work/launch.err" || true
    python3 - "$work/report.json" "$arm" "$r" <<'PY'
import json, sys
j = json.load(open(sys.argv[1]))
c = j["controller_timing"]
us = lambda x, *k: "/".join(f"{x[q] / 1e3:.1f}" for q in k)
print(f"{sys.argv[3]:<5} {sys.argv[2]:<3} {us(c['exec'], 'p50_ns', 'p99_ns', 'p999_ns', 'max_ns'):<34} "
      f"{c['wake_latency']['p999_ns'] / 1e3:<14.1f} {c['missed_periods']:<7} {j['verdict']['verdict']}")
PY
  done
done
