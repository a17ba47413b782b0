"""The backend registry: one :class:`Backend` entry per backend (see ``labrig.backends``)."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType

from labrig.errors import BadInput


@dataclass(frozen=True)
class Backend:
    """One backend, as the application sees it before its module is imported."""

    name: str
    module: str                  # the module of its build(cfg, request), imported when built
    help: str                    # what it is, for --backend's help
    simulated: bool = False      # the simulated rig: may arm on the rig file's nominal constants,
    #                              and its calibrations are the simulation's (never hardware's)
    in_process: bool = False     # runs in the loop's process, in lock step (what --virtual needs)
    spawns_device: bool = False  # starts a device process of its own (Rig.release ends it); its
    #                              module's placement(loop_cpu) gives the loop and it a CPU each
    takes: tuple[str, ...] = ()  # the CLI options it takes, by dest ("port")
    connects: bool = False       # reaches a device the user names (--port, --can-channel): a link
    #                              that cannot be opened, or where nothing answers, is bad input


REGISTRY: dict[str, Backend] = {b.name: b for b in (
    Backend("sim", "labrig.backends.sim", "the simulated rig, in this process; the default",
            simulated=True, in_process=True),
    Backend("emulator", "labrig.backends.emulator",
            "the simulated rig as a serial device in its own process",
            simulated=True, spawns_device=True),
    Backend("serial", "labrig.backends.serial", "a labrig I/O device, --port", takes=("port",),
            connects=True),
    Backend("can", "labrig.backends.can",
            "a CANopen CiA 401 I/O node through python-can, --can-interface/--can-channel",
            takes=("can_interface", "can_channel", "can_bitrate", "node"), connects=True),
    Backend("can-emulator", "labrig.backends.can_emulator",
            "the simulated rig as a CANopen node in its own process, behind SLCAN",
            simulated=True, spawns_device=True),
)}


def names() -> tuple[str, ...]:
    return tuple(REGISTRY)


def get(name: str) -> Backend:
    """The entry of ``name``; BadInput (one line, exit 2) naming the available ones otherwise."""
    backend = REGISTRY.get(name)
    if backend is None:
        raise BadInput(f"backend {name!r} is not available (available: {', '.join(REGISTRY)})")
    return backend


def load(name: str) -> ModuleType:
    """The module that builds backend ``name``, imported now (a hardware rig never imports the
    sim)."""
    return importlib.import_module(get(name).module)


def is_simulated(name: str) -> bool:
    """Whether ``name`` is a simulated backend (a name not in the registry is not: hardware's
    rules apply to it)."""
    backend = REGISTRY.get(name)
    return backend is not None and backend.simulated


def in_process(name: str) -> bool:
    """Whether backend ``name`` runs in the loop's process, in lock step (False for a name not in
    the registry: it is refused when the rig is built)."""
    backend = REGISTRY.get(name)
    return backend is not None and backend.in_process


def connects(name: str) -> bool:
    """Whether backend ``name`` reaches a device the user names (``Backend.connects``)."""
    backend = REGISTRY.get(name)
    return backend is not None and backend.connects


def takes(name: str, option: str) -> bool:
    """Whether backend ``name`` takes the CLI option ``option`` (by dest, e.g. ``"port"``)."""
    backend = REGISTRY.get(name)
    return backend is not None and option in backend.takes


def help_text() -> str:
    """--backend's help, from the entries."""
    return "DAQ backend: " + ", ".join(f"{b.name} ({b.help})" for b in REGISTRY.values())


@dataclass(frozen=True)
class Option:
    """A CLI option that some backends take (``Backend.takes`` names it by ``dest``)."""

    flag: str
    metavar: str
    help: str


# Every option a backend may take; --backend's commands offer each (the CAN backend adds its own).
OPTIONS: dict[str, Option] = {
    "port": Option("--port", "PATH", "serial port of the serial backend"),
    "can_interface": Option("--can-interface", "NAME",
                            "python-can interface of the can backend (socketcan, slcan, pcan, "
                            "kvaser, ...; default: the rig file's can.interface, else python-can's "
                            "configuration)"),
    "can_channel": Option("--can-channel", "CH",
                          "python-can channel of the can backend (can0, /dev/ttyACM0, ...)"),
    "can_bitrate": Option("--can-bitrate", "B", "CAN bit rate of the can backend, bit/s "
                          "(default: the rig file's can.bitrate)"),
    "node": Option("--node", "N", "CANopen node id of the can backend's I/O node, 1..127 "
                   "(default: the rig file's can.node_id)"),
}
