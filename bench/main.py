"""The harpoon-bench program: the console script's entry point.

The commands are bench.cli's typer app; this adds how the process itself starts and ends:
- a Ctrl-C while the program is still loading (numba, the model: a second or so) ends it
  with exit 130 and one line, not a traceback; nothing has been started then;
- after a run, the signals that could change its exit code (Ctrl-C, SIGTERM, SIGHUP,
  SIGQUIT) are ignored through the interpreter's shutdown (bench.run.operator_signals,
  with HOLD_TO_EXIT set here), and after any other command Ctrl-C is.
"""

from __future__ import annotations

import signal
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
    try:
        app()
    finally:
        # The command is over, its exit code decided: the process only exits now, and a
        # Ctrl-C there (the interpreter's shutdown, a few hundred ms) would add a traceback
        # or turn the code into 130. After a run SIGTERM, SIGHUP and SIGQUIT are ignored
        # as well (bench.run.operator_signals); SIGKILL ends a shutdown that hangs. This is
        # the process's own entry point: not for in-process use, which it would leave so.
        signal.signal(signal.SIGINT, signal.SIG_IGN)


if __name__ == "__main__":  # pragma: no cover
    main()
