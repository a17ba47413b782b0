"""The CAN backend: a CiA 401 I/O node through python-can and canopen.

:mod:`drivers.can.objects` is the object map (and ``labrig_io401.eds`` the EDS both sides load),
:mod:`drivers.can.settings` what the host needs, :mod:`drivers.can.daq` the DAQ contract over the
node. python-can and canopen are imported when a bus is opened, so ``drivers`` imports without them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from drivers.can.daq import CanOpenDAQ
    from drivers.can.settings import CanSettings

__all__ = ["CanOpenDAQ", "CanSettings"]


def __getattr__(name: str) -> Any:
    # Imported when first asked for: the rig file's can: section reads the object map's sizes
    # (drivers.can.objects) at every load, which must not import the DAQ and numpy behind it.
    if name == "CanOpenDAQ":
        from drivers.can.daq import CanOpenDAQ

        return CanOpenDAQ
    if name == "CanSettings":
        from drivers.can.settings import CanSettings

        return CanSettings
    raise AttributeError(f"module 'drivers.can' has no attribute {name!r}")
