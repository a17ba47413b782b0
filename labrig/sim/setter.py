"""Who sets each calibration point on the simulated rig, unattended (``labrig calibrate --yes``):
:class:`SimFixtureSetter` on the rig in this process, :class:`LinkFixtureSetter` on an emulated
device over its link. Both are ``calibration.PointSetter``s, and both end in the one
implementation of a point, ``labrig.sim.fixture.Fixture.set_point`` (the emulator applies the
FIXTURE frame with it). Hardware's points are set by the operator (``calibration.OperatorSetter``).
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
    """Sets each known point on an emulated device over its link (``SerialDAQ.fixture``: a FIXTURE
    frame, applied by the emulator with the same ``Fixture.set_point``), unattended: ``--backend
    emulator``, or ``--backend serial`` on a device whose INFO says it is emulated. Only such a
    device accepts FIXTURE; a real one has no fixture (the operator sets its points)."""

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
