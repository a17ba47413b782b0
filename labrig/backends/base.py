"""What a backend's module is handed and what it gives back: one :class:`Request` in, one
:class:`Parts` out. Each backend builds its DAQ in a module of its own (``labrig.backends.sim``,
``emulator``, ``serial``) with the same face, ``build(cfg, request) -> Parts``."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from drivers.daq import DAQ, SampleCheck


@dataclass(frozen=True)
class Request:
    """What :func:`labrig.rig.build_rig` was asked for (see there); each backend takes what it
    uses."""

    sample_check: SampleCheck
    seed: int | None = None
    realtime: bool = False
    sim_options: Any = None
    sample_rate: float | None = None
    options: Mapping[str, Any] | None = None    # the backend's options by dest ({"port": ...})
    device_cpus: set[int] | None = None
    device_spin_s: float | None = None
    device_fixture: bool = False

    @property
    def port(self) -> str | None:
        return (self.options or {}).get("port")


@dataclass(frozen=True)
class Parts:
    """A backend's DAQ, and what else it made: the in-process RigSim (``sim``, which is then the
    DAQ itself) and what :meth:`labrig.rig.Rig.release` ends besides the DAQ (``device``: the
    emulator's process)."""

    daq: DAQ
    sim: Any = None
    device: Any = None
