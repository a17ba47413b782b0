"""The serial backend: the labrig wire protocol and the DAQ contract over it.

* ``frames``  the wire protocol: frames, CRC-16, the resyncing :class:`FrameParser`
* ``daq``     :class:`SerialDAQ`, the DAQ contract over a serial port (pyserial)

A CAN backend sits beside it as ``drivers.can``, the same two halves.
"""

from drivers.serial.daq import FUTURE_S, SerialDAQ
from drivers.serial.frames import DeviceInfo, FrameError, FrameParser

__all__ = ["FUTURE_S", "DeviceInfo", "FrameError", "FrameParser", "SerialDAQ"]
