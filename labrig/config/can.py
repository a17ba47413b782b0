"""The rig file's ``can:`` section: the CANopen CiA 401 I/O node of ``--backend can``.

Which bus (python-can's interface, channel, bitrate; unset: python-can's own configuration, its
config file or ``CAN_*`` environment variables), which node (its id, and what it must say it is:
0x1000 and 0x1018), how its converters scale (the module's data sheet: volts = counts × scale +
offset, per channel; CiA 401's analog values are left-adjusted INTEGER16 counts), and the
heartbeats. Seconds in SI, as everywhere in a rig file. The node's consumer heartbeat time is the
rig's device watchdog, ``wiring.watchdog`` (one watchdog per rig, whatever the transport); the
wiring's channels and bits say which of the node's inputs and outputs is what.
"""

from __future__ import annotations

from dataclasses import dataclass

import drivers.can.objects as obj
from labrig.config.schema import spec
from labrig.errors import ConfigError

# CiA 301's bit rates (CiA 102): any other is refused at load, not by the adapter at open.
BITRATES = (10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)
# The node's shape and defaults are the object map's (drivers/can/objects.py, the EDS's).
N_AI = obj.N_AI     # 0x6401:01..04
N_BITS = min(obj.N_DI, obj.N_DO)      # a byte of digital inputs (0x6000:01) and outputs (0x6200:01)
DEVICE_TYPE_401 = obj.DEVICE_TYPE_401
COUNT_V = obj.COUNT_V                 # ±10 V over the INTEGER16 range: a common module's default
U32 = 0xFFFFFFFF


@dataclass(frozen=True, kw_only=True)
class Can:
    """The CANopen node of the rig (``--backend can``); see the module docstring."""

    interface: str | None = spec(None, max_len=64,
                                 doc="python-can interface (socketcan, slcan, pcan, kvaser, ...); "
                                     "unset: python-can's config file or CAN_INTERFACE")
    channel: str | None = spec(None, max_len=256,
                               doc="python-can channel (can0, /dev/ttyACM0, PCAN_USBBUS1, ...); "
                                   "unset: python-can's configuration")
    bitrate: int = spec(1_000_000, check="positive",
                        doc="bit/s, one of CiA 301's rates (the node must be set to the same)")
    tty_baudrate: int | None = spec(None, check="positive", hi=10_000_000,
                                    doc="slcan only: the baud rate of an adapter's serial line "
                                        "(a UART adapter; unset: python-can's 115200; a USB CDC "
                                        "adapter ignores it)")
    node_id: int = spec(1, lo=1, hi=127, doc="the node's CANopen id, 1..127")
    host_id: int = spec(127, lo=1, hi=127,
                        doc="the id of the host's heartbeat (0x700 + id), which the node consumes")
    host_heartbeat: float = spec(0.01, check="positive", lo=0.001, hi=65.535,
                                 doc="period of the host's heartbeat, s (shorter than "
                                     "wiring.watchdog, the node's consumer time)")
    node_heartbeat: float = spec(0.05, check="positive", lo=0.001, hi=65.535,
                                 doc="the node's producer heartbeat (0x1017), s")
    heartbeat_loss: float = spec(3.0, check="positive", lo=1.5, hi=100.0,
                                 doc="the node is lost after this many of its heartbeat periods")
    sdo_timeout: float = spec(0.3, check="positive", lo=0.001, hi=60.0,
                              doc="how long each SDO request of the set-up waits, s")
    # Long enough that a stall of the host or the bus is a late tick (an overrun, which the loop
    # watchdog bounds), not a lost sample that ends the run; shorter than wiring.loop_watchdog.
    sync_window: float = spec(0.015, check="positive", lo=1e-4, hi=1.0,
                              doc="how long after a SYNC its TPDOs may come, s (later: the sample "
                                  "is lost); shorter than wiring.loop_watchdog")
    command_at_sync: bool = spec(False,
                                 doc="the command (RPDO2) synchronous, CiA 301 type 1: applied "
                                     "at the SYNC after its sample, one period later, and sent "
                                     "with that SYNC (one write a tick); false: on reception")
    sync_producer: str = spec("host", choices=("host", "node"),
                              doc="who sends SYNC: host (each read sends one, lock step) or node "
                                  "(CiA 301 0x1005 bit 30, 0x1006 = the loop's period: the node's "
                                  "clock paces the loop, as a streaming device's)")
    device_type: int = spec(DEVICE_TYPE_401, check="nonneg", hi=U32,
                            doc="0x1000 the node must report (CiA 401 with DI, DO, AI, AO)")
    vendor_id: int | None = spec(None, check="nonneg", hi=U32,
                                 doc="0x1018:01 the node must report (unset: not checked)")
    product_code: int | None = spec(None, check="nonneg", hi=U32, doc="0x1018:02 (unset: any)")
    revision: int | None = spec(None, check="nonneg", hi=U32, doc="0x1018:03 (unset: any)")
    serial_number: int | None = spec(None, check="nonneg", hi=U32, doc="0x1018:04 (unset: any)")
    ai_scale: list[float] = spec([COUNT_V] * N_AI, min_len=N_AI, max_len=N_AI, lo=-1.0, hi=1.0,
                                 doc="V per count of 0x6401:01..04 (the data sheet)")
    ai_offset: list[float] = spec([0.0] * N_AI, min_len=N_AI, max_len=N_AI, lo=-100.0, hi=100.0,
                                  doc="V at count 0 of 0x6401:01..04")
    ao_scale: float = spec(COUNT_V, lo=-1.0, hi=1.0, doc="V per count of 0x6411:01")
    ao_offset: float = spec(0.0, lo=-100.0, hi=100.0, doc="V at count 0 of 0x6411:01")

    def validate(self, src: str, prefix: str) -> None:
        if self.interface is not None and not self.interface.strip():
            raise ConfigError(src, f"{prefix}.interface", "must be a python-can interface name "
                              "or unset", self.interface)
        if self.bitrate not in BITRATES:
            raise ConfigError(src, f"{prefix}.bitrate", "must be one of CiA 301's bit rates ("
                              + ", ".join(str(b) for b in BITRATES) + ")", self.bitrate)
        if self.host_id == self.node_id:
            raise ConfigError(src, f"{prefix}.host_id", f"must differ from node_id "
                              f"({self.node_id}): two producers of one heartbeat", self.host_id)
        for k, x in enumerate(self.ai_scale):
            if x == 0:
                raise ConfigError(src, f"{prefix}.ai_scale[{k}]", "must not be 0 (V per count)", x)
        if self.sync_producer == "node" and self.command_at_sync:
            raise ConfigError(src, f"{prefix}.command_at_sync", "must be false with "
                              "sync_producer node (the host sends no SYNC)", self.command_at_sync)
        if self.ao_scale == 0:
            raise ConfigError(src, f"{prefix}.ao_scale", "must not be 0 (V per count)",
                              self.ao_scale)


def check_wiring(cfg: object, src: str) -> None:
    """The wiring must fit the node: analog inputs 0..3, the one analog output 0, bits 0..7.
    Checked when the CAN backend is chosen (a rig file for a 16-channel serial device is valid)."""
    w = cfg.wiring  # type: ignore[attr-defined]
    for key, chan in (("pot_channel", w.pot_channel),
                      *((f"strain_channels[{i}]", c) for i, c in enumerate(w.strain_channels))):
        if chan >= N_AI:
            raise ConfigError(src, f"wiring.{key}", f"must be 0..{N_AI - 1} on a CAN node (its "
                              f"{N_AI} analog inputs 0x6401:01..04)", chan)
    if w.motor_channel != 0:
        raise ConfigError(src, "wiring.motor_channel", "must be 0 on a CAN node (its one analog "
                          "output 0x6411:01)", w.motor_channel)
    for key in ("enable_bit", "brake_bit", "limit_low_bit", "limit_high_bit"):
        bit = getattr(w, key)
        if bit >= N_BITS:
            raise ConfigError(src, f"wiring.{key}", f"must be 0..{N_BITS - 1} on a CAN node (one "
                              "byte of digital lines)", bit)
