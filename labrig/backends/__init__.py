"""The DAQ backends: one registry entry per backend, its construction in a module of its own.

The registry (``registry``, in the style of python-can's ``can/interfaces``: name → module,
loaded when the backend is built) is what everything that depends on the backend reads: the
CLI's ``--backend`` help and the options a backend takes (``options``: ``--port``, checked by
:func:`check_options`), :func:`labrig.rig.build_rig`, preflight's ``Rig.simulated``, and which
calibrations may arm which backend (``labrig.calibrations``).

A new backend is one :class:`Backend` entry in :data:`REGISTRY` (and its options in
:data:`OPTIONS`) and a module ``labrig/backends/<name>.py`` with ``build(cfg, request) -> Parts``
(``base``): ``sim`` (the simulated rig in this process), ``emulator`` (the simulated rig as a
device in a child process, through the serial backend), ``serial`` (a labrig I/O device),
``can`` (a CANopen CiA 401 node through python-can) and ``can-emulator`` (the simulated rig as
such a node in a child process, behind SLCAN on a pty).
"""

from __future__ import annotations

from labrig.backends.base import Parts, Request
from labrig.backends.options import check_options, check_port, given
from labrig.backends.registry import (
    OPTIONS,
    REGISTRY,
    Backend,
    Option,
    connects,
    get,
    help_text,
    in_process,
    is_simulated,
    load,
    names,
    takes,
)

__all__ = ["OPTIONS", "REGISTRY", "Backend", "Option", "Parts", "Request", "check_options",
           "check_port", "connects", "get", "given",
           "help_text", "in_process", "is_simulated", "load", "names", "takes"]
