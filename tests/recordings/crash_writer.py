"""Record a paced stream until killed: the subprocess of the SIGKILL test.

Prints one line per 100 ms of bench time, ``put <t_ns>``, the time of the last sample put.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from recordings import Event, EventKind, Metadata, Recorder, SignalBlock


def main(path: str, seconds: float) -> None:
    """Put 1 ms ticks (10 torque samples, one speed sample) paced at the wall clock."""
    rec = Recorder(path, Metadata.for_this_process(backend="sim", seed=0))
    rec.start()
    rec.declare("motor_speed_rpm", "rpm")
    start = time.monotonic()
    tick = 0
    while tick < seconds * 1000:
        t0 = tick * 1_000_000
        t = t0 + np.arange(10, dtype=np.int64) * 100_000
        rec(SignalBlock("torque_nm", "Nm", t, np.sin(t * 1e-8)))
        rec(SignalBlock("motor_speed_rpm", "rpm", t[:1], np.array([1800.0 + tick])))
        if tick % 100 == 99:
            rec(Event(t0, EventKind.info, "tick", str(tick)))
            print(f"put {int(t[-1])}", flush=True)
        tick += 1
        delay = start + tick / 1000 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    rec.close()


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))
