"""Searches written out for their kernels (planners.specialise): cached across processes,
computing what a fresh compile computes, and refusing what cannot be written out."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from toy_problems import drift_to_zero, finite_actions

from planners.actions import mixed_actions, uniform_actions
from planners.base import GaussianBelief, Plugin
from planners.leaf_values import immediate_reward_value, rollout_value_estimate
from planners.specialise import generated_dir, specialise, template
from planners.tree_search import SearchSettings, TreeSearchPlanner, iterate

TESTS = Path(__file__).parent

# One MCTS decision on the toy problem, and how many functions numba compiled for it.
CHILD = """
import json, sys
import numpy as np
from numba.core import event
sys.path.insert(0, sys.argv[1])
from toy_problems import drift_to_zero
from planners.actions import uniform_actions
from planners.base import GaussianBelief
from planners.leaf_values import rollout_value_estimate
from planners.tree_search import SearchSettings, TreeSearchPlanner
model = drift_to_zero()
settings = SearchSettings(iterations=300, depth=4)
planner = TreeSearchPlanner(model, uniform_actions(),
                            rollout_value_estimate(model, uniform_actions(), 0.9), settings)
start = GaussianBelief(np.array([3.0]), np.array([[0.01]]))
with event.install_recorder("numba:compile") as rec:
    u, info = planner.act(start, np.random.default_rng(5))
compiled = sum(1 for _, ev in rec.buffer if ev.is_start)
print(json.dumps({"u": u.tolist(), "q": info["tree"].root_q.tolist(), "compiled": compiled}))
"""


def _decide_in_a_new_process(cache: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    done = subprocess.run([sys.executable, "-c", CHILD, str(TESTS)], capture_output=True,
                          text=True, env=env, timeout=600, check=True)  # fmt: skip
    return json.loads(done.stdout.splitlines()[-1])


def test_a_second_process_loads_the_search_and_decides_alike(tmp_path):
    cold = _decide_in_a_new_process(tmp_path)
    warm = _decide_in_a_new_process(tmp_path)
    assert cold["compiled"] > 0
    assert warm["compiled"] == 0  # nothing compiled: the whole search came from the cache
    assert warm["u"] == cold["u"] and warm["q"] == cold["q"]
    written = list((tmp_path / "specialised").glob("*.py"))
    assert len(written) == 1 and "rollout_value" in written[0].read_text()


def _planner(actions):
    model = drift_to_zero()
    value = immediate_reward_value(model, 0.9)
    return TreeSearchPlanner(model, actions, value, SearchSettings(iterations=200, depth=3))


def test_each_combination_of_plugins_is_a_module_of_its_own():
    model = drift_to_zero()
    value = immediate_reward_value(model, 0.9)
    one = specialise(iterate, {"next_action": uniform_actions(), "estimate_value": value}, model)
    again = specialise(iterate, {"next_action": uniform_actions(), "estimate_value": value}, model)
    mixed = mixed_actions(uniform_actions(), finite_actions([-1.0, 1.0]), 0.5)
    other = specialise(iterate, {"next_action": mixed, "estimate_value": value}, model)
    assert one is again and one is not other
    text = Path(other.py_func.__code__.co_filename).read_text()
    assert "finite_action" in text and "mixed_action" in text
    assert Path(other.py_func.__code__.co_filename).parent == generated_dir()


def test_the_same_template_twice_gets_its_own_parts():
    inner = mixed_actions(finite_actions([-1.0]), finite_actions([1.0]), 1.0)  # always +1
    outer = mixed_actions(inner, finite_actions([0.5]), 0.0)  # always the inner one
    u, _ = _planner(outer).act(GaussianBelief(np.array([3.0]), np.eye(1)), np.random.default_rng(1))
    assert u.tolist() == [1.0]


def test_a_rollout_leaf_value_is_written_with_its_policy():
    model = drift_to_zero(sigma=0.0)
    value = rollout_value_estimate(model, finite_actions([-1.0]), 0.9)
    planner = TreeSearchPlanner(model, finite_actions([-1.0, 1.0]), value,
                                SearchSettings(iterations=100, depth=2))  # fmt: skip
    u, _ = planner.act(GaussianBelief(np.array([3.0]), np.eye(1) * 1e-6), np.random.default_rng(0))
    assert u.tolist() == [-1.0]


@template
def _two_parts(params, model, mean, cov, rng, *, first, second):
    return first(params, model, mean, cov, rng) + second(params, model, mean, cov, rng)


def test_wrong_parts_and_kernels_are_refused():
    model = drift_to_zero()
    value = immediate_reward_value(model, 0.9)
    with pytest.raises(TypeError, match="takes the parts"):
        _planner(Plugin(_two_parts, (), (("first", uniform_actions()),))).act(
            GaussianBelief(np.array([3.0]), np.eye(1)), np.random.default_rng(0)
        )
    with pytest.raises(TypeError, match="no parts"):
        TreeSearchPlanner(model, Plugin(uniform_actions().kernel, (), (("x", value),)), value)
    with pytest.raises(TypeError, match="numba-compiled"):
        TreeSearchPlanner(model, Plugin(lambda *a: None, ()), value)
