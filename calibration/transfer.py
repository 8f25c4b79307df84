"""The transfer function of the torque sensor: telemetry voltage <-> shaft torque.

This is the interface the torque-sensor driver applies and the simulated sensor inverts.
A fitted calibration file (see the fitting code in this package) implements the same
Protocol; until one is loaded, a linear gain and zero offset stand in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@runtime_checkable
class Calibration(Protocol):
    """Map telemetry voltage to torque and back, inside a calibrated voltage range."""

    @property
    def id(self) -> str:
        """Identifier of this calibration (a content hash for calibration files)."""
        ...

    @property
    def valid_range_v(self) -> tuple[float, float]:
        """Voltages the calibration covers; readings outside are flagged, not extrapolated."""
        ...

    def torque_nm(self, voltage_v: FloatArray) -> FloatArray:
        """Torque for each voltage (no range check here; the driver flags the range)."""
        ...

    def voltage_v(self, torque_nm: FloatArray) -> FloatArray:
        """Voltage the sensor outputs for each torque (the inverse, for simulated sensors)."""
        ...


@dataclass(frozen=True, slots=True)
class LinearCalibration:
    """torque = gain (voltage - zero): the stand-in before a calibration file is loaded.

    The defaults are Table 7.1 read as a straight line: about 2.0 V at zero torque and
    about 25.2 Nm/V (../docs; model-notes "Rig facts").
    """

    gain_nm_per_v: float = 25.2
    zero_v: float = 2.005
    range_v: tuple[float, float] = (0.0, 10.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain_nm_per_v) and self.gain_nm_per_v != 0.0):
            raise ValueError(
                f"gain_nm_per_v = {self.gain_nm_per_v!r}: must be a finite, non-zero number"
            )
        if not math.isfinite(self.zero_v):
            raise ValueError(f"zero_v = {self.zero_v!r}: must be finite")
        lo, hi = self.range_v
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"range_v = {self.range_v!r}: must be (low, high) with low < high")

    @property
    def id(self) -> str:
        """Name the line by its numbers: there is no file to hash."""
        return f"linear:{self.gain_nm_per_v:g}Nm/V@{self.zero_v:g}V"

    @property
    def valid_range_v(self) -> tuple[float, float]:
        """Voltages the line is trusted over."""
        return self.range_v

    def torque_nm(self, voltage_v: FloatArray) -> FloatArray:
        """Torque for each voltage."""
        return self.gain_nm_per_v * (np.asarray(voltage_v, dtype=np.float64) - self.zero_v)

    def voltage_v(self, torque_nm: FloatArray) -> FloatArray:
        """Voltage for each torque."""
        return np.asarray(torque_nm, dtype=np.float64) / self.gain_nm_per_v + self.zero_v


@dataclass(frozen=True, slots=True)
class CheckedTorque:
    """Torques read through a calibration, with the readings outside its range flagged."""

    torque_nm: FloatArray  # NaN where out_of_range: no extrapolated value leaks out
    out_of_range: npt.NDArray[np.bool_]

    @property
    def any_out_of_range(self) -> bool:
        """Whether any reading fell outside the calibrated voltages."""
        return bool(np.any(self.out_of_range))


def checked_torque_nm(calibration: Calibration, voltage_v: npt.ArrayLike) -> CheckedTorque:
    """Read torques through a calibration; flag (and blank) voltages outside its range.

    A NaN voltage counts as out of range. The driver decides what a flag means (signal
    health, a trip); this function never returns an extrapolated torque.
    """
    v = np.asarray(voltage_v, dtype=np.float64)
    lo, hi = calibration.valid_range_v
    outside = ~((v >= lo) & (v <= hi))
    torque = np.where(outside, np.nan, calibration.torque_nm(v))
    return CheckedTorque(torque_nm=np.asarray(torque, dtype=np.float64), out_of_range=outside)
