"""``CanOpenDAQ``: the DAQ contract over a CiA 401 I/O node on a CAN bus (python-can + canopen).

Open (CiA 301 set-up over SDO, canopen's client with its Notifier running): the bus is opened
with python-can; 0x1000 device type and 0x1018 identity are read and checked against
:class:`~drivers.can.settings.CanSettings`; NMT pre-operational; the four PDOs of
:data:`drivers.can.objects.PDO_SET` written the CiA 301 way (0x14xx/0x16xx/0x18xx/0x1Axx:
COB-ID invalid, transmission type, mapping count 0, entries, count, COB-ID valid); the outputs
0x6411:01 and 0x6200:01 zeroed; 0x1017 producer heartbeat, 0x1016:01 consumer heartbeat on the
host's own, 0x1029:01 error behaviour (pre-operational), the fail-safe values 0x6443/0x6444
(command to 0) and 0x6206/0x6207 (every digital output low); NMT operational, awaited in the
node's heartbeat.

Cyclic phase: canopen's Notifier is stopped and the thread that reads owns the bus (a Notifier
hand-off costs the tick path 2-4x its CPU and adds jitter). Each ``read`` sends SYNC (the node
samples its inputs at SYNC and answers with TPDO1, the digital inputs, and TPDO2, the four analog
inputs) and receives until both arrived; each ``write`` sends RPDO1 (digital outputs) and RPDO2
(the command) and, when due, the host's heartbeat, so a host that stops writing also stops its
heartbeat and the node's consumer heartbeat puts its outputs at the fail-safe values: that is
the contract's device watchdog. Every other frame goes to ``network.notify``, where canopen's
heartbeat and EMCY consumers see it.

Faults: an EMCY, a node that leaves operational, or no node heartbeat for
``settings.node_lost_s`` put their status bits on the next sample (EMCY 0x23xx AMP_FAULT, 0x8130
and a lost heartbeat WATCHDOG_TRIPPED — the node's consumer heartbeat is the device watchdog —,
0x81xx/0x82xx and leaving operational COMM_ERROR, 0x3xxx SUPPLY_FAULT, others an unnamed bit),
raised as ``DeviceFault`` whose line names the code and its meaning; with no TPDOs coming the fault
is raised when the SYNC window closes. A SYNC whose TPDOs miss ``settings.sync_window_s`` is a lost
sample (its seq is skipped: ``DroppedSamples``), and a TPDO still waiting at the next SYNC is a
late one, dropped (``late_tpdos``): with no counter in SYNC, it must not pass for the next
sample. A cyclic PDO, EMCY or heartbeat of the wrong length is ``LinkProtocol``; no TPDOs within
the read's timeout ``ReadTimeout``; the interface failing (python-can's ``CanError``) an
``OSError``, which the contract types as ``Disconnected``. At open a node that does not answer is
``Disconnected``, one that is not the one the settings describe (device type, identity, an SDO
abort) ``LinkProtocol``; each one line, nothing armed.

Pacing: software-paced, lock step (``streams`` False, as the in-process sim): the loop keeps its
own grid and the sample is taken at the SYNC its read sends; ``busy_wait`` polls the bus instead
of blocking in ``recv``.

With ``settings.sync_producer`` "node" the node is the SYNC producer instead (CiA 301: 0x1006 the
communication cycle period in µs, then 0x1005 with bit 30 set, written at open; bit 30 cleared at
close before NMT pre-operational): the host sends no SYNC, the DAQ ``streams`` at
``1 / sync_period_s`` and the loop is paced by the samples' arrival, as with the serial device.
Each frame read is put in its group: a TPDO belongs to the SYNC before it (the node sends SYNC,
then its TPDOs, in order); a group is a sample once both TPDOs came, with the SYNC count as its
seq (a SYNC whose TPDOs did not all come before the next SYNC is a lost sample: its seq is
skipped, ``DroppedSamples``). Its instant is its SYNC's count × the period from a phase: the
least of (time the host took a SYNC from the link − its count × period) over the last one to two
hundred SYNCs. So an instant is never later than the read that took its SYNC, and a host that
took a SYNC late (stalled, or reading a backlog at once) stamps it when it came, not when it was
read: the loop's ``max_sample_age`` judges the sample's true age (a node clock slower than its
period makes samples look older by the drift over that window, ~10 µs at 50 ppm; a SYNC frame
lost on the link, older by a period: both on the safe side; a host stalled longer than the window
is the loop watchdog's). A read returns the oldest sample
not yet read, ``skip_to_newest`` drops all but the newest (the loop's overrun count), and with no
SYNC group completing the read ends in ``ReadTimeout`` (or the node's heartbeat loss,
``DeviceFault``).

Close: zero outputs (``DAQ.close``), NMT pre-operational, the network and bus released.

Identity (``info``, read at open): the node's name from 0x1018, and whether it is labrig's emulator
(0x2F00:01 holds ``objects.EMULATOR_MAGIC``; a real module answers abort 0x06020000: no such
object) and which rig it serves (0x2F00:02). Only an emulator takes :meth:`CanOpenDAQ.fixture`.
"""

from __future__ import annotations

import collections
import math
import queue
import struct
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

import drivers.can.objects as obj
from drivers.can.settings import CanSettings
from drivers.daq import DAQ, SampleCheck
from drivers.faults import (
    DAQFault,
    DeviceFault,
    Disconnected,
    LinkProtocol,
    ReadTimeout,
    StaleSample,
)
from drivers.sample import DeviceStatus, Sample, describe_status

if TYPE_CHECKING:  # python-can and canopen are imported at open: drivers import without them
    import can
    import canopen

_monotonic = time.monotonic
_from_floats = Sample.from_floats     # the backends' Sample: volts as a fresh list of floats
_U8, _U16, _U32, _I32 = (struct.Struct(f) for f in ("<B", "<H", "<I", "<i"))
_TPDO1, _TPDO2 = obj.TPDO1_LAYOUT, obj.TPDO2_LAYOUT
_RPDO1, _RPDO2 = obj.RPDO1_LAYOUT, obj.RPDO2_LAYOUT
NOTIFIER_CYCLE_S = 0.005


def _volts(counts: tuple[int, ...], scale: list[float], offset: list[float]) -> list[float]:
    """TPDO2's four analog inputs in volts from their counts (the data sheet's scale and offset
    per channel): count × scale + offset on Python floats, the products and sums numpy's would
    give, written out (one call a tick, not one per channel)."""
    c0, c1, c2, c3 = counts
    return [c0 * scale[0] + offset[0], c1 * scale[1] + offset[1],
            c2 * scale[2] + offset[2], c3 * scale[3] + offset[3]]

_PHASE_BLOCK = 100              # SYNCs a node-produced SYNC's phase is the least over (twice)
_CAN_ERR_BUSOFF = 0x40          # socketcan's error class bit (linux/can/error.h CAN_ERR_BUSOFF)
_HOST_STATE = bytes((obj.STATE_OPERATIONAL,))  # a host heartbeat reports the host's NMT state


class _NoError(Exception):
    """Stands for ``can.CanError`` before python-can is imported (nothing raises it)."""


class _NoAnswer(Exception):
    """No SDO response by the fixture's deadline (not canopen's SdoCommunicationError: that one
    makes its client send an abort and log it at error level)."""


RIG_NAME_MAX = 200              # characters of 0x2F00:02 kept (a node's string is unbounded)


@dataclass(frozen=True)
class NodeInfo:
    """Who the node is, read over SDO at open (what ``calibrations.schema.device_record`` reads).

    name:       ``CANopen node N vendor 0x... product 0x...`` (0x1018:01/:02)
    rig:        the rig an emulator serves (0x2F00:02); "" on a real node
    emulated:   labrig's emulated node (0x2F00:01 holds its mark)
    version:    the object map the host configured it with (``objects.OBJECT_MAP_VERSION``)
    """

    name: str
    rig: str
    emulated: bool
    version: int
    vendor_id: int
    product_code: int | None


class CanOpenDAQ(DAQ):
    """A labrig I/O node (CiA 401) on a CAN bus (see the module docstring).

    settings:     the bus, the node and its scaling (:class:`CanSettings`)
    bus_factory:  builds the ``can.BusABC`` instead of ``can.Bus(**settings)`` (a test's bus, an
                  adapter python-can does not know by name); called at each open
    rig:          the rig file's name: an emulated node (``info.emulated``) serving another rig is
                  ``LinkProtocol`` at open and in :meth:`identify` (a real node says none)
    """

    def __init__(self, settings: CanSettings, *, name: str = "can rig",
                 sample_check: SampleCheck | None = None,
                 bus_factory: Any = None, rig: str | None = None) -> None:
        if not isinstance(settings, CanSettings):
            raise TypeError(f"CanOpenDAQ: settings must be a CanSettings, got "
                            f"{type(settings).__name__}")
        super().__init__(name=name, sample_check=sample_check, n_ai=obj.N_AI, n_ao=obj.N_AO,
                         n_do=obj.N_DO, watchdog_s=settings.watchdog_s)
        self.settings = settings
        self._bus_factory = bus_factory
        self.rig = rig               # the rig an emulated node must serve (None: not checked)
        n = settings.node_id
        self._tpdo1, self._tpdo2 = obj.tpdo1(n), obj.tpdo2(n)
        self._rpdo1, self._rpdo2 = obj.rpdo1(n), obj.rpdo2(n)
        self._hb_node, self._emcy = obj.heartbeat(n), obj.emcy(n)
        # The data sheet's scale and offset per analog input, as Python floats (_volts).
        self._ai_scale_f = [float(v) for v in settings.ai_scale]
        self._node_lost_s = settings.node_lost_s     # read every tick (a property's call)
        self._ai_offset_f = [float(v) for v in settings.ai_offset]
        self._ao_scale, self._ao_offset = float(settings.ao_scale), float(settings.ao_offset)
        # The command's count for 0 V (with a data sheet's offset it is not count 0).
        self._zero_counts = obj.clamp16(round(-self._ao_offset / self._ao_scale))
        self._bus: can.BusABC | None = None
        self._network: canopen.Network | None = None
        self._node: canopen.RemoteNode | None = None
        self._msgs: tuple[Any, ...] = ()
        # The cyclic read on an SLCAN adapter that answers each frame (FastSlcanBus.recv_cyclic):
        # the reply to the SYNC marks its place in the stream (see _read_marked).
        self._marked = False
        self._lines_out = False      # the bus takes SLCAN lines (FastSlcanBus.send_raw)
        self._lines_bus: Any = None  # the bus _take_lines was looked up on (_start_cyclic)
        self._take_lines: Any = None
        self._heads: dict[bytes, int] = {}
        self._sync_line = b""
        # RPDO2 (the command) is synchronous (type 1): the node applies it at the next SYNC. What
        # went out and what the node applies: the digital-output byte last sent (RPDO1, applied
        # on arrival), the command's counts last sent, and those the last SYNC applied.
        self._do_sent: int | None = None
        self._cmd_sent = self._cmd_applied = self._zero_counts
        self._ticking = False        # a read came since the last write: this write is a tick's
        self._pending = b""          # marked: a tick's frames, to go out with the next SYNC
        self._pending_n = 0
        self._seq = -1
        self._last_t = -math.inf
        self._next_hb = 0.0
        self._node_hb_at = -math.inf
        self._node_state: int | None = None
        self._fault: DeviceFault | None = None
        # python-can's error base, known once it is imported (at open); until then nothing matches
        self._can_error: type[BaseException] = _NoError
        self.late_tpdos = 0          # TPDOs that came after their SYNC's window, dropped
        # sync_producer "node": the SYNC the node sends, the group (SYNC instant, its count, TPDO1,
        # TPDO2) being filled, and the complete groups not yet read, oldest first.
        self._node_sync = settings.sync_producer == "node"
        self._sync_set = False       # 0x1005 bit 30 written: to be cleared at close
        self._syncs = -1
        self._group: list[Any] | None = None
        self._ready: collections.deque[tuple[float, int, int, tuple[int, ...]]] = (
            collections.deque(maxlen=4096))
        self.node_syncs = 0          # SYNCs the node produced that the host read
        self._phase = self._phase_prev = math.inf    # see _group_frames
        self._sync_t = math.inf      # the newest SYNC's instant (inf: none yet)
        n = settings.node_id
        # An SLCAN line's head for TPDO1 and TPDO2 (their group slots), and SYNC's whole line.
        self._heads_node = {b"t%03X" % obj.tpdo1(n): 2, b"t%03X" % obj.tpdo2(n): 3}
        self._sync_key = b"t%03X0" % obj.SYNC
        self._phase_n = 0
        self.other_frames = 0        # frames forwarded to canopen during the cyclic phase
        self.error_frames = 0        # error frames the interface reported (not all report them)
        self.info: NodeInfo | None = None

    # ---- the contract's properties -----------------------------------------------------------

    @property
    def port_name(self) -> str:
        """The bus and the node, for messages: ``virtual:rig node 5``."""
        return f"{self.settings.where} node {self.settings.node_id}"

    @property
    def streams(self) -> bool:
        """True with ``sync_producer`` "node": the node's SYNC is the sample clock."""
        return self._node_sync

    @property
    def sample_clock_hz(self) -> float | None:
        return 1.0 / self.settings.sync_period_s if self._node_sync else None

    def next_sample_time(self) -> float | None:
        if not self._node_sync or self._last_t == -math.inf:
            return None
        return self._last_t + self.settings.sync_period_s

    @property
    def node_state(self) -> int | None:
        """The NMT state in the node's last heartbeat (``objects.STATE_*``), None before one."""
        return self._node_state

    # ---- open: set-up over SDO -----------------------------------------------------------------

    def _open(self) -> None:
        self.info = None
        self._fault = None
        # Set-up writes 0 V and all outputs low over SDO (0x6411:01, 0x6200:01).
        self._do_sent, self._cmd_sent = 0, self._zero_counts
        self._cmd_applied = self._zero_counts
        self._ticking, self._pending, self._pending_n = False, b"", 0
        self._syncs, self._group = -1, None
        self._ready.clear()
        self._phase = self._phase_prev = math.inf
        self._phase_n = 0
        self._sync_t = math.inf
        self._node_state = None
        self._node_hb_at = -math.inf
        bus = self._connect()
        try:
            self._setup(bus)
        except BaseException:
            self._release(pre_operational=True)
            raise
        self._seq, self._last_t = -1, -math.inf

    def _connect(self) -> can.BusABC:
        import can

        self._can_error = can.CanError
        s = self.settings
        try:
            if self._bus_factory is not None:
                bus = self._bus_factory()
            else:
                kw: dict[str, Any] = dict(s.bus_options)
                if s.interface is not None:
                    kw["interface"] = s.interface
                if s.channel is not None:
                    kw["channel"] = s.channel
                bus = can.Bus(bitrate=s.bitrate, **kw)
        except (can.CanError, ValueError, OSError, ImportError, TypeError) as e:
            raise Disconnected(f"{self.name}: cannot open CAN interface "
                               f"{s.interface or '(python-can default)'!r} channel "
                               f"{s.channel!r}: {type(e).__name__}: {e}") from None
        self._bus = bus
        return bus

    def identify(self) -> NodeInfo:
        """Who the node is, without opening the DAQ: its device type and identity checked against
        the settings and its :class:`NodeInfo` read over SDO (0x1018, the emulator's 0x2F00);
        nothing is written to it and no NMT is sent, and the bus is released after. While open,
        the ``info`` read at open. ``Disconnected`` if nothing answers (or the interface cannot be
        opened), ``LinkProtocol`` if the node is not the settings' (both one line)."""
        if self.is_open:
            assert self.info is not None
            return self.info
        bus = self._connect()
        try:
            self._check_node(bus)
            assert self.info is not None
            return self.info
        finally:
            self._release(pre_operational=False)

    def _setup(self, bus: can.BusABC) -> None:
        self._check_node(bus)
        self._configure_node()
        assert self._network is not None
        self._start_cyclic(self._network)

    def _check_node(self, bus: can.BusABC) -> None:
        """canopen's network (its Notifier running) and client on ``bus``; 0x1000 and 0x1018
        checked against the settings; ``info`` read."""
        import canopen

        s = self.settings
        net = canopen.Network(bus)
        self._network = net
        # Its recv timeout bounds how long stopping it takes at the end of set-up, when no host
        # heartbeat goes out (canopen's default, 1 s, is 20 consumer-heartbeat times).
        net.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
        net.connect()                 # a bus given: only the Notifier is started
        node = canopen.RemoteNode(s.node_id, canopen.import_od(str(obj.EDS_PATH), s.node_id))
        node.sdo.RESPONSE_TIMEOUT = s.sdo_timeout_s
        node.sdo.MAX_RETRIES = 1       # attempts in all: one (0 would retry forever in 2.4.1)
        net.add_node(node)
        self._node = node
        net.subscribe(self._hb_node, self._on_heartbeat)
        node.emcy.add_callback(self._on_emcy)

        got = self._upload(obj.DEVICE_TYPE, 0, "device type 0x1000", first=True)
        if got != s.device_type:
            raise LinkProtocol(f"{self.name}: node {s.node_id} on {s.where}: device type 0x1000 is "
                               f"{got:#010x}, the settings expect {s.device_type:#010x}")
        known: dict[int, int] = {}     # the 0x1018 entries read here, by sub (for _identify)
        for what, sub in obj.IDENTITY_SUBS.items():
            want = getattr(s, what.replace(" id", "_id").replace(" ", "_"))
            if want is None:
                continue
            got = known[sub] = self._upload(obj.IDENTITY, sub,
                                            f"identity 0x1018:{sub:02X} ({what})")
            if got != want:
                raise LinkProtocol(f"{self.name}: node {s.node_id} on {s.where}: identity "
                                   f"0x1018:{sub:02X} ({what}) is {got:#010x}, the settings "
                                   f"expect {want:#010x}")
        self.info = self._identify(known)
        if self.info.emulated and self.rig is not None and self.info.rig != self.rig:
            # An emulator serves one rig file's physics: another's would run the wrong beam.
            raise LinkProtocol(f"{self.name}: the emulated node {s.node_id} on {s.where} serves "
                               f"rig {self.info.rig!r}, the rig file is {self.rig!r}")

    def _configure_node(self) -> None:
        """Pre-operational, then the PDOs, 0 V out, the fail-safe outputs, the error behaviour
        and the heartbeats written over SDO (see the module docstring)."""
        s = self.settings
        zero = _RPDO2.pack(self._zero_counts)
        self._nmt(obj.NMT_PRE_OPERATIONAL)
        for label, comm, mapping, base, trans, entries in obj.PDO_SET:
            if label == "RPDO2" and s.command_at_sync:
                trans = obj.TRANS_SYNC_EVERY   # applied at the next SYNC (see _write_pdos)
            cob = base + s.node_id
            self._download(comm, 1, _U32.pack(cob | obj.COB_ID_INVALID), f"{label} COB-ID")
            self._download(comm, 2, _U8.pack(trans), f"{label} transmission type")
            self._download(mapping, 0, _U8.pack(0), f"{label} mapping count")
            for k, entry in enumerate(entries, 1):
                self._download(mapping, k, _U32.pack(entry), f"{label} mapping entry {k}")
            self._download(mapping, 0, _U8.pack(len(entries)), f"{label} mapping count")
            self._download(comm, 1, _U32.pack(cob), f"{label} COB-ID")
        # Safe outputs before anything can apply a PDO; then the fail-safe the node itself keeps.
        self._download(obj.AO_16, 1, zero, "analog output 0x6411:01")
        self._download(obj.DO_8, 1, _U8.pack(0), "digital outputs 0x6200:01")
        self._download(obj.AO_ERROR_MODE, 1, _U8.pack(1), "AO error mode 0x6443:01")
        # 0x6444 holds the output's own value (INTEGER32, the count left-adjusted as 0x6411's):
        # 0 V is the count that the data sheet's offset makes 0 V, not count 0.
        self._download(obj.AO_ERROR_VALUE, 1, _I32.pack(self._zero_counts),
                       "AO error value 0x6444:01")
        self._download(obj.DO_ERROR_MODE, 1, _U8.pack(0xFF), "DO error mode 0x6206:01")
        self._download(obj.DO_ERROR_VALUE, 1, _U8.pack(0), "DO error value 0x6207:01")
        self._download(obj.ERROR_BEHAVIOUR, 1, _U8.pack(obj.ERROR_BEHAVIOUR_PRE_OPERATIONAL),
                       "error behaviour 0x1029:01")
        self._download(obj.PRODUCER_HEARTBEAT, 0, _U16.pack(s.producer_heartbeat_ms),
                       "producer heartbeat 0x1017")
        self._download(obj.CONSUMER_HEARTBEAT, 1, _U32.pack(s.consumer_heartbeat),
                       "consumer heartbeat 0x1016:01")
        if self._node_sync:
            # CiA 301: the period first, then the generate bit (a producer starts at once).
            self._download(obj.COMM_CYCLE_PERIOD, 0, _U32.pack(s.sync_period_us),
                           "communication cycle period 0x1006")
            self._sync_set = True      # cleared at close even if the write below fails midway
            self._download(obj.COB_ID_SYNC, 0, _U32.pack(obj.SYNC | obj.SYNC_GENERATE),
                           "COB-ID SYNC 0x1005 (bit 30: the node produces SYNC)")


    def _start_cyclic(self, net: canopen.Network) -> None:
        """The host heartbeat going, NMT start, operational awaited; then the reading thread owns
        the bus (canopen's Notifier stopped)."""
        s = self.settings
        # The cyclic phase's messages, built once.
        import can

        self._msgs = (can.Message(arbitration_id=obj.SYNC, data=b"", is_extended_id=False),
                      can.Message(arbitration_id=obj.heartbeat(s.host_id), data=_HOST_STATE,
                                  is_extended_id=False))
        self._send_heartbeat()         # the node's consumer starts at the first one it sees
        self._nmt(obj.NMT_START)
        self._await_operational()
        # From here the thread that reads owns the bus; canopen is fed by _other.
        notifier, net.notifier = net.notifier, None
        if notifier is not None:
            notifier.stop(1.0)
        bus = self._live_bus()
        answers = getattr(bus, "replies_to_frames", False)   # FastSlcanBus: the adapter acks
        n = s.node_id
        # FastSlcanBus takes a tick's frames as their SLCAN lines (send_raw): the RPDOs' heads
        # and the heartbeat's line built once, the data formatted each write (_write_at_once).
        self._lines_out = getattr(bus, "send_raw", None) is not None
        # The node-paced read's line source, looked up once (FastSlcanBus.take_lines).
        self._lines_bus, self._take_lines = bus, getattr(bus, "take_lines", None)
        # The adapter's replies mark each SYNC's place in its stream (see _read_marked).
        self._marked = (self._lines_out and bool(answers) and not self._node_sync
                        and getattr(bus, "recv_cyclic", None) is not None)
        if self._lines_out:
            from drivers.can.slcan import frame_line

            self._rpdo_heads = (b"t%03X1" % obj.rpdo1(n), b"t%03X2" % obj.rpdo2(n))
            self._hb_line = frame_line(self._msgs[1])
            if self._marked:
                self._sync_line = frame_line(self._msgs[0])
                # A cyclic TPDO's line starts with 't' and its 3-digit COB-ID (upper-case hex,
                # as adapters write it; lower case goes the general way and is not lost: _other
                # drops it).
                self._heads = {b"t%03X" % obj.tpdo1(n): 0, b"t%03X" % obj.tpdo2(n): 1}

    def _identify(self, known: dict[int, int]) -> NodeInfo:
        """:class:`NodeInfo` over SDO: 0x1018:01 (mandatory in CiA 301) and :02 (optional: an
        abort leaves it unknown) unless ``known`` has them (read by the identity check), then
        0x2F00, which only labrig's emulator has."""
        import canopen

        assert self._node is not None
        s = self.settings
        vendor = known.get(1)
        if vendor is None:
            vendor = self._upload(obj.IDENTITY, 1, "identity 0x1018:01 (vendor id)")
        product = known.get(2)
        if product is None:
            try:
                product = self._upload(obj.IDENTITY, 2, "identity 0x1018:02 (product code)")
            except LinkProtocol:
                product = None
        name = (f"CANopen node {s.node_id} vendor 0x{vendor:08x} "
                + ("no product code" if product is None else f"product 0x{product:08x}"))
        what = "the emulator's mark 0x2F00:01"
        try:
            mark = self._node.sdo.upload(obj.EMULATOR, obj.EMULATOR_FLAG)
        except canopen.SdoAbortedError as e:
            if e.code in (obj.ABORT_NOT_IN_OD, obj.ABORT_NO_SUBINDEX):
                # A real module: it has no such object (or a vendor object there without :01).
                return NodeInfo(name, "", False, obj.OBJECT_MAP_VERSION, vendor, product)
            raise LinkProtocol(f"{self.name}: node {s.node_id} on {s.where} aborted reading "
                               f"{what}: SDO abort {e}") from None
        except canopen.SdoCommunicationError as e:
            raise LinkProtocol(f"{self.name}: node {s.node_id} on {s.where} did not answer "
                               f"reading {what}: {e}") from None
        if mark != _U32.pack(obj.EMULATOR_MAGIC):
            # A vendor's own object at 0x2F00: hardware, whose 0x2F01 must never be written.
            return NodeInfo(name, "", False, obj.OBJECT_MAP_VERSION, vendor, product)
        try:
            raw = self._node.sdo.upload(obj.EMULATOR, obj.EMULATOR_RIG)
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as e:
            raise LinkProtocol(f"{self.name}: emulated node {s.node_id} on {s.where}: reading "
                               f"the rig it serves (0x2F00:02) failed: {e}") from None
        rig = raw.decode("utf-8", errors="replace")[:RIG_NAME_MAX]
        return NodeInfo(name, rig, True, obj.OBJECT_MAP_VERSION, vendor, product)

    # ---- the emulator's calibration fixture ----------------------------------------------------

    def fixture(self, op: str, value: float = 0.0, direction: int = 0,
                timeout: float = 1.0) -> int:
        """Put an emulated node's rig at a known calibration point (0x2F01 over SDO: op, value,
        direction, then the go, which the node applies before it confirms) and return the seq of
        the first sample taken under the new state (the next read's).

        No SYNC is sent meanwhile, so no sample older than the point can follow it (with a node
        that produces SYNC, its SYNCs are counted and every sample before the confirmation is
        dropped). The cyclic
        phase owns the bus (canopen's Notifier is stopped), so the SDO exchange pumps it itself:
        the node is kept fed (zero RPDOs: 0 V, outputs low; the host heartbeat), frames that are
        not SDO go to canopen as in a read (a fault it reports stays for the next read), TPDOs
        are dropped. Only for a node that says it is labrig's emulator (RuntimeError otherwise:
        0x2F01 is never written to a real module); LinkProtocol if the node refuses the point (its
        reason, 0x2F01:05, in the line), aborts, or does not answer within ``timeout`` s."""
        import canopen

        self._require_open("set a fixture")
        info = self.info
        if info is None or not info.emulated:
            raise RuntimeError(f"{self.name}: the node on {self.port_name} is not an emulator: "
                               "it has no fixture")
        code = obj.FIXTURE_OPS.index(op)     # ValueError: not a fixture op
        node = self._node
        assert node is not None
        what = f"the fixture {op} {value:g}"
        with self._io_lock:
            deadline = _monotonic() + timeout
            node.sdo.read_response = lambda: self._pumped_response(deadline)
            try:
                for sub, data in ((obj.FIXTURE_OP, _U8.pack(code)),
                                  (obj.FIXTURE_VALUE, struct.pack("<d", float(value))),
                                  (obj.FIXTURE_DIRECTION, struct.pack("<b", int(direction))),
                                  (obj.FIXTURE_GO, _U8.pack(1))):
                    node.sdo.download(obj.FIXTURE, sub, data)
            except canopen.SdoAbortedError as e:
                why = ""
                if e.code == obj.ABORT_NOT_STORED:
                    try:
                        why = ": " + node.sdo.upload(obj.FIXTURE, obj.FIXTURE_WHY).decode(
                            "utf-8", errors="replace")[:80]
                    except (canopen.SdoAbortedError, _NoAnswer):
                        pass
                raise LinkProtocol(f"{self.name}: the node on {self.port_name} refused {what} "
                                   f"(SDO abort {e}{why})") from None
            except _NoAnswer:
                raise LinkProtocol(f"{self.name}: no SDO answer to {what} from "
                                   f"{self.port_name} within {timeout:g} s") from None
            except canopen.SdoCommunicationError as e:  # an answer out of turn (a late one)
                raise LinkProtocol(f"{self.name}: the SDO exchange of {what} with "
                                   f"{self.port_name} failed: {e}") from None
            except (OSError, self._can_error) as e:   # the interface failed: the link is lost
                raise Disconnected(f"{self.name}: set {what} failed: {e}") from None
            finally:
                del node.sdo.read_response        # canopen's own again (a queue it waits on)
        if self._node_sync:
            # Every group complete before the confirmation was sampled before the point: dropped,
            # and the sequence check starts afresh (the SYNCs meanwhile are a gap by design).
            self._ready.clear()
            self._group = None
            self.sample_check.reset()
            return self._syncs + 1
        return self._seq + 1

    def _pumped_response(self, deadline: float) -> bytes:
        """canopen's ``SdoClient.read_response`` while this thread owns the bus: receive, feed the
        node, until the SDO response canopen's subscription queues (via :meth:`_other`)."""
        import canopen

        assert self._node is not None
        responses = self._node.sdo.responses
        bus = self._live_bus()
        feed_every = min(self.watchdog_s / 5.0, self.settings.host_heartbeat_s)
        next_feed = _monotonic()
        while True:
            try:
                response = responses.get_nowait()
                break
            except queue.Empty:
                pass
            now = _monotonic()
            if now >= deadline:
                raise _NoAnswer
            if now >= next_feed:
                # 0 V and the heartbeat, never a SYNC: no sample older than the point follows it
                self._write_pdos(0.0, 0, feed=True)
                next_feed = now + feed_every
            msg = bus.recv(min(deadline, next_feed) - now)
            if msg is None:
                continue
            cob = msg.arbitration_id
            if self._node_sync and cob == obj.SYNC:
                # The node's SYNC keeps counting (the seq and instant of what follows); its
                # group is dropped, as its TPDOs are.
                self._syncs += 1
                self._group = None
            elif cob not in (self._tpdo1, self._tpdo2):
                self._other(msg)
        if response[0] == 0x80:                # CiA 301: abort transfer (the server's)
            raise canopen.SdoAbortedError(_U32.unpack_from(response, 4)[0])
        return response

    def _await_operational(self) -> None:
        s = self.settings
        deadline = _monotonic() + s.node_lost_s + s.sdo_timeout_s
        while self._node_state != obj.STATE_OPERATIONAL:
            left = deadline - _monotonic()
            if left <= 0:
                st = self._node_state
                seen = ("no heartbeat" if st is None
                        else f"its heartbeat says {obj.STATE_NAMES.get(st, hex(st))}")
                raise LinkProtocol(f"{self.name}: node {s.node_id} on {s.where} did not go "
                                   f"operational after NMT start: {seen}")
            self._send_heartbeat_if_due()
            time.sleep(min(left, 0.002))
        self._fault = None             # nothing that happened during set-up is a run's fault

    def _upload(self, index: int, sub: int, what: str, *, first: bool = False) -> int:
        import canopen

        assert self._node is not None
        s = self.settings
        try:
            data = self._node.sdo.upload(index, sub)
        except canopen.SdoAbortedError as e:
            raise LinkProtocol(f"{self.name}: node {s.node_id} on {s.where} aborted reading "
                               f"{what}: SDO abort {e}") from None
        except canopen.SdoCommunicationError as e:
            if first:
                raise Disconnected(f"{self.name}: no CANopen node {s.node_id} answered on "
                                   f"{s.where} within {s.sdo_timeout_s:g} s ({e})") from None
            raise Disconnected(f"{self.name}: node {s.node_id} on {s.where} stopped answering "
                               f"reading {what}: {e}") from None
        if len(data) != 4:
            raise LinkProtocol(f"{self.name}: node {s.node_id} on {s.where} sent {len(data)} "
                               f"bytes for {what}, expected 4 (UNSIGNED32)")
        return int(_U32.unpack(data)[0])

    def _download(self, index: int, sub: int, data: bytes, what: str) -> None:
        import canopen

        assert self._node is not None
        s = self.settings
        try:
            self._node.sdo.download(index, sub, data)
        except canopen.SdoAbortedError as e:
            raise LinkProtocol(f"{self.name}: node {s.node_id} on {s.where} aborted writing "
                               f"{what} = 0x{data[::-1].hex()}: SDO abort {e}") from None
        except canopen.SdoCommunicationError as e:
            raise Disconnected(f"{self.name}: node {s.node_id} on {s.where} did not answer "
                               f"writing {what}: {e}") from None

    def _nmt(self, command: int) -> None:
        assert self._bus is not None
        import can

        self._bus.send(can.Message(arbitration_id=obj.NMT, is_extended_id=False,
                                   data=bytes((command, self.settings.node_id))))

    # ---- canopen's consumers (the Notifier's thread at open, the reading thread after) ---------

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 1:
            return                    # not a heartbeat (a boot-up carries one byte, 0)
        state = data[0] & 0x7F        # bit 7 is the node-guarding toggle (CiA 301 node guarding)
        self._node_hb_at = _monotonic()
        prev, self._node_state = self._node_state, state
        if prev == obj.STATE_OPERATIONAL and state != obj.STATE_OPERATIONAL:
            self._note(DeviceStatus.COMM_ERROR,
                       f"left operational: its heartbeat says "
                       f"{obj.STATE_NAMES.get(state, hex(state))}")

    def _on_emcy(self, err: Any) -> None:
        if err.code == obj.EMCY_NO_ERROR:
            return                    # an error reset: what it cleared was already raised
        cls = err.code & 0xFF00
        status = (DeviceStatus.AMP_FAULT if cls in (0x2300, 0x2200) else
                  DeviceStatus.WATCHDOG_TRIPPED if err.code == obj.EMCY_HEARTBEAT else
                  DeviceStatus.COMM_ERROR if cls in (0x8100, 0x8200) else
                  DeviceStatus.SUPPLY_FAULT if err.code & 0xF000 == 0x3000 else
                  DeviceStatus.OVERRANGE if err.code == obj.EMCY_INPUT_OVERRANGE else
                  DeviceStatus(0x100))
        self._note(status, f"sent EMCY 0x{err.code:04X} "
                           f"({err.get_desc() or 'no standard meaning'}), error register "
                           f"0x{err.register:02X}")

    def _note(self, status: DeviceStatus, why: str) -> None:
        """A fault the node reported: its status bits go on the next sample (the first reported
        is the one named)."""
        if self._fault is None:
            self._fault = DeviceFault(f"node {self.settings.node_id} on {self.settings.where} "
                                      f"{why}", status=status)
        else:
            self._fault.status = DeviceStatus(int(self._fault.status) | int(status))

    # ---- the cyclic phase ----------------------------------------------------------------------

    def _read(self, timeout: float) -> Sample:
        try:
            bus = self._bus
            if self._marked and bus is not None:     # the cyclic tick's read, one call nearer
                return self._read_marked(bus, timeout)
            return self._read_pdos(timeout)
        except self._can_error as e:   # the interface's own failure: the link is not usable
            # An OSError, which DAQ.read/close type as Disconnected ("read failed: ...").
            raise ConnectionError(f"CAN {self.settings.where}: {e}") from None

    def _read_marked(self, bus: Any, timeout: float) -> Sample:
        """:meth:`_read_pdos` on an SLCAN adapter that answers every frame it takes: the reply to
        the SYNC (written last) marks where the SYNC went out in the adapter's stream, so a TPDO
        read before it answered an earlier SYNC (late, or sent twice) and is dropped
        (``late_tpdos``) without a look at the port before SYNC (one system call a tick fewer).
        The TPDOs' lines are decoded straight to their data (``FastSlcanBus.recv_cyclic``)."""
        deadline = _monotonic() + timeout
        window = self.settings.sync_window_s
        heads, other = self._heads, self._other
        self._ticking = True
        while True:
            # The tick's frames written last (RPDO2, the heartbeat when due), then SYNC, in one
            # write: the node samples its inputs, then applies the command (type 1).
            if self._pending_n:
                bus.send_raw(self._pending + self._sync_line, self._pending_n + 1)
                self._pending, self._pending_n = b"", 0
            else:
                bus.send_raw(self._sync_line, 1)
            self._cmd_applied = self._cmd_sent
            t = _monotonic()
            if not t > self._last_t:
                t = math.nextafter(self._last_t, math.inf)
            self._seq += 1
            got: list[bytes | None] = [None, None]
            self.late_tpdos += bus.recv_cyclic(heads, got, min(t + window, deadline), other)
            di_data, ai_data = got
            if ai_data is not None and len(ai_data) != 8:
                self._wrong_length("TPDO2", self._tpdo2, ai_data, 8)
            if di_data is not None and len(di_data) != 1:
                self._wrong_length("TPDO1", self._tpdo1, di_data, 1)
            if ai_data is not None and di_data is not None:
                break
            self._check_node_alive(_monotonic())
            if self._fault is not None:
                self._raise_fault(None)
            if _monotonic() >= deadline:
                missing = " and ".join(n for n, v in (("TPDO1", di_data), ("TPDO2", ai_data))
                                       if v is None)
                raise ReadTimeout(f"{self.name}: no {missing} from node {self.settings.node_id} "
                                  f"on {self.settings.where} within {timeout:g} s of SYNC",
                                  timeout_s=timeout)
        self._last_t = t
        volts = _volts(_TPDO2.unpack(ai_data), self._ai_scale_f, self._ai_offset_f)
        self._check_node_alive(_monotonic())
        if self._fault is None:
            return _from_floats(t, self._seq, volts, di_data[0], 0)
        return self._raise_fault(_from_floats(t, self._seq, volts, di_data[0], self._fault.status))

    def _read_pdos(self, timeout: float) -> Sample:
        """SYNC, then TPDO1 and TPDO2 within the SYNC window; a SYNC they miss is a lost sample
        (its seq is skipped, so the check reports the gap) and the next SYNC follows, until
        ``timeout``."""
        bus = self._live_bus()
        if self._node_sync:
            return self._read_streamed(timeout)
        if self._marked:
            return self._read_marked(bus, timeout)
        self._drain_late()
        recv = bus.recv
        deadline = _monotonic() + timeout
        window = self.settings.sync_window_s
        self._ticking = True
        while True:
            bus.send(self._msgs[0])    # SYNC: the node samples its inputs, then applies RPDO2
            self._cmd_applied = self._cmd_sent
            t = _monotonic()
            if not t > self._last_t:
                t = math.nextafter(self._last_t, math.inf)
            self._seq += 1
            end = min(t + window, deadline)
            ai: tuple[int, ...] | None = None
            di: int | None = None
            while ai is None or di is None:
                now = _monotonic()
                if now >= end:
                    break
                msg = recv(0.0 if self.busy_wait else end - now)
                if msg is None:
                    continue
                cob = msg.arbitration_id
                if cob == self._tpdo2 and not msg.is_remote_frame:
                    data = msg.data
                    if len(data) != 8:
                        self._wrong_length("TPDO2", cob, data, 8)
                    ai = _TPDO2.unpack(data)
                elif cob == self._tpdo1 and not msg.is_remote_frame:
                    data = msg.data
                    if len(data) != 1:
                        self._wrong_length("TPDO1", cob, data, 1)
                    di = data[0]
                else:
                    self._other(msg)
            else:
                break
            # The node missed this SYNC: a lost sample, or a node that stopped.
            self._check_node_alive(_monotonic())
            if self._fault is not None:
                self._raise_fault(None)
            if _monotonic() >= deadline:
                missing = " and ".join(n for n, v in (("TPDO1", di), ("TPDO2", ai)) if v is None)
                raise ReadTimeout(f"{self.name}: no {missing} from node {self.settings.node_id} "
                                  f"on {self.settings.where} within {timeout:g} s of SYNC",
                                  timeout_s=timeout)
        self._last_t = t
        volts = _volts(ai, self._ai_scale_f, self._ai_offset_f)
        self._check_node_alive(_monotonic())
        if self._fault is None:
            return _from_floats(t, self._seq, volts, di, 0)
        return self._raise_fault(_from_floats(t, self._seq, volts, di, self._fault.status))

    # ---- sync_producer "node": the node's SYNC paces ------------------------------------------

    def _read_streamed(self, timeout: float) -> Sample:
        """The oldest complete SYNC group not yet read, waiting up to ``timeout`` for one."""
        ready = self._ready
        deadline = _monotonic() + timeout
        fault_by = math.inf
        while not ready:
            now = _monotonic()
            self._check_node_alive(now)
            if self._fault is not None:
                # Its status bits go on the next sample; with none within the SYNC window, the
                # fault is raised alone.
                fault_by = min(fault_by, now + self.settings.sync_window_s)
                if now >= fault_by:
                    self._raise_fault(None)
            max_age = self.sample_check.max_age_s
            if max_age is not None and now - self._sync_t > max_age + self.settings.sync_period_s:
                # The node's clock stopped (or its link): nothing fresh can come in this read.
                raise StaleSample(f"{self.name}: no SYNC from node {self.settings.node_id} on "
                                  f"{self.settings.where} for {(now - self._sync_t) * 1e3:.4g} "
                                  f"ms (it produces one every "
                                  f"{self.settings.sync_period_s * 1e3:g} ms; max sample age "
                                  f"{max_age * 1e3:g} ms)")
            if now >= deadline:
                raise ReadTimeout(f"{self.name}: no SYNC with its TPDO1 and TPDO2 from node "
                                  f"{self.settings.node_id} on {self.settings.where} within "
                                  f"{timeout:g} s (the node produces SYNC every "
                                  f"{self.settings.sync_period_s * 1e3:g} ms)", timeout_s=timeout)
            self._take(0.0 if self.busy_wait else min(deadline, fault_by) - now)
        t, seq, di, ai = ready.popleft()
        self._seq, self._last_t = seq, t
        volts = _volts(ai, self._ai_scale_f, self._ai_offset_f)
        self._check_node_alive(_monotonic())
        if self._fault is None:
            return _from_floats(t, seq, volts, di, 0)
        return self._raise_fault(_from_floats(t, seq, volts, di, self._fault.status))

    def _take(self, wait: float) -> None:
        """Receive what has arrived (waiting up to ``wait`` s for a first frame if nothing has)
        and put each frame in its SYNC group (see the module docstring)."""
        bus = self._bus
        if bus is None:
            bus = self._live_bus()             # raises: not open
        take = self._take_lines if bus is self._lines_bus else getattr(bus, "take_lines", None)
        if take is not None:                   # FastSlcanBus: the lines, decoded here
            lines = take(_monotonic() + wait)
            if lines:
                self._group_lines(bus, lines, _monotonic())
            return
        arrived = getattr(bus, "recv_arrived", None)     # one look at the port
        if arrived is not None:
            msgs = arrived()
            if not msgs and wait > 0.0:
                first = bus.recv(wait)
                if first is not None:
                    msgs = [first, *arrived()]
        else:
            msgs = []
            msg = bus.recv(wait) if wait > 0.0 else bus.recv(0.0)
            while msg is not None:
                msgs.append(msg)
                msg = bus.recv(0.0)
        if msgs:
            self._group_frames(msgs, _monotonic())

    def _new_group(self, t_read: float) -> list[Any]:
        """A SYNC came: its group (a group still open lost a TPDO: its seq is skipped, the
        check's gap). The instant: count × period from the least-delayed SYNC of the last one or
        two blocks (the module docstring), never later than this read."""
        self._syncs += 1
        self.node_syncs += 1
        k_period = self._syncs * self.settings.sync_period_s
        x = t_read - k_period
        if x < self._phase:
            self._phase = x
        self._phase_n += 1
        if self._phase_n >= _PHASE_BLOCK:
            self._phase_prev, self._phase, self._phase_n = self._phase, math.inf, 0
        t = min(self._phase, self._phase_prev) + k_period
        if not t > self._last_t:
            t = math.nextafter(self._last_t, math.inf)
        ready = self._ready
        if ready and not t > ready[-1][0]:
            t = math.nextafter(ready[-1][0], math.inf)
        self._sync_t = t
        return [t, self._syncs, None, None]

    def _place(self, group: list[Any] | None, slot: int, value: Any) -> list[Any] | None:
        """A TPDO's value into the open SYNC group (slot 2: TPDO1, 3: TPDO2); the group still
        open, or None once both TPDOs came and it went to the ready samples."""
        if group is None or group[slot] is not None:
            self.late_tpdos += 1   # no SYNC before it, or a second one: not this sample's
            return group
        group[slot] = value
        if group[3 if slot == 2 else 2] is None:
            return group
        self._ready.append((group[0], group[1], group[2], group[3]))
        return None

    def _group_lines(self, bus: Any, lines: list[bytes], t_read: float) -> None:
        """:meth:`_group_frames` on an SLCAN adapter's lines (``FastSlcanBus.take_lines``): SYNC
        and the TPDOs decoded from their lines, every other line as ``recv`` makes it."""
        heads, sync_line = self._heads_node, self._sync_key
        fromhex = bytes.fromhex
        group = self._group
        for line in lines:
            if line == sync_line:
                group = self._new_group(t_read)
                continue
            slot = heads.get(line[:4])
            if slot is None or len(line) != (7 if slot == 2 else 21) or line[4] != (
                    49 if slot == 2 else 56):             # DLC '1' (TPDO1), '8' (TPDO2)
                if slot is not None:      # the wrong length (or a malformed line): as recv
                    self._group = group
                    msg = bus.parse_line(line)
                    if msg is not None:
                        self._group_frames([msg], t_read)
                    group = self._group
                    continue
                msg = bus.parse_line(line)
                if msg is not None:
                    self._other(msg)
                continue
            try:
                data = fromhex(line[5:].decode("ascii"))
            except (ValueError, UnicodeDecodeError):
                bus.parse_line(line)      # counted as garbage
                continue
            value = data[0] if slot == 2 else _TPDO2.unpack(data)
            group = self._place(group, slot, value)
        self._group = group

    def _group_frames(self, msgs: list[Any], t_read: float) -> None:
        tpdo1, tpdo2 = self._tpdo1, self._tpdo2
        group = self._group
        for msg in msgs:
            cob = msg.arbitration_id
            if msg.is_remote_frame or msg.is_error_frame:
                self._other(msg)
                continue
            if cob == obj.SYNC:
                group = self._new_group(t_read)
                continue
            if cob == tpdo2:
                data = msg.data
                if len(data) != 8:
                    self._wrong_length("TPDO2", cob, data, 8)
                slot, value = 3, _TPDO2.unpack(data)
            elif cob == tpdo1:
                data = msg.data
                if len(data) != 1:
                    self._wrong_length("TPDO1", cob, data, 1)
                slot, value = 2, data[0]
            else:
                self._other(msg)
                continue
            group = self._place(group, slot, value)
        self._group = group

    def _drop_ready(self, *, keep_newest: bool) -> int:
        if self._bus is None or self._network is None or self._network.notifier is not None:
            return 0
        self._take(0.0)
        ready = self._ready
        keep = ready[-1] if keep_newest and ready else None
        dropped = len(ready) - (keep is not None)
        ready.clear()
        if keep is not None:
            ready.append(keep)
        if dropped:
            self.sample_check.reset()
        return dropped

    def skip_to_newest(self) -> int:
        """``sync_producer`` "node": keep only the newest complete SYNC group for the next read;
        returns how many were dropped (``DAQ.skip_to_newest``). Lock step: nothing to drop."""
        return self._drop_ready(keep_newest=True) if self._node_sync else 0

    def _clear_sync_producer(self) -> None:
        """0x1005 back to a SYNC consumer's value (bit 30 clear) over SDO, before NMT
        pre-operational: a SYNC producer keeps producing in pre-operational (CiA 301). In the
        cyclic phase the SDO exchange pumps the bus itself (as :meth:`fixture`). A link that
        fails it is let be: the node's consumer heartbeat makes its outputs safe."""
        import canopen

        self._sync_set = False
        node, net = self._node, self._network
        if node is None or net is None or self._bus is None:
            return
        try:
            if net.notifier is None:
                deadline = _monotonic() + self.settings.sdo_timeout_s
                node.sdo.read_response = lambda: self._pumped_response(deadline)
                try:
                    node.sdo.download(obj.COB_ID_SYNC, 0, _U32.pack(obj.SYNC))
                finally:
                    del node.sdo.read_response
            else:
                node.sdo.download(obj.COB_ID_SYNC, 0, _U32.pack(obj.SYNC))
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError, _NoAnswer, DAQFault,
                OSError, self._can_error):
            pass

    def _drain_late(self) -> None:
        """Before a SYNC: a TPDO still waiting answered an earlier SYNC after its window (or
        twice); it must not pass for the next one's. Other frames go to canopen."""
        tpdo1s, tpdo2s = self._drain(self._live_bus())
        self.late_tpdos += tpdo1s + tpdo2s

    def _drain(self, bus: can.BusABC) -> tuple[int, int]:
        """Receive what has arrived without waiting: the TPDO1s and TPDO2s counted and dropped,
        every other frame to canopen (:meth:`_other`)."""
        tpdo1s = tpdo2s = 0
        arrived = getattr(bus, "recv_arrived", None)     # FastSlcanBus: one look at the port
        msgs = iter(arrived()) if arrived is not None else iter(lambda: bus.recv(0.0), None)
        for msg in msgs:
            cob = msg.arbitration_id
            if cob == self._tpdo2:
                tpdo2s += 1
            elif cob == self._tpdo1:
                tpdo1s += 1
            else:
                self._other(msg)
        return tpdo1s, tpdo2s

    def _wrong_length(self, label: str, cob: int, data: bytes | bytearray, want: int,
                      rule: str = "the object map has") -> None:
        raise LinkProtocol(f"{self.name}: {label} (COB-ID 0x{cob:03X}) from node "
                           f"{self.settings.node_id} on {self.settings.where} has {len(data)} "
                           f"bytes ({bytes(data[:8]).hex() or 'none'}), {rule} {want}")

    def _other(self, msg: can.Message) -> None:
        """A frame that is not a cyclic PDO: to canopen's consumers (heartbeat, EMCY), as its
        MessageListener would pass it (error and remote frames are not theirs)."""
        if msg.is_error_frame:
            self.error_frames += 1
            if self.settings.interface == "socketcan" and msg.arbitration_id & _CAN_ERR_BUSOFF:
                # Linux's error class (linux/can/error.h): the host's controller left the bus.
                # Nothing it sends arrives; the node's consumer heartbeat makes it safe.
                raise Disconnected(f"{self.name}: the CAN controller on {self.settings.where} "
                                   f"is bus-off (error frame 0x{msg.arbitration_id:X}): it sends "
                                   "nothing until restarted; the node's consumer heartbeat puts "
                                   "its outputs at the fail-safe values")
            return
        net = self._network
        if msg.is_remote_frame or net is None:
            return
        cob, data = msg.arbitration_id, msg.data
        if (cob == self._emcy and len(data) != obj.EMCY_LAYOUT.size) or (
                cob == self._hb_node and len(data) != 1):
            emcy = cob == self._emcy
            self._wrong_length("EMCY" if emcy else "heartbeat", cob, data,
                               obj.EMCY_LAYOUT.size if emcy else 1, rule="CiA 301 says")
        self.other_frames += 1
        try:
            net.notify(cob, data, msg.timestamp)
        except Exception as e:  # noqa: BLE001 - a consumer's refusal is the frame's fault
            raise LinkProtocol(f"{self.name}: frame COB-ID 0x{cob:03X} "
                               f"({bytes(data[:8]).hex() or 'no data'}) on "
                               f"{self.settings.where} is not what canopen expects: "
                               f"{type(e).__name__}: {e}") from None

    def _check_node_alive(self, now: float) -> None:
        quiet = now - self._node_hb_at
        if quiet > self._node_lost_s and (
                self._fault is None
                or not self._fault.status & DeviceStatus.WATCHDOG_TRIPPED):
            self._note(DeviceStatus.WATCHDOG_TRIPPED,
                       f"sent no heartbeat for {quiet:.3g} s (it produces one every "
                       f"{self.settings.node_heartbeat_s:g} s)")

    def _raise_fault(self, sample: Sample | None) -> Sample:
        """Raise the fault the node reported, with the sample that carries its status bits; the
        line names the status as the contract's sample check does, then what the node said."""
        fault, self._fault = self._fault, None
        assert fault is not None
        status = DeviceStatus(int(fault.status))
        if sample is None:
            raise DeviceFault(f"{self.name}: device status {describe_status(status)}: {fault}",
                              status=status)
        try:
            self.sample_check.check(sample, self.now())
        except DeviceFault as e:
            raise DeviceFault(f"{e}: {fault}", status=e.status, sample=sample) from None
        return sample                  # not reached: the sample carries status bits

    def discard_buffered(self) -> int:
        """Receive what has arrived: TPDOs are dropped (returns how many TPDO2s, one per sample),
        every other frame goes to canopen as in a read."""
        if self._node_sync:
            return self._drop_ready(keep_newest=False)
        if self._bus is None or self._network is None or self._network.notifier is not None:
            return 0
        return self._drain(self._bus)[1]

    def _write(self, ao_volts: np.ndarray, do: int) -> None:
        self._write_floats([ao_volts.item(0)], do)      # the one command, as the clean case has it

    def _write_floats(self, ao_volts: list[float], do: int) -> None:
        """``_write`` for DAQ.write's clean case: the command read from the checked list itself
        (DAQ._write_floats), no array built."""
        try:
            self._write_pdos(ao_volts[0], do)
        except self._can_error as e:
            raise ConnectionError(f"CAN {self.settings.where}: {e}") from None

    def _write_pdos(self, volts: float, do: int, *, feed: bool = False) -> None:
        if not self.settings.command_at_sync:
            self._write_at_once(volts, do)
            return
        self._write_synced(volts, do, feed=feed)

    def _write_at_once(self, volts: float, do: int) -> None:
        """RPDO1 and RPDO2 (both applied on reception) and, when due, the heartbeat, now."""
        bus = self._bus
        if bus is None:
            bus = self._live_bus()         # raises: not open
        counts = round((volts - self._ao_offset) / self._ao_scale)
        if self._lines_out:
            # FastSlcanBus: the lines formatted here, byte for byte what send_frames makes of
            # the two messages (upper-case hex; RPDO2's INTEGER16 little-endian), in one write.
            out = b"%s%02X\r" % (self._rpdo_heads[0], do & 0xFF) + self._rpdo2_line(
                obj.clamp16(counts))
            fast: Any = bus            # FastSlcanBus (_lines_out)
            now = _monotonic()
            if now >= self._next_hb:
                self._next_hb = now + self.settings.host_heartbeat_s
                fast.send_raw(out + self._hb_line, 3)
            else:
                fast.send_raw(out, 2)
            return
        msgs = self._rpdo_messages()
        rp1, rp2 = msgs[2], msgs[3]
        rp1.data = bytearray(_RPDO1.pack(do & 0xFF))
        rp2.data = bytearray(_RPDO2.pack(obj.clamp16(counts)))
        send_frames = getattr(bus, "send_frames", None)
        if send_frames is None:
            bus.send(rp1)
            bus.send(rp2)
            self._send_heartbeat_if_due()
        elif _monotonic() >= self._next_hb:
            # One write for the tick's frames (FastSlcanBus): on a pty or a USB serial adapter
            # each write is a system call and a wake-up of the adapter's reader.
            send_frames((rp1, rp2, msgs[1]))
            self._next_hb = _monotonic() + self.settings.host_heartbeat_s
        else:
            send_frames((rp1, rp2))

    def _rpdo2_line(self, counts: int) -> bytes:
        """RPDO2's SLCAN line for the command's (clamped) counts: byte for byte what send_frames
        makes of its message (upper-case hex, INTEGER16 little-endian)."""
        v = counts & 0xFFFF
        return self._rpdo_heads[1] + b"%02X%02X\r" % (v & 0xFF, v >> 8)

    def _rpdo_messages(self) -> tuple[Any, ...]:
        """The cyclic messages with RPDO1 and RPDO2 after SYNC and the heartbeat, built at the
        first write that needs them (a bus that takes Messages, not SLCAN lines)."""
        msgs = self._msgs
        if len(msgs) < 4:
            import can
            msgs = self._msgs = msgs[:2] + (
                can.Message(arbitration_id=self._rpdo1, data=b"\0", is_extended_id=False),
                can.Message(arbitration_id=self._rpdo2, data=b"\0\0", is_extended_id=False))
        return msgs

    def _write_synced(self, volts: float, do: int, *, feed: bool = False) -> None:
        """RPDO1 (the digital outputs, applied on arrival) when the byte changes, RPDO2 (the
        command, applied at the next SYNC) and the heartbeat when due.

        A tick's write (a read came since the last one) leaves the command for the next read's
        SYNC: on an adapter whose replies mark the SYNC (``_marked``) its frames go out in that
        read's one write, before the SYNC; elsewhere now. A change of the digital outputs goes
        out now (an amplifier disabled is disabled at once). A write outside a tick (a write
        after a write: ``keep_safe``, open's and close's zeroing) goes out now. 0 V, when the
        node applies another command, goes out with a SYNC of its own, outside a tick or with
        a change of the outputs (a stop), so that the node applies it at once, not only holds
        it. ``feed``: now and never with a SYNC (the fixture's keep-alive: no sample may be
        taken meanwhile)."""
        bus = self._live_bus()
        counts = obj.clamp16(round((float(volts) - self._ao_offset) / self._ao_scale))
        do &= 0xFF
        # Close's (and open's) zeroing write is never a tick's: it goes out now, and a link that
        # fails it fails the close (DAQ.close clears is_open before it).
        ticking, self._ticking = self._ticking and not feed and self._is_open, False
        urgent = do != self._do_sent
        now = _monotonic()
        hb = now >= self._next_hb
        if hb:
            self._next_hb = now + self.settings.host_heartbeat_s
        # 0 V, when the node applies another command, goes out with a SYNC of its own outside a
        # tick or with the outputs' change (a stop: applied now, not at the next sample); any
        # other command waits for the next read's SYNC, as a tick's does.
        sync = (not feed and counts == self._zero_counts and counts != self._cmd_applied
                and (urgent or not ticking))
        if self._marked:
            out = self._rpdo2_line(counts)
            n = 1
            if urgent:
                out = self._rpdo_heads[0] + b"%02X\r" % do + out
                n += 1
            if hb:
                out += self._hb_line
                n += 1
            self._cmd_sent = counts
            if ticking and not urgent:
                self._pending, self._pending_n = out, n
                return
            if self._pending_n and not hb and self._pending.endswith(self._hb_line):
                out += self._hb_line          # a tick's heartbeat not yet sent: with this write
                n += 1
            self._pending, self._pending_n = b"", 0
            if sync:
                out += self._sync_line
                n += 1
                self._cmd_applied = counts
            fast: Any = bus            # FastSlcanBus (_marked)
            fast.send_raw(out, n)
            self._do_sent = do
            return
        msgs = self._rpdo_messages()
        rp1, rp2 = msgs[2], msgs[3]
        frames = []
        if urgent:
            rp1.data = bytearray(_RPDO1.pack(do))
            frames.append(rp1)
        rp2.data = bytearray(_RPDO2.pack(counts))
        frames.append(rp2)
        if hb:
            frames.append(msgs[1])
        if sync:
            frames.append(msgs[0])
        send_frames = getattr(bus, "send_frames", None)
        if send_frames is not None:
            # One write for the frames (FastSlcanBus): on a pty or a USB serial adapter each
            # write is a system call and a wake-up of the adapter's reader.
            send_frames(frames)
        else:
            for m in frames:
                bus.send(m)
        self._do_sent, self._cmd_sent = do, counts
        if sync:
            self._cmd_applied = counts

    def _send_heartbeat_if_due(self) -> None:
        if _monotonic() >= self._next_hb:
            self._send_heartbeat()

    def _send_heartbeat(self) -> None:
        assert self._bus is not None
        self._bus.send(self._msgs[1])
        self._next_hb = _monotonic() + self.settings.host_heartbeat_s

    def _live_bus(self) -> can.BusABC:
        bus = self._bus
        if bus is None:
            raise Disconnected(f"{self.name}: the CAN bus {self.settings.where} is not open")
        return bus

    # ---- close ---------------------------------------------------------------------------------

    def _close(self) -> None:
        self._release(pre_operational=True)

    def _release(self, *, pre_operational: bool) -> None:
        """NMT pre-operational (the node stops its PDOs), then the network and bus released; the
        bus is shut down whatever failed before. A node made the SYNC producer stops first."""
        if self._sync_set:
            self._clear_sync_producer()
        bus, net = self._bus, self._network
        msgs, pending = self._msgs, self._pending
        unapplied = self._pending_n or self._cmd_sent != self._cmd_applied
        self._bus = self._network = self._node = None
        self._lines_bus = self._take_lines = None
        self._msgs = ()
        self._marked = self._lines_out = False
        self._pending, self._pending_n = b"", 0
        try:
            if pre_operational and bus is not None:
                import can

                try:
                    if unapplied and msgs and net is not None and net.notifier is None:
                        # The command last written (close's 0 V) applied at a SYNC before the
                        # node leaves operational (RPDO2 is synchronous).
                        if pending:
                            fast: Any = bus    # FastSlcanBus: only it has a pending write
                            fast.send_raw(pending, pending.count(b"\r"))
                        bus.send(msgs[0])
                    bus.send(can.Message(arbitration_id=obj.NMT, is_extended_id=False,
                                         data=bytes((obj.NMT_PRE_OPERATIONAL,
                                                     self.settings.node_id))))
                except (can.CanError, OSError):
                    pass               # the link is gone: the node's consumer heartbeat acts
        finally:
            try:
                if net is not None and net.notifier is not None:
                    net.notifier.stop(1.0)
                    net.notifier = None
            finally:
                if bus is not None:
                    bus.shutdown()
