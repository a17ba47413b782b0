"""The DAQ backends: one registry entry per backend, its construction in a module of its own.

The registry (in the style of python-can's ``can/interfaces``: name → module, loaded when the
backend is built) is what everything that depends on the backend reads: the CLI's ``--backend``
help and the options a backend takes (``--port``), :func:`labrig.rig.build_rig`, preflight's
``Rig.simulated``, :func:`check_port`, and which calibrations may arm which backend
(``labrig.calibrations``). A new backend is one :class:`Backend` entry in :data:`REGISTRY` (and
its options in :data:`OPTIONS`) and a module ``labrig/backends/<name>.py`` with
``build(cfg, request) -> Parts`` (``labrig.backends.base``).
"""

from __future__ import annotations

from labrig.backends.base import Parts, Request
from labrig.backends.port import check_port
from labrig.backends.registry import (
           OPTIONS,
           REGISTRY,
           Backend,
           Option,
           get,
           help_text,
           in_process,
           is_simulated,
           load,
           names,
           takes,
)

__all__ = ["OPTIONS", "REGISTRY", "Backend", "Option", "Parts", "Request", "check_port", "get",
           "help_text", "in_process", "is_simulated", "load", "names", "takes"]
