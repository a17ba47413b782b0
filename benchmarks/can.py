"""The CAN backend's host cost and latency at 1 kHz, beside the in-process sim's and the serial
emulator's, in the same run (issue 16's Speed part).

Three backends, ``--seconds`` each after ``WARM_TICKS`` unmeasured ticks, the host pinned to one
CPU and each device process to another (``labrig.sim.emulator.placement``):

* ``sim``: ``RigSim`` in virtual time in this process (``--backend sim``): each tick reads the
  sample computed ahead, writes the command, and ``idle()`` computes the next sample under it;
* ``serial``: ``SerialDAQ`` against the emulator child of ``labrig.sim.emulator.spawn`` (a
  real-time RigSim streaming on its own clock over a pty);
* ``can``: ``CanOpenDAQ`` on ``FastSlcanBus`` against the emulated CiA 401 node
  (``labrig.sim.can_node.CanOpenNode`` on ``SlcanDeviceBus``, a virtual-time RigSim sampled at
  each SYNC) in a child process behind SLCAN on a pty, as with a USB SLCAN adapter. The node
  stamps (``time.monotonic``, one clock for both processes on Linux) each SYNC it takes and each
  command (RPDO2) it applies, and reports them when the host is done.

Pacing, as the loop paces each backend: ``sim`` and ``can`` are lock step (``DAQ.streams`` False),
ticks on a fixed 1-ms grid; ``serial`` (and ``can`` with the node producing SYNC) streams, so a
tick waits until 0.25 ms (or the warm-up's median arrival lag) after the instant of the sample
after the one just read — its stamp plus a period, as the loop's deadlines (``sample.t + lag``) —
and a tick a period late first skips to the newest sample. The wait is a sleep (timer slack 1 ns)
and the reads block (``busy_wait`` False): the loop's default whole-period spin would make the
host 100 % busy whatever the backend costs, so this is the backend's own cost. A tick: read,
write the next command (0.5 V sine at 2 Hz: a new value nearly every tick, so that the node's
applied commands are matched to the host's writes one for one), the sim's ``idle``. The garbage
collector is off for the ticks, as in the loop's armed phase.

Figures:

* ``host_cpu_us_per_tick``: this process's CPU (``time.process_time``: every thread, user +
  system) over the measured ticks, divided by their number; ``work_cpu_us``: the loop thread's
  CPU (``time.thread_time``) from the start of a tick's read to the end of its work, p50/p99;
* ``overruns_per_10s``: ticks whose work ended after the next period began (scaled to 10 s);
  ``dropped_samples``: samples lost (on CAN a SYNC whose TPDOs missed ``sync_window_s``), counted
  and carried on past, where the loop would stop; a run that raises another fault (a stall past
  the device's watchdog) is reported as failed, with the fault's line;
* latency, p50/p99: ``serial`` sample instant (the device's stamp) → the host's command written;
  ``can`` SYNC (the host's stamp, taken as its write returns: ``Sample.t``) → the host's command
  written, → the node taking the SYNC, and → the node applying that tick's command (the figure
  issue 16 asks for: what the rig's amplifier would see);
* ``can_over_serial_cpu``: the CAN host's CPU per tick ÷ the serial host's; goal (issue 16): CAN
  <= 150 µs a tick;
* the machine's noise over the run: ``steal_percent`` (the hypervisor's, VM only) and
  ``others_cpu_percent`` (every other process, % of a core).

``--split``: where the CAN host's CPU goes, per tick (:class:`Split`). ``--command-at-sync``: the
CAN backend with ``CanSettings.command_at_sync`` (the command synchronous, sent with the next
SYNC: one write a tick; the node applies it one period after its sample, so "SYNC → node applies
command" is a period plus the transport). ``--only NAME``: that backend alone (repeatable).

Run: python -P benchmarks/can.py [--seconds 10] [--rig steel-beam] [--split] [--json]
"""

from __future__ import annotations

import os
import sys

# This file has python-can's name: run as ``python benchmarks/can.py`` (without -P), its directory
# comes first on sys.path and ``import can`` would find it. Moved last, python-can is found first.
sys.path.sort(key=lambda p: os.path.realpath(p or ".") == os.path.dirname(
    os.path.realpath(__file__)))

import argparse
import gc
import json
import math
import subprocess
import time
from pathlib import Path

import numpy as np

import drivers.can.objects as obj
from drivers.can import CanOpenDAQ, CanSettings
from drivers.can.slcan import FastSlcanBus
from drivers.faults import DAQFault, DroppedSamples
from drivers.serial import SerialDAQ
from labrig import config
from labrig.ostime import set_timer_slack
from labrig.sim import emulator
from labrig.sim.daq import RigSim

sys.path.append(str(Path(__file__).resolve().parent))
from slcan import WAIT_S, child_on_pty  # noqa: E402

from _machine import machine_busy_s, others_cpu_percent, own_cpu_s, steal_percent, steal_s  # noqa: E402

PERIOD_S = 1e-3
WARM_TICKS = 300             # unmeasured: caches, the first transition matrices, the pty's pace
NODE_ID = 5
MARGIN_S = 2.5e-4            # a streaming tick starts this long after the device's instant
READY = b"node ready\n"
BACKENDS = ("sim", "serial", "can")


def command(k: int) -> float:
    """The command of tick ``k``, V."""
    return 0.5 * math.sin(2 * math.pi * 2.0 * k * PERIOD_S)


# ---- the node's child process --------------------------------------------------------------------

def node_child(fd: int, rig: str, seed: int) -> None:
    """The emulated CiA 401 node on the pty master ``fd``: serve until a line (or EOF) on stdin,
    then print its stamps as one JSON object."""
    from labrig.ostime import die_with_parent
    from labrig.sim.can_node import SYNC_SPIN_S, CanOpenNode
    from labrig.sim.slcan_device import SlcanDeviceBus

    die_with_parent()
    set_timer_slack(1)
    clock = time.monotonic
    rpdo2 = obj.rpdo2(NODE_ID)

    class StampingNode(CanOpenNode):
        """Stamps each SYNC as it is taken and each command once applied (the node's thread)."""

        def _sync(self, produce: int | None = None) -> None:
            stamps["sync"].append(clock())
            super()._sync(produce)

        def _apply_rpdo(self, cob: int, data) -> None:
            super()._apply_rpdo(cob, data)     # RPDO2 is synchronous: at the next SYNC
            if cob == rpdo2:
                stamps["applied"].append(clock())
                stamps["counts"].append(obj.RPDO2_LAYOUT.unpack(data)[0])

    stamps: dict[str, list] = {"sync": [], "applied": [], "counts": []}
    node = StampingNode(RigSim(config.load(rig), seed=seed, name="CAN node rig"),
                        SlcanDeviceBus(fd, coalesce=True), node_id=NODE_ID,
                        sync_spin_s=SYNC_SPIN_S)     # as labrig.sim.can_emulator's child
    node.start()
    try:
        sys.stdout.buffer.write(READY)
        sys.stdout.flush()
        sys.stdin.readline()
    finally:
        node.stop()
    json.dump({**stamps, "error": None if node.error is None else repr(node.error),
               "cpu_s": time.process_time()}, sys.stdout)
    sys.stdout.flush()


# ---- the host's ticks ----------------------------------------------------------------------------

class Ticks:
    """Per-tick columns of one backend's measured run."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.work_cpu = np.empty(n)      # s of the loop thread's CPU
        self.sample_t = np.empty(n)      # the sample's instant (serial) or its SYNC (can), s
        self.seq = np.empty(n, dtype=np.int64)
        self.written = np.empty(n)       # when the command's write returned, monotonic s
        self.counts = np.empty(n, dtype=np.int64)   # the command as CAN counts (can)
        self.overruns = 0
        self.dropped = 0                 # samples lost (DroppedSamples), measured ticks only
        self.cpu_s = 0.0
        self.wall_s = 0.0
        self.margin_s = MARGIN_S         # how long after a sample instant a streaming tick starts


def _sleep_until(t: float) -> None:
    left = t - time.monotonic()
    if left > 0:
        time.sleep(left)


def run_ticks(daq, n_warm: int, n: int, on: int, *, streaming: bool, idle: bool,
              counts_of=None, on_start=None, lag_margin: bool = False) -> Ticks:
    """``n_warm`` + ``n`` ticks at 1 kHz (see the module docstring); the last ``n`` measured
    (``on_start`` called as they start). ``lag_margin``: streaming, the measured ticks start the
    median arrival lag of the warm-up's second half after each sample instant (at least
    ``MARGIN_S``), as the loop's deadlines do (its preflight's ``arrival_lag_s``)."""
    out = Ticks(n)
    # As the loop's armed phase: the collector off for the ticks (a collection inside a period is
    # the loop's to avoid, not a backend's cost). main() collects before each backend opens: a
    # full collection here, with the link live and no heartbeat sent, took longer than a loaded
    # machine's node waits for one.
    was_on = gc.isenabled()
    gc.disable()
    try:
        return _ticks(out, daq, n_warm, n, on, streaming=streaming, idle=idle,
                      counts_of=counts_of, on_start=on_start, lag_margin=lag_margin)
    finally:
        if was_on:
            gc.enable()


def _ticks(out: Ticks, daq, n_warm: int, n: int, on: int, *, streaming: bool, idle: bool,
           counts_of, on_start, lag_margin: bool) -> Ticks:
    mono, tt = time.monotonic, time.thread_time
    margin = MARGIN_S
    next_t = (daq.next_sample_time() + margin) if streaming else mono() + PERIOD_S
    t_wall = cpu0 = 0.0
    lags: list[float] = []
    rows: list[tuple[float, float, int, float]] = []
    for k in range(n_warm + n):
        i = k - n_warm
        if i == 0:
            if lag_margin and lags:
                tail = sorted(lags[len(lags) // 2:])
                margin = max(MARGIN_S, tail[len(tail) // 2])
                out.margin_s = margin
                next_t = daq.next_sample_time() + margin
            if on_start is not None:
                on_start()
            t_wall, cpu0 = mono(), time.process_time()
        _sleep_until(next_t)
        start = mono()
        following = next_t + PERIOD_S
        if streaming and start > following:     # a period late: the newest sample, back onto
            daq.skip_to_newest()                # the device's grid (the loop's realign)
            following = daq.next_sample_time() + margin
        c0 = tt()
        try:
            s = daq.read(0.1)
        except DroppedSamples as e:      # a SYNC whose TPDOs missed the window (or the frames
            s = e.sample                 # a device lost): counted; the loop would stop on it
            if i >= 0:
                out.dropped += e.count
        if streaming:
            # As the loop's deadlines: the next tick is due the margin after the instant of the
            # sample after this one (its stamp + a period), not on a grid fixed once (a grid a
            # period off for the whole run woke each tick before its sample and waited again).
            following = s.t + PERIOD_S + margin
        if i < 0 and lag_margin:
            lags.append(mono() - s.t)
        v = command(k)
        daq.write([v], on)
        written = mono()
        if idle:
            daq.idle()
        end = mono()
        c1 = tt()
        if i >= 0:
            # a list's append: numpy's item stores are measurement code the tick would count
            rows.append((c1 - c0, s.t, s.seq, written))
            if end > following:
                out.overruns += 1
        if streaming:
            next_t = following
        else:
            # Lock step: the grid, or a period after a late end (the loop re-anchors after a
            # late tick rather than running the missed ones back to back).
            next_t = following if end <= following else end + PERIOD_S
    if n:
        out.cpu_s = time.process_time() - cpu0
        out.wall_s = mono() - t_wall
        out.work_cpu[:] = [r[0] for r in rows]
        out.sample_t[:] = [r[1] for r in rows]
        out.seq[:] = [r[2] for r in rows]
        out.written[:] = [r[3] for r in rows]
        if counts_of is not None:       # after the run: the pairing's work is not the tick's
            out.counts[:] = [counts_of(command(n_warm + i)) for i in range(n)]
    return out


def _us(a: np.ndarray) -> dict:
    return {"p50": round(float(np.percentile(a, 50)) * 1e6, 1),
            "p99": round(float(np.percentile(a, 99)) * 1e6, 1)}


def summary(t: Ticks) -> dict:
    return {"ticks": t.n,
            "host_cpu_us_per_tick": round(t.cpu_s / t.n * 1e6, 1),
            "host_cpu_percent": round(100 * t.cpu_s / t.wall_s, 1),
            "work_cpu_us": _us(t.work_cpu),
            "overruns": t.overruns,
            "dropped_samples": t.dropped,
            "overruns_per_10s": round(t.overruns * 10.0 / (t.n * PERIOD_S), 1)}


def _enable(cfg) -> int:
    return 1 << cfg.wiring.enable_bit | 1 << cfg.wiring.brake_bit


# ---- the three backends --------------------------------------------------------------------------

def bench_sim(cfg, n: int, seed: int) -> dict:
    sim = RigSim(cfg, seed=seed, name="sim rig")
    with sim:
        t = run_ticks(sim, WARM_TICKS, n, _enable(cfg), streaming=False, idle=True)
    return summary(t)


def bench_serial(cfg, n: int, seed: int, cpus) -> dict:
    w = cfg.wiring
    with emulator.spawn(cfg, seed=seed, cpus=cpus) as dev:
        daq = SerialDAQ(dev.port, n_ai=1 + max(w.pot_channel, *w.strain_channels),
                        n_ao=1 + w.motor_channel, n_do=1 + max(w.enable_bit, w.brake_bit),
                        watchdog_s=w.watchdog, sample_rate_hz=1000.0, rig=cfg.name)
        with daq:
            daq.write([0.0], 0)
            daq.read(0.1)                # the device's clock known: its next instant
            daq.discard_buffered()
            t = run_ticks(daq, WARM_TICKS, n, _enable(cfg), streaming=True, idle=False)
    out = summary(t)
    out["sample_to_command_written_us"] = _us(t.written - t.sample_t)
    return out


class Split:
    """``--split``: where the CAN host's CPU goes. Wrapped calls (instance attributes over the
    methods) add up the loop thread's CPU inside them (``time.thread_time``; a stamp pair's own
    cost subtracted) and count themselves; each wrapped call still costs ~1 µs more, so the run's
    figures are a little higher than without ``--split``."""

    def __init__(self) -> None:
        self.cpu: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        tt = time.thread_time
        c0 = tt()
        for _ in range(1000):
            tt()
        self._stamp = (tt() - c0) / 1000

    def wrap(self, obj_, name: str, label: str) -> None:
        fn, tt, stamp = getattr(obj_, name), time.thread_time, self._stamp
        self.cpu[label], self.calls[label] = 0.0, 0
        cpu, calls = self.cpu, self.calls

        def timed(*a, **k):
            c0 = tt()
            try:
                return fn(*a, **k)
            finally:
                cpu[label] += tt() - c0 - stamp
                calls[label] += 1

        setattr(obj_, name, timed)

    def reset(self) -> None:
        for k in self.cpu:
            self.cpu[k], self.calls[k] = 0.0, 0

    def per_tick(self, n: int) -> dict:
        return {k: {"cpu_us": round(self.cpu[k] / n * 1e6, 1),
                    "calls": round(self.calls[k] / n, 2)} for k in self.cpu}


SPLIT_PIECES = (("read", "DAQ.read, all of it"),
                ("drain", "  the late-TPDO drain before SYNC (CanOpenDAQ._drain_late)"),
                ("port reads", "  FastSlcanBus._take: select + read, each a wake-up or a look"),
                ("write", "DAQ.write, all of it"),
                ("port writes", "FastSlcanBus._write_bytes: one os.write each (SYNC; RPDOs and "
                                "the heartbeat)"))


def bench_can(cfg, rig: str, n: int, seed: int, cpus, split: Split | None = None,
              command_at_sync: bool = False, sync_producer: str = "host") -> dict:
    with child_on_pty(__file__, ["--rig", rig, "--seed", str(seed)], cpus=cpus,
                      stdin=subprocess.PIPE, stdout=subprocess.PIPE) as (port, proc):
        assert proc.stdin is not None and proc.stdout is not None
        line = proc.stdout.readline()
        if line != READY:
            raise SystemExit(f"the CAN node did not start (it said {line!r})")
        # The heartbeats loosened (0.5 s, 10 periods): a stall of this shared machine is not
        # what is measured, and a run it ends measures nothing (tests/rig_helpers.py does so too).
        settings = CanSettings(interface="slcan", channel=port, node_id=NODE_ID,
                               enable_bit=cfg.wiring.enable_bit, brake_bit=cfg.wiring.brake_bit,
                               consumer_timeout_s=0.5, heartbeat_loss=10.0,
                               sync_producer=sync_producer, sync_period_s=PERIOD_S,
                               **({"command_at_sync": True} if command_at_sync else {}))
        streaming = sync_producer == "node"    # the node's SYNC paces the host, as serial's
        scale, offset = settings.ao_scale, settings.ao_offset

        def bus() -> FastSlcanBus:
            b = FastSlcanBus(port, bitrate=settings.bitrate, sleep_after_open=0)
            if split is not None:
                split.wrap(b, "_take", "port reads")
                split.wrap(b, "_write_bytes", "port writes")
            return b

        daq = CanOpenDAQ(settings, bus_factory=bus)
        if split is not None:
            for name, label in (("read", "read"), ("_drain_late", "drain"), ("write", "write")):
                split.wrap(daq, name, label)
        try:
            with daq:
                if streaming:
                    daq.read(0.1)            # the node's clock known: its next SYNC
                t = run_ticks(daq, WARM_TICKS, n, _enable(cfg), streaming=streaming, idle=False,
                              lag_margin=streaming,
                              counts_of=lambda v: obj.clamp16(round((v - offset) / scale)),
                              on_start=None if split is None else split.reset)
                late, other = daq.late_tpdos, daq.other_frames
        finally:
            proc.stdin.write(b"stop\n")
            proc.stdin.flush()
        node = json.loads(proc.stdout.read() or b"{}")
        proc.wait(WAIT_S)
    if node.get("error"):
        raise SystemExit(f"the CAN node failed: {node['error']}")
    out = summary(t)
    out.update(late_tpdos=late, other_frames=other, node_cpu_s=round(node["cpu_s"], 2),
               sync_producer=sync_producer, tick_margin_us=round(t.margin_s * 1e6, 1))
    sync = np.array(node["sync"])
    applied, counts = np.array(node["applied"]), np.array(node["counts"], dtype=np.int64)
    # The node's n-th applied command after the open's zero write (and the warm-up's) is the
    # host's n-th write; the counts must agree one for one, or the pairing is not known.
    # (The open's zeroing write reaches a node that is not yet operational or just is: it is
    # applied or not, so the offset is found, not assumed.)
    # With command_at_sync the last tick's command is held for a SYNC that never comes (close's
    # 0 V replaces it): n - 1 pairs.
    m = n - 1 if command_at_sync else n
    paired, mine = False, applied[:0]
    for first in (WARM_TICKS, WARM_TICKS + 1, WARM_TICKS + 2):
        mine = applied[first:first + m]
        if len(mine) == m and np.array_equal(counts[first:first + m], t.counts[:m]):
            paired = True
            break
    out["commands_paired"] = paired
    out["sync_to_command_written_us"] = _us(t.written - t.sample_t)
    # The node's stamps are indexed by the host's SYNCs only when the host sends them (a node
    # that produces SYNC counts those of its pre-operational phase too, which the host does not).
    if not streaming and t.seq[-1] < len(sync):
        out["sync_to_node_sync_us"] = _us(sync[t.seq] - t.sample_t)
    if streaming and len(sync) > n:
        # The node's own SYNC clock: each SYNC's instant after the one before, less the period
        # (its punctuality: a late one makes the host, paced by it, wait a second time).
        out["node_sync_interval_error_us"] = _us(np.diff(sync[-n:]) - PERIOD_S)
    if paired:
        out["sync_to_command_applied_us"] = _us(mine - t.sample_t[:m])
    if split is not None:
        out["split"] = split.per_tick(n)
    return out


class _InstantBus:
    """A bus that answers each SYNC with TPDO1 and TPDO2 at once, with no system call: what
    CanOpenDAQ's own Python costs a tick (the floor under the transport)."""

    def __init__(self) -> None:
        import can

        self._q: list = []
        self._answer = [can.Message(arbitration_id=obj.tpdo1(NODE_ID), data=b"\x03",
                                    is_extended_id=False),
                        can.Message(arbitration_id=obj.tpdo2(NODE_ID), data=bytes(8),
                                    is_extended_id=False)]

    def send(self, msg, timeout=None) -> None:
        if msg.arbitration_id == obj.SYNC:
            self._q += self._answer

    def send_frames(self, msgs, timeout=None) -> None:
        for m in msgs:
            self.send(m)

    def recv(self, timeout=None):
        return self._q.pop(0) if self._q else None

    def recv_arrived(self) -> list:
        out, self._q = self._q, []
        return out


def python_floor(n: int) -> float:
    """µs of CPU per CanOpenDAQ read + write on :class:`_InstantBus` (warm: back to back)."""
    import can

    daq = CanOpenDAQ(CanSettings(interface="virtual", channel="floor", node_id=NODE_ID))
    # The state open leaves, without a node to set up: the bus, the cyclic messages, a node alive.
    daq._bus, daq._is_open = _InstantBus(), True
    daq._msgs = (can.Message(arbitration_id=obj.SYNC, data=b"", is_extended_id=False),
                 can.Message(arbitration_id=obj.heartbeat(127), data=b"\x05",
                             is_extended_id=False))
    daq._node_hb_at, daq._next_hb = math.inf, math.inf
    zero = np.zeros(1)
    t0 = time.process_time()
    for _ in range(n):
        try:
            daq.read(0.1)
        except DroppedSamples:       # this process descheduled past the SYNC window: go on
            pass
        daq.write(zero, 0)
    return (time.process_time() - t0) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rig", default="steel-beam")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--split", action="store_true",
                    help="also where the CAN host's CPU goes, per tick (adds ~1 µs a wrapped call)")
    ap.add_argument("--command-at-sync", action="store_true",
                    help="the CAN backend with CanSettings.command_at_sync (RPDO2 type 1: the "
                         "command goes out with the next SYNC, one write a tick)")
    ap.add_argument("--sync-producer", choices=("host", "node"), default="host",
                    help="who sends SYNC on the CAN backend: host (each read, lock step) or node "
                         "(CanSettings.sync_producer: the node's SYNC at 1 kHz paces the host)")
    ap.add_argument("--only", choices=BACKENDS, action="append",
                    help="run only this backend (repeatable; default: all three)")
    ap.add_argument("--device-fd", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.device_fd is not None:
        node_child(args.device_fd, args.rig, args.seed)
        return
    if not (args.seconds >= 1.0):
        ap.error("--seconds must be >= 1")
    cfg = config.load(args.rig)
    n = int(round(args.seconds / PERIOD_S))
    host_cpu, dev_cpus = emulator.placement(None)
    if host_cpu is not None and dev_cpus:
        os.sched_setaffinity(0, {host_cpu})
    set_timer_slack(1)
    out: dict = {"seconds": args.seconds, "rig": args.rig, "rate_hz": 1 / PERIOD_S,
                 "command_at_sync": args.command_at_sync, "sync_producer": args.sync_producer,
                 "host_cpu": host_cpu, "device_cpus": sorted(dev_cpus) if dev_cpus else None}
    st0, busy0, own0, t0 = steal_s(), machine_busy_s(), own_cpu_s(), time.monotonic()
    runs = {"sim": lambda: bench_sim(cfg, n, args.seed),
            "serial": lambda: bench_serial(cfg, n, args.seed, dev_cpus),
            "can": lambda: bench_can(cfg, args.rig, n, args.seed, dev_cpus,
                                     Split() if args.split else None, args.command_at_sync,
                                     args.sync_producer)}
    chosen = [b for b in BACKENDS if not args.only or b in args.only]
    for name in BACKENDS:
        if name not in chosen:
            out[name] = {"error": "not run (--only)"}
            continue
        gc.collect()
        try:
            out[name] = runs[name]()
        except DAQFault as e:        # a stall beyond the device's watchdog, say: that run ends
            out[name] = {"error": str(e)}
    wall = time.monotonic() - t0
    out["can_python_floor_us"] = round(python_floor(20_000), 1)
    out["steal_percent"] = round(steal_percent(st0, wall), 1)
    out["others_cpu_percent"] = round(others_cpu_percent(busy0, own0, wall), 1)
    can_cpu = out["can"].get("host_cpu_us_per_tick")
    serial_cpu = out["serial"].get("host_cpu_us_per_tick")
    out["can_over_serial_cpu"] = (None if can_cpu is None or serial_cpu is None
                                  else round(can_cpu / max(serial_cpu, 1e-9), 2))
    out["can_goal_us"] = 150.0
    out["can_meets_goal"] = None if can_cpu is None else can_cpu <= 150.0
    if args.json:
        print(json.dumps(out))
        return
    print(f"{'backend':<8}{'CPU µs/tick':>12}{'CPU %':>7}{'work p50':>10}{'p99 µs':>8}"
          f"{'overruns/10 s':>15}")
    for name in BACKENDS:
        r = out[name]
        if "error" in r:
            print(f"{name:<8}failed: {r['error']}")
            continue
        print(f"{name:<8}{r['host_cpu_us_per_tick']:>12.1f}{r['host_cpu_percent']:>7.1f}"
              f"{r['work_cpu_us']['p50']:>10.1f}{r['work_cpu_us']['p99']:>8.1f}"
              f"{r['overruns_per_10s']:>15.1f}")
    print(f"\nlatency, µs{'p50':>26}{'p99':>9}")
    rows = [("serial", "sample instant → command written", "sample_to_command_written_us"),
            ("can", "SYNC → command written", "sync_to_command_written_us"),
            ("can", "SYNC → node takes the SYNC", "sync_to_node_sync_us"),
            ("can", "SYNC → node applies command", "sync_to_command_applied_us")]
    if args.sync_producer == "node":
        rows.append(("can", "node's SYNC interval − period", "node_sync_interval_error_us"))
    for name, what, key in rows:
        r = out[name].get(key)
        if r is None:
            print(f"{name:<7}{what:<30}  (not measured: "
                  f"{'the run failed' if 'error' in out[name] else 'the stamps did not pair'})")
        else:
            print(f"{name:<7}{what:<30}{r['p50']:>7.0f}{r['p99']:>9.0f}")
    c = out["can"]
    if can_cpu is not None:
        ratio = out["can_over_serial_cpu"]
        print(f"\nCAN host CPU {can_cpu:.1f} µs/tick "
              f"({'meets' if out['can_meets_goal'] else 'misses'} the 150 µs goal), "
              + (f"{ratio:.2f}x the serial emulator's" if ratio is not None else "")
              + f"; late TPDOs {c['late_tpdos']}, dropped samples {c['dropped_samples']}")
    print(f"CanOpenDAQ read + write on a bus that answers at once, no system call: "
          f"{out['can_python_floor_us']:.1f} µs a tick (the floor under the transport)")
    if "split" in c:
        print(f"\n{'CAN host, per tick':<76}{'CPU µs':>6}{'calls':>8}")
        for key, what in SPLIT_PIECES:
            r = c["split"][key]
            print(f"{what:<76}{r['cpu_us']:>6.1f}{r['calls']:>8.2f}")
    print(f"{args.seconds:g} s each at 1 kHz after {WARM_TICKS} warm-up ticks; host on CPU "
          f"{host_cpu}, devices on {out['device_cpus']}; steal {out['steal_percent']:.1f} %, "
          f"other processes {out['others_cpu_percent']:.0f} % of a core")


if __name__ == "__main__":
    main()
