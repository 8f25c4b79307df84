"""The harpoon-bench program: the console script's entry point.

The commands are bench.cli's typer app; this adds how the process itself starts and ends:
- a Ctrl-C while the program is still loading (numba, the model: a second or so) ends it
  with exit 130 and one line, not a traceback; nothing has been started then;
- after a run, the signals that could change its exit code (Ctrl-C, SIGTERM, SIGHUP,
  SIGQUIT) are ignored through the interpreter's shutdown (bench.run.operator_signals,
  with HOLD_TO_EXIT set here), and after any other command Ctrl-C is;
- so that a shutdown which hangs (a thread that never ends, a stuck exit hook) does not
  keep the process with those signals ignored, it ends EXIT_GRACE_S after the command
  with the command's own exit code and one line saying so. A hang later in Python's
  finalization (an object's __del__ as the modules are torn down), once daemon threads
  are frozen, is not covered: SIGKILL ends that. The devices are closed inside the
  command, so their drivers' finalizers have nothing left to do.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

# The longest the interpreter's shutdown may take after a command. The commands close
# what they open (devices, recordings, a dask cluster, a Rerun stream) before they return;
# this is for the libraries' leftover exit hooks. Past it the process exits anyway with
# the command's code.
EXIT_GRACE_S = 30.0


def _exit_code(code: object) -> int:
    """The process exit code SystemExit(code) gives."""
    if code is None:
        return 0
    return code if isinstance(code, int) else 1


def _end_within(grace_s: float, code: int) -> None:
    """End the process with `code` if it is still shutting down after grace_s."""

    def force() -> None:
        time.sleep(grace_s)
        line = (
            f"harpoon-bench: the shutdown after the command took over {grace_s:g} s "
            f"(a thread or exit hook that does not end); exiting with {code}\n"
        )
        try:  # straight to fd 2: sys.stderr's lock may be held by what hangs
            os.write(2, line.encode())
        except OSError:  # stderr gone: the exit matters, not the line
            pass
        os._exit(code)

    threading.Thread(target=force, name="harpoon-bench exit grace", daemon=True).start()


def main() -> None:
    """Run the harpoon-bench command line."""
    try:
        import bench.run
        from bench.cli import app
    except KeyboardInterrupt:
        sys.stderr.write("harpoon-bench: interrupted while starting; nothing was run\n")
        raise SystemExit(130) from None
    bench.run.HOLD_TO_EXIT = True
    code = 1  # an exception out of the command: Python's traceback and exit 1
    try:
        app()
        code = 0
    except SystemExit as ended:
        code = _exit_code(ended.code)
        raise
    except KeyboardInterrupt:  # one that slipped past the command's own handling
        code = 130
        raise
    finally:
        # The command is over, its exit code decided: the process only exits now, and a
        # Ctrl-C there (the interpreter's shutdown, a few hundred ms) would add a traceback
        # or turn the code into 130. After a run SIGTERM, SIGHUP and SIGQUIT are ignored
        # as well (bench.run.operator_signals); a shutdown that hangs ends after
        # EXIT_GRACE_S. This is the process's own entry point: not for in-process use,
        # which it would leave so.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:  # what the command printed is out before a forced exit could drop it
            sys.stdout.flush()
        except (OSError, ValueError):  # a closed pipe: Python's own exit says so
            pass
        _end_within(EXIT_GRACE_S, code)


if __name__ == "__main__":  # pragma: no cover
    main()
