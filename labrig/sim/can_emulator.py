"""The simulated rig as a CANopen CiA 401 node in its own process, behind SLCAN on a pty
(``--backend can-emulator``, ``labrig emulate --can``).

The child (``python -m labrig.sim.can_emulator --fd N``, the rig document on stdin as
:func:`labrig.sim.emulator.spawn` sends it) builds a virtual-time :class:`RigSim` (the SYNC is its
sample clock: one sample period per SYNC, in lock step with the host, as the in-process node on
python-can's ``virtual`` bus) and a :class:`~labrig.sim.can_node.CanOpenNode` from the rig file's
``can:`` section (node id, device type, identity — the file's values where given, else labrig's
own, ``drivers.can.objects.LABRIG_*`` — and the converters' scaling), with the emulator's own
objects (0x2F00, its flag and rig name; 0x2F01, the calibration fixture), on a
:class:`~labrig.sim.slcan_device.SlcanDeviceBus` over the inherited pty master. It prints
:data:`READY`, serves until SIGTERM or its parent's death (PR_SET_PDEATHSIG and a parent-pid
check), and ends with one summary line on stderr. A bad rig document is ``error: ...`` on stderr,
exit 2, which :func:`spawn` raises as BadInput.

The host side is python-can's ``slcan`` interface on :attr:`CanEmulatorProcess.channel` (the pty's
slave, held open by the parent), exactly as with a USB SLCAN adapter; the fast reader
:class:`drivers.can.slcan.FastSlcanBus` with ``sleep_after_open=0``. Process handling is the serial
emulator's (:mod:`labrig.sim.emulator`): its pty, its child's session, its READY wait, its close.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import drivers.can.objects as obj
from labrig.errors import BadInput
from labrig.ostime import die_with_parent
from labrig.sim.emulator import EmulatorProcess, _terminate, child_parser, spawn_child

if TYPE_CHECKING:
    import can

    from labrig.config import RigConfig
    from labrig.sim.can_node import CanOpenNode
    from labrig.sim.daq import RigSim

READY = b"labrig-can-emulator ready\n"   # the child's one line on stdout once it serves
PARENT_CHECK_S = 0.25                    # how often the child looks for its parent's death


class CanEmulatorProcess(EmulatorProcess):
    """A running CAN emulator child: ``channel`` is the pty path for python-can's ``slcan``;
    ``close()`` ends it (SIGTERM, then kill; idempotent; ``stderr_tail`` keeps its report)."""

    @property
    def channel(self) -> str:
        return self.port

    def __enter__(self) -> CanEmulatorProcess:
        return self


def identity(cfg: RigConfig) -> tuple[int, int, int, int]:
    """0x1018:01..04 of the emulated node: the rig file's where it names them, else labrig's."""
    c = cfg.can
    own = (obj.LABRIG_VENDOR_ID, obj.LABRIG_PRODUCT_CODE, obj.LABRIG_REVISION,
           obj.LABRIG_SERIAL_NUMBER)
    given = (c.vendor_id, c.product_code, c.revision, c.serial_number)
    return tuple(o if g is None else g for g, o in zip(given, own))   # type: ignore[return-value]


def make_node(sim: RigSim, bus: can.BusABC, **kw: Any) -> CanOpenNode:
    """The node of ``sim``'s rig file (its ``can:`` section) on ``bus``, with the emulator's
    objects; ``kw`` to CanOpenNode (``own_bus``, ``name``...)."""
    from labrig.sim.can_node import CanOpenNode

    c = sim.cfg.can
    return CanOpenNode(sim, bus, node_id=c.node_id, identity=identity(sim.cfg),
                       device_type=c.device_type, ai_scale=c.ai_scale, ai_offset=c.ai_offset,
                       ao_scale=c.ao_scale, ao_offset=c.ao_offset, emulated=True, **kw)


def spawn(cfg: RigConfig, *, seed: int | None = None, sim_options: Mapping | None = None,
          cpus: set[int] | None = None, fixture: bool = False) -> CanEmulatorProcess:
    """Start the CAN emulator of ``cfg`` in a child process on a new pty (see the module
    docstring). ``cpus``: the CPUs it may run on (None: any); ``fixture``: the clamped mechanics
    built first (a calibration). BadInput if it does not start (its ``error:`` line)."""
    return spawn_child("labrig.sim.can_emulator", cfg, seed=seed, sim_options=sim_options,
                       cpus=cpus, extra=["--fixture"] if fixture else [], ready=READY,
                       what="the simulated rig's CAN emulator", cls=CanEmulatorProcess)


def _build_sim(doc: dict, *, fixture: bool) -> RigSim:
    from labrig import config
    from labrig.config.can import check_wiring
    from labrig.sim.daq import RigSim

    src = doc.get("source") or "<can emulator>"
    cfg = config.from_data(doc["rig"], src)
    check_wiring(cfg, src)
    sim = RigSim(cfg, seed=doc.get("seed"), name="emulated CAN rig")   # virtual time: SYNC paced
    _warm(sim, fixture=fixture)
    return sim


def _warm(sim: RigSim, *, fixture: bool) -> None:
    # Every transition now: the first SYNC must be answered within the host's SYNC window (ms),
    # and a fixture point within the node's consumer heartbeat time (the clamp's pieces: ~1 s).
    sim.stepper.warm()
    if fixture:
        sim.fixture.warm()


def _serve(node: CanOpenNode, parent: int | None) -> None:
    """Run ``node`` until SIGTERM (SystemExit), its thread's failure, or the parent's death; then
    stop it (0 V, outputs low) and print the summary line on stderr."""
    signal.signal(signal.SIGTERM, _terminate)
    node.start()
    try:
        if parent is not None:
            sys.stdout.buffer.write(READY)
            sys.stdout.flush()
        while not node.wait(PARENT_CHECK_S):
            if parent is not None and os.getppid() != parent:
                return
    finally:
        try:
            node.stop()
        finally:
            bus = node.bus
            print(f"labrig CAN emulator: {node.syncs} SYNCs served, {node.rpdos} RPDOs, "
                  f"{node.ignored} ignored frames, {len(node.emcys)} EMCYs, {node.fixtures} "
                  f"fixture points, {getattr(bus, 'tx_dropped', 0)} frames lost to a host not "
                  f"reading, CPU {time.process_time():.3f} s", file=sys.stderr, flush=True)
    if node.error is not None:
        raise RuntimeError(f"the node's thread failed: {type(node.error).__name__}: "
                           f"{node.error}")


def serve_on_new_pty(rig: str, *, seed: int | None = None, out: Any = None) -> int:
    """``labrig emulate --can``: serve ``rig``'s node on a new pty, printing the channel and the
    command to use, until Ctrl-C or SIGTERM (exit 130). BadInput for a bad rig file."""
    from labrig import config
    from labrig.config.can import check_wiring
    from labrig.sim.daq import RigSim
    from labrig.sim.slcan_device import SlcanDeviceBus

    cfg = config.load(rig)
    check_wiring(cfg, cfg.source)
    sim = RigSim(cfg, seed=seed, name="emulated CAN rig")
    _warm(sim, fixture=True)             # by hand: slews and calibrations
    bus = SlcanDeviceBus.on_new_pty(coalesce=True)   # it holds the slave (a host may close its end)
    from labrig.sim.can_node import SYNC_SPIN_S

    node = make_node(sim, bus, sync_spin_s=SYNC_SPIN_S)     # a process of its own: see there
    print(f"serving {sim.cfg.name} as CANopen node {node.node_id} on {bus.port}: labrig slew "
          f"--backend can --can-interface slcan --can-channel {bus.port} --rig {rig}  "
          "(Ctrl-C ends)", file=out or sys.stdout, flush=True)
    try:
        _serve(node, None)
    except (KeyboardInterrupt, SystemExit):
        return 130
    finally:
        bus.shutdown()                   # idempotent: the node shut it down already
    return 0


def main(argv: list[str] | None = None) -> int:
    """The child of :func:`spawn` (``--fd``, the rig on stdin), or :func:`serve_on_new_pty`."""
    parent = os.getppid()        # first: the parent may die during the start-up (imports, the sim)
    args = child_parser("labrig.sim.can_emulator",
                        "the simulated rig as a CANopen CiA 401 node on SLCAN").parse_args(argv)
    try:
        if args.fd is None:
            return serve_on_new_pty(args.rig, seed=args.seed)
        die_with_parent()
        if os.getppid() != parent:
            return 0             # it died before the death signal was asked for: none will come
        try:
            doc = json.loads(sys.stdin.read())
        except ValueError as e:
            raise BadInput(f"the rig document on stdin is not JSON: {e}") from None
        sim = _build_sim(doc, fixture=args.fixture)
        from labrig.sim.can_node import SYNC_SPIN_S
        from labrig.sim.slcan_device import SlcanDeviceBus

        _serve(make_node(sim, SlcanDeviceBus(args.fd, coalesce=True), sync_spin_s=SYNC_SPIN_S),
               parent)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, SystemExit):
        return 0
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
