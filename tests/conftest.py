"""Test configuration.

The package is imported first, so that numba caches every kernel, the generic planners'
included, in the source's own cache folder (``dualctrl_sim.compile_cache``). When the
suite runs on several workers and that cache is cold, it is warmed once, in the
controlling process, before any worker starts (``dualctrl_sim.bench_compile.warm``): the
workers and the commands the tests start then load the kernels instead of each compiling
them. ``DUALCTRL_WARM_CACHE=0`` skips the warming.
"""

import os
import sys
import time

import dualctrl_sim  # noqa: F401
from dualctrl_sim.bench_compile import warm
from dualctrl_sim.compile_cache import warmed_marker


def pytest_sessionstart(session):
    config = session.config
    workers = getattr(config.option, "numprocesses", None) or 0
    if hasattr(config, "workerinput") or not isinstance(workers, int) or workers < 2:
        return
    marker = warmed_marker()
    if marker is None or marker.exists() or os.environ.get("DUALCTRL_WARM_CACHE") == "0":
        return
    start = time.perf_counter()
    print("\nwarming the compile cache once for this source ...", file=sys.stderr, flush=True)
    warm(min(workers, 2))
    print(f"warmed in {time.perf_counter() - start:.1f} s", file=sys.stderr, flush=True)
