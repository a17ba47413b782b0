"""What the CAN host needs to reach and check a CiA 401 node: :class:`CanSettings`.

Built by the caller (the rig file's ``can:`` section, the command line); nothing here reads a
file. Scaling is the module's data sheet: volts = counts × scale + offset per channel (CiA 401
AI/AO are left-adjusted INTEGER16 counts, whatever the converter's resolution), never assumed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import drivers.can.objects as obj


def _fail(what: str, why: str, value: object) -> ValueError:
    return ValueError(f"CanSettings: {what} {why}, got {value!r}")


def _positive(what: str, v: float, hi: float = math.inf) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= hi:
        raise _fail(what, f"must be seconds in (0, {hi:g}]", v)


def _u32(what: str, v: int | None) -> None:
    if v is not None and (type(v) is not int or not 0 <= v <= 0xFFFFFFFF):
        raise _fail(what, "must be an unsigned 32-bit integer or None (not checked)", v)


def _ms(seconds: float) -> int:
    return int(round(seconds * 1e3))


def _us(seconds: float) -> int:
    return int(round(seconds * 1e6))


SYNC_PRODUCERS = ("host", "node")


@dataclass(frozen=True)
class CanSettings:
    """The host's view of one CiA 401 node on one bus.

    interface, channel, bitrate: passed to ``can.Bus`` (None: python-can's own configuration,
                     its config file or ``CAN_*`` environment variables, decides)
    bus_options:     further ``can.Bus`` keyword arguments, as (name, value) pairs
    node_id:         the node's CANopen id (1..127)
    host_id:         the id of the host's own heartbeat (0x700 + host_id), which the node consumes
    host_heartbeat_s:    period of the host's heartbeat (sent from the loop's writes)
    node_heartbeat_s:    the node's producer heartbeat, written to 0x1017
    consumer_timeout_s:  the node's consumer heartbeat time, written to 0x1016:01: with no host
                     heartbeat for this long the node goes to its fail-safe outputs (this is the
                     DAQ contract's device watchdog)
    heartbeat_loss:  the host flags the node lost after this many of its heartbeat periods
    sdo_timeout_s:   how long each SDO request at open waits for the node
    sync_window_s:   how long after a SYNC its TPDOs may come (CiA 301's synchronous window,
                     0x1007, as the host enforces it): a SYNC they miss is a lost sample
    device_type:     expected 0x1000 (CiA 401 with DI, DO, AI, AO by default)
    vendor_id, product_code, revision, serial_number:  expected 0x1018:01..04 (None: not checked)
    ai_scale, ai_offset: per analog input 0x6401:01..04, V per count and V
    ao_scale, ao_offset: for 0x6411:01, V per count and V
    command_at_sync: RPDO2 (the command) synchronous, CiA 301 type 1: the node applies each
                     command at the SYNC after the sample it answers (one period later, exactly),
                     and on an SLCAN adapter whose replies mark the SYNC a tick's command goes out
                     in the next read's one write, before that SYNC; False: applied on reception
                     (type 255), written at once. With it, a write takes effect at the next read,
                     not on its own (see drivers.can.daq)
    sync_producer:   "host" (default): the host sends each SYNC from its read (lock step); "node":
                     the node produces SYNC (0x1005 bit 30, 0x1006 = ``sync_period_s`` in µs,
                     written at open, bit 30 cleared at close), the host sends none and the DAQ
                     streams (the loop is paced by the samples' arrival)
    sync_period_s:   the node's communication cycle period with ``sync_producer`` "node" (the
                     loop's period), s
    enable_bit, brake_bit: the rig file's wiring bits in 0x6200:01
    limit_low_bit, limit_high_bit: the rig file's wiring bits in 0x6000:01
    """

    interface: str | None = None
    channel: str | int | None = None
    bitrate: int = 1_000_000
    bus_options: tuple[tuple[str, object], ...] = ()
    node_id: int = 1
    host_id: int = 127
    host_heartbeat_s: float = 0.01
    node_heartbeat_s: float = 0.05
    consumer_timeout_s: float = 0.05
    heartbeat_loss: float = 3.0
    sdo_timeout_s: float = 0.3
    sync_window_s: float = 0.015
    device_type: int = obj.DEVICE_TYPE_401
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    serial_number: int | None = None
    ai_scale: tuple[float, ...] = field(default=(obj.COUNT_V,) * obj.N_AI)
    ai_offset: tuple[float, ...] = field(default=(0.0,) * obj.N_AI)
    ao_scale: float = obj.COUNT_V
    ao_offset: float = 0.0
    command_at_sync: bool = False
    sync_producer: str = "host"
    sync_period_s: float = 0.001
    enable_bit: int = 0
    brake_bit: int = 1
    limit_low_bit: int = 0
    limit_high_bit: int = 1

    def __post_init__(self) -> None:
        for what, v in (("node_id", self.node_id), ("host_id", self.host_id)):
            if type(v) is not int or not 1 <= v <= 127:
                raise _fail(what, "must be a CANopen node id in 1..127", v)
        if type(self.command_at_sync) is not bool:
            raise _fail("command_at_sync", "must be true or false", self.command_at_sync)
        if self.sync_producer not in SYNC_PRODUCERS:
            raise _fail("sync_producer", "must be " + " or ".join(SYNC_PRODUCERS),
                        self.sync_producer)
        if self.sync_producer == "node":
            if self.command_at_sync:
                raise _fail("command_at_sync", "must be false with sync_producer node (the host "
                            "sends no SYNC to send the command with)", self.command_at_sync)
            if (isinstance(self.sync_period_s, bool)
                    or not isinstance(self.sync_period_s, (int, float))
                    or not 1e-4 <= self.sync_period_s <= 1.0
                    or abs(_us(self.sync_period_s) - self.sync_period_s * 1e6) > 1e-3):
                raise _fail("sync_period_s", "must be whole microseconds in [1e-4, 1] s (0x1006 "
                            "counts µs)", self.sync_period_s)
        if self.host_id == self.node_id:
            raise _fail("host_id", f"must differ from node_id {self.node_id} (two producers of "
                        "one heartbeat COB-ID)", self.host_id)
        if type(self.bitrate) is not int or self.bitrate <= 0:
            raise _fail("bitrate", "must be a positive integer, bit/s", self.bitrate)
        if self.interface is not None and (not isinstance(self.interface, str)
                                           or not self.interface):
            raise _fail("interface", "must be a python-can interface name or None", self.interface)
        for what, s, hi in (("host_heartbeat_s", self.host_heartbeat_s, 65.535),
                            ("node_heartbeat_s", self.node_heartbeat_s, 65.535),
                            ("consumer_timeout_s", self.consumer_timeout_s, 65.535),
                            ("sdo_timeout_s", self.sdo_timeout_s, 60.0),
                            ("sync_window_s", self.sync_window_s, 1.0)):
            _positive(what, s, hi)
        for what, s in (("node_heartbeat_s", self.node_heartbeat_s),
                        ("consumer_timeout_s", self.consumer_timeout_s)):
            if _ms(s) < 1:       # 0x1016/0x1017 hold whole milliseconds; 0 would switch them off
                raise _fail(what, "must be at least 1 ms (0x1016/0x1017 count ms)", s)
        if not self.host_heartbeat_s < self.consumer_timeout_s:
            raise _fail("host_heartbeat_s", f"must be shorter than consumer_timeout_s "
                        f"({self.consumer_timeout_s:g} s), or the node trips on a live host",
                        self.host_heartbeat_s)
        if isinstance(self.heartbeat_loss, bool) or not self.heartbeat_loss >= 1.5:
            raise _fail("heartbeat_loss", "must be at least 1.5 heartbeat periods",
                        self.heartbeat_loss)
        ids: tuple[tuple[str, int | None], ...] = (
            ("device_type", self.device_type), ("vendor_id", self.vendor_id),
            ("product_code", self.product_code), ("revision", self.revision),
            ("serial_number", self.serial_number))
        for what, u in ids:
            _u32(what, u)
        if self.device_type is None:
            raise _fail("device_type", "must be given", None)
        for what, seq in (("ai_scale", self.ai_scale), ("ai_offset", self.ai_offset)):
            if len(seq) != obj.N_AI:
                raise _fail(what, f"must have {obj.N_AI} entries (0x6401:01..04)", seq)
            for k, x in enumerate(seq):
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                    raise _fail(f"{what}[{k}]", "must be a finite number", x)
        for k, x in enumerate(self.ai_scale):
            if x == 0:
                raise _fail(f"ai_scale[{k}]", "must not be 0 (V per count)", x)
        for what, x in (("ao_scale", self.ao_scale), ("ao_offset", self.ao_offset)):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise _fail(what, "must be a finite number", x)
        if self.ao_scale == 0:
            raise _fail("ao_scale", "must not be 0 (V per count)", self.ao_scale)
        for what, b, width in (("enable_bit", self.enable_bit, obj.N_DO),
                               ("brake_bit", self.brake_bit, obj.N_DO),
                               ("limit_low_bit", self.limit_low_bit, obj.N_DI),
                               ("limit_high_bit", self.limit_high_bit, obj.N_DI)):
            if type(b) is not int or not 0 <= b < width:
                raise _fail(what, f"must be a bit of the node's {width}-bit byte (0..{width - 1})",
                            b)

    @property
    def watchdog_s(self) -> float:
        """The DAQ contract's device watchdog: the node's consumer heartbeat time."""
        return self.consumer_timeout_s

    @property
    def node_lost_s(self) -> float:
        """With no heartbeat from the node for this long the host says it is lost."""
        return self.heartbeat_loss * self.node_heartbeat_s

    @property
    def consumer_heartbeat(self) -> int:
        """The 0x1016:01 value: the host's id and the consumer time in ms."""
        return obj.consumer_heartbeat(self.host_id, _ms(self.consumer_timeout_s))

    @property
    def sync_period_us(self) -> int:
        """The 0x1006 value (communication cycle period), µs."""
        return _us(self.sync_period_s)

    @property
    def producer_heartbeat_ms(self) -> int:
        """The 0x1017 value, ms."""
        return _ms(self.node_heartbeat_s)

    @property
    def where(self) -> str:
        """The bus, for messages: ``virtual:rig`` (messages name the node themselves)."""
        bus = self.interface or "python-can default"
        return bus if self.channel is None else f"{bus}:{self.channel}"
