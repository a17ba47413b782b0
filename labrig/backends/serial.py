"""The ``serial`` backend: a labrig I/O device on a serial port (``drivers.serial.daq.SerialDAQ``),
its channel counts and watchdog from the rig file's wiring."""

from __future__ import annotations

from typing import Any

from labrig.backends.base import Parts, Request
from labrig.errors import BadInput


def serial_daq(cfg: Any, port: str, request: Request, name: str) -> Any:
    """The serial DAQ of rig ``cfg`` on ``port`` (the device's clock must be the loop's rate when
    one is asked: ``request.sample_rate``)."""
    from drivers.serial.daq import SerialDAQ

    w = cfg.wiring
    rate = None if request.sample_rate is None else float(request.sample_rate)
    return SerialDAQ(port, n_ai=1 + max(w.pot_channel, *w.strain_channels),
                     n_ao=1 + w.motor_channel, n_do=1 + max(w.enable_bit, w.brake_bit),
                     watchdog_s=w.watchdog,
                     sample_rate_hz=rate, name=name, sample_check=request.sample_check,
                     rig=cfg.name)


def build(cfg: Any, request: Request) -> Parts:
    if not request.port:
        raise BadInput("the serial backend needs a port (--port /dev/ttyUSB0)")
    return Parts(daq=serial_daq(cfg, request.port, request, "serial rig"))
