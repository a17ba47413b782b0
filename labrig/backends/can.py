"""The ``can`` backend: a CANopen CiA 401 I/O node on a CAN bus (``drivers.can.CanOpenDAQ``).

What bus and node: the command line (``--can-interface``, ``--can-channel``, ``--can-bitrate``,
``--node``) over the rig file's ``can:`` section (``labrig.config.can``). When neither names the
interface, python-can's own configuration does (its config file, ``~/.canrc`` or
``~/can.conf``, and the ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE`` environment variables,
read by ``can.util.load_config``), and its channel and bitrate apply unless the command line gives
them. Everything is checked here, before anything is opened: one line, exit 2.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from labrig.backends.base import Parts, Request
from labrig.config.can import BITRATES, check_wiring
from labrig.errors import BadInput

WHO = "--backend can"
# The CiA 301 rates an SLCAN adapter can be set to (Lawicel's S0-S8 codes, as python-can sends
# them); 800 kbit/s has none.
SLCAN_BITRATES = tuple(b for b in BITRATES if b != 800_000)


def _int(flag: str, value: Any, lo: int, hi: int, what: str) -> int:
    try:
        n = int(str(value), 0)        # 0x7f as well as 127
    except ValueError:
        raise BadInput(f"{WHO}: {flag} must be {what}, got {str(value)[:40]!r}") from None
    if not lo <= n <= hi:
        raise BadInput(f"{WHO}: {flag} must be {what}, got {n}")
    return n


def _bitrate(flag: str, value: Any) -> int:
    rate = _int(flag, value, 1, 10_000_000, "a bit rate in bit/s")
    if rate not in BITRATES:
        raise BadInput(f"{WHO}: {flag} must be one of CiA 301's bit rates ("
                       + ", ".join(str(b) for b in BITRATES) + f"), got {rate}")
    return rate


def bus_choice(cfg: Any, options: dict[str, Any]) -> dict[str, Any]:
    """The ``can.Bus`` arguments (interface, channel, bitrate and any others python-can's
    configuration adds) and the node id, by the precedence of the module docstring."""
    import can

    section = cfg.can
    interface = options.get("can_interface") or section.interface
    channel = options.get("can_channel") or section.channel
    bitrate = options.get("can_bitrate")
    if bitrate is not None:
        bitrate = _bitrate("--can-bitrate", bitrate)
    node = options.get("node")
    node_id = section.node_id if node is None else _int("--node", node, 1, 127,
                                                        "a CANopen node id 1..127")
    if node_id == section.host_id:
        raise BadInput(f"{WHO}: --node {node_id} is the host's heartbeat id (can.host_id in "
                       f"{cfg.source}): choose another")
    extra: dict[str, Any] = {}
    if interface is None:
        try:
            found = dict(can.util.load_config())
        except can.CanInterfaceNotImplementedError as exc:
            if "None" in str(exc):
                raise BadInput(f"{WHO}: no CAN interface named: give --can-interface NAME, the "
                               f"rig file's can.interface ({cfg.source}), or python-can's "
                               "configuration (CAN_INTERFACE, ~/.canrc)") from None
            raise BadInput(f"{WHO}: python-can's configuration names an unknown interface: "
                           f"{exc}") from None
        except (ValueError, OSError, KeyError) as exc:
            raise BadInput(f"{WHO}: python-can's configuration cannot be read: "
                           f"{type(exc).__name__}: {exc}") from None
        interface = found.pop("interface")
        configured_channel, configured_rate = found.pop("channel", None), found.pop("bitrate", None)
        channel = options.get("can_channel") or configured_channel
        if bitrate is None and configured_rate is not None:
            bitrate = _bitrate("python-can's configuration: bitrate", configured_rate)
        extra = found             # its further keys go to the interface
    elif interface not in can.VALID_INTERFACES:
        source = ("--can-interface" if options.get("can_interface")
                  else f"{cfg.source}: can.interface")
        raise BadInput(f"{WHO}: {source}: unknown python-can interface {interface!r} (known: "
                       f"{', '.join(sorted(can.VALID_INTERFACES))})")
    rate = section.bitrate if bitrate is None else bitrate
    if interface == "slcan":
        if rate not in SLCAN_BITRATES:
            raise BadInput(f"{WHO}: SLCAN has no code for {rate} bit/s (it has "
                           + ", ".join(str(b) for b in SLCAN_BITRATES) + ")")
        if section.tty_baudrate is not None:
            extra.setdefault("tty_baudrate", section.tty_baudrate)
    return {"interface": interface, "channel": channel,
            "bitrate": rate,
            "bus_options": tuple(sorted(extra.items())), "node_id": node_id}


def settings(cfg: Any, options: dict[str, Any] | None = None, **override: Any) -> Any:
    """The host's ``drivers.can.CanSettings`` of rig ``cfg``: the bus (:func:`bus_choice`), the
    node's identity, scaling and heartbeats from the ``can:`` section, the wiring's bits, and the
    device watchdog ``wiring.watchdog`` as the node's consumer heartbeat time. ``override``:
    CanSettings fields set afterwards (the emulator's channel)."""
    from drivers.can import CanSettings

    check_wiring(cfg, cfg.source)
    c, w = cfg.can, cfg.wiring
    bus = bus_choice(cfg, dict(options or {})) if not override.get("interface") else {
        "node_id": c.node_id, "bitrate": c.bitrate, "bus_options": ()}
    s = CanSettings(
        **bus, host_id=c.host_id, host_heartbeat_s=c.host_heartbeat,
        node_heartbeat_s=c.node_heartbeat, consumer_timeout_s=w.watchdog,
        heartbeat_loss=c.heartbeat_loss, sdo_timeout_s=c.sdo_timeout,
        sync_window_s=c.sync_window, command_at_sync=c.command_at_sync,
        sync_producer=c.sync_producer,
        device_type=c.device_type, vendor_id=c.vendor_id,
        product_code=c.product_code, revision=c.revision, serial_number=c.serial_number,
        ai_scale=tuple(c.ai_scale), ai_offset=tuple(c.ai_offset), ao_scale=c.ao_scale,
        ao_offset=c.ao_offset, enable_bit=w.enable_bit, brake_bit=w.brake_bit,
        limit_low_bit=w.limit_low_bit, limit_high_bit=w.limit_high_bit)
    return dataclasses.replace(s, **override) if override else s


def can_daq(cfg: Any, request: Request, name: str, **override: Any) -> Any:
    """The CanOpenDAQ of rig ``cfg`` (:func:`settings`, ``override`` its fields)."""
    from drivers.can import CanOpenDAQ

    if cfg.can.sync_producer == "node" and "sync_period_s" not in override:
        # The node's SYNC is the loop's sample clock: one period of the loop's rate (0x1006).
        rate = request.sample_rate or float(dict(cfg.sim).get("sample_rate", 1000.0))
        period = 1.0 / rate
        if abs(round(period * 1e6) - period * 1e6) > 1e-3 or not 1e-4 <= period <= 1.0:
            raise BadInput(f"{WHO}: can.sync_producer node in {cfg.source}: the loop's period "
                           f"at {rate:g} Hz is {period * 1e6:.6g} µs; the node's 0x1006 takes "
                           "whole microseconds, 100 µs to 1 s")
        override = {**override, "sync_period_s": period}
    s = settings(cfg, dict(request.options or {}), **override)
    return CanOpenDAQ(s, name=name, sample_check=request.sample_check,
                      bus_factory=_slcan_factory(s), rig=cfg.name)


def _slcan_factory(s: Any) -> Any:
    """SLCAN through labrig's bulk-reading bus (python-can's own reads one byte per call:
    ``drivers.can.slcan``); None (python-can's ``can.Bus``) for every other interface."""
    if s.interface != "slcan":
        return None
    from drivers.can.slcan import FastSlcanBus

    return lambda: FastSlcanBus(s.channel, bitrate=s.bitrate, **dict(s.bus_options))


def build(cfg: Any, request: Request) -> Parts:
    return Parts(daq=can_daq(cfg, request, "can rig"))
