#!/usr/bin/env bash
# The Panda preset's loop delay against the controller's phase offset (BENCHMARKS.md, "The Panda's
# phase offset"): `launch` of config/panda.toml with `timing.controller_phase_offset_s` set to each
# offset, ROUNDS rounds in a shuffled order per round, a 5 s cyclictest on the loop's CPU after each
# round (the host's own tail, for reading the rounds).
#
# Per run, from its plant_report.json and controller_report.json: exit code (0 OK, 3 DEGRADED),
# loop delay p50/p99/p99.9/max, the controller's wake-up p99.9, the plant's tick p99.9, late samples.
#
# Usage: bench/scripts/phase-sweep.sh [ROUNDS=5] [OFFSETS_US="50 75 100 125"]
#        (release build: target/release/flexjoint; cyclictest from rt-tests, root for SCHED_FIFO)
# Run with nothing else on the machine (figures taken next to a build are not figures).
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds=${1:-5}
offsets=${2:-"50 75 100 125"}
exe=$PWD/target/release/flexjoint
work=$(mktemp -d /var/tmp/fj-phase.XXXXXX)
trap 'rm -rf "$work"' EXIT
for us in $offsets; do
  printf 'base = "%s"\n[timing]\ncontroller_phase_offset_s = %s\n' "$PWD/config/panda.toml" "$(python3 -c "print($us * 1e-6)")" > "$work/phi$us.toml"
done
printf '%-7s %-4s %-28s %-15s %-15s %s\n' "phi us" rc "loop delay p50/p99/p99.9/max" "wake p99.9 us" "tick p99.9 us" "late"
for r in $(seq 1 "$rounds"); do
  for us in $(printf '%s\n' $offsets | shuf); do
    out=$work/run$r-$us
    rc=0
    "$exe" launch --config "$work/phi$us.toml" --instance "phase$r$us$$" --out "$out" > "$work/launch.log" 2>&1 || rc=$?
    python3 - "$out" "$rc" "$us" <<'PY'
import json, sys
out, rc, us = sys.argv[1:4]
p = json.load(open(out + "/plant_report.json")); c = json.load(open(out + "/controller_report.json"))
d, w, t = p["loop_delay"], c["wake_latency"], p["tick_latency"]
u = lambda x: round(x / 1000)
print(f"{us:<7} {rc:<4} {u(d['p50_ns'])}/{u(d['p99_ns'])}/{u(d['p999_ns'])}/{u(d['max_ns']):<15} {u(w['p999_ns']):<15} {u(t['p999_ns']):<15} {c['late_samples']}")
PY
  done
  if command -v cyclictest > /dev/null; then
    cyclictest --priority=80 --policy=fifo --interval=1000 --affinity=1 --threads=1 --loops=5000 \
      --histogram=2000 --quiet --mlockall --latency=0 --json="$work/ct.json" > /dev/null 2>&1 || true
    python3 - "$work/ct.json" <<'PY'
import json, sys
t = json.load(open(sys.argv[1]))["thread"]["0"]; h = t["histogram"]; n = sum(h.values()); acc = 0; q = {}
for k in sorted(h, key=int):
    acc += h[k]
    for p in (0.5, 0.99, 0.999):
        q.setdefault(p, int(k)) if acc >= p * n else None
print(f"  cyclictest p50/p99/p99.9/max {q[0.5]}/{q[0.99]}/{q[0.999]}/{t['max']} us")
PY
  fi
done
