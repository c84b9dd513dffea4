"""Saying on stderr that numba is compiling, while it compiles, so that a first run (an
empty cache: a new install, or code changed since the cache was filled) is not a silent
wait of a minute or more.

A listener on numba's ``numba:compile`` event hears every compilation that the disk cache
could not answer (a cache hit raises no event), so the notice appears exactly when a command
compiles: once per process, a line saying what happens and how long it takes, then the name
of each kernel as its compilation starts (a kernel that compiles the kernels it calls is
one), and every few seconds that a long one is still compiling. Every kernel is cached, the
tree search's included (``planners.specialise``), so a warm cache compiles nothing and the
notice never appears.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable

from numba.core import event
from tqdm import tqdm

# Measured from an empty cache on 2 cores (README, "first run"): the filter, the model and
# the MPC's simplex take about a minute; a tree planner's search 10-20 s more.
HEARTBEAT_S = 5.0  # the longest the notices are silent while one kernel compiles
FIRST_NOTICE = (
    "numba is compiling the kernels this command needs (a first run from an empty cache "
    "takes about 1-2 minutes on 2 cores; the kernels are cached for later runs, and "
    "`dualctrl compile` fills the cache for every planner at once)"
)


def say_on_stderr(message: str) -> None:
    """Write ``message`` on stderr as a line of its own, above any progress bar."""
    tqdm.write(message, file=sys.stderr)


class CompileNotice(event.Listener):
    """Hands ``say`` the first notice at the first compilation, then one line per kernel
    that starts compiling (``prefix`` before each, e.g. which worker compiles), and, while
    one kernel compiles for long, a line every ``heartbeat_s`` that it still does (from a
    thread of its own: a progress bar in the compiling process is frozen meanwhile)."""

    def __init__(
        self, say: Callable[[str], None], prefix: str = "", heartbeat_s: float = HEARTBEAT_S
    ) -> None:
        self._say = say
        self._prefix = prefix
        self._heartbeat_s = heartbeat_s
        self._depth = 0
        self._kernels = 0
        self._started = 0.0
        self._current: tuple[str, float] | None = None  # the kernel compiling, since when
        self._changed = threading.Event()
        self._watcher: threading.Thread | None = None

    def on_start(self, event: event.Event) -> None:
        """A compilation starts: name it, unless a kernel being compiled asked for it."""
        if self._depth == 0:
            if self._kernels == 0:
                self._say(self._prefix + FIRST_NOTICE)
                self._started = time.perf_counter()
                self._watcher = threading.Thread(target=self._watch, daemon=True)
                self._watcher.start()
            self._kernels += 1
            elapsed = time.perf_counter() - self._started
            self._current = (_name(event), time.perf_counter())
            self._changed.set()
            self._say(
                f"{self._prefix}compiling kernel {self._kernels}: {self._current[0]} "
                f"({elapsed:.0f} s so far)"
            )
        self._depth += 1

    def on_end(self, event: event.Event) -> None:
        """A compilation ends."""
        self._depth -= 1
        if self._depth == 0:
            self._current = None

    def _watch(self) -> None:
        """Say, every ``heartbeat_s`` while the same kernel compiles, that it still does."""
        while True:
            self._changed.clear()
            if self._changed.wait(self._heartbeat_s):
                continue  # another kernel started: its own line was said
            current = self._current
            if current is not None:
                name, since = current
                self._say(
                    f"{self._prefix}still compiling {name} "
                    f"({time.perf_counter() - since:.0f} s on it)"
                )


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
