"""The harpoon-bench program: the console script's entry point.

The commands are bench.cli's typer app; this adds how the process itself starts and ends:
- a Ctrl-C while the program is still loading (numba, the model: a second or so) ends it
  with exit 130 and one line, not a traceback; nothing has been started then;
- after a run, the signal handlers that keep its exit code (bench.run.signals_held) stay
  in place through the interpreter's shutdown.
"""

from __future__ import annotations

import sys


def main() -> None:
    """Run the harpoon-bench command line."""
    try:
        import bench.run
        from bench.cli import app
    except KeyboardInterrupt:
        sys.stderr.write("harpoon-bench: interrupted while starting; nothing was run\n")
        raise SystemExit(130) from None
    bench.run.HOLD_TO_EXIT = True
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
