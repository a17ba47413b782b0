"""The simulated rig as a device in its own process, behind a serial link (``--backend emulator``).

A real rig's I/O device samples, converts and runs its watchdog on its own hardware; the host only
exchanges frames with it. The in-process ``sim`` backend instead computes the physics on the loop's
thread (in ``DAQ.idle``, up to ~1 ms for a sample dense with backlash and friction events). The
emulator moves that work where a device's is: a child process owns a real-time :class:`RigSim`
and speaks :mod:`drivers.frames` on a pseudo-terminal; the host drives it with the ordinary
serial backend, :class:`drivers.serial_daq.SerialDAQ` — the same code that drives hardware.

Each sample period the device (``DeviceEmulator.serve``):

1. waits on the link until the next sample instant, applying every CMD on arrival (its volts act
   from that instant, as a DAC's do) and computing the next sample under it at once
   (``RigSim.idle``), so the SAMPLE frame can leave at the instant;
2. at the instant, takes the sample (the one computed ahead, or computes it now if no command came)
   and sends it.

Everything else is the sim's own device behaviour (watchdog, faults of the rig file's ``sim:``
section, FIFO catch-up after a stall). Frames it cannot use are counted and ignored, as a device
would; HELLO is answered at any time; START restarts the stream from seq 0 with 0 V out; STOP (or
the host going away) zeroes the outputs and stops it.

``spawn(cfg, ...)`` starts the child on a fresh pty and returns an :class:`EmulatorProcess` with the
port path; the child dies with its parent (PR_SET_PDEATHSIG, and a parent-pid check). By hand,
``labrig emulate --rig solar-panel`` serves on a new pty and prints its path, for a host started
separately (``labrig slew --backend serial --port PATH``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import select
import signal
import subprocess
import sys
import time
import tty
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from drivers import frames
from drivers.faults import DAQFault
from labrig.errors import BadInput
from labrig.ostime import die_with_parent, set_timer_slack

if TYPE_CHECKING:
    from labrig.config import RigConfig
    from labrig.sim.daq import RigSim

READY = b"labrig-emulator ready\n"    # the child's one line on stdout once it serves
SPIN_S = 2e-4     # the device wakes this long before each sample instant and spins to it: a
                  # wake-up from select is ~0.1 ms late here (p99 more), and the frame is due at the instant
START_TIMEOUT_S = 30.0                 # building the sim and importing numpy/scipy: ~1-2 s here


class DeviceEmulator:
    """Serves one RigSim (real time) on a file descriptor speaking :mod:`drivers.frames`."""

    def __init__(self, sim: RigSim, fd: int, *, name: str = "labrig emulator", spin_s: float = SPIN_S) -> None:
        if not sim.realtime:
            raise ValueError("the emulator needs a real-time RigSim")
        self.sim, self.fd, self.name = sim, fd, name
        self.spin_s = float(spin_s)
        # Every transition matrix now (~0.1 s), not at START: a host's first read would time out.
        sim.stepper.warm()
        self.parser = frames.FrameParser()
        self.streaming = False
        self.ignored = 0          # frames the device could not use (wrong size, not finite, ...)
        self.sent = 0
        self.max_lag_s = 0.0      # the latest a sample left after its instant (a stalled device)
        self._parent = os.getppid()
        self._info = frames.DeviceInfo(frames.VERSION, sim.n_ai, sim.n_ao, sim.n_do, sim.sample_clock_hz,
                                       sim.watchdog_s, 0.0, name)

    def serve(self, until: float = math.inf) -> None:
        """Serve until ``until`` (monotonic s), the parent's death, or the link's end."""
        sim = self.sim
        while time.monotonic() < until:
            if not self.streaming:
                if not self._wait(min(until, time.monotonic() + 0.25)):
                    if os.getppid() != self._parent:
                        return
                continue
            t_next = sim.next_sample_time()
            # Commands first, also when the instant has passed (a device catching up after a
            # stall must still see its keep-alives, or its watchdog trips on the backlog).
            while self.streaming and self._wait(t_next - self.spin_s):
                pass
            if not self.streaming:
                continue
            while time.monotonic() < t_next:
                pass
            lag = time.monotonic() - t_next
            if lag > self.max_lag_s:
                self.max_lag_s = lag
            try:
                s = sim._read(1.0)       # the device's own output: no host-side checks here
            except OSError:              # an injected disconnect: the device sampled, nothing is sent
                continue
            self._send(frames.sample(s.seq, s.t, int(s.status), s.di, s.ai.tolist()))

    def _wait(self, until: float) -> bool:
        """Wait for bytes until ``until``; handle every whole frame. False if none came."""
        left = until - time.monotonic()
        if not select.select((self.fd,), (), (), max(0.0, left))[0]:
            return False
        try:
            data = os.read(self.fd, 65536)
        except BlockingIOError:
            return False
        except OSError as e:     # EIO: the pty's other end is gone for good
            raise EOFError(f"{self.name}: link closed ({e})") from None
        if not data:
            raise EOFError(f"{self.name}: link closed")
        self.parser.feed(data)
        commanded = False
        while True:
            try:
                fr = self.parser.next()
            except frames.FrameError:
                self.ignored += 1
                continue
            if fr is None:
                break
            commanded |= self._handle(*fr)
        if commanded and self.streaming:
            self.sim.idle()          # the next sample, under the command just applied
        return True

    def _handle(self, kind: int, payload: bytes) -> bool:
        sim = self.sim
        if kind == frames.HELLO:
            self._send(frames.info(dataclasses.replace(self._info, device_now=time.monotonic())))
        elif kind == frames.START:
            if sim.is_open:
                sim.close()
            try:
                sim.open()           # 0 V, digital outputs low, seq from 0, watchdog unarmed
            except DAQFault:
                return False         # an injected disconnect: no stream
            self.streaming = True
            return True
        elif kind == frames.STOP:
            self.streaming = False
            if sim.is_open:
                sim.close()          # 0 V and outputs low before the mechanics pause
        elif kind == frames.CMD and self.streaming:
            ao, do = frames.parse_command(payload)
            try:
                sim.write(ao, do)
            except (ValueError, DAQFault):   # a device ignores what it cannot apply
                self.ignored += 1
                return False
            return True
        else:
            self.ignored += 1
        return False

    def _send(self, data: bytes) -> None:
        try:
            os.write(self.fd, data)
            self.sent += 1
        except BlockingIOError:
            pass                     # the host is not reading: the frame is lost, as on a UART


class EmulatorProcess:
    """A running emulator child: ``port`` is the pty path for ``SerialDAQ``; ``close()`` ends it."""

    def __init__(self, proc: subprocess.Popen, port: str, slave_fd: int) -> None:
        self.proc, self.port, self._slave = proc, port, slave_fd

    def close(self) -> None:
        proc = self.proc
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self._slave >= 0:
            os.close(self._slave)
            self._slave = -1

    def __enter__(self) -> "EmulatorProcess":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def placement(loop_cpu: int | None) -> tuple[int | None, set[int] | None]:
    """(the loop's CPU, the device's CPUs): each its own CPU when this process may use two or more.

    Left to the scheduler, the device wakes on the CPU of the thread that wrote to it (the loop's,
    which spins) and the two take turns: samples then left ~0.8 ms after their instants (p50) on
    this 2-CPU VM, against ~0.3 ms pinned apart. The loop gets ``loop_cpu`` (or the first CPU),
    the device the highest other one."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except AttributeError:           # not Linux: no placement
        return loop_cpu, None
    if len(cpus) < 2:
        return loop_cpu, None
    loop = loop_cpu if loop_cpu is not None else cpus[0]
    others = [c for c in cpus if c != loop]
    return loop, {others[-1]} if others else None


def _sim_document(cfg: RigConfig, seed: int | None, sim_options: Mapping | None) -> dict:
    doc = cfg.to_dict()
    if sim_options is not None:
        if not isinstance(sim_options, Mapping):
            raise BadInput("the emulator backend takes sim options as a mapping (a rig file's sim: section)")
        doc["sim"] = dict(sim_options)
    return {"rig": doc, "source": cfg.source, "seed": seed}


def spawn(cfg: RigConfig, *, seed: int | None = None, sim_options: Mapping | None = None,
          cpus: set[int] | None = None, spin_s: float = SPIN_S) -> EmulatorProcess:
    """Start the emulator of ``cfg`` in a child process on a new pty (see the module docstring).
    ``cpus``: the CPUs it may run on (None: any)."""
    doc = json.dumps(_sim_document(cfg, seed, sim_options))
    master, slave = os.openpty()
    try:
        tty.setraw(slave)        # before anything is written: a cooked pty would echo and translate
        os.set_blocking(master, False)
        port = os.ttyname(slave)
        proc = subprocess.Popen([sys.executable, "-m", "labrig.sim.emulator", "--fd", str(master),
                                 "--spin", repr(float(spin_s))],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                pass_fds=(master,), close_fds=True,
                                preexec_fn=None if cpus is None else (lambda: os.sched_setaffinity(0, cpus)))
    except BaseException:
        os.close(slave)
        os.close(master)
        raise
    os.close(master)             # the child has its own copy; the parent keeps the slave open
    proc.stdin.write(doc.encode())
    proc.stdin.close()
    line = _ready_line(proc)
    if line != READY:
        err = proc.stderr.read().decode(errors="replace").strip().splitlines() if proc.poll() is not None else []
        EmulatorProcess(proc, port, slave).close()
        raise BadInput(f"the simulated rig's emulator did not start: {err[-1] if err else line!r}")
    return EmulatorProcess(proc, port, slave)


def _ready_line(proc: subprocess.Popen) -> bytes:
    deadline = time.monotonic() + START_TIMEOUT_S
    fd = proc.stdout.fileno()
    while time.monotonic() < deadline:
        if select.select((fd,), (), (), 0.1)[0]:
            return proc.stdout.readline()
        if proc.poll() is not None:
            return b""
    return b""


def _build_sim(doc: dict) -> RigSim:
    import yaml

    from labrig import config
    from labrig.sim.daq import RigSim

    cfg = config.loads(yaml.safe_dump(doc["rig"]), doc.get("source") or "<emulator>")
    return RigSim(cfg, seed=doc.get("seed"), realtime=True, name="emulated rig")


def _check_spin(spin_s: float) -> float:
    if not (isinstance(spin_s, (int, float)) and math.isfinite(spin_s) and spin_s >= 0):
        raise BadInput(f"the emulator's spin must be seconds >= 0, got {spin_s!r}")
    return float(spin_s)


def _serve_reporting(emu: DeviceEmulator) -> None:
    signal.signal(signal.SIGTERM, _terminate)
    try:
        emu.serve()
    finally:
        # One line on stderr (a spawning parent can read it from proc.stderr once the child ended).
        print(f"labrig emulator: {emu.sent} frames sent, {emu.ignored} ignored, latest sample "
              f"{emu.max_lag_s * 1e3:.3f} ms after its instant, CPU {time.process_time():.3f} s",
              file=sys.stderr, flush=True)


def serve_on_new_pty(rig: str, *, seed: int | None = None, spin_s: float = SPIN_S,
                     out=None) -> int:
    """``labrig emulate``: serve ``rig``'s simulated rig on a new pty, printing its path, until
    Ctrl-C or SIGTERM (exit 130). Raises BadInput (a bad rig file, a bad spin)."""
    from labrig import config
    from labrig.sim.daq import RigSim

    spin_s = _check_spin(spin_s)
    sim = RigSim(config.load(rig), seed=seed, realtime=True, name="emulated rig")
    fd, slave = os.openpty()     # the slave stays open for as long as we serve (a pty's rule)
    try:
        tty.setraw(slave)
        os.set_blocking(fd, False)
        emu = DeviceEmulator(sim, fd, spin_s=spin_s)
        set_timer_slack(1)
        print(f"serving {sim.cfg.name} on {os.ttyname(slave)}: labrig slew --backend serial --port "
              f"{os.ttyname(slave)} --rig {rig}  (Ctrl-C ends)", file=out or sys.stdout, flush=True)
        try:
            _serve_reporting(emu)
        except (KeyboardInterrupt, SystemExit):
            return 130
        return 0
    finally:
        os.close(fd)
        os.close(slave)


def main(argv: list[str] | None = None) -> int:
    """The child of :func:`spawn` (``--fd``, the rig on stdin), or :func:`serve_on_new_pty`."""
    p = argparse.ArgumentParser(prog="python -m labrig.sim.emulator",
                                description="the simulated rig as a serial I/O device")
    p.add_argument("--fd", type=int, default=None, help="serve on this inherited fd (spawn() uses it)")
    p.add_argument("--rig", default="solar-panel", help="serve this rig on a new pty and print its path")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--spin", type=float, default=SPIN_S,
                   help=f"s the device spins before each sample instant (default {SPIN_S:g}; 0: select alone)")
    args = p.parse_args(argv)
    try:
        if args.fd is None:
            return serve_on_new_pty(args.rig, seed=args.seed, spin_s=args.spin)
        die_with_parent()
        set_timer_slack(1)       # the sample instants are kept by select's timeout
        emu = DeviceEmulator(_build_sim(json.loads(sys.stdin.read())), args.fd, spin_s=_check_spin(args.spin))
        sys.stdout.buffer.write(READY)
        sys.stdout.flush()
        _serve_reporting(emu)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, EOFError, SystemExit):
        return 0
    return 0


def _terminate(signum, frame) -> None:
    raise SystemExit(0)


if __name__ == "__main__":
    sys.exit(main())
