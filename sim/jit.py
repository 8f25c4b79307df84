"""The one numba decorator the physics kernels use (cached, no Python error checks).

numba's on-disk cache checks only the file a function is defined in, not the files it
inlines, so an edit to, say, synchronizer.py would leave a stale compiled run() in
kernel.py's cache. The cache therefore lives in a folder named after a hash of the
compiled sources under sim/ (every module that imports this one, and the layouts): any
edit to them compiles afresh, an edit to the Python-only modules does not.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from numba import config, njit

_SRC = Path(__file__).resolve().parent
# The layouts are compiled in as constants; this file sets the compile options.
_ALWAYS = frozenset({"jit.py", "layout.py"})


def source_hash() -> str:
    """Short hash of the compiled sources of the sim package (the key of the kernel cache)."""
    h = hashlib.sha256()
    for f in sorted(_SRC.glob("*.py")):
        text = f.read_text(encoding="utf-8")
        if f.name not in _ALWAYS and "sim.jit import" not in text:
            continue
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """Folder of the compiled kernels for these sources."""
    root = os.environ.get("NUMBA_CACHE_DIR") or os.environ.get("XDG_CACHE_HOME")
    base = Path(root) if root else Path.home() / ".cache"
    if not os.environ.get("NUMBA_CACHE_DIR"):
        base = base / "harpoon-bench"
    return base / f"numba-{source_hash()}"


config.CACHE_DIR = str(cache_dir())  # type: ignore[attr-defined]

# error_model="numpy": a division by zero gives inf/nan instead of a Python exception
# check on every division, which would cost more than the arithmetic in the hot loop.
kernel = njit(cache=True, error_model="numpy", fastmath=True)
inline = njit(cache=True, error_model="numpy", fastmath=True, inline="always")
