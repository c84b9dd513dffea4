"""Ctrl-C that is not lost on the way.

Python turns SIGINT into a KeyboardInterrupt wherever the program happens to be. When that
is a ctypes callback (llvmlite calls back into Python while numba compiles a kernel),
ctypes prints the exception and swallows it, and the command runs on as if no key had been
pressed. The command line's handler therefore also records the signal, and the program
raises a swallowed one again at its next safe point: when numba starts or ends compiling a
function, and at every step of an episode."""

from __future__ import annotations

import signal
import threading
from typing import Any

from numba.core import event

_received = False
_checkpoint: event.Listener | None = None


def _record_and_raise(signum: int, frame: Any) -> None:
    global _received
    _received = True
    raise KeyboardInterrupt


class _CompileCheckpoint(event.Listener):
    """Raises a swallowed Ctrl-C as numba starts or ends compiling each function."""

    def on_start(self, event: event.Event) -> None:
        raise_if_received()

    def on_end(self, event: event.Event) -> None:
        raise_if_received()


def install() -> None:
    """Record every SIGINT before raising it (the main thread's handler; elsewhere signals
    are not ours to handle), and check for a swallowed one around each numba compilation.
    Installing twice changes nothing."""
    global _checkpoint
    if threading.current_thread() is not threading.main_thread():
        return
    signal.signal(signal.SIGINT, _record_and_raise)
    if _checkpoint is None:
        _checkpoint = _CompileCheckpoint()
        event.register("numba:compile", _checkpoint)


def raise_if_received() -> None:
    """KeyboardInterrupt if a Ctrl-C has come since ``install`` (one a ctypes callback
    swallowed, or one already on its way)."""
    if _received:
        raise KeyboardInterrupt
