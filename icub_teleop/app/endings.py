"""How a run ends: the stop signals and the command's exit codes.

SIGINT, SIGTERM and SIGHUP each stop a run cleanly: the run loop catches
the exception the signal raises in the main thread (KeyboardInterrupt for
SIGINT, `Stopped` for the others), writes what was logged and its summary
(`completed: false`, `reason: "interrupted (SIGTERM)"`, `signal`), and the
command exits with 128 + the signal's number. While the run folder is
written (`signals_held`) the three signals are only recorded, so that a
second Ctrl-C cannot cut a file in half.

A non-interactive shell starts its background jobs with SIGINT ignored;
`restore_sigint` (called when the program starts) gives SIGINT back its
default handling, so that `kill -INT` stops such a job too.

Exit codes of `icub-teleop` (the README's CLI section lists them):
  0    the run completed (whether or not the robot fell, unless --fail-on-fall)
  1    the run stopped early on its own (a system raised, the controller
       held its command too long: summary.json says why)
  2    bad input or usage (one line on stderr; nothing was run)
  3    the robot fell, with --fail-on-fall
  129  SIGHUP, 130 SIGINT, 143 SIGTERM (128 + the signal's number)
"""

import signal
import threading
from contextlib import contextmanager
from typing import Optional

__all__ = ["EXIT_COMPLETED", "EXIT_FAILED", "EXIT_FELL", "EXIT_USAGE", "STOP_SIGNALS",
           "Stopped", "exit_code_for_signal", "install_stop_handlers", "restore_handlers",
           "restore_sigint",
           "signal_name", "signals_held"]

EXIT_COMPLETED = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_FELL = 3
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Stopped(BaseException):
    """A stop signal (SIGTERM, SIGHUP) received by the main thread. A
    BaseException, like KeyboardInterrupt, so that no `except Exception`
    in a system swallows it."""

    def __init__(self, signum: int):
        super().__init__(signal_name(signum))
        self.signum = signum


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def exit_code_for_signal(signum: int) -> int:
    return 128 + int(signum)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def restore_sigint() -> None:
    """SIGINT raises KeyboardInterrupt again, even in a background job that
    its shell started with SIGINT ignored."""
    if _in_main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _raise_stopped(signum, frame):
    raise Stopped(signum)


def install_stop_handlers() -> dict:
    """SIGTERM and SIGHUP raise `Stopped` in the main thread (SIGINT keeps
    raising KeyboardInterrupt). Returns the previous handlers (for
    `restore_handlers`). Only from the main thread (signals are delivered
    there); elsewhere a no-op."""
    if not _in_main_thread():
        return {}
    previous = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        previous[sig] = signal.getsignal(sig)
        signal.signal(sig, _raise_stopped)
    return previous


def restore_handlers(previous: dict) -> None:
    """The handlers install_stop_handlers replaced."""
    for sig, handler in previous.items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


@contextmanager
def signals_held(received: Optional[list] = None):
    """Within the block SIGINT, SIGTERM and SIGHUP are recorded in
    `received` (their numbers), not acted on; the previous handlers are
    restored after it. Outside the main thread a plain block."""
    if not _in_main_thread():
        yield received
        return
    received = [] if received is None else received
    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}

    def hold(signum, frame):
        received.append(signum)

    try:
        for sig in STOP_SIGNALS:
            signal.signal(sig, hold)
        yield received
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
