"""The simulated rig: the DAQ contract implemented at the electrical level over a truth model.

* ``config``   the rig file's ``sim:`` section → :class:`SimConfig` (validated, frozen)
* ``faults``   :class:`Fault` (rig file or ``RigSim.inject``) and its schedule
* ``physics``  truth model: coupled hub–beam–motor with backlash, friction, brake, drag (Eqs. 6–20)
* ``stepper``  exact piecewise-linear transitions, event bisection, ETD2 drag
* ``signals``  sensor volts, noise/drift, converters, limit switches
* ``fixture``  test/calibration fixtures (clamp, tip load, state) — not part of the DAQ contract
* ``daq``      :class:`RigSim`, the ``drivers.daq.DAQ`` backend

Imports ``labrig.model``, ``labrig.config`` (types only), ``labrig.schema`` and ``drivers``
(DESIGN.md). The names below load lazily, so ``import labrig.sim.config`` (e.g. from
``labrig.config``, to validate ``sim:`` at load time) pulls in neither the physics nor the drivers.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "SimConfig": "config", "MotorSim": "config", "Backlash": "config", "Friction": "config",
    "Drag": "config", "sim_config": "config",
    "Fault": "faults", "FAULT_KINDS": "faults",
    "RigSim": "daq", "DeviceOutputs": "daq",
    "Fixture": "fixture",
    "Truth": "physics",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'labrig.sim' has no attribute {name!r}")
    module = importlib.import_module(f"labrig.sim.{mod}")
    value = getattr(module, "KINDS" if name == "FAULT_KINDS" else name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
