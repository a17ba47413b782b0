"""The simulated rig as a device in its own process, behind a serial link (``--backend emulator``).

A real rig's I/O device samples, converts and runs its watchdog on its own hardware; the host only
exchanges frames with it. The in-process ``sim`` backend instead computes the physics on the loop's
thread (in ``DAQ.idle``, up to ~1 ms for a sample dense with backlash and friction events). The
emulator moves that work where a device's is: a child process owns a real-time :class:`RigSim`
and speaks :mod:`drivers.serial.frames` on a pseudo-terminal; the host drives it with the ordinary
serial backend, :class:`drivers.serial.SerialDAQ` — the same code that drives hardware.

Each sample period the device (``DeviceEmulator.serve``):

1. waits on the link until the next sample instant, applying every CMD on arrival (its volts act
   from that instant, as a DAC's do) and computing the next sample under it at once
   (``RigSim.idle``), so the SAMPLE frame can leave at the instant;
2. at the instant, takes the sample (the one computed ahead, or computes it now if no command came)
   and sends it.

Everything else is the sim's own device behaviour (watchdog, faults of the rig file's ``sim:``
section, FIFO catch-up after a stall). Frames it cannot use are counted and ignored, as a device
would; HELLO is answered at any time (its INFO names the rig served and carries the ``EMULATED``
flag); START restarts the stream from seq 0 with 0 V out; STOP zeroes the outputs and stops it.
FIXTURE sets a known calibration point on the simulated mechanics (``Fixture.set_point``, as the
in-process setter does: what an operator does by hand on the real rig) and is answered by ACK, sent
before any sample taken under the new state (``fixture=True`` builds the clamped mechanics first:
~1 s, which the first point would otherwise stall the device for). The host going away is not seen
on the link (the pty stays open: its other end is held by the spawning parent, or by ``labrig
emulate``), so a host that stops
writing without a STOP leaves the stream running: the device watchdog zeroes the outputs. Frames
leave through a transmit FIFO (:class:`_TxFifo`): a host that stops reading makes it overflow and
lose whole frames (a gap in ``seq``), never tear one.

``spawn(cfg, ...)`` starts the child on a fresh pty, in a session of its own (a terminal's Ctrl-C
reaches the host only, which stops the device with STOP), and returns an :class:`EmulatorProcess`
with the port path; the child dies with its parent (PR_SET_PDEATHSIG, and a parent-pid check). By
hand, ``labrig emulate --rig solar-panel`` serves on a new pty and prints its path, for a host
started separately (``labrig slew --backend serial --port PATH``).
"""

from __future__ import annotations

import argparse
import collections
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

import drivers.serial.frames as frames
from drivers.faults import DAQFault
from labrig.errors import BadInput
from labrig.ostime import die_with_parent, set_timer_slack

if TYPE_CHECKING:
    from labrig.config import RigConfig
    from labrig.sim.daq import RigSim

READY = b"labrig-emulator ready\n"    # the child's one line on stdout once it serves
# How long before each sample instant the device wakes and spins to it; 0: select alone. Spinning
# bought no punctuality for its share of a core (benchmarks/emulator.py, docs/benchmarks.md).
SPIN_S = 0.0
START_TIMEOUT_S = 30.0       # building the sim and importing numpy/scipy take seconds
TX_LIMIT = 32768             # bytes the device's transmit FIFO holds beyond the pty's own buffer
PARENT_CHECK_PERIODS = 1000  # while streaming, the parent-pid check every this many periods
STDERR_TAIL_LINES = 10       # of the child's stderr kept by EmulatorProcess.close (a traceback)
END_WAIT_S = 2.0             # for a child whose stdout ended before its ready line to exit


class _TxFifo:
    """The device's transmit FIFO on a non-blocking fd: whole frames in, whole frames out.

    ``os.write`` takes what the fd has room for: on a pty whose host is not reading (~20 KB
    buffered) that is part of a frame, and the rest written later after other frames would tear it
    (a corrupt frame on the host, where what happened is an overflow). So a frame partly written is
    finished first, before any other; beyond ``limit`` bytes queued the oldest frames not started
    are dropped (``dropped``), as a full FIFO loses samples: the host sees a gap in ``seq``."""

    def __init__(self, fd: int, limit: int = TX_LIMIT) -> None:
        self.fd, self.limit = fd, int(limit)
        self._q: collections.deque[bytes] = collections.deque()   # whole frames, oldest first
        self._head = 0            # bytes of the first queued frame already written
        self._queued = 0          # bytes queued and not yet written
        self.sent = 0             # frames written in full
        self.dropped = 0          # frames lost to overflow

    def send(self, data: bytes) -> None:
        if not self._q:           # the usual case: the host keeps up, one write
            try:
                n = os.write(self.fd, data)
            except BlockingIOError:
                n = 0
            if n == len(data):
                self.sent += 1
                return
            self._q.append(data)
            self._head, self._queued = n, len(data) - n
            return
        self._q.append(data)
        self._queued += len(data)
        self.flush()
        self._trim()

    def flush(self) -> None:
        """Write what the fd accepts now, in order."""
        q, fd = self._q, self.fd
        while q:
            first = q[0]
            try:
                n = os.write(fd, memoryview(first)[self._head:])
            except BlockingIOError:
                return
            self._head += n
            self._queued -= n
            if self._head < len(first):
                return            # the fd is full mid-frame: the rest goes first next time
            q.popleft()
            self._head = 0
            self.sent += 1

    @property
    def queued(self) -> int:
        """Bytes waiting for room on the fd."""
        return self._queued

    def _trim(self) -> None:
        q = self._q
        while self._queued > self.limit:
            i = 1 if self._head else 0          # a frame begun on the wire must be finished
            if i >= len(q):
                return
            self._queued -= len(q[i])
            del q[i]
            self.dropped += 1


    def discard_waiting(self) -> int:
        """Drop every queued frame not yet begun on the wire (a frame begun is finished: the host
        must not see a torn one); returns how many. At STOP and START: samples of the stream
        that ended would otherwise reach the host after the new one began (seq going backwards)."""
        q = self._q
        keep = 1 if self._head else 0
        n = len(q) - keep
        while len(q) > keep:
            self._queued -= len(q.pop())
        self.dropped += n
        return n


class DeviceEmulator:
    """Serves one RigSim (real time) on a file descriptor speaking :mod:`drivers.serial.frames`."""

    def __init__(self, sim: RigSim, fd: int, *, name: str = "labrig emulator",
                 spin_s: float = SPIN_S, parent: int | None = None, tx_limit: int = TX_LIMIT,
                 fixture: bool = False) -> None:
        if not sim.realtime:
            raise ValueError("the emulator needs a real-time RigSim")
        self.sim, self.fd, self.name = sim, fd, name
        self.spin_s = float(spin_s)
        # Every transition matrix now (~0.1 s), not at START: a host's first read would time out.
        sim.stepper.warm()
        if fixture:
            sim.fixture.warm()   # a calibration's clamp: its first point must not stall the device
        self.parser = frames.FrameParser()
        self.streaming = False
        self.ignored = 0          # frames the device could not use (wrong size, not finite, ...)
        self.max_lag_s = 0.0      # the latest a sample left after its instant (a stalled device)
        self._tx = _TxFifo(fd, tx_limit)
        # The pid whose death ends serving. main() passes the one it saw first thing: read here,
        # after the seconds of start-up, it may already be init's (the parent died meanwhile).
        self._parent = os.getppid() if parent is None else int(parent)
        self._info = frames.DeviceInfo(frames.VERSION, sim.n_ai, sim.n_ao, sim.n_do,
                                       sim.sample_clock_hz, sim.watchdog_s, 0.0, name,
                                       rig=sim.cfg.name, emulated=True)

    @property
    def sent(self) -> int:
        """Frames written to the link in full."""
        return self._tx.sent

    @property
    def dropped(self) -> int:
        """Frames lost to a full transmit FIFO (a host not reading)."""
        return self._tx.dropped

    def serve(self, until: float = math.inf) -> None:
        """Serve until ``until`` (monotonic s), the parent's death, or the link's end."""
        sim = self.sim
        check_in = PARENT_CHECK_PERIODS
        while time.monotonic() < until:
            if not self.streaming:
                if not self._wait(min(until, time.monotonic() + 0.25)):
                    if os.getppid() != self._parent:
                        return
                continue
            # Also while streaming (a host that died without STOP leaves the stream on), but
            # only now and then: a system call per period is time taken from the sample instants.
            check_in -= 1
            if not check_in:
                check_in = PARENT_CHECK_PERIODS
                if os.getppid() != self._parent:
                    return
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
            except OSError:              # an injected disconnect: sampled, but nothing is sent
                continue
            self._send(frames.sample(s.seq, s.t, int(s.status), s.di, s.ai.tolist()))

    def _wait(self, until: float) -> bool:
        """Wait for bytes until ``until``; handle every whole frame. False if none came."""
        if self._tx.queued:
            self._tx.flush()         # what a host that was not reading has made room for since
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
        for fr in self.parser.drain(self._ignore):
            commanded |= self._handle(*fr)
        if commanded and self.streaming:
            self.sim.idle()          # the next sample, under the command just applied
        return True

    def _ignore(self, error: frames.FrameError) -> None:
        self.ignored += 1            # bytes that are not a frame: counted, the stream goes on

    def _handle(self, kind: int, payload: bytes) -> bool:
        sim = self.sim
        if kind == frames.HELLO:
            self._send(frames.info(dataclasses.replace(self._info, device_now=time.monotonic())))
        elif kind == frames.START:
            self._tx.discard_waiting()   # nothing of an earlier stream after the new one's start
            self._close_sim()
            try:
                sim.open()           # 0 V, digital outputs low, seq from 0, watchdog unarmed
            except DAQFault:
                return False         # an injected disconnect: no stream
            self.streaming = True
            return True
        elif kind == frames.STOP:
            self.streaming = False
            self._tx.discard_waiting()
            self._close_sim()        # 0 V and outputs low before the mechanics pause
        elif kind == frames.FIXTURE:
            self._fixture(payload)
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

    def _fixture(self, payload: bytes) -> None:
        """Set the point (the mechanics change now: a sample computed ahead is void) and ACK it with
        the seq of the next sample, the first taken under it."""
        try:
            op, value, direction = frames.parse_fixture(payload)
            self.sim.fixture.set_point(op, value, direction)
            result, why = 0, ""
        except (ValueError, BadInput) as e:
            self.ignored += 1
            result, why = 1, str(e)
        self._send(frames.ack(frames.FIXTURE, result, self.sim._k if self.streaming else 0, why))

    def _close_sim(self) -> None:
        if not self.sim.is_open:
            return
        try:
            self.sim.close()
        except DAQFault:
            # An injected disconnect: the sim's zero write fails (its link is down), and DAQ.close
            # has marked it closed all the same. Nothing is driven meanwhile: a closed sim's
            # mechanics do not advance, and the next START (open) sets 0 V and outputs low first.
            pass

    def _send(self, data: bytes) -> None:
        self._tx.send(data)          # a host not reading: whole frames are lost, as on a UART


class EmulatorProcess:
    """A running emulator child: ``port`` is the pty path for ``SerialDAQ``; ``close()`` ends it."""

    def __init__(self, proc: subprocess.Popen, port: str, slave_fd: int) -> None:
        self.proc, self.port, self._slave = proc, port, slave_fd
        self.stderr_tail = ""     # the child's last lines on stderr (its report), once closed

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
        self._close_pipes()

    def _close_pipes(self) -> None:
        # The child has ended: stderr reads to its end without blocking.
        err, out = self.proc.stderr, self.proc.stdout
        if err is not None and not err.closed:
            try:
                lines = err.read().decode(errors="replace").strip().splitlines()
            except OSError:
                lines = []
            self.stderr_tail = "\n".join(lines[-STDERR_TAIL_LINES:])
            err.close()
        if out is not None and not out.closed:
            out.close()

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def placement(loop_cpu: int | None) -> tuple[int | None, set[int] | None]:
    """(the loop's CPU, the device's CPUs): each its own CPU when this process may use two or more.

    Left to the scheduler, the device wakes on the CPU of the thread that wrote to it (the loop's,
    which spins) and the two take turns, which makes the samples leave late (docs/benchmarks.md
    has the figures, pinned and not). The loop gets ``loop_cpu`` (or the first CPU),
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


def open_pty() -> tuple[int, int, str]:
    """(master fd, slave fd, the slave's path): a pseudo-terminal ready to carry frames. The slave
    is put in raw mode before anything is written (a cooked pty echoes and translates bytes) and
    must stay open while the link is served; the master is non-blocking (the device's side)."""
    master, slave = os.openpty()
    try:
        tty.setraw(slave)
        os.set_blocking(master, False)
        return master, slave, os.ttyname(slave)
    except BaseException:
        os.close(master)
        os.close(slave)
        raise


def _sim_document(cfg: RigConfig, seed: int | None, sim_options: Mapping | None) -> dict:
    doc = cfg.to_dict()
    if sim_options is not None:
        if not isinstance(sim_options, Mapping):
            raise BadInput("the emulator backend takes sim options as a mapping (a rig file's "
                           "sim: section)")
        doc["sim"] = dict(sim_options)
    return {"rig": doc, "source": cfg.source, "seed": seed}


def spawn(cfg: RigConfig, *, seed: int | None = None, sim_options: Mapping | None = None,
          cpus: set[int] | None = None, spin_s: float = SPIN_S,
          fixture: bool = False) -> EmulatorProcess:
    """Start the emulator of ``cfg`` in a child process on a new pty (see the module docstring).
    ``cpus``: the CPUs it may run on (None: any); ``fixture``: ready for FIXTURE (a calibration)."""
    return spawn_child("labrig.sim.emulator", cfg, seed=seed, sim_options=sim_options, cpus=cpus,
                       extra=["--spin", repr(float(spin_s)), *(["--fixture"] if fixture else [])],
                       ready=READY, what="the simulated rig's emulator", cls=EmulatorProcess)


def spawn_child(module: str, cfg: RigConfig, *, seed: int | None, sim_options: Mapping | None,
                cpus: set[int] | None, extra: list[str], ready: bytes, what: str,
                cls: type[EmulatorProcess]) -> Any:
    """``python -m module --fd N *extra`` on a new pty's master, in a session of its own, the rig
    document on its stdin; an instance of ``cls`` once it printed ``ready``. BadInput with the
    child's last stderr line (its ``error:``) if it does not start. The serial emulator's and the
    CAN emulator's start-up (``labrig.sim.can_emulator``)."""
    doc = json.dumps(_sim_document(cfg, seed, sim_options))
    master, slave, port = open_pty()
    try:
        argv = [sys.executable, "-m", module, "--fd", str(master), *extra]
        proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, pass_fds=(master,), close_fds=True,
                                # Its own session: a terminal's Ctrl-C (SIGINT to the foreground
                                # group) must reach the host only, whose soft stop still needs the
                                # device. It dies with the host all the same (PR_SET_PDEATHSIG).
                                start_new_session=True,
                                preexec_fn=None if cpus is None
                                else (lambda: os.sched_setaffinity(0, cpus)))
    except BaseException:
        os.close(slave)
        os.close(master)
        raise
    os.close(master)             # the child has its own copy; the parent keeps the slave open
    dev = cls(proc, port, slave)
    try:
        try:
            proc.stdin.write(doc.encode())
            proc.stdin.close()
        except BrokenPipeError:
            pass                 # the child ended already: its stderr says why, below
        line = _ready_line(proc)
    except BaseException:        # Ctrl-C during the second or two of start-up, say
        dev.close()
        raise
    if line != ready:
        if not line:             # its stdout ended: so is the child, about now (its line below)
            try:
                proc.wait(END_WAIT_S)
            except subprocess.TimeoutExpired:
                pass
        ended = proc.poll() is not None
        dev.close()
        err = dev.stderr_tail.splitlines() if ended else []
        raise BadInput(f"{what} did not start: {err[-1] if err else line!r}")
    return dev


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
    from labrig import config
    from labrig.sim.daq import RigSim

    # The parent's validated rig as plain data (JSON keeps its types): validated again as data.
    cfg = config.from_data(doc["rig"], doc.get("source") or "<emulator>")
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
        print(f"labrig emulator: {emu.sent} frames sent, {emu.dropped} dropped, "
              f"{emu.ignored} ignored, latest sample {emu.max_lag_s * 1e3:.3f} ms after its "
              f"instant, CPU {time.process_time():.3f} s", file=sys.stderr, flush=True)


def serve_on_new_pty(rig: str, *, seed: int | None = None, spin_s: float = SPIN_S,
                     out=None) -> int:
    """``labrig emulate``: serve ``rig``'s simulated rig on a new pty, printing its path, until
    Ctrl-C or SIGTERM (exit 130). Raises BadInput (a bad rig file, a bad spin)."""
    from labrig import config
    from labrig.sim.daq import RigSim

    spin_s = _check_spin(spin_s)
    sim = RigSim(config.load(rig), seed=seed, realtime=True, name="emulated rig")
    fd, slave, port = open_pty()     # the slave stays open for as long as we serve (a pty's rule)
    try:
        emu = DeviceEmulator(sim, fd, spin_s=spin_s, fixture=True)   # by hand: slews, calibrations
        set_timer_slack(1)
        print(f"serving {sim.cfg.name} on {port}: labrig slew --backend serial --port "
              f"{port} --rig {rig}  (Ctrl-C ends)", file=out or sys.stdout, flush=True)
        try:
            _serve_reporting(emu)
        except (KeyboardInterrupt, SystemExit):
            return 130
        return 0
    finally:
        os.close(fd)
        os.close(slave)


def child_parser(module: str, description: str) -> argparse.ArgumentParser:
    """The options of an emulator's ``python -m module``: the child of :func:`spawn_child`
    (``--fd``, ``--fixture``), or by hand (``--rig``, ``--seed``)."""
    p = argparse.ArgumentParser(prog=f"python -m {module}", description=description)
    p.add_argument("--fd", type=int, default=None,
                   help="serve on this inherited pty master (spawn() uses it)")
    p.add_argument("--rig", default="solar-panel",
                   help="serve this rig on a new pty and print its path")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--fixture", action="store_true",
                   help="build the fixture's clamped mechanics first (calibrations)")
    return p


def main(argv: list[str] | None = None) -> int:
    """The child of :func:`spawn` (``--fd``, the rig on stdin), or :func:`serve_on_new_pty`."""
    parent = os.getppid()        # first: the parent may die during the start-up (imports, the sim)
    p = child_parser("labrig.sim.emulator", "the simulated rig as a serial I/O device")
    p.add_argument("--spin", type=float, default=SPIN_S,
                   help=f"s the device spins before each sample instant (default {SPIN_S:g}; "
                        "0: select alone)")
    args = p.parse_args(argv)
    try:
        if args.fd is None:
            return serve_on_new_pty(args.rig, seed=args.seed, spin_s=args.spin)
        die_with_parent()
        if os.getppid() != parent:
            return 0             # it died before the death signal was asked for: none will come
        set_timer_slack(1)       # the sample instants are kept by select's timeout
        emu = DeviceEmulator(_build_sim(json.loads(sys.stdin.read())), args.fd,
                             spin_s=_check_spin(args.spin), parent=parent, fixture=args.fixture)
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
