"""Typed device errors: what the sequencer catches and acts on, never a silent zero."""

from __future__ import annotations


class DeviceError(RuntimeError):
    """A device failed to do what it was asked; names the device."""

    def __init__(self, device: str, message: str) -> None:
        super().__init__(f"{device}: {message}")
        self.device = device
        self.message = message


class DeviceTimeout(DeviceError):
    """No answer (ack, reply, state change) within the time allowed."""


class LinkLost(DeviceError):
    """The transport is gone: serial port disappeared, no heartbeat, closed bus."""


class BusOff(LinkLost):
    """The CAN controller went bus-off (or the bus refused to send)."""


class CrcError(DeviceError):
    """A frame failed its CRC; raised when the error rate makes the link untrustworthy."""


class ProtocolError(DeviceError):
    """A well-formed frame that makes no sense here (wrong type, length, version)."""


class DriveFault(DeviceError):
    """The motor drive reports a fault; reset_fault() clears it once the cause is gone."""

    def __init__(self, device: str, message: str, code: int = 0) -> None:
        super().__init__(device, message)
        self.code = code


class DeviceRejected(DeviceError):
    """The device answered with an error reply (carries the device's error code)."""

    def __init__(self, device: str, message: str, code: int = 0) -> None:
        super().__init__(device, message)
        self.code = code
