"""The one numba decorator the physics kernels use (cached, no Python error checks)."""

from __future__ import annotations

from numba import njit

# error_model="numpy": a division by zero gives inf/nan instead of a Python exception
# check on every division, which would cost more than the arithmetic in the hot loop.
kernel = njit(cache=True, error_model="numpy", fastmath=True)
inline = njit(cache=True, error_model="numpy", fastmath=True, inline="always")
