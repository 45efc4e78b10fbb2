#!/usr/bin/env python3
"""What the Python driver's design rests on, measured (docs/DRIVER.md, BENCHMARKS.md):

1. the iceoryx2 bindings' `Listener.timed_wait(timeout)` with no event: how long it really sleeps;
2. the same wait woken by an event sent 1 ms later from another thread;
3. one 1 ms RK4 advance of the paper's joint in CPython (examples/python/plant.py).

Usage: target/py-iox/bin/python bench/scripts/py-driver-costs.py   (the venv of
examples/python/requirements.txt; `cargo test --test driver` makes it). Nothing else running.
"""
import os
import sys
import threading
import time

import iceoryx2 as iox2

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "examples", "python"))
import flexjoint_contract as fj  # noqa: E402
import plant  # noqa: E402

iox2.set_log_level(iox2.LogLevel.Error)
node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
event = node.service_builder(iox2.ServiceName.new(f"fj-probe-{os.getpid()}")).event().open_or_create()
listener = event.listener_builder().create()
notifier = event.notifier_builder().create()

for us in (100, 270, 500, 900):
    t = time.perf_counter_ns()
    listener.timed_wait(iox2.Duration.from_micros(us))
    print(f"timed_wait({us} us), no event: slept {(time.perf_counter_ns() - t) / 1e3:.0f} us")

for _ in range(3):
    th = threading.Thread(target=lambda: (time.sleep(0.001), notifier.notify()))
    t = time.perf_counter_ns()
    th.start()
    listener.timed_wait(iox2.Duration.from_millis(100))
    print(f"timed_wait(100 ms), event sent after 1 ms: woke after {(time.perf_counter_ns() - t) / 1e3:.0f} us")
    th.join()

joint = plant.FlexibleJoint(fj.load_config(None))
x, n = [0.0] * 4, 1000
t = time.perf_counter()
for i in range(n):
    x = joint.advance(x, i * 1e-3, 1e-3, 0.1)
print(f"one 1 ms RK4 advance of the paper's joint: {(time.perf_counter() - t) / n * 1e6:.1f} us (mean of {n})")

listener.delete()
notifier.delete()
