"""Hardware abstraction: the DAQ contract, signal chain and sensors (volts, counts, frames).

Never imports ``labrig`` or ``calibration`` (docs/architecture.md). Modules:

* ``sample``     what a device reports: ``Sample``, ``DeviceStatus``, ``describe_status``
* ``faults``     the typed faults, all ``DAQFault`` (also importable from ``drivers.daq``)
* ``daq``        the DAQ contract (``DAQ``, ``Watchdog``, ``SampleCheck``, ``keep_safe``)
* ``chain``      ``AnalogChannel``: counts ↔ volts, gain, offset, saturation, machine units
* ``sensors``    ``PotBridge`` (Eq. 21), ``StrainBridge`` (Eq. 24)
* ``amplifier``  ``MotorAmplifier``: clamp, enable, brake, DAC volts and digital-output bits
* ``switches``   ``LimitSwitch``: active level, debounce, latch
* ``serial``     the serial backend: ``frames`` (the wire protocol: frames, CRC, the resyncing
                 parser) and ``daq`` (``SerialDAQ``: the DAQ contract over it, pyserial)
"""

from drivers.amplifier import AmplifierConfig, AmpOutput, MotorAmplifier
from drivers.chain import MACHINE_UNIT_V, AnalogChannel, mu_to_volts, volts_to_mu
from drivers.daq import DAQ, SampleCheck, Watchdog
from drivers.faults import (
    DAQFault,
    DeviceFault,
    Disconnected,
    DroppedSamples,
    LimitSwitchTripped,
    LinkProtocol,
    NotOpen,
    OpenBridge,
    ReadTimeout,
    SensorRail,
    StaleSample,
)
from drivers.sample import DeviceStatus, Sample, describe_status
from drivers.sensors import DEFAULT_RAIL_FRACTION, PotBridge, StrainBridge, bridge_factor
from drivers.switches import LimitSwitch, LimitSwitchConfig

__all__ = [
    "DAQ", "DEFAULT_RAIL_FRACTION", "MACHINE_UNIT_V", "AmpOutput", "AmplifierConfig",
    "AnalogChannel", "DAQFault", "DeviceFault", "DeviceStatus", "Disconnected", "DroppedSamples",
    "LimitSwitch", "LimitSwitchConfig", "LimitSwitchTripped", "LinkProtocol", "MotorAmplifier",
    "NotOpen", "OpenBridge", "PotBridge", "ReadTimeout", "Sample", "SampleCheck", "SensorRail",
    "StaleSample", "StrainBridge", "Watchdog", "bridge_factor", "describe_status",
    "mu_to_volts", "volts_to_mu",
]
