"""Test configuration: the package first, so that numba caches every kernel, the generic
planners' included, in the source's own cache folder (``dualctrl_sim.compile_cache``)."""

import dualctrl_sim  # noqa: F401
