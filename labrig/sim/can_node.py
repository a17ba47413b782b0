"""The simulated rig as a CANopen CiA 401 I/O node on any python-can bus (``CanOpenNode``).

What a commercial CiA 401 module does for the rig, served from a :class:`RigSim`: the object
dictionary of ``drivers/can/labrig_io401.eds`` behind canopen's SDO server (a ``LocalNode``; its
NMT and heartbeat are this node's own, as canopen's LocalNode has no SYNC consumer and produces
its heartbeat from a periodic-send thread), and one thread that owns the bus:

* NMT (CiA 301, COB-ID 0): start, stop, enter pre-operational, reset node (the dictionary back
  to its defaults), reset communication (0x1000-0x1FFF back); a boot-up message after each reset;
* SYNC: when operational, the inputs sampled (one ``RigSim`` sample: a virtual-time sim advances
  one sample period per SYNC, in lock step with its host) and sent as TPDO1 (0x6000:01) and TPDO2
  (0x6401:01..04), each only while its COB-ID (0x1800/0x1801:01) is valid;
* SYNC producer (CiA 301 0x1005 bit 30 set and 0x1006, the communication cycle period in µs,
  non-zero): the node sends SYNC (COB-ID 0x1005 bits 0-10) on its own clock every period while
  pre-operational or operational, and, operational, answers it as any SYNC: its inputs sampled
  and sent as TPDO1 and TPDO2 right after its SYNC, in order (a real producer's SYNC and its own
  TPDOs). The grid is kept: a SYNC this thread is late for (a loaded machine's stall) is sent as
  soon as it can, so that the sim's sample clock keeps the wall clock's time (a backlog the host
  drops as a streaming device's, and stamps by count × period: on the safe side); a stall of more
  than ``SYNC_CATCH_UP`` periods is skipped instead (``syncs_missed``). A SYNC from another
  producer meanwhile is ignored;
* RPDO1 (0x6200:01) and RPDO2 (0x6411:01), when operational, to the sim's digital outputs and
  command DAC, by their transmission types (0x1400/0x1401:02): 255 (or 254) applied on reception,
  0-240 held and applied at the next SYNC, after that SYNC's inputs were sampled (CiA 301's
  synchronous RPDO: the command of one sample acts from the next sample instant; the last one
  received before the SYNC wins); one of the wrong length is not applied and answered by EMCY
  0x8210 (PDO not processed due to length error);
* heartbeat: produced every 0x1017 ms with the NMT state; consumed per 0x1016:01 from the host: the
  first heartbeat arms it, and with none for its time the node sends EMCY 0x8130, applies the
  error behaviour 0x1029:01 (0: pre-operational) and puts its outputs at the fail-safe values
  (0x6443/0x6444 the command, 0x6206/0x6207 the digital outputs). Leaving operational by any path
  does the same to the outputs (a choice of this node: the host zeroes them before it asks);
* EMCY (0x80 + n): on the rising edge of a sim status bit (amplifier fault 0x2310, overrange
  0xFF01, the sim's own watchdog 0x8130, anything else 0x1000), error reset 0x0000 once clear;
  0x1001 follows.

An emulated node (``emulated=True``: ``labrig.sim.can_emulator``'s) adds manufacturer-specific
objects that no EDS lists and no real module has: 0x2F00 (:01 the emulator's mark, :02 the rig's
name, :03/:04 the sim's outputs) and 0x2F01, the calibration fixture (:01 op, :02 value REAL64,
:03 direction, then a write of 1 to :04 applies them with ``Fixture.set_point``, as the serial
emulator's FIXTURE frame is; a refusal is SDO abort 0x08000020 with the reason in :05). The go is
applied in the node's thread before its SDO confirmation leaves, and SYNCs are served in order
after it, so every sample taken after the confirmation is under the new state. A real module
answers 0x2F00:01 with abort 0x06020000.

Counts are left-adjusted INTEGER16 (CiA 401): volts = counts × scale + offset per channel, the
node's "data sheet" (``ai_scale``... as the host's :class:`drivers.can.CanSettings` should say).
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import canopen
import canopen.objectdictionary as od_types
import numpy as np

import drivers.can.objects as obj
from drivers.faults import DAQFault
from drivers.sample import DeviceStatus, Sample
from labrig.errors import BadInput

if TYPE_CHECKING:
    import can

    from labrig.sim.daq import RigSim

DEFAULT_SCALE = obj.COUNT_V         # the default module: ±10 V over the INTEGER16 range
EMCY_PDO_LENGTH = 0x8210            # CiA 301: PDO not processed due to length error
EMCY_AMP_FAULT = 0x2310             # CiA 301: current at the device output side
_EMCY_OF_STATUS = ((DeviceStatus.AMP_FAULT, EMCY_AMP_FAULT),
                   (DeviceStatus.OVERRANGE, obj.EMCY_INPUT_OVERRANGE),
                   (DeviceStatus.WATCHDOG_TRIPPED, obj.EMCY_HEARTBEAT))
_POLL_S = 0.01                      # the longest the loop blocks in recv (stop is seen within it)
_F64, _I8 = struct.Struct("<d"), struct.Struct("<b")
# How long before its SYNC instant a node that produces SYNC stops waiting and spins to it, in a
# process of its own (the emulators': a module's SYNC timer is hardware, punctual to µs; a select
# timeout on this VM wakes 50–500 µs late, so a host paced by the SYNC would wake before it and
# wait again). 0: no spin (in-process nodes: a spinning thread holds the host's GIL).
SYNC_SPIN_S = 2e-4
SYNC_CATCH_UP = 50                   # periods a late SYNC producer sends late before it skips
WHY_MAX = 200                       # bytes of a fixture refusal's reason kept in 0x2F01:05


class _Dictionary(canopen.LocalNode):
    """canopen's LocalNode as an object dictionary and SDO server only."""

    def __init__(self, node_id: int, od: Any) -> None:
        super().__init__(node_id, od)
        # canopen's NmtSlave would start a periodic-send thread on a 0x1017 write: the node's own
        # loop produces the heartbeat instead (it stops when the node does).
        self._write_callbacks.clear()


class CanOpenNode:
    """The rig of ``sim`` as CiA 401 node ``node_id`` on ``bus`` (see the module docstring).

    sim:          the simulated rig (opened by :meth:`start`, closed by :meth:`stop`)
    bus:          any python-can bus (``virtual`` in tests, an SLCAN device bus across processes);
                  the node owns it while it runs and shuts it down at :meth:`stop` if ``own_bus``
    identity:     0x1018:01..04 (vendor id, product code, revision, serial number)
    ai_scale, ai_offset, ao_scale, ao_offset:  the converters, V per count and V
    clock:        monotonic seconds for the heartbeats
    emulated:     add 0x2F00 (the emulator's flag and the rig's name) and 0x2F01 (the calibration
                  fixture): only an emulator has them (see the module docstring)
    """

    def __init__(self, sim: RigSim, bus: can.BusABC, *, node_id: int = 1,
                 identity: Sequence[int] | None = None,
                 device_type: int = obj.DEVICE_TYPE_401,
                 ai_scale: Sequence[float] = (DEFAULT_SCALE,) * obj.N_AI,
                 ai_offset: Sequence[float] = (0.0,) * obj.N_AI,
                 ao_scale: float = DEFAULT_SCALE, ao_offset: float = 0.0,
                 own_bus: bool = True, clock: Callable[[], float] = time.monotonic,
                 name: str = "labrig CAN node", emulated: bool = False,
                 sync_spin_s: float = 0.0) -> None:
        if sim.n_ai > obj.N_AI or sim.n_ao != obj.N_AO:
            raise ValueError(f"{name}: the rig has {sim.n_ai} analog inputs and {sim.n_ao} "
                             f"outputs; the node has {obj.N_AI} (0x6401) and {obj.N_AO} (0x6411)")
        self.sim, self.bus, self.name = sim, bus, name
        self.node_id = node_id
        self._own_bus = own_bus
        self._clock = clock
        self._ai_scale = np.array(ai_scale, dtype=np.float64)
        self._ai_offset = np.array(ai_offset, dtype=np.float64)
        self._ao_scale, self._ao_offset = float(ao_scale), float(ao_offset)
        self._n_ai = sim.n_ai
        self.network = canopen.Network(bus)   # not connected: no Notifier, this loop reads
        self._od = canopen.import_od(str(obj.EDS_PATH), node_id)
        self.local = _Dictionary(node_id, self._od)
        self.network.add_node(self.local)
        self._fixed: dict[tuple[int, int], bytes] = {
            (obj.DEVICE_TYPE, 0): struct.pack("<I", device_type)}
        if identity is not None:
            if len(identity) != 4:
                raise ValueError(f"{name}: identity is (vendor id, product code, revision, "
                                 f"serial number), got {identity!r}")
            for sub, v in enumerate(identity, 1):
                self._fixed[(obj.IDENTITY, sub)] = struct.pack("<I", v)
        self.emulated = bool(emulated)
        if self.emulated:
            self._add_emulator_objects(sim.cfg.name)
        self._restore(0x0000)
        self.local.add_write_callback(self._on_write)
        self.state = obj.STATE_BOOTUP
        self._ao = 0.0
        self._do = 0
        self._status = 0
        self._config_dirty = True
        self._tpdo_cobs: tuple[int | None, int | None] = (None, None)
        self._rpdo_sync: frozenset[int] = frozenset()   # RPDO COB-IDs applied at SYNC
        self._held: dict[int, bytes] = {}               # synchronous RPDOs for the next SYNC
        self._hb_period = 0.0
        self._next_hb = math.inf
        self._sync_cob = obj.SYNC
        self._sync_period = 0.0          # s; 0: not the SYNC producer
        self._next_sync = math.inf
        self._sync_spin = float(sync_spin_s)    # see SYNC_SPIN_S
        self.sync_stopped = False        # fault injection: the producer's timer stopped
        self.syncs_produced = 0
        self.syncs_missed = 0
        self._consumer: tuple[int, float] | None = None      # (producer COB-ID, timeout s)
        self._host_seen: float | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.syncs = 0             # SYNCs answered with TPDOs
        self.rpdos = 0             # RPDOs applied
        self.ignored = 0           # frames the node could not use
        self.emcys: list[int] = []  # error codes sent, oldest first
        self.heartbeat_events = 0  # consumer heartbeat timeouts
        self.fixtures = 0          # fixture points applied (0x2F01:04)
        # The node's own record of the host's heartbeat and of the fail-safe (clock seconds): the
        # last host heartbeat it saw, and when its consumer heartbeat last put the outputs safe.
        self.last_host_heartbeat: float | None = None
        self.fail_safe_at: float | None = None
        self._skip = 0
        self._tpdo2_data: bytes | None = None
        self.last_sample: Sample | None = None   # the sim's sample behind the last TPDOs

    # ---- running -------------------------------------------------------------------------------

    def start(self) -> CanOpenNode:
        """Power up: open the sim (0 V, outputs low), boot-up message, pre-operational, and serve
        from a thread of its own until :meth:`stop`."""
        if self._thread is not None:
            raise RuntimeError(f"{self.name}: already running")
        self.sim.open()
        self._boot()
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name=self.name, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Power down: the thread joined, the sim closed (0 V, outputs low), the bus released if
        the node owns it. Idempotent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        try:
            if self.sim.is_open:
                self.sim.close()
        finally:
            if self._own_bus:
                self.bus.shutdown()
                self._own_bus = False

    def __enter__(self) -> CanOpenNode:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait up to ``timeout`` s for the node's thread to end (it ends by :meth:`stop` or by a
        failure, kept in ``error``); True if it is not running."""
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
            return not thread.is_alive()
        return True

    @property
    def outputs(self) -> tuple[float, int]:
        """The command volts and the digital-output byte the node is applying."""
        return self._ao, self._do

    def _serve(self) -> None:
        try:
            while not self._stop.is_set():
                self.poll(_POLL_S)
        except BaseException as e:  # noqa: BLE001 - kept for the test or host that runs the node
            self.error = e
            self._fail_safe()

    def poll(self, timeout: float) -> None:
        """Serve one frame (waiting at most ``timeout`` s) and the node's timers."""
        now = self._clock()
        spin = self._sync_spin
        wait = min(timeout, max(0.0, self._next_hb - now),
                   max(0.0, self._next_sync - spin - now))
        if self._consumer is not None and self._host_seen is not None:
            wait = min(wait, max(0.0, self._host_seen + self._consumer[1] - now))
        msg = self.bus.recv(wait)
        if msg is not None and not msg.is_error_frame:
            self._handle(msg.arbitration_id, msg.data, msg.is_remote_frame)
        if self._config_dirty:
            self._configure()
        now = self._clock()
        if msg is None and spin and self._next_sync - spin <= now < self._next_sync:
            while now < self._next_sync:      # the SYNC timer's instant (frames wait till after)
                now = self._clock()
        if now >= self._next_sync:
            self._produce_sync(now)
        if now >= self._next_hb:
            self._send(obj.heartbeat(self.node_id), bytes((self.state,)))
            self._next_hb = now + self._hb_period if self._hb_period else math.inf
        # Judged with nothing waiting: a heartbeat queued while this thread was busy (a fixture
        # point, a stall of the machine) arrived in time, as a module's controller would have
        # received it in its FIFO meanwhile; a host that is gone sends nothing, so it is still seen.
        if (msg is None and self._consumer is not None and self._host_seen is not None
                and now - self._host_seen > self._consumer[1]):
            self._heartbeat_event()

    # ---- frames --------------------------------------------------------------------------------

    def _handle(self, cob: int, data: bytearray, remote: bool) -> None:
        n = self.node_id
        if remote:
            self.ignored += 1
        elif cob == obj.SYNC:
            if not self._sync_period:     # a producer ignores another's SYNC
                self._sync()
        elif cob == obj.rpdo2(n) or cob == obj.rpdo1(n):
            self._rpdo(cob, data)
        elif cob == obj.SDO_RX_BASE + n:
            if len(data) == 8:        # CiA 301: every SDO frame has 8 bytes; others ignored
                self.local.sdo.on_request(cob, data, 0.0)
            else:
                self.ignored += 1
        elif cob == obj.NMT:
            self._nmt(data)
        elif self._consumer is not None and cob == self._consumer[0]:
            self._host_seen = self.last_host_heartbeat = self._clock()
        # anything else (other nodes' traffic) is not for this node

    def _nmt(self, data: bytearray) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        cmd = data[0]
        if cmd == obj.NMT_START:
            self._set_state(obj.STATE_OPERATIONAL)
        elif cmd == obj.NMT_STOP:
            self._set_state(obj.STATE_STOPPED)
        elif cmd == obj.NMT_PRE_OPERATIONAL:
            self._set_state(obj.STATE_PRE_OPERATIONAL)
        elif cmd in (obj.NMT_RESET_NODE, obj.NMT_RESET_COMMUNICATION):
            self._held.clear()
            self._fail_safe()
            self._restore(0x0000 if cmd == obj.NMT_RESET_NODE else 0x1000)
            self._boot()
        else:
            self.ignored += 1

    def _set_state(self, state: int) -> None:
        if state == self.state:
            return
        if self.state == obj.STATE_OPERATIONAL:
            self._held.clear()
            self._fail_safe()
        self.state = state
        if self._hb_period:       # a state change is reported at once (CiA 301 allows it)
            self._next_hb = self._clock()

    def _produce_sync(self, now: float) -> None:
        """The SYNC producer's period came: SYNC, then (operational) its TPDOs; the next one on
        the grid, a missed period skipped."""
        period = self._sync_period
        nxt = self._next_sync + period
        behind = int((now - nxt) // period) + 1 if nxt <= now else 0
        if behind > SYNC_CATCH_UP:
            self.syncs_missed += behind
            nxt += behind * period
        self._next_sync = nxt
        if self.sync_stopped or self.state not in (obj.STATE_PRE_OPERATIONAL,
                                                   obj.STATE_OPERATIONAL):
            return
        self.syncs_produced += 1
        self._sync(self._sync_cob)

    def stop_sync(self) -> None:
        """Fault injection: the node stops producing SYNC (its timer died; heartbeats go on)."""
        self.sync_stopped = True

    def skip_syncs(self, n: int) -> None:
        """Fault injection: the next ``n`` SYNCs get no TPDOs (a node that misses them)."""
        self._skip += int(n)

    def replace_tpdo2(self, data: bytes) -> None:
        """Fault injection: the next SYNC's TPDO2 carries ``data`` instead (a wrong length)."""
        self._tpdo2_data = bytes(data)

    def _sync(self, produce: int | None = None) -> None:
        """SYNC taken (or, ``produce``: this node's own SYNC COB-ID, sent here): the inputs
        sampled and sent as TPDO1 and TPDO2. A producer sends its SYNC once the sample is taken,
        right before the TPDOs: on the wire SYNC and its TPDOs then follow each other as a
        module's controller sends them (its sampling is hardware, not a physics step)."""
        if self.state != obj.STATE_OPERATIONAL:
            if produce is not None:
                self._send(produce, b"")
            return
        if self._skip:
            self._skip -= 1
            if produce is not None:
                self._send(produce, b"")
            return
        try:
            s = self.sim._read(1.0)   # the device's own sample: no host-side checks here
        except OSError:               # an injected disconnect: sampled, nothing sent
            self._apply_held()
            return
        if produce is not None:
            self._send(produce, b"")
        counts = np.rint((s.ai - self._ai_offset[:self._n_ai]) / self._ai_scale[:self._n_ai])
        ai = [obj.clamp16(int(c)) for c in counts.tolist()] + [0] * (obj.N_AI - self._n_ai)
        self.last_sample = s          # before the TPDOs leave: a host that has them sees it
        c1, c2 = self._tpdo_cobs
        if c1 is not None:
            self._send(c1, obj.TPDO1_LAYOUT.pack(s.di & 0xFF))
        if c2 is not None:
            bad, self._tpdo2_data = self._tpdo2_data, None
            self._send(c2, obj.TPDO2_LAYOUT.pack(*ai) if bad is None else bad)
        self.syncs += 1
        self._apply_held()            # sampled first: the held command acts from this instant
        self._report_status(int(s.status))

    def _apply_held(self) -> None:
        held = self._held
        if held:
            for cob, data in list(held.items()):
                self._apply_rpdo(cob, data)
            held.clear()

    def _rpdo(self, cob: int, data: bytearray) -> None:
        if self.state != obj.STATE_OPERATIONAL:
            return
        size = (obj.RPDO1_LAYOUT if cob == obj.rpdo1(self.node_id) else obj.RPDO2_LAYOUT).size
        if len(data) != size:
            self._emcy(EMCY_PDO_LENGTH, bytes(data[:5]))
            return
        if cob in self._rpdo_sync:
            self._held[cob] = bytes(data)      # applied at the next SYNC
        else:
            self._apply_rpdo(cob, data)

    def _apply_rpdo(self, cob: int, data: bytes | bytearray) -> None:
        """An RPDO of the right length applied to the sim's outputs (on reception, or at SYNC)."""
        if cob == obj.rpdo1(self.node_id):
            self._apply(self._ao, data[0])
        else:
            (counts,) = obj.RPDO2_LAYOUT.unpack(data)
            self._apply(counts * self._ao_scale + self._ao_offset, self._do)
        self.rpdos += 1

    def _apply(self, ao: float, do: int) -> None:
        self._ao, self._do = ao, do
        try:
            self.sim.write([ao], do)
        except (ValueError, DAQFault):
            self.ignored += 1         # a device ignores what it cannot apply

    # ---- errors --------------------------------------------------------------------------------

    def _report_status(self, status: int) -> None:
        rising = status & ~self._status
        self._status = status
        if rising:
            code = next((c for bit, c in _EMCY_OF_STATUS if rising & bit), obj.EMCY_GENERIC)
            self._emcy(code)
        elif not status and self._error_register():
            self._set_error_register(0)
            self._emcy(obj.EMCY_NO_ERROR)

    def emcy(self, code: int, vendor: bytes = b"") -> None:
        """Send an EMCY (a test's device fault); 0x1001 bit 0 (generic error) set."""
        self._emcy(code, vendor)

    def _emcy(self, code: int, vendor: bytes = b"") -> None:
        register = 0 if code == obj.EMCY_NO_ERROR else 0x01
        self._set_error_register(register)
        self.emcys.append(code)
        self._send(obj.emcy(self.node_id),
                   obj.EMCY_LAYOUT.pack(code, register, vendor[:5].ljust(5, b"\0")))

    def _error_register(self) -> int:
        return self.local.data_store.get(obj.ERROR_REGISTER, {}).get(0, b"\0")[0]

    def _set_error_register(self, value: int) -> None:
        self.local.data_store.setdefault(obj.ERROR_REGISTER, {})[0] = bytes((value,))

    def _heartbeat_event(self) -> None:
        """The host's heartbeat is overdue (CiA 301 heartbeat consumer, 0x1016): EMCY, error
        behaviour, the fail-safe outputs; monitoring waits for the host's next heartbeat."""
        self.heartbeat_events += 1
        self._host_seen = None
        # Safe before it says so: a host that reads the EMCY finds the outputs already safe.
        self._fail_safe()
        self._emcy(obj.EMCY_HEARTBEAT)
        behaviour = self._u8(obj.ERROR_BEHAVIOUR, 1)
        if behaviour == 0 and self.state == obj.STATE_OPERATIONAL:
            self._set_state(obj.STATE_PRE_OPERATIONAL)
        elif behaviour == 2:
            self._set_state(obj.STATE_STOPPED)
        self._fail_safe()
        self.fail_safe_at = self._clock()

    def _fail_safe(self) -> None:
        """CiA 401 error values: 0x6443/0x6444 for the command, 0x6206/0x6207 for the outputs."""
        ao = self._ao
        if self._u8(obj.AO_ERROR_MODE, 1):
            (err,) = struct.unpack("<i", self.local.get_data(obj.AO_ERROR_VALUE, 1))
            ao = err * self._ao_scale + self._ao_offset
        mode = self._u8(obj.DO_ERROR_MODE, 1)
        do = (self._do & ~mode) | (self._u8(obj.DO_ERROR_VALUE, 1) & mode)
        if self.sim.is_open:
            self._apply(ao, do & 0xFF)

    # ---- the object dictionary -----------------------------------------------------------------

    def _restore(self, start: int) -> None:
        store = self.local.data_store
        for index in [i for i in store if i >= start]:
            del store[index]
        for (index, sub), raw in self._fixed.items():
            if index >= start:
                store.setdefault(index, {})[sub] = raw
        self._config_dirty = True

    def _boot(self) -> None:
        self.state = obj.STATE_BOOTUP
        self._send(obj.heartbeat(self.node_id), b"\0")      # boot-up (CiA 301: state 0)
        self.state = obj.STATE_PRE_OPERATIONAL
        self._host_seen = None
        self._configure()

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == obj.FIXTURE and subindex == obj.FIXTURE_GO:
            self._fixture_go(bytes(data))
            return
        self._config_dirty = True     # applied after the store (canopen calls this before it)

    def _add_emulator_objects(self, rig: str) -> None:
        """0x2F00 and 0x2F01 into this node's dictionary (not the EDS's: a real module has none)."""
        def var(index: int, sub: int, name: str, kind: int, access: str,
                default: object = None) -> od_types.ODVariable:
            v = od_types.ODVariable(name, index, sub)
            v.data_type, v.access_type = kind, access
            if default is not None:
                v.default = default
            return v

        for index, name, members in (
                (obj.EMULATOR, "labrig emulator", (
                    (obj.EMULATOR_FLAG, "emulated", od_types.UNSIGNED32, "ro",
                     obj.EMULATOR_MAGIC),
                    (obj.EMULATOR_RIG, "rig", od_types.VISIBLE_STRING, "ro", None),
                    (obj.EMULATOR_AO, "command at the sim", od_types.REAL64, "ro", None),
                    (obj.EMULATOR_DO, "outputs at the sim", od_types.UNSIGNED8, "ro", None))),
                (obj.FIXTURE, "labrig fixture", (
                    (obj.FIXTURE_OP, "op", od_types.UNSIGNED8, "rw", 0),
                    (obj.FIXTURE_VALUE, "value", od_types.REAL64, "rw", 0.0),
                    (obj.FIXTURE_DIRECTION, "direction", od_types.INTEGER8, "rw", 0),
                    (obj.FIXTURE_GO, "go", od_types.UNSIGNED8, "wo", None),
                    (obj.FIXTURE_WHY, "refusal", od_types.VISIBLE_STRING, "ro", None)))):
            record = od_types.ODRecord(name, index)
            record.add_member(var(index, 0, "highest sub-index", od_types.UNSIGNED8, "ro",
                                  len(members)))
            for sub, *rest in members:
                record.add_member(var(index, sub, *rest))
            self._od.add_object(record)
        # Raw bytes, restored at each reset: the name as UTF-8 (canopen encodes strings as ASCII).
        self._fixed[(obj.EMULATOR, obj.EMULATOR_RIG)] = rig.encode()
        self._fixed[(obj.FIXTURE, obj.FIXTURE_WHY)] = b"none"
        self.local.add_read_callback(self._on_read)

    def _on_read(self, index: int, subindex: int, od: Any) -> object:
        """0x2F00:03/:04: what the simulated rig is driven with now (its DAC and output lines),
        for a test or an operator across the process boundary; None: the stored value."""
        if index != obj.EMULATOR:
            return None
        out = self.sim.outputs
        if subindex == obj.EMULATOR_AO:
            return float(out.ao[0])
        if subindex == obj.EMULATOR_DO:
            return int(out.do) & 0xFF
        return None

    def _fixture_go(self, data: bytes) -> None:
        """0x2F01:04 written: set the staged point on the mechanics now, in this thread, before the
        confirmation is sent (an abort, 0x08000020 with the reason in :05, if it cannot be set)."""
        if data != b"\1":
            raise canopen.SdoAbortedError(obj.ABORT_VALUE_RANGE)
        code = self._u8(obj.FIXTURE, obj.FIXTURE_OP)
        (value,) = _F64.unpack(self.local.get_data(obj.FIXTURE, obj.FIXTURE_VALUE))
        (direction,) = _I8.unpack(self.local.get_data(obj.FIXTURE, obj.FIXTURE_DIRECTION))
        try:
            if code >= len(obj.FIXTURE_OPS):
                raise ValueError(f"unknown fixture op {code}")
            self.sim.fixture.set_point(obj.FIXTURE_OPS[code], value, direction)
        except (ValueError, BadInput) as e:
            self.ignored += 1
            why = str(e).encode()[:WHY_MAX] or b"refused"
            self.local.data_store.setdefault(obj.FIXTURE, {})[obj.FIXTURE_WHY] = why
            raise canopen.SdoAbortedError(obj.ABORT_NOT_STORED) from None
        self.fixtures += 1

    def _u8(self, index: int, sub: int) -> int:
        return self.local.get_data(index, sub)[0]

    def _u32(self, index: int, sub: int) -> int:
        return int(struct.unpack("<I", self.local.get_data(index, sub))[0])

    def _configure(self) -> None:
        """Re-read what the host may have written: TPDO COB-IDs, heartbeat times."""
        self._config_dirty = False
        cobs = []
        for comm in (obj.TPDO_COMM, obj.TPDO_COMM + 1):
            cob = self._u32(comm, 1)
            cobs.append(None if cob & obj.COB_ID_INVALID else cob & 0x7FF)
        self._tpdo_cobs = (cobs[0], cobs[1])
        # CiA 301: transmission types 0-240 synchronous (applied at SYNC), 254/255 on reception
        self._rpdo_sync = frozenset(
            cob(self.node_id) for comm, cob in ((obj.RPDO_COMM, obj.rpdo1),
                                                (obj.RPDO_COMM + 1, obj.rpdo2))
            if self._u8(comm, 2) <= 240)
        sync_cob = self._u32(obj.COB_ID_SYNC, 0)
        cycle_us = self._u32(obj.COMM_CYCLE_PERIOD, 0)
        self._sync_cob = sync_cob & 0x7FF
        sync_period = cycle_us / 1e6 if sync_cob & obj.SYNC_GENERATE else 0.0
        if sync_period != self._sync_period:
            self._sync_period = sync_period
            self._next_sync = self._clock() + sync_period if sync_period else math.inf
        period = struct.unpack("<H", self.local.get_data(obj.PRODUCER_HEARTBEAT, 0))[0] / 1e3
        if period != self._hb_period:
            self._hb_period = period
            self._next_hb = self._clock() if period else math.inf
        entry = self._u32(obj.CONSUMER_HEARTBEAT, 1)
        producer, ms = (entry >> 16) & 0x7F, entry & 0xFFFF
        consumer = (obj.heartbeat(producer), ms / 1e3) if producer and ms else None
        if consumer != self._consumer:
            self._consumer = consumer
            self._host_seen = None    # armed by the producer's next heartbeat

    def _send(self, cob: int, data: bytes) -> None:
        self.network.send_message(cob, data)
