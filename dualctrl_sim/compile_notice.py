"""Saying on stderr that numba is compiling, while it compiles, so that a first run (an
empty cache: a new install, or code changed since the cache was filled) is not a silent
wait of a minute or more.

A listener on numba's ``numba:compile`` event hears every compilation that the disk cache
could not answer (a cache hit raises no event), so the notice appears exactly when a command
compiles: once per process, a line saying what happens and how long it takes, then the name
of each kernel as its compilation starts (a kernel that compiles the kernels it calls is
one). The tree search is built from first-class functions that numba cannot cache, so its
kernels compile in every process.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from numba.core import event
from tqdm import tqdm

# Measured from an empty cache on 2 cores (README, "first run"): the filter, the model and
# the MPC's simplex take about a minute; a tree planner's search 10-20 s more.
FIRST_NOTICE = (
    "numba is compiling the kernels this command needs (a first run from an empty cache "
    "takes about 1-2 minutes on 2 cores; the kernels are cached for later runs, except the "
    "tree search's, which compile in every process in 10-20 s)"
)


def say_on_stderr(message: str) -> None:
    """Write ``message`` on stderr as a line of its own, above any progress bar."""
    tqdm.write(message, file=sys.stderr)


class CompileNotice(event.Listener):
    """Hands ``say`` the first notice at the first compilation, then one line per kernel
    that starts compiling (``prefix`` before each, e.g. which worker compiles)."""

    def __init__(self, say: Callable[[str], None], prefix: str = "") -> None:
        self._say = say
        self._prefix = prefix
        self._depth = 0
        self._kernels = 0
        self._started = 0.0

    def on_start(self, event: event.Event) -> None:
        """A compilation starts: name it, unless a kernel being compiled asked for it."""
        if self._depth == 0:
            if self._kernels == 0:
                self._say(self._prefix + FIRST_NOTICE)
                self._started = time.perf_counter()
            self._kernels += 1
            elapsed = time.perf_counter() - self._started
            self._say(
                f"{self._prefix}compiling kernel {self._kernels}: {_name(event)} "
                f"({elapsed:.0f} s so far)"
            )
        self._depth += 1

    def on_end(self, event: event.Event) -> None:
        """A compilation ends."""
        self._depth -= 1


def _name(ev: event.Event) -> str:
    """The compiled function's qualified name."""
    dispatcher = ev.data.get("dispatcher") if isinstance(ev.data, dict) else None
    function = getattr(dispatcher, "py_func", None)
    return getattr(function, "__qualname__", None) or "a numba function"


_installed: list[CompileNotice] = []


def install(say: Callable[[str], None] = say_on_stderr, prefix: str = "") -> None:
    """Announce this process's compilations through ``say`` from now on (once per process:
    a second call changes nothing)."""
    if _installed:
        return
    notice = CompileNotice(say, prefix)
    event.register("numba:compile", notice)
    _installed.append(notice)
