#!/usr/bin/env bash
# The Zenoh bridge's cost to the control loop, A B A B (BENCHMARKS.md, "Zenoh bridge").
#
#   A: flexjoint launch (no bridge)
#   B: flexjoint launch --zenoh-listen tcp/127.0.0.1:PORT --wait-remote 30, with a remote logger
#      connected from its own mount namespace (as on another host), pinned to CPU 0 (the
#      logger's), so it costs what a real remote side costs the robot: the bridge and the network.
#
# Per round: the controller's wake-up latency (p50/p99/p99.9/max, from launch --json), missed
# periods; in B rounds also the bridge's CPU time, and the end-to-end latency sample -> file of
# the remote and the local logger (log_time - publish_time of every /joint/sensor record, read with
# the official Python mcap reader; both clocks are this machine's).
#
# Usage: bench/scripts/zenoh-ab.sh [ROUNDS=3] [SECONDS=10]   (release build: target/release/flexjoint)
# Run with nothing else on the machine (figures taken next to a build are not figures).
set -euo pipefail
cd "$(dirname "$0")/../.."
rounds=${1:-3}
secs=${2:-10}
exe=$PWD/target/release/flexjoint
py=$PWD/target/py-mcap/bin/python
work=$(mktemp -d /var/tmp/fj-zab.XXXXXX)
trap 'rm -rf "$work"' EXIT

latency() { # MCAP -> "p50 p99" of log_time - publish_time on /joint/sensor [us]
  "$py" - "$1" <<'PY'
import sys
from mcap.reader import make_reader
d = sorted((m.log_time - m.publish_time) / 1e3 for _s, _c, m in make_reader(open(sys.argv[1], "rb")).iter_messages(topics=["/joint/sensor"]))
q = lambda p: d[min(len(d) - 1, int(p * len(d)))]
print(f"{q(0.5):.0f} {q(0.99):.0f} {len(d)}")
PY
}

printf '%-6s %-4s %9s %9s %9s %9s %7s %9s %22s %22s\n' round arm wake_p50 wake_p99 wake_p999 wake_max missed bridge_cpu "remote e2e p50/p99 us" "local e2e p50/p99 us"
for r in $(seq 1 "$rounds"); do
  for arm in A B; do
    inst="zab${r}${arm}$$"
    out="$work/$inst"
    if [ "$arm" = A ]; then
      "$exe" launch --instance "$inst" --duration "$secs" --out "$out" --json > "$work/report.json" 2> "$work/launch.err"
    else
      port=$(( 20000 + RANDOM % 20000 ))
      taskset -c 0 unshare --mount --propagation private sh -c '
        exec 3<"$0" && mount -t tmpfs tmpfs /dev/shm && mount -t tmpfs tmpfs /tmp &&
        exec /proc/self/fd/3 logger --zenoh-connect "$1" --instance "$2" --out "$3" --connect-timeout 60' \
        "$exe" "tcp/127.0.0.1:$port" "$inst" "$out-remote" > "$work/remote.out" 2>&1 &
      remote=$!
      "$exe" launch --instance "$inst" --duration "$secs" --out "$out" --json \
        --zenoh-listen "tcp/127.0.0.1:$port" --wait-remote 30 > "$work/report.json" 2> "$work/launch.err"
      wait "$remote"
    fi
    "$py" - "$work/report.json" "$arm" "$r" <<'PY' | tr -d '\n'
import json, sys
j = json.load(open(sys.argv[1])); w = j["controller_timing"]["wake_latency"]
b = j.get("bridge") or {}
print(f'{sys.argv[3]:<6} {sys.argv[2]:<4} {w["p50_ns"]/1e3:9.1f} {w["p99_ns"]/1e3:9.1f} {w["p999_ns"]/1e3:9.1f} {w["max_ns"]/1e3:9.1f} {j["controller_timing"]["missed_periods"]:7d} '
      + (f'{b["cpu_s"]:8.2f}s' if b else f'{"-":>9}'), end="")
PY
    if [ "$arm" = B ]; then
      read -r rp50 rp99 _ < <(latency "$out-remote/flexjoint.mcap")
      read -r lp50 lp99 _ < <(latency "$out/flexjoint.mcap")
      printf ' %22s %22s\n' "$rp50 / $rp99" "$lp50 / $lp99"
    else
      printf ' %22s %22s\n' - -
    fi
    rm -rf "$out" "$out-remote"
  done
done
