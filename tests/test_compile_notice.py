"""While numba compiles, the user is told: once per process a notice of what happens and
how long it takes, then each kernel's name as it starts compiling; a kernel the disk cache
answers raises no notice."""

import subprocess
import sys
import textwrap
import time

from numba import njit
from numba.core import event

from dualctrl_sim.compile_notice import FIRST_NOTICE, CompileNotice

KERNELS = textwrap.dedent("""
    from numba import njit

    @njit(cache=True)
    def inner(x):
        return x + 1.0

    @njit(cache=True)
    def outer(x):
        return inner(x) * 2.0
""")
CALL = (
    "from dualctrl_sim import compile_notice; compile_notice.install(); "
    "import kernels; kernels.outer(1.0)"
)


def test_the_first_compilation_is_announced_then_each_kernel_by_name():
    @njit
    def doubled(x):
        return 2.0 * x

    said = []
    notice = CompileNotice(said.append, prefix="worker 1: ")
    with event.install_listener("numba:compile", notice):
        doubled(3.0)
        doubled(4.0)  # compiled already: no notice
        doubled(1)  # a new signature compiles again
    assert said[0] == "worker 1: " + FIRST_NOTICE
    assert said[1].startswith("worker 1: compiling kernel 1: ")
    assert "doubled" in said[1] and said[2].startswith("worker 1: compiling kernel 2: ")
    assert len(said) == 3


def test_a_long_compilation_is_said_to_go_on():
    @njit
    def tripled(x):
        return 3.0 * x

    said = []
    notice = CompileNotice(said.append, heartbeat_s=0.001)
    with event.install_listener("numba:compile", notice):
        tripled(1.0)
        time.sleep(0.05)  # nothing compiles now: the heartbeat is silent
    assert any(line.startswith("still compiling ") and "tripled" in line for line in said)
    count = len(said)
    time.sleep(0.05)
    assert len(said) == count


def test_a_cold_cache_is_announced_and_a_warm_one_is_silent(tmp_path):
    (tmp_path / "kernels.py").write_text(KERNELS)
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(tmp_path)}

    def run():
        p = subprocess.run(
            [sys.executable, "-c", CALL], capture_output=True, text=True, env=env, timeout=120
        )
        assert p.returncode == 0, p.stderr
        return p.stderr.splitlines()

    cold = run()
    assert cold[0] == FIRST_NOTICE
    # outer compiles inner on its way: one kernel, named once
    assert [line for line in cold if line.startswith("compiling kernel")] == [
        "compiling kernel 1: outer (0 s so far)"
    ]
    assert run() == []  # loaded from the cache: nothing said
