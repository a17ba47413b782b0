"""Who sets each calibration point on the simulated rig, unattended (``labrig calibrate --yes``):
:class:`SimFixtureSetter` on the rig in this process, :class:`LinkFixtureSetter` on an emulated
device over its link (serial or CAN). Both are ``calibration.PointSetter``s, and both end in the
one implementation of a point, ``labrig.sim.fixture.Fixture.set_point`` (the serial emulator
applies the FIXTURE frame with it, the CAN emulator's node the 0x2F01 write). Hardware's points
are set by the operator (``calibration.OperatorSetter``).
"""

from __future__ import annotations

from typing import Any

from drivers.faults import DAQFault
from labrig.errors import BadInput


class SimFixtureSetter:
    """Sets each known point on the in-process simulated rig with ``rig.sim.fixture.set_point``
    (unattended ``--yes``; see there for how angles are set through the gear backlash).
    ``wrong``: {point index: angle error, rad} — an operator who set those points wrongly (tests).
    """

    def __init__(self, rig: Any, wrong: dict[int, float] | None = None) -> None:
        self.fx = rig.sim.fixture
        self.wrong = dict(wrong or {})
        self.count = 0

    def set(self, point: Any) -> None:
        err = self.wrong.get(self.count, 0.0)
        self.count += 1
        if point.kind in ("rest", "angle"):
            value = (0.0 if point.kind == "rest" else point.value) + err
        else:
            value = point.value
        self.fx.set_point(point.kind, value, point.direction)

    def review(self, point: Any, volts: list[float]) -> bool:
        return True

    def finish(self) -> None:
        self.fx.release()


class LinkFixtureSetter:
    """Sets each known point on an emulated device over its link, unattended: ``SerialDAQ.fixture``
    (a FIXTURE frame; ``--backend emulator``, or ``--backend serial`` on a device whose INFO says
    it is emulated) or ``CanOpenDAQ.fixture`` (0x2F01 over SDO; ``--backend can-emulator``, or
    ``--backend can`` on a node whose 0x2F00 says it is labrig's emulator), each applied with
    the same ``Fixture.set_point``. Only such a device has the fixture; a real one has none (the
    operator sets its points). It needs of the DAQ: ``info.emulated``, ``port_name``, ``is_open``
    and ``fixture(kind, value, direction)``."""

    def __init__(self, rig: Any) -> None:
        info = getattr(rig.daq, "info", None)
        if info is None or not info.emulated:
            port = getattr(rig.daq, "port_name", rig.backend)
            raise BadInput(f"labrig calibrate: the device on {port} is not an emulator: it has no "
                           "fixture (the operator sets each point)")
        self.daq = rig.daq
        self.release_error: DAQFault | None = None

    def set(self, point: Any) -> None:
        self.daq.fixture(point.kind, point.value, point.direction)

    def review(self, point: Any, volts: list[float]) -> bool:
        return True

    def finish(self) -> None:
        # Called on every way out of the procedures (also after a fault of the link): a release that
        # cannot reach the device must not hide the fault that ended the run.
        if not self.daq.is_open:
            return
        try:
            self.daq.fixture("release")
        except DAQFault as exc:
            self.release_error = exc
