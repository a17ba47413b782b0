"""The CAN backend: a CiA 401 I/O node through python-can and canopen.

:mod:`drivers.can.objects` is the object map (and ``labrig_io401.eds`` the EDS both sides load),
:mod:`drivers.can.settings` what the host needs, :mod:`drivers.can.daq` the DAQ contract over the
node. python-can and canopen are imported when a bus is opened, so ``drivers`` imports without them.
"""

from drivers.can.daq import CanOpenDAQ
from drivers.can.settings import CanSettings

__all__ = ["CanOpenDAQ", "CanSettings"]
