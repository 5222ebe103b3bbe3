"""Stopping on SIGTERM as on Ctrl-C.

SIGTERM is what ``ray job stop``, a pod's deletion and a batch system's preemption send. The `factory` command
(:func:`install`, from its entry point) handles it as it handles Ctrl-C: the handler records the signal and calls
whatever handles SIGINT at that moment (the driver loop's deferred interrupt, else Python's KeyboardInterrupt), so
every path that stops cleanly on Ctrl-C (the ledger saved, shards in flight back to planned, locks released,
partial folders removed, loader workers reaped) stops the same way. The command then exits 143 (128 + SIGTERM)
instead of 130, and says which signal stopped it.

``ray.init`` installs its own SIGTERM handler (``sys.exit(15)`` wherever the main thread is, which leaves Ray's
C++ core to crash on the way out); :func:`keep_after` puts ours back after it.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType

from factory.core.errors import EXIT_INTERRUPTED

EXIT_TERMINATED = 128 + signal.SIGTERM
_state = {"installed": False, "terminated": False}


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    _state["terminated"] = True
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler):
        handler(signal.SIGINT, frame)  # the deferred interrupt of a driver loop, or default_int_handler
    else:  # SIGINT ignored or default (a background job of a shell): stop here all the same
        raise KeyboardInterrupt


def install() -> None:
    """Handle SIGTERM as Ctrl-C in this process (the main thread only can; elsewhere nothing changes)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)
        _state["installed"] = True


def keep_after() -> None:
    """Put the handler back after a library replaced it (``ray.init``), where :func:`install` had set it."""
    if _state["installed"] and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)


def stopped_by() -> str:
    """What stopped the command, as messages say it: 'SIGTERM' or 'Ctrl-C'."""
    return "SIGTERM" if _state["terminated"] else "Ctrl-C"


def stop_exit_code() -> int:
    """The exit code of a command that stopped on a signal: 143 for SIGTERM, 130 for Ctrl-C."""
    return EXIT_TERMINATED if _state["terminated"] else EXIT_INTERRUPTED
