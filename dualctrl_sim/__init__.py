"""The box-pushing problem, its worlds and the benchmark harness.

Importing the package first points numba's cache at this source's own folder
(:mod:`dualctrl_sim.compile_cache`), before any kernel is defined.

Importing the package registers its Gymnasium environment, ``dualctrl/BoxPush-v0``
(``dualctrl_sim.env``; the module itself is imported only when an env is made), so
``gymnasium.make("dualctrl_sim:dualctrl/BoxPush-v0")`` needs no import of its own: Gymnasium 1.x
has no plugin entry points, and imports the module named before the colon instead.
"""

import gymnasium

from dualctrl_sim.compile_cache import configure

configure()

gymnasium.register(id="dualctrl/BoxPush-v0", entry_point="dualctrl_sim.env:make_env")
