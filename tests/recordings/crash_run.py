"""Record a simulated run paced to the wall clock until killed: the SIGKILL test's subprocess.

    python -m tests.recordings.crash_run RUN.mcap

One engagement on the `sim` rig, then a long cool-down, so the run is still going when the
test kills it. Prints ``t <t_ns>`` at every 100 ms of bench time: the tick the sequencer
has just handed to the recorder's listeners.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from bench.run import run_sequence
from bench.sequencer import Sequencer
from tests.recordings.helpers import short_sequence


def report(seq: Sequencer) -> None:
    """Print the bench time every 100 ms of it."""
    if seq.t_ns % 100_000_000 == 0:
        print(f"t {seq.t_ns}", flush=True)


def main(path: str) -> None:
    """Run the sequence into path, paced to real time (the watchdog made lenient)."""
    with tempfile.TemporaryDirectory() as tmp:
        seq = Path(tmp) / "crash.toml"
        seq.write_text(short_sequence(cool_down_s=60.0), encoding="utf-8")
        run_sequence(seq, "sim", out=path, realtime=True, on_tick=report, watchdog_s=5.0)


if __name__ == "__main__":
    main(sys.argv[1])
