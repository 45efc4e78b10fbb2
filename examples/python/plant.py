#!/usr/bin/env python3
"""An example joint driver in Python: the paper's flexible joint in place of `plant-sim`.

It honours the driver contract (docs/DRIVER.md) with nothing but the generated contract module
(`flexjoint_contract.py`, from `flexjoint contract --python`) and the official iceoryx2 bindings
(`pip install -r examples/python/requirements.txt`):

- start: open the ports with the contract's QoS, wait for the controller and the logger (the
  start handshake), connect, then publish sample 0;
- real time: a sample every `timing.period_s` on CLOCK_MONOTONIC, each stamped on the absolute grid
  t0 + k T and sent at its tick (absolute `clock_nanosleep`); a command is applied when it arrives
  (zero-order hold from its arrival, as plant-sim does); ticks it woke too late for are skipped,
  counted, and integrated through;
- lockstep (`--lockstep`): sample k, wait for the command answering k, apply it for one period;
- every duty: the command watchdog (`plant.command_watchdog_s`: zero torque, WATCHDOG_SAFE_TORQUE),
  STALE_SENSOR commands ask for the safe state (zero torque), implausible commands or commands for
  another joint count are rejected (COMMAND_REJECTED, the previous torque kept), the safety limits
  (`plant.link_angle_limit_rad`, `plant.link_velocity_limit_rad_per_s`) stop the joint
  (SAFETY_STOP), a SHUTDOWN command ends the run, and the run always ends with a sample flagged
  SHUTDOWN (also on SIGINT/SIGTERM), leaving no iceoryx2 files behind.

The model is the one of plant-sim (docs/PHYSICS.md): state x = [q, q', theta_m, theta_m'],
  tau = ks (theta_m/n - q)                       (3)
  Jl q'' = tau - m g l sin q - bl q'             (1)
  Jm theta_m'' = tau_m - bm theta_m' - tau/n - rho_m(t)   (2'), eq. (2) with tau/n
with fixed-step RK4 (`plant.integration_step_s`), the disturbance of `[disturbance]`, ideal sensors
(no noise, no quantisation: a simplification of this example), the motor torque clamped at
`plant.motor_torque_limit_nm`. One joint: an `[arm]` config is refused (plant-sim models arms).

Run it in place of plant-sim: `cargo run --release -- launch --external-plant -- python3
examples/python/plant.py` (launch passes the instance, config and handshake in the environment),
or by hand beside a logger and a controller: `python3 examples/python/plant.py --instance NAME
[--config F]`.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import signal
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import flexjoint_contract as fj  # noqa: E402  (the generated contract beside this file)

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
_libc = ctypes.CDLL(None, use_errno=True)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def say(*args, file=None, flush=True) -> None:
    """Print, but never die of it: a closed stdout or stderr (a pipe gone, a full disk) must not
    take the joint down mid-run."""
    try:
        print(*args, file=file or sys.stdout, flush=flush)
    except (OSError, ValueError):
        pass


def now_ns() -> int:
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def sleep_until(t_ns: int) -> None:
    """Absolute sleep on CLOCK_MONOTONIC (the bindings have none): no drift, whatever the loop costs."""
    ts = _Timespec(t_ns // 1_000_000_000, t_ns % 1_000_000_000)
    while _libc.clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None) == 4:  # EINTR
        if stop_signal is not None:
            return


stop_signal = None


def _on_signal(sig, _frame):
    global stop_signal
    stop_signal = sig


class FlexibleJoint:
    """The paper's joint, eqs. (1)-(3) with eq. (2) as tau/n, integrated with RK4."""

    def __init__(self, cfg: dict):
        j, d, p = cfg["joint"], cfg["disturbance"], cfg["plant"]
        self.ks = j["stiffness_nm_per_rad"]
        self.n = j["gear_ratio"]
        self.jl = j["link_inertia_kgm2"]
        self.jm = j["motor_inertia_kgm2"]
        self.bm = j["motor_damping_nms_per_rad"]
        self.bl = j["link_damping_nms_per_rad"]
        self.mgl = j["link_mass_kg"] * j["gravity_m_per_s2"] * j["link_length_m"]
        b = self.ks / (self.n * self.jm)
        # rho_m(t) = offset + A sin(w t) at the motor; "lumped" adds d to rho of eq. (7), which is a
        # motor torque d/b (docs/PHYSICS.md).
        scale = 1.0 if d["placement"] == "motor" else 1.0 / b
        self.rho = (d["offset"] * scale, d["amplitude"] * scale, d["frequency_rad_per_s"])
        self.jn = cfg["controller"]["nominal_link_inertia_kgm2"]
        self.h = p["integration_step_s"]
        self.tau_limit = p["motor_torque_limit_nm"]

    def torque(self, x) -> float:
        return self.ks * (x[2] / self.n - x[0])

    def energy(self, x) -> float:
        s = x[2] / self.n - x[0]
        return 0.5 * self.jl * x[1] ** 2 + 0.5 * self.jm * x[3] ** 2 + 0.5 * self.ks * s * s + self.mgl * (1.0 - math.cos(x[0]))

    def rho_m(self, t: float) -> float:
        """The load torque at the motor (its motor equivalent for "lumped") [Nm]."""
        return self.rho[0] + self.rho[1] * math.sin(self.rho[2] * t)

    def input_disturbance_nm(self, x, t: float) -> float:
        """What the DOB estimates (docs/PHYSICS.md §4): d = -rho_m - bm theta_m' + n Jm [(m g l sin q
        + bl q')/Jl + tau (1/Jn - 1/Jl)], with the controller's nominal link inertia Jn."""
        tau = self.torque(x)
        link = self.mgl * math.sin(x[0]) + self.bl * x[1]
        return -self.rho_m(t) - self.bm * x[3] + self.n * self.jm * (link / self.jl + tau * (1.0 / self.jn - 1.0 / self.jl))

    def _f(self, x, t, tau_m):
        tau = self.ks * (x[2] / self.n - x[0])
        rho = self.rho_m(t)
        return (
            x[1],
            (tau - self.mgl * math.sin(x[0]) - self.bl * x[1]) / self.jl,
            x[3],
            (tau_m - self.bm * x[3] - tau / self.n - rho) / self.jm,
        )

    def advance(self, x, t, dt, tau_m):
        """The state dt seconds after (x, t) under the held motor torque tau_m (RK4, steps <= h)."""
        if dt <= 0.0:
            return x
        steps = max(1, math.ceil(dt / self.h - 1e-9))
        h = dt / steps
        for i in range(steps):
            ti = t + i * h
            k1 = self._f(x, ti, tau_m)
            k2 = self._f([x[j] + 0.5 * h * k1[j] for j in range(4)], ti + 0.5 * h, tau_m)
            k3 = self._f([x[j] + 0.5 * h * k2[j] for j in range(4)], ti + 0.5 * h, tau_m)
            k4 = self._f([x[j] + h * k3[j] for j in range(4)], ti + h, tau_m)
            x = [x[j] + h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]) for j in range(4)]
        return x


class Driver:
    """The duties of docs/DRIVER.md around the model: samples out, commands in, flags."""

    def __init__(self, cfg: dict, ports: fj.DriverPorts, joint: FlexibleJoint):
        self.cfg, self.ports, self.joint = cfg, ports, joint
        self.period_s = cfg["timing"]["period_s"]
        self.period_ns = round(self.period_s * 1e9)
        self.watchdog_periods = round(cfg["plant"]["command_watchdog_s"] / self.period_s)
        self.q_limit = cfg["plant"]["link_angle_limit_rad"]
        self.v_limit = cfg["plant"]["link_velocity_limit_rad_per_s"]
        self.x = [0.0, 0.0, 0.0, 0.0]  # at rest hanging down, tau = 0
        self.tau_m = 0.0
        self.k = 0  # the next tick's index on the grid t0 + k T
        self.seq = 0  # the next sample's seq: +1 per sample sent (a missed tick sends none)
        self.status = 0
        self.commander = None  # the first command's seq stream is the commander's
        self.last_command_tick = 0
        self.cmd_seq = 2**64 - 1
        self.cmd_delay_ns = 0
        self.stamps = {}  # seq -> stamp of the last samples, for the loop delay
        self.loop_delays = []
        self.tick_latencies = []
        self.publish_latencies = []  # tick -> sample sent [ns]
        self.watchdog_trips = 0
        self.watchdog_since = None  # tick the watchdog fired at, while it holds
        self.longest_watchdog_ticks = 0
        self.max_abs_tau_m = 0.0
        self.end = "scenario_complete"
        self.counts = {"samples": 0, "commands_applied": 0, "commands_rejected": 0, "missed_ticks": 0, "late_publish": 0}
        self.shutdown_asked = False
        self.skip_shutdown = False

    def sample(self, stamp_ns: int, extra_status: int = 0):
        x = self.x
        s = fj.JointSensorSample(seq=self.seq, stamp_ns=stamp_ns, sim_time_s=self.k * self.period_s, joint_count=1)
        s.status = self.status | extra_status
        s.tau_nm[0] = self.joint.torque(x)
        s.motor_angle_rad[0], s.motor_velocity_rad_s[0] = x[2], x[3]
        s.link_angle_rad[0], s.link_velocity_rad_s[0] = x[0], x[1]
        t = fj.PlantTruth(seq=self.seq, stamp_ns=stamp_ns, sim_time_s=s.sim_time_s, joint_count=1, status=s.status)
        t.cmd_seq, t.loop_delay_ns, t.energy_j = self.cmd_seq, self.cmd_delay_ns, self.joint.energy(x)
        t.q_rad[0], t.q_rate_rad_s[0], t.theta_m_rad[0], t.theta_m_rate_rad_s[0] = x
        t.tau_true_nm[0], t.tau_m_applied_nm[0] = s.tau_nm[0], self.tau_m
        t.disturbance_nm[0] = self.joint.rho_m(s.sim_time_s)
        t.disturbance_equiv_nm[0] = self.joint.input_disturbance_nm(x, s.sim_time_s)
        return s, t

    def publish(self, stamp_ns: int, extra_status: int = 0) -> None:
        s, t = self.sample(stamp_ns, extra_status)
        self.ports.publish(s, t)
        self.stamps[self.seq] = stamp_ns
        self.stamps.pop(self.seq - 64, None)
        self.counts["samples"] += 1
        self.seq += 1
        self.k += 1

    def take(self, cmds, arrival_ns: int) -> bool:
        """Apply the newest acceptable command of `cmds`; True if one was applied."""
        applied = False
        for c in cmds:
            if c.flags & fj.MotorCommand.SHUTDOWN:
                self.shutdown_asked = True
                return applied
            tau = c.tau_m_nm[0]
            if c.joint_count != 1 or not math.isfinite(tau) or abs(tau) > 1e6:
                self.counts["commands_rejected"] += 1
                self.status |= fj.JointSensorSample.COMMAND_REJECTED
                continue
            self.status &= ~fj.JointSensorSample.COMMAND_REJECTED
            stale = c.flags & fj.MotorCommand.STALE_SENSOR
            self.tau_m = 0.0 if stale else max(-self.joint.tau_limit, min(self.joint.tau_limit, tau))
            self.max_abs_tau_m = max(self.max_abs_tau_m, abs(self.tau_m))
            self.cmd_seq = c.seq
            if c.sensor_seq in self.stamps:
                self.cmd_delay_ns = max(0, arrival_ns - self.stamps[c.sensor_seq])
                self.loop_delays.append(self.cmd_delay_ns)
            applied = True
        if applied:
            self.counts["commands_applied"] += 1
            self.last_command_tick = self.k
            self.status &= ~fj.JointSensorSample.WATCHDOG_SAFE_TORQUE
            if self.watchdog_since is not None:
                self.longest_watchdog_ticks = max(self.longest_watchdog_ticks, self.k - self.watchdog_since)
                self.watchdog_since = None
        return applied

    def watchdog(self) -> None:
        """No command for `plant.command_watchdog_s`: the safe state (zero torque), flagged."""
        if self.k - self.last_command_tick > self.watchdog_periods:
            self.tau_m = 0.0
            self.status |= fj.JointSensorSample.WATCHDOG_SAFE_TORQUE
            if self.watchdog_since is None:
                self.watchdog_trips += 1
                self.watchdog_since = self.k

    def note_end(self) -> None:
        """Why the run ends, as plant-sim's report says it (`PlantEnd`)."""
        if "safety_stop" in self.end:
            return
        if stop_signal is not None:
            self.end = {"signal": stop_signal}
        elif self.shutdown_asked:
            self.end = "controller_shutdown"

    def report(self, mode: str, rt: dict) -> dict:
        """The run's report in plant-sim's schema (`plant_report.json`, docs/DRIVER.md): launch
        reads it from the run directory, with the loop delay the stack cannot measure itself."""
        c = self.counts
        return {
            "mode": mode,
            "samples_published": c["samples"],
            "commands_applied": c["commands_applied"],
            "commands_rejected": c["commands_rejected"],
            "publish_failures": 0,
            "missed_ticks": c["missed_ticks"],
            "command_seq_gaps": 0,
            "loop_delay": percentiles(self.loop_delays if mode == "real-time" else []),
            "end": self.end,
            # The Python bindings cannot tell publishers apart (no list_publishers): not counted.
            "commands_from_second_publisher": 0,
            "watchdog_trips": self.watchdog_trips,
            "longest_watchdog_safe_torque_ms": self.longest_watchdog_ticks * self.period_s * 1e3,
            "max_abs_applied_torque_nm": self.max_abs_tau_m,
            "tick_latency": percentiles(self.tick_latencies),
            **rt,
        }

    def safety_stop(self) -> bool:
        """Beyond a safety limit (or non-finite): zero torque, SAFETY_STOP on the last sample, exit 1."""
        x = self.x
        if abs(x[0]) <= self.q_limit and abs(x[1]) <= self.v_limit and all(map(math.isfinite, x)):
            return False
        self.status |= fj.JointSensorSample.SAFETY_STOP
        self.tau_m = 0.0
        self.end = {"safety_stop": f"link state beyond its limits: q {x[0]} rad, q' {x[1]} rad/s"}
        say(f"plant.py: SAFETY STOP at t = {self.k * self.period_s:.3f} s: q {x[0]} rad, q' {x[1]} rad/s", file=sys.stderr)
        return True

    def run_real_time(self, duration_s: float) -> int:
        T = self.period_ns
        ticks = round(duration_s / self.period_s)
        guard_ns = T // 5  # stop looking for a command this long before the tick, then sleep to it
        phase_ns = round(self.cfg["timing"]["controller_phase_offset_s"] * 1e9)
        poll_ns = 20_000
        t0 = now_ns() + 2 * T
        tick = t0
        while True:
            sleep_until(tick)
            late = now_ns() - tick
            self.tick_latencies.append(max(0, late))
            if late >= T:  # woke too late for whole ticks: integrate through them, count them
                skipped = late // T
                self.x = self.joint.advance(self.x, self.k * self.period_s, skipped * self.period_s, self.tau_m)
                self.k += skipped
                tick += skipped * T
                self.counts["missed_ticks"] += skipped
            stop = self.safety_stop()
            end = stop or self.k >= ticks or stop_signal is not None or self.shutdown_asked
            self.note_end()
            if end and self.skip_shutdown:
                return 0  # the fault this option stands for: gone without the SHUTDOWN sample
            self.publish(tick, fj.JointSensorSample.SHUTDOWN if end else 0)
            sent = now_ns() - tick
            self.publish_latencies.append(sent)
            if sent > phase_ns:
                self.counts["late_publish"] += 1
            if end:
                return 1 if stop else 0
            # The period: integrate to the next tick, switching torque at each command's arrival.
            # The command is polled, not waited for: the bindings' Listener.timed_wait oversleeps
            # short timeouts (iceoryx2 0.10.0: asked 100 us, it slept 7.6 ms; docs/DRIVER.md), so
            # the driver sleeps to the controller's wake-up, then looks every `poll_ns` until the
            # command is there or the tick nears.
            t_from_ns, x_from = tick, self.x
            t_from_s = (self.k - 1) * self.period_s
            nxt = tick + T
            self.watchdog()
            x_next = self.joint.advance(x_from, t_from_s, self.period_s, self.tau_m)
            t_poll = tick + phase_ns
            while not self.shutdown_asked:
                cmds = self.ports.commands()
                if cmds:
                    arrival = min(now_ns(), nxt)
                    dt = (arrival - t_from_ns) * 1e-9
                    x_from = self.joint.advance(x_from, t_from_s, dt, self.tau_m)
                    t_from_ns, t_from_s = arrival, t_from_s + dt
                    self.take(cmds, arrival)
                    x_next = self.joint.advance(x_from, t_from_s, (nxt - arrival) * 1e-9, self.tau_m)
                    break
                now = now_ns()
                if now >= nxt - guard_ns:
                    break
                sleep_until(min(max(t_poll, now + poll_ns), nxt - guard_ns))
            self.ports.command_listener.try_wait()  # drain the controller's notifications
            self.x = x_next
            tick = nxt

    def run_lockstep(self, duration_s: float, silence_s: float) -> int:
        ticks = round(duration_s / self.period_s)
        while True:
            stop = self.safety_stop()
            end = stop or self.k >= ticks or stop_signal is not None or self.shutdown_asked
            self.note_end()
            if end and self.skip_shutdown:
                return 0
            self.publish(now_ns(), fj.JointSensorSample.SHUTDOWN if end else 0)
            if end:
                return 1 if stop else 0
            answered = False
            t_wait = time.monotonic()
            while not answered and not self.shutdown_asked:
                cmds = self.ports.commands()
                mine = [c for c in cmds if c.sensor_seq == self.seq - 1 or c.flags & fj.MotorCommand.SHUTDOWN]
                answered = self.take(mine, now_ns()) if mine else False
                if not answered and not self.shutdown_asked:
                    if time.monotonic() - t_wait > silence_s:
                        say(f"plant.py: controller silent for {silence_s} s in lockstep mode", file=sys.stderr)
                        return 1
                    self.ports.command_listener.timed_wait(fj_duration(100_000_000))
            self.watchdog()
            self.x = self.joint.advance(self.x, (self.k - 1) * self.period_s, self.period_s, self.tau_m)


def fj_duration(ns: int):
    import iceoryx2 as iox2

    return iox2.Duration.from_nanos(int(ns))


def real_time_settings(cfg: dict, wanted: bool) -> dict:
    """Pin to `realtime.plant_cpu` at SCHED_FIFO `realtime.plant_priority` (if `wanted`); what
    was obtained and refused, in the report's `RtSettings` keys. Memory is not locked (Python
    allocates as it runs) and no CPU latency request is held."""
    rt = cfg["realtime"]
    got = {"rt": "", "fifo": False, "pinned": False, "memory_locked": False,
           "cpu_latency": {"requested_us": None, "held": False, "effective_us": None}, "rt_refusals": []}
    words = []
    if wanted and rt["plant_priority"] > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt["plant_priority"]))
            got["fifo"] = True
            words.append(f"SCHED_FIFO {rt['plant_priority']}")
        except OSError as e:
            got["rt_refusals"].append(f"SCHED_FIFO {rt['plant_priority']} refused: {e}")
    if wanted:
        try:
            os.sched_setaffinity(0, {rt["plant_cpu"]})
            got["pinned"] = True
            words.append(f"pinned to CPU {rt['plant_cpu']}")
        except OSError as e:
            got["rt_refusals"].append(f"pinning to CPU {rt['plant_cpu']} refused: {e}")
    got["rt"] = ", ".join(words + ["memory not locked (Python)"]) if wanted else "no real-time settings"
    return got


def percentiles(values: list[int]) -> dict:
    """count, min, p50 ... p99.99, max [ns] (nearest rank), the report's `Percentiles`."""
    s = sorted(values)
    if not s:
        return {k: 0 for k in ("count", "min_ns", "p50_ns", "p90_ns", "p99_ns", "p999_ns", "p9999_ns", "max_ns")}
    at = lambda q: int(s[min(len(s) - 1, math.ceil(q * len(s)) - 1)])  # noqa: E731
    return {
        "count": len(s), "min_ns": int(s[0]), "p50_ns": at(0.5), "p90_ns": at(0.9), "p99_ns": at(0.99),
        "p999_ns": at(0.999), "p9999_ns": at(0.9999), "max_ns": int(s[-1]),
    }


def main() -> int:
    env = os.environ
    ap = argparse.ArgumentParser(
        description="The paper's flexible joint as an external driver of a flexjoint instance (docs/DRIVER.md).",
        epilog="Under `flexjoint launch --external-plant -- python3 examples/python/plant.py` the defaults come from the "
        "environment launch sets: FLEXJOINT_INSTANCE, FLEXJOINT_CONFIG, FLEXJOINT_LOCKSTEP, FLEXJOINT_SENSOR_SUBSCRIBERS.",
    )
    ap.add_argument("--instance", default=env.get("FLEXJOINT_INSTANCE"), help="instance name [default: the config's]")
    ap.add_argument("--config", default=env.get("FLEXJOINT_CONFIG"), help="flexjoint TOML config [default: the defaults]")
    ap.add_argument("--lockstep", action="store_true", default=env.get("FLEXJOINT_LOCKSTEP") == "1", help="lockstep instead of real time")
    ap.add_argument(
        "--wait-subscribers",
        type=int,
        default=int(env.get("FLEXJOINT_SENSOR_SUBSCRIBERS", fj.START_WAIT_FOR["sensor_subscribers"])),
        help="sensor subscribers to wait for before the first sample [default: %(default)s: controller and logger]",
    )
    ap.add_argument("--duration", type=float, help="seconds to run [default: scenario.duration_s]")
    ap.add_argument("--connect-timeout", type=float, default=30.0, help="seconds to wait for the stack [default: %(default)s]")
    ap.add_argument("--no-rt", action="store_true", help="do not ask for CPU pinning and SCHED_FIFO")
    ap.add_argument(
        "--report",
        default=os.path.join(env["FLEXJOINT_RUN_DIR"], "plant_report.json") if env.get("FLEXJOINT_RUN_DIR") else None,
        help="write the run's report (plant-sim's schema) here [default: <FLEXJOINT_RUN_DIR>/plant_report.json, else none]",
    )
    ap.add_argument(
        "--skip-shutdown",
        action="store_true",
        help="a fault for tests: end without the final SHUTDOWN sample (the stack must say so)",
    )
    a = ap.parse_args()

    try:
        cfg = fj.load_config(a.config)
    except (OSError, ValueError) as e:
        say(f"plant.py: cannot read the config {a.config}: {e}", file=sys.stderr)
        return 2
    if cfg.get("arm"):
        say("plant.py: this example models the paper's one joint; the config has an [arm] (plant-sim models arms)", file=sys.stderr)
        return 2
    instance = a.instance or cfg["instance"]
    duration = a.duration if a.duration is not None else cfg["scenario"]["duration_s"]
    if not duration > 0:
        say(f"plant.py: --duration must be > 0 s, not {duration}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)

    try:
        import iceoryx2  # noqa: F401
    except ImportError:
        say("plant.py: the iceoryx2 Python bindings are missing: pip install -r examples/python/requirements.txt", file=sys.stderr)
        return 2
    ports = fj.DriverPorts(instance, lockstep=a.lockstep, name="plant-py", truth=True)
    try:
        t = time.monotonic()
        while not ports.peers_ready(a.wait_subscribers):
            if stop_signal is not None:
                return 1
            if time.monotonic() - t > a.connect_timeout:
                say(
                    f"plant.py: the stack of instance {instance!r} did not connect within {a.connect_timeout} s "
                    f"({a.wait_subscribers} sensor subscribers and a command publisher expected)",
                    file=sys.stderr,
                )
                return 1
            time.sleep(0.005)
        ports.connect()
        rt = real_time_settings(cfg, not a.lockstep and not a.no_rt)
        if a.lockstep:
            rt["rt"] = "lockstep (no real-time settings)"
        for r in rt["rt_refusals"]:
            say(f"plant.py: WARNING: {r}; timing figures of this run are not real-time figures", file=sys.stderr)
        driver = Driver(cfg, ports, FlexibleJoint(cfg))
        driver.skip_shutdown = a.skip_shutdown
        mode = "lockstep" if a.lockstep else "real-time"
        say(f"plant.py: {mode} run of instance {instance!r} for {duration} s started", flush=True)
        rc = driver.run_lockstep(duration, a.connect_timeout) if a.lockstep else driver.run_real_time(duration)
        c = driver.counts
        report = driver.report(mode, rt)
        us = lambda p: f"p50 {p['p50_ns'] / 1e3:.1f} us, p99 {p['p99_ns'] / 1e3:.1f} us, max {p['max_ns'] / 1e3:.1f} us"  # noqa: E731
        say(
            f"plant.py: {mode} run ended (rc {rc}): {c['samples']} samples, {c['commands_applied']} commands applied, "
            f"{c['commands_rejected']} rejected, {c['missed_ticks']} missed ticks, {c['late_publish']} published after "
            f"the controller's phase offset; loop delay {us(report['loop_delay'])}; tick latency "
            f"{us(report['tick_latency'])}; publish latency after the tick {us(percentiles(driver.publish_latencies))}",
            flush=True,
        )
        if a.report:
            with open(a.report, "w") as f:
                json.dump(report, f, indent=2)
        return rc
    finally:
        ports.close()


if __name__ == "__main__":
    sys.exit(main())
