"""The ``emulator`` backend: the simulated rig as a device, in a child process of its own behind a
pty (``labrig.sim.emulator``), driven through the serial backend exactly as hardware is."""

from __future__ import annotations

from typing import Any

from labrig.backends.base import Parts, Request
from labrig.backends.serial import serial_daq
from labrig.backends.sim import options_at_rate
from labrig.errors import BadInput


def placement(loop_cpu: int | None) -> tuple[int | None, set[int] | None]:
    """(the loop's CPU, the device's CPUs): each on a CPU of its own
    (``labrig.sim.emulator.placement``)."""
    from labrig.sim.emulator import placement as place

    return place(loop_cpu)


def build(cfg: Any, request: Request) -> Parts:
    if not request.realtime:
        raise BadInput("the emulator backend runs in real time only "
                       "(--virtual needs --backend sim)")
    from labrig.sim import emulator

    spin = {} if request.device_spin_s is None else {"spin_s": request.device_spin_s}
    options = options_at_rate(cfg, request.sim_options, request.sample_rate)
    device = emulator.spawn(cfg, seed=request.seed, sim_options=options, cpus=request.device_cpus,
                            fixture=request.device_fixture, **spin)
    return Parts(daq=serial_daq(cfg, device.port, request, "emulator rig"), device=device)
