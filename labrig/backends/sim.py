"""The ``sim`` backend: the simulated rig (``labrig.sim.RigSim``) in the loop's own process."""

from __future__ import annotations

import dataclasses
from typing import Any

from labrig.backends.base import Parts, Request


def options_at_rate(cfg: Any, sim_options: Any, sample_rate: float | None) -> Any:
    """The ``sim:`` options with the device's sample clock at ``sample_rate`` (the loop's rate):
    a mapping (the rig file's section when None) or a SimConfig, unchanged when no rate is asked."""
    if sample_rate is None:
        return sim_options
    if sim_options is None:
        return {**cfg.sim, "sample_rate": float(sample_rate)}
    if isinstance(sim_options, dict):
        return {**sim_options, "sample_rate": float(sample_rate)}
    return dataclasses.replace(sim_options, sample_rate=float(sample_rate))    # a SimConfig


def build(cfg: Any, request: Request) -> Parts:
    from labrig.sim import RigSim  # here, so that building a hardware rig never imports the sim

    sim = RigSim(cfg, seed=request.seed, realtime=request.realtime,
                 options=options_at_rate(cfg, request.sim_options, request.sample_rate),
                 sample_check=request.sample_check)
    return Parts(daq=sim, sim=sim)
