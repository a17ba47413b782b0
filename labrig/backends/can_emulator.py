"""The ``can-emulator`` backend: the simulated rig as a CANopen CiA 401 node in a child process of
its own, behind SLCAN on a new pty (``labrig.sim.can_emulator``), driven through the CAN backend
exactly as a node behind a USB SLCAN adapter is (``python-can``'s slcan interface, read in bulk)."""

from __future__ import annotations

from typing import Any

from labrig.backends.base import Parts, Request
from labrig.backends.can import can_daq
from labrig.backends.emulator import placement
from labrig.backends.sim import options_at_rate
from labrig.errors import BadInput

__all__ = ["build", "placement"]


def build(cfg: Any, request: Request) -> Parts:
    if not request.realtime:
        raise BadInput("the can-emulator backend runs in real time only "
                       "(--virtual needs --backend sim)")
    from labrig.sim import can_emulator

    options = options_at_rate(cfg, request.sim_options, request.sample_rate)
    device = can_emulator.spawn(cfg, seed=request.seed, sim_options=options,
                                cpus=request.device_cpus, fixture=request.device_fixture)
    try:
        daq = can_daq(cfg, request, "emulated can rig", interface="slcan",
                      channel=device.channel, bus_options=(("sleep_after_open", 0),))
    except BaseException:
        device.close()
        raise
    return Parts(daq=daq, device=device)
