"""Engagement detection: valve state, torque peak and speed-difference collapse, fused.

Fed every tick after the valve is fired. The engagement is the moment the speed
difference between the output side (encoder on the brake shaft) and the motor side
collapses and stays collapsed for ``confirm_s``, once the cylinder's pressure switch says
the valve has switched. The torque onset and peak come from the torque sensor's 10 kHz
samples. Every event carries its bench-clock time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.base import ValveState

NS = 1_000_000_000
_FMAX = np.fmax.reduce


@dataclass(frozen=True, slots=True)
class Detection:
    """What the detector saw of one engagement (times in bench ns, NaN/None if not seen)."""

    t_fire_ns: int
    dspeed_at_fire_rpm: float
    valve_response_ns: int | None
    torque_onset_ns: int | None
    lock_ns: int | None
    torque_peak_nm: float
    torque_peak_ns: int | None

    @property
    def engaged(self) -> bool:
        """Whether lock-up was detected."""
        return self.lock_ns is not None

    @property
    def engaging_time_s(self) -> float:
        """Fire command to lock-up (NaN if not engaged)."""
        return (self.lock_ns - self.t_fire_ns) / NS if self.lock_ns is not None else math.nan

    @property
    def valve_response_s(self) -> float:
        """Fire command to the pressure switch (NaN if it never switched)."""
        if self.valve_response_ns is None:
            return math.nan
        return (self.valve_response_ns - self.t_fire_ns) / NS


class EngagementDetector:
    """Watch one engagement from the fire command on."""

    def __init__(
        self,
        t_fire_ns: int,
        dspeed_at_fire_rpm: float,
        *,
        lock_tolerance_rpm: float,
        confirm_s: float,
        onset_nm: float = 1.0,
    ) -> None:
        self.t_fire_ns = t_fire_ns
        self.dspeed_at_fire_rpm = dspeed_at_fire_rpm
        self._tol = lock_tolerance_rpm
        self._confirm_ns = round(confirm_s * NS)
        self._onset = onset_nm
        self.valve_response_ns: int | None = None
        self.torque_onset_ns: int | None = None
        self.lock_ns: int | None = None
        self._collapsed_since: int | None = None
        self.peak_nm = 0.0
        self.peak_ns: int | None = None

    def update(
        self,
        t_ns: int,
        dspeed_rpm: float,
        torque_t_ns: np.ndarray,
        torque_nm: np.ndarray,
        valve: ValveState | None,
    ) -> None:
        """Take one tick's readings."""
        if torque_nm.size:
            mag = np.abs(torque_nm)
            self.update_abs(t_ns, dspeed_rpm, torque_t_ns, mag, float(_FMAX(mag)), valve)
        else:
            self.update_abs(t_ns, dspeed_rpm, torque_t_ns, None, math.nan, valve)

    def update_abs(
        self,
        t_ns: int,
        dspeed_rpm: float,
        torque_t_ns: np.ndarray,
        torque_abs: np.ndarray | None,
        torque_max: float,
        valve: ValveState | None,
    ) -> None:
        """update() given |torque| (None: no samples) and its largest value, NaN ignored.

        For a caller that has worked these out already (the sequencer checks the limits
        on them every tick).
        """
        if self.valve_response_ns is None and valve is ValveState.ENGAGE:
            self.valve_response_ns = t_ns
        if torque_abs is not None:
            # The first sample at the largest magnitude (what nanargmax finds; NaN, when
            # every sample is NaN, is no peak).
            if torque_max > self.peak_nm:
                self.peak_nm = torque_max
                self.peak_ns = int(torque_t_ns[int(np.argmax(torque_abs == torque_max))])
            if self.torque_onset_ns is None and torque_max > self._onset:
                self.torque_onset_ns = int(torque_t_ns[int(np.argmax(torque_abs > self._onset))])
        if self.lock_ns is not None or self.valve_response_ns is None:
            return
        if math.isfinite(dspeed_rpm) and abs(dspeed_rpm) < self._tol:
            if self._collapsed_since is None:
                self._collapsed_since = t_ns
            elif t_ns - self._collapsed_since >= self._confirm_ns:
                self.lock_ns = self._collapsed_since
        else:
            self._collapsed_since = None

    def result(self) -> Detection:
        """What has been seen so far."""
        return Detection(
            t_fire_ns=self.t_fire_ns,
            dspeed_at_fire_rpm=self.dspeed_at_fire_rpm,
            valve_response_ns=self.valve_response_ns,
            torque_onset_ns=self.torque_onset_ns,
            lock_ns=self.lock_ns,
            torque_peak_nm=self.peak_nm if self.peak_ns is not None else math.nan,
            torque_peak_ns=self.peak_ns,
        )
