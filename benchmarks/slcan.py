"""Device→host SLCAN throughput over a pty: python-can 4.6.1's ``slcanBus`` against
``drivers.can.slcan.FastSlcanBus``, in the same run.

For each host driver, a child process serves a fresh pty as the adapter
(``labrig.sim.slcan_device.SlcanDeviceBus``); once the host has opened the channel, the child sends
``--frames`` classic frames (standard and extended mixed, DLC 2–8, the index in the first two data
bytes) as fast as the host takes them, in one of two ways:

* ``blob``: the frames' SLCAN lines pre-encoded and written in 4 KB blocks with blocking writes —
  the host is the only limit (what the host driver can take);
* ``send``: one ``SlcanDeviceBus.send`` per frame, waiting for room — as the emulated node sends.

The host times from the first frame received to the last: frames/s, and its own CPU (user +
system) per frame over that span. ``complete``: every frame arrived, in order.

``cycle``: the CANopen cycle's transport alone, unpaced, ``--cycles`` times after 200 unmeasured:
the host sends SYNC (0x080, DLC 0), receives TPDO1 (0x185, 1 byte) and TPDO2 (0x285, 8 bytes),
which the child sends on each SYNC, and sends RPDO2 (0x305, 2 bytes); the adapter's ``z`` acks
come back too, as from a real one. Cycles/s, host CPU per cycle, and SYNC → TPDO2 p50/p99.

The rows alternate stock/fast ``--rounds`` times; the best figure of each is kept (this machine is
shared and noisy).

Run: python -P benchmarks/slcan.py [--frames 10000] [--cycles 3000] [--rounds 2] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
from can.interfaces.slcan import slcanBus

from drivers.can.slcan import FastSlcanBus
from labrig.sim.emulator import open_pty
from labrig.sim.slcan_device import SlcanDeviceBus, encode

sys.path.append(str(Path(__file__).resolve().parent))
from _machine import own_cpu_s  # noqa: E402

HOSTS = {"stock": slcanBus, "fast": FastSlcanBus}
MODES = ("blob", "send")
WARM_CYCLES = 200
SYNC = can.Message(arbitration_id=0x080, is_extended_id=False, data=b"")
TPDO1 = can.Message(arbitration_id=0x185, is_extended_id=False, data=b"\x03")
TPDO2 = can.Message(arbitration_id=0x285, is_extended_id=False,
                    data=struct.pack("<4h", 12000, -5, 7, 300))
RPDO2 = can.Message(arbitration_id=0x305, is_extended_id=False, data=struct.pack("<h", -1234))
WAIT_S = 30.0        # a guard against a hang, far above any frame's or cycle's time


def frame(i: int) -> can.Message:
    ext = i % 3 == 0
    return can.Message(arbitration_id=(i * 7919) & (0x1FFFFFFF if ext else 0x7FF),
                       is_extended_id=ext, data=struct.pack("<H", i & 0xFFFF) + bytes(i % 7))


def device(fd: int, n: int, mode: str) -> None:
    """The child: wait for the host's open, send ``n`` frames, serve until the host's close."""
    dev = SlcanDeviceBus(fd)
    try:
        deadline = time.monotonic() + WAIT_S
        first = None                 # a SYNC may come in the same read as the open sequence
        while not dev.is_open and time.monotonic() < deadline:
            first = dev.recv(0.05)
        if mode == "cycle":
            m = first
            while dev.is_open and not dev.hung_up:
                if m is not None and m.arbitration_id == SYNC.arbitration_id:
                    dev.send(TPDO1)
                    dev.send(TPDO2)
                m = dev.recv(0.05)
            return
        frames = [frame(i) for i in range(n)]
        if mode == "blob":
            blob = memoryview(b"".join(encode(m) for m in frames))
            os.set_blocking(fd, True)
            for k in range(0, len(blob), 4096):
                os.write(fd, blob[k:k + 4096])
            os.set_blocking(fd, False)
        else:
            for m in frames:
                dev.send(m, timeout=WAIT_S)
        while dev.is_open and not dev.hung_up and time.monotonic() < deadline + WAIT_S:
            dev.recv(0.05)           # writes out what the FIFO holds; ends at the host's C
    finally:
        dev.shutdown()


@contextlib.contextmanager
def child_on_pty(script: str, args: list[str], *, cpus: set[int] | None = None, **popen_kw):
    """A child ``python -P script --device-fd FD *args`` serving the master of a new pty; yields
    (the slave's path, the child). The parent holds the slave for as long as the child runs (a pty
    whose slave has no holder hangs up); on the way out the child is waited for (killed if it
    hangs) and the slave closed. ``cpus``: the CPUs the child may run on (None: any)."""
    master, slave, port = open_pty()
    try:
        proc = subprocess.Popen([sys.executable, "-P", script, "--device-fd", str(master), *args],
                                pass_fds=(master,),
                                preexec_fn=None if cpus is None
                                else (lambda: os.sched_setaffinity(0, cpus)), **popen_kw)
    except BaseException:
        os.close(slave)
        raise
    finally:
        os.close(master)
    try:
        yield port, proc
        proc.wait(WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(slave)


@contextlib.contextmanager
def host_on_child_device(cls: type, frames: int, mode: str):
    """A host bus of ``cls`` on a new pty whose device side is a child process in ``mode``; the
    host shut down, the child waited for (killed if it hangs) and the pty closed on the way out."""
    with child_on_pty(__file__, ["--frames", str(frames), "--mode", mode]) as (port, _):
        host = cls(port, bitrate=1_000_000, sleep_after_open=0)
        try:
            yield host
        finally:
            host.shutdown()


def run_one(cls: type, n: int, mode: str) -> dict:
    got = []
    with host_on_child_device(cls, n, mode) as host:
        m = host.recv(WAIT_S)
        t0, c0 = time.perf_counter(), own_cpu_s()
        while m is not None:
            got.append(struct.unpack_from("<H", m.data)[0])
            if len(got) == n:
                break
            m = host.recv(WAIT_S)
        t1, c1 = time.perf_counter(), own_cpu_s()
    span = max(len(got) - 1, 1)
    return {"frames": len(got),
            "complete": got == [i & 0xFFFF for i in range(n)],
            "frames_per_s": round(span / max(t1 - t0, 1e-9)),
            "host_cpu_us_per_frame": round((c1 - c0) / span * 1e6, 2),
            "garbage": getattr(host, "garbage", None)}


def run_cycles(cls: type, n: int) -> dict:
    lat = []
    clock = time.perf_counter
    t0 = c0 = 0.0
    with host_on_child_device(cls, 2, "cycle") as host:
        for k in range(WARM_CYCLES + n):
            if k == WARM_CYCLES:
                t0, c0 = clock(), own_cpu_s()
            ts = clock()
            host.send(SYNC)
            seen = 0
            while seen != 3:
                m = host.recv(WAIT_S)
                if m is None:
                    raise SystemExit(f"{cls.__name__}: no TPDO within {WAIT_S:g} s")
                if m.arbitration_id == TPDO1.arbitration_id:
                    seen |= 1
                elif m.arbitration_id == TPDO2.arbitration_id:
                    seen |= 2
                    lat.append(clock() - ts)
            host.send(RPDO2)
        t1, c1 = clock(), own_cpu_s()
    lat_us = sorted(x * 1e6 for x in lat[WARM_CYCLES:])
    return {"cycles_per_s": round(n / (t1 - t0)),
            "host_cpu_us_per_cycle": round((c1 - c0) / n * 1e6, 1),
            "sync_to_tpdo2_us": {"p50": round(lat_us[len(lat_us) // 2]),
                                 "p99": round(lat_us[int(len(lat_us) * 0.99)])}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--cycles", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--device-fd", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--mode", choices=(*MODES, "cycle"), default="blob", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.device_fd is not None:
        device(args.device_fd, args.frames, args.mode)
        return
    if args.frames < 2 or args.cycles < 100 or args.rounds < 1:
        ap.error("--frames must be >= 2, --cycles >= 100 and --rounds >= 1")
    best: dict[str, dict[str, dict]] = {mode: {} for mode in MODES}
    cycle: dict[str, dict] = {}
    for _ in range(args.rounds):
        for mode in MODES:
            for name, cls in HOSTS.items():
                r = run_one(cls, args.frames, mode)
                old = best[mode].get(name)
                if old is None or r["frames_per_s"] > old["frames_per_s"]:
                    best[mode][name] = r
        for name, cls in HOSTS.items():
            r = run_cycles(cls, args.cycles)
            old = cycle.get(name)
            if old is None or r["host_cpu_us_per_cycle"] < old["host_cpu_us_per_cycle"]:
                cycle[name] = r
    out = {"frames": args.frames, "rounds": args.rounds, "python_can": can.__version__,
           "device_to_host": best, "cycles": args.cycles, "cycle": cycle,
           "speedup": {mode: round(best[mode]["fast"]["frames_per_s"]
                                   / max(best[mode]["stock"]["frames_per_s"], 1), 1)
                       for mode in MODES}}
    if args.json:
        print(json.dumps(out))
        return
    print(f"{'device':<8}{'host':<7}{'frames/s':>10}{'CPU µs/frame':>14}{'complete':>10}")
    for mode in MODES:
        for name in HOSTS:
            r = best[mode][name]
            print(f"{mode:<8}{name:<7}{r['frames_per_s']:>10}{r['host_cpu_us_per_frame']:>14.2f}"
                  f"{'yes' if r['complete'] else 'NO':>10}")
    print(f"fast/stock: {out['speedup']['blob']}x (blob), {out['speedup']['send']}x (send); "
          f"{args.frames} frames, best of {args.rounds}; python-can {can.__version__}")
    print(f"\n{'cycle':<8}{'host':<7}{'cycles/s':>10}{'CPU µs/cycle':>14}"
          f"{'SYNC→TPDO2 p50':>16}{'p99 µs':>8}")
    for name in HOSTS:
        r = cycle[name]
        print(f"{'':<8}{name:<7}{r['cycles_per_s']:>10}{r['host_cpu_us_per_cycle']:>14.1f}"
              f"{r['sync_to_tpdo2_us']['p50']:>16}{r['sync_to_tpdo2_us']['p99']:>8}")
    print(f"unpaced, {args.cycles} cycles (SYNC out, TPDO1 + TPDO2 + acks in, RPDO2 out)")


if __name__ == "__main__":
    main()
