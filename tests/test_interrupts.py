"""A Ctrl-C swallowed on its way (ctypes ignores exceptions raised in its callbacks, which
llvmlite makes while numba compiles) is raised again at the next safe point."""

import contextlib
import os
import signal

import numpy as np
import pytest
from numba import njit

from dualctrl_sim import interrupts


@pytest.fixture
def installed():
    previous = signal.getsignal(signal.SIGINT)
    interrupts.install()
    yield
    signal.signal(signal.SIGINT, previous)
    interrupts._received = False


def test_a_swallowed_ctrl_c_stops_the_next_compilation(installed):
    with contextlib.suppress(KeyboardInterrupt):  # swallowed, as a ctypes callback would
        os.kill(os.getpid(), signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        interrupts.raise_if_received()

    @njit
    def fresh(x):
        return x + 1.0

    with pytest.raises(KeyboardInterrupt):
        fresh(np.float64(1.0))  # its compilation starts: the checkpoint raises


def test_without_a_ctrl_c_nothing_is_raised(installed):
    interrupts.install()  # twice: the same handler and one checkpoint
    interrupts.raise_if_received()

    @njit
    def fresh(x):
        return x * 2.0

    assert fresh(np.float64(2.0)) == 4.0
