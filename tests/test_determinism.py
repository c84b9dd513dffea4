"""Results must not depend on what numba's compile cache holds: a caller compiled against
cached callees (object code, not inlined) must compute what it computes when everything is
compiled in one go. Compiler flags that let the optimiser reassociate or fuse floating-point
operations across inlined calls break this, and closed loops amplify the last bit."""

import os
import subprocess
import sys

import pytest

# Compiles (and caches) the leaf kernels of the model and the filter on their own.
LEAVES = """
import numpy as np
from dualctrl_sim import model
from dualctrl_sim.estimators import sigma_points
xi, u, out = np.ones(11), np.ones(3), np.empty(11)
model.f_trig_into(xi, u, 0.1, 1.0, 0.0, out)
model.f_zoh_trig_into(xi, u, 0.1, 1.0, 0.0, out)
model.f_authors_trig_into(xi, u, 0.1, 1.0, 0.0, out)
model.h_trig_into(xi, u, 1.0, 0.0, np.empty(model.N_OBS))
model.clip_parameters_into(xi, np.zeros(5), np.full(5, 3.0))
sigma_points.cholesky_lower_into(np.eye(11), np.empty((11, 11)))
"""
# An episode that steps the filter every step, printing its outcome to the last bit.
EPISODE = """
import numpy as np
from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import Scenario
s = Scenario(steps=15, truth="mujoco")
r = run_episode(s, build_policy("mpc", s))
print(repr(float(r.reward.sum())), r.belief_mean.tobytes().hex()[:64], r.belief_cov.sum().hex())
"""


def python(code, cache):
    env = os.environ | {"NUMBA_CACHE_DIR": str(cache)}
    p = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600
    )
    assert p.returncode == 0, p.stderr
    return p.stdout


@pytest.mark.slow  # 74 s: everything compiled twice, into two empty caches
def test_an_episode_does_not_depend_on_the_compile_cache(tmp_path):
    python(LEAVES, tmp_path / "leaves_first")
    against_cached_leaves = python(EPISODE, tmp_path / "leaves_first")
    all_at_once = python(EPISODE, tmp_path / "empty")
    again_from_cache = python(EPISODE, tmp_path / "empty")
    assert against_cached_leaves == all_at_once == again_from_cache
