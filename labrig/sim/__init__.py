"""The simulated rig: the DAQ contract implemented at the electrical level over a truth model.

* ``faults``   the schedule of the injected faults (:class:`Fault`, their schema, is the rig
               file's: ``labrig.config.faults``; the ``sim:`` section is ``labrig.config.sim``)
* ``physics``  truth model: coupled hub–beam–motor with backlash, friction, brake, drag (Eqs. 6–20)
* ``stepper``  exact piecewise-linear transitions, event bisection, ETD2 drag
* ``signals``  sensor volts, noise/drift, converters, limit switches
* ``fixture``  test/calibration fixtures (clamp, tip load, state) — not part of the DAQ contract
* ``setter``   who sets calibration points: on the sim in process, or on an emulated device
* ``daq``      :class:`RigSim`, the ``drivers.daq.DAQ`` backend
* ``emulator`` the simulated rig as a serial device in its own process

Imports ``labrig.model``, ``labrig.config`` and ``drivers`` (docs/architecture.md). The names below
load lazily, so importing the package pulls in neither the physics nor the drivers.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "SimConfig": "labrig.config.sim", "MotorSim": "labrig.config.sim",
    "Backlash": "labrig.config.sim", "Friction": "labrig.config.sim", "Drag": "labrig.config.sim",
    "sim_config": "labrig.config.sim",
    "Fault": "labrig.config.faults", "FAULT_KINDS": "labrig.config.faults",
    "RigSim": "daq", "DeviceOutputs": "daq",
    "Fixture": "fixture",
    "Truth": "physics",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'labrig.sim' has no attribute {name!r}")
    module = importlib.import_module(mod if "." in mod else f"labrig.sim.{mod}")
    value = getattr(module, "KINDS" if name == "FAULT_KINDS" else name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
