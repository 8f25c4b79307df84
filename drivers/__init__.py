"""Device interfaces and real transports for the rig's four devices.

Interfaces and values in ``drivers.base``, typed errors in ``drivers.errors``; the I/O
unit protocol in ``drivers.iounit`` (docs/io-unit-protocol.md) and the CiA 402 drive in
``drivers.cia402``. Decisions in ../docs/drivers.md.
"""

from drivers.base import (
    Block,
    Encoder,
    MotorSpeedController,
    MotorStatus,
    PneumaticValve,
    SignalHealth,
    TorqueBlock,
    TorqueSensor,
    ValveState,
)
from drivers.errors import (
    BusOff,
    CrcError,
    DeviceError,
    DeviceRejected,
    DeviceTimeout,
    DriveFault,
    LinkLost,
    ProtocolError,
)

__all__ = [
    "Block",
    "BusOff",
    "CrcError",
    "DeviceError",
    "DeviceRejected",
    "DeviceTimeout",
    "DriveFault",
    "Encoder",
    "LinkLost",
    "MotorSpeedController",
    "MotorStatus",
    "PneumaticValve",
    "ProtocolError",
    "SignalHealth",
    "TorqueBlock",
    "TorqueSensor",
    "ValveState",
]
