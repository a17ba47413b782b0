"""How punctual the simulated rig is as a device in its own process (``--backend emulator``).

A host reads through ``SerialDAQ`` at each of the device's sample instants + 0.25 ms (the loop's
``sample_margin_s``) and writes a command back, as the loop does, for ``--seconds``; per sample it
measures the *age* (read time − the sample's instant: how late the frame was there), the read's
wait and the write. The host spins, pinned to one CPU; the device is pinned to another
(``labrig.sim.emulator.placement``). Command: a ±0.5 V square wave on the steel beam (backlash
impacts every half period, the device's costly samples).

Baseline, measured in the same run: the same device loop (``DeviceEmulator``: wait on the link,
spin the last ``SPIN_S``, send at the instant) over a device with no physics — each sample a
constant — so the machine's own floor for a device process's punctuality. ``age_p99_ratio``: the
emulator's age p99 ÷ the floor's. ``device_cpu_percent``: the device process's CPU over the
timed part, % of one core. ``steal_percent``: the hypervisor's steal over the run (VM only).

Run: python -P benchmarks/emulator.py [--seconds 5] [--rig steel-beam] [--spin S] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from drivers.daq import Sample
from drivers.serial import SerialDAQ
from labrig import config
from labrig.sim import emulator

sys.path.append(str(Path(__file__).resolve().parent))
from _machine import steal_percent, steal_s  # noqa: E402


class _Still:
    """A device with no physics (the floor): the RigSim methods DeviceEmulator uses, each
    trivial."""

    realtime = True

    def __init__(self, n_ai: int, rate: float, watchdog: float) -> None:
        self.n_ai, self.n_ao, self.n_do = n_ai, 1, 8
        self.sample_clock_hz, self.watchdog_s = rate, watchdog
        self.is_open, self._k, self._t0 = False, 0, 0.0
        self.stepper = type("S", (), {"warm": staticmethod(lambda: None)})()
        self.cfg = type("C", (), {"name": "floor"})()  # the rig the device says it serves (INFO)
        self._ai = np.zeros(n_ai)

    def open(self) -> None:
        self.is_open, self._k, self._t0 = True, 0, time.monotonic()

    def close(self) -> None:
        self.is_open = False

    def next_sample_time(self) -> float:
        return self._t0 + (self._k + 1) / self.sample_clock_hz

    def _read(self, timeout: float) -> Sample:
        self._k += 1
        return Sample(self._t0 + self._k / self.sample_clock_hz, self._k - 1, self._ai, 0, 0)

    def write(self, ao, do) -> None:
        pass

    def idle(self) -> None:
        pass


def _floor_child(fd: int, n_ai: int, rate: float, watchdog: float, spin: float) -> None:
    from labrig.ostime import die_with_parent, set_timer_slack

    die_with_parent()
    set_timer_slack(1)
    emu = emulator.DeviceEmulator(_Still(n_ai, rate, watchdog), fd, spin_s=spin)
    sys.stdout.buffer.write(emulator.READY)
    sys.stdout.flush()
    try:
        emu.serve()
    except (EOFError, SystemExit, KeyboardInterrupt):
        pass


def _spawn_floor(cfg, cpus, spin: float) -> emulator.EmulatorProcess:
    import subprocess

    master, slave, port = emulator.open_pty()
    n_ai = 1 + max(cfg.wiring.pot_channel, *cfg.wiring.strain_channels)
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
            "import emulator as b; "
            f"b._floor_child({master}, {n_ai}, 1000.0, {cfg.wiring.watchdog!r}, {spin!r})")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, pass_fds=(master,),
                            preexec_fn=None if cpus is None
                            else (lambda: os.sched_setaffinity(0, cpus)))
    os.close(master)
    if emulator._ready_line(proc) != emulator.READY:
        raise SystemExit(f"the floor device did not start: {proc.stderr.read().decode()[-300:]}")
    return emulator.EmulatorProcess(proc, port, slave)


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _on_grid(daq: SerialDAQ, now: float) -> float:
    """The loop's rule (SlewLoop._on_device_grid) with its default margin: 0.25 ms after the next
    instant, even when that is past (the sample due then has not been read)."""
    return daq.next_sample_time() + 2.5e-4


def _measure(cfg, dev: emulator.EmulatorProcess, seconds: float) -> dict:
    w = cfg.wiring
    daq = SerialDAQ(dev.port, n_ai=1 + max(w.pot_channel, *w.strain_channels),
                    n_ao=1 + w.motor_channel, n_do=1 + max(w.enable_bit, w.brake_bit),
                    watchdog_s=w.watchdog, sample_rate_hz=1000.0)
    on = 1 << w.enable_bit | 1 << w.brake_bit
    n = int(seconds * 1000)
    age, wait, write = np.empty(n), np.empty(n), np.empty(n)
    with daq:
        for _ in range(20):
            daq.write([0.0], 0)
            daq.read(0.1)
        daq.discard_buffered()
        cpu0, t_wall0 = _cpu_s(dev.proc.pid), time.monotonic()
        deadline = _on_grid(daq, time.monotonic())
        for k in range(n):
            while time.monotonic() < deadline:
                pass
            t0 = time.monotonic()
            next_deadline = deadline + 1e-3
            if t0 > next_deadline:   # a period late: the newest sample, back onto the grid
                daq.skip_to_newest()  # (as the loop's _realign, at the late tick's start)
                next_deadline = _on_grid(daq, t0)
            s = daq.read(0.1)
            t1 = time.monotonic()
            daq.write([0.5 if (k // 250) % 2 else -0.5], on)
            t2 = time.monotonic()
            age[k], wait[k], write[k] = t1 - s.t, t1 - t0, t2 - t1
            deadline = next_deadline
        cpu = _cpu_s(dev.proc.pid) - cpu0
        wall = time.monotonic() - t_wall0
    us = lambda a, q: round(float(np.percentile(a, q)) * 1e6, 1)   # noqa: E731
    return {"age_us": {q: us(age, p) for q, p in (("p50", 50), ("p99", 99), ("max", 100))},
            "read_wait_us": {q: us(wait, p) for q, p in (("p50", 50), ("p99", 99))},
            "write_us": {q: us(write, p) for q, p in (("p50", 50), ("p99", 99))},
            "late_frames": int(np.count_nonzero(age > 1e-3)),
            "device_cpu_percent": round(100 * cpu / wall, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--spin", type=float, default=emulator.SPIN_S,
                    help="the device's spin before each instant, s")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if not (args.seconds > 0) or not (args.spin >= 0):
        ap.error("--seconds must be > 0 and --spin >= 0")
    cfg = config.load(args.rig)
    host_cpu, dev_cpus = emulator.placement(None)
    if host_cpu is not None and dev_cpus:
        os.sched_setaffinity(0, {host_cpu})
    out = {"seconds": args.seconds, "rig": args.rig, "spin_s": args.spin, "host_cpu": host_cpu,
           "device_cpus": sorted(dev_cpus) if dev_cpus else None}
    st0, t0 = steal_s(), time.monotonic()
    with _spawn_floor(cfg, dev_cpus, args.spin) as floor:
        out["floor"] = _measure(cfg, floor, args.seconds)
    with emulator.spawn(cfg, cpus=dev_cpus, spin_s=args.spin) as dev:
        out["emulator"] = _measure(cfg, dev, args.seconds)
    out["steal_percent"] = round(steal_percent(st0, time.monotonic() - t0), 1)
    out["age_p99_ratio"] = round(out["emulator"]["age_us"]["p99"]
                                 / max(out["floor"]["age_us"]["p99"], 1e-9), 2)
    if args.json:
        print(json.dumps(out))
        return
    print(f"{'':<12}{'age p50':>9}{'p99':>9}{'max µs':>9}{'wait p50':>10}{'p99':>8}"
          f"{'write p50':>11}{'p99':>8}{'late':>6}{'device CPU':>12}")
    for name in ("floor", "emulator"):
        r = out[name]
        print(f"{name:<12}{r['age_us']['p50']:>9.0f}{r['age_us']['p99']:>9.0f}"
              f"{r['age_us']['max']:>9.0f}{r['read_wait_us']['p50']:>10.0f}"
              f"{r['read_wait_us']['p99']:>8.0f}{r['write_us']['p50']:>11.0f}"
              f"{r['write_us']['p99']:>8.0f}{r['late_frames']:>6}"
              f"{r['device_cpu_percent']:>11.1f}%")
    print(f"age p99 ratio emulator/floor {out['age_p99_ratio']:.2f}; host on CPU {host_cpu}, "
          f"device on {out['device_cpus']}; steal {out['steal_percent']:.1f} %; "
          f"{args.seconds:g} s each at 1 kHz")


if __name__ == "__main__":
    main()
