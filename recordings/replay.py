"""Serve a recording back as the stream it was made from."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

from recordings.reader import iter_samples
from recordings.types import Sample


def replay(
    path: str | Path,
    *,
    realtime: bool = False,
    speed: float = 1.0,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> Iterator[Sample]:
    """Yield the recording's samples in bench-time order, as recorded.

    Signal blocks come as the recorder wrote them (about 100 ms each), at the time their
    last sample arrived; events and result rows at their own time. With ``realtime`` the
    iterator waits so that samples come at ``speed`` times the recorded pace.
    """
    if speed <= 0:
        raise ValueError(f"replay speed={speed}: must be > 0")
    items = list(iter_samples(path))
    # Stable sort: samples of one time keep the order they were written in.
    items.sort(key=lambda item: item[0])
    if not items:
        return
    t0 = items[0][0]
    start = clock()
    for log_time, sample in items:
        if realtime:
            due = start + (log_time - t0) / 1e9 / speed
            delay = due - clock()
            if delay > 0:
                sleep(delay)
        yield sample
