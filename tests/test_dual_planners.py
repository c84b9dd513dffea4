"""Planners that use MPC inside the search, on toys with known answers: the MPC leaf value is
the LP's plan, the exploration means the same at any reward scale, and the rollout planner
probes where certainty equivalence never moves."""

import math

import numpy as np
import pytest
from scipy.optimize import linprog
from toy_problems import UnknownGainSign, double_integrator, drift_to_zero, gain_sign_episode

from planners.actions import mpc_mean_actions, propose, uniform_actions
from planners.base import GaussianBelief, LinearL1Model
from planners.leaf_values import (
    immediate_reward_value,
    leaf_value,
    mpc_plan_value,
    mpc_rollout_value_estimate,
)
from planners.mpc import L1MPC, MPCPlanner, MPCSettings
from planners.rollout import RolloutPlanner, RolloutSettings
from planners.tree_search import SearchSettings, TreeSearchPlanner

HORIZON = 8


def _value(plugin, model, mean, remaining=0):
    cov = np.eye(mean.size) * 1e-3
    return leaf_value(plugin, model, mean, cov, remaining, np.random.default_rng(0))


def _discounted_return(model, x0, inputs, discount):
    """The plan's discounted return under the L1 reward, the final state held forever."""
    a, b, _, wx, wu, _ = model.linearise(model.data, x0)
    x, total, weight = x0.copy(), 0.0, 1.0
    for u in inputs:
        total -= weight * (wx @ np.abs(x) + wu @ np.abs(u))
        x = a @ x + b @ u
        weight *= discount
    return total - weight * (wx @ np.abs(x)) / (1 - discount)


@pytest.mark.parametrize("start", [(1.0, 0.0), (-0.7, 0.9), (2.0, -1.5), (0.1, 0.05)])
def test_the_mpc_leaf_is_the_lp_plan_on_the_double_integrator(start):
    model, discount = double_integrator(), 0.9
    x0 = np.array(start)
    plugin = mpc_plan_value(model, 2, 1, HORIZON, discount)
    value = _value(plugin, model, x0)
    work = plugin.params[0]
    plan, states = work.inputs.copy(), work.states.copy()
    # The plan is the LP's optimum (HiGHS on the same LP) ...
    lp = L1MPC(MPCSettings(horizon=HORIZON)).lp_matrices(
        LinearL1Model(*model.linearise(model.data, x0))
    )
    highs = linprog(lp.c, A_eq=lp.a_eq, b_eq=lp.b_eq, bounds=lp.bounds, method="highs")
    _, _, _, wx, wu, _ = model.linearise(model.data, x0)
    cost = np.abs(states) @ wx + np.abs(plan) @ wu
    assert cost.sum() == pytest.approx(highs.fun, rel=1e-9, abs=1e-12)
    # ... and the leaf's value is that plan's discounted return, plus the tail.
    assert value == pytest.approx(_discounted_return(model, x0, plan, discount), rel=1e-12)
    assert plugin.params[-1].tolist() == [1, 0]  # one plan, no failure


def test_the_mpc_rollout_leaf_is_mpc_steps_then_the_plan_value():
    model, discount = double_integrator(), 0.9
    x0 = np.array([1.5, -0.5])
    plan_value = mpc_plan_value(model, 2, 1, HORIZON, discount)
    at_zero = mpc_rollout_value_estimate(model, 2, 1, HORIZON, 0, discount)
    assert _value(at_zero, model, x0) == pytest.approx(_value(plan_value, model, x0), rel=1e-14)
    # Two closed-loop steps on the deterministic model, then the plan value where they end.
    policy = mpc_mean_actions(2, 1, HORIZON)
    x, expected, weight = x0.copy(), 0.0, 1.0
    for _ in range(2):
        u = propose(policy, model, x, np.eye(2), np.random.default_rng(0))
        x, _, r = model.generate(model.data, x, np.eye(2), u, np.zeros(1))
        expected += weight * r
        weight *= discount
    expected += weight * _value(plan_value, model, x)
    two = mpc_rollout_value_estimate(model, 2, 1, HORIZON, 2, discount)
    assert _value(two, model, x0) == pytest.approx(expected, rel=1e-12)
    with pytest.raises(ValueError, match="depth"):
        mpc_rollout_value_estimate(model, 2, 1, HORIZON, -1, discount)


def _drift_search(settings, scale, seed):
    """One search on the drift toy with every reward times ``scale``: the input, the root's
    visit counts and the chosen index."""
    model = drift_to_zero(sigma=0.5, scale=scale)
    planner = TreeSearchPlanner(model, uniform_actions(), immediate_reward_value(model, 0.9),
                                settings)  # fmt: skip
    u, info = planner.act(GaussianBelief(np.array([2.0]), np.eye(1)), np.random.default_rng(seed))
    return u.tolist(), info["tree"].root_n.tolist(), info["tree"].chosen


@pytest.mark.parametrize("seed", range(3))
def test_relative_exploration_chooses_alike_at_any_reward_scale(seed):
    relative = SearchSettings(
        iterations=300, depth=5, exploration=0.5, discount=0.9, exploration_scale="q-range"
    )
    assert _drift_search(relative, 1.0, seed) == _drift_search(relative, 100.0, seed)
    # The absolute constant, at the same value, explores differently once rewards grow.
    absolute = SearchSettings(iterations=300, depth=5, exploration=0.5, discount=0.9)
    assert _drift_search(absolute, 1.0, seed)[1] != _drift_search(absolute, 100.0, seed)[1]


def _rollout_planner(problem, settings=None):
    base = mpc_mean_actions(1, 1, 5)
    tail = mpc_plan_value(problem.model, 1, 1, 5, 0.95)
    settings = settings or RolloutSettings(
        candidates=8, uniform=3, samples=8, horizon=5, discount=0.95
    )
    return RolloutPlanner(problem.model, base, tail, settings)


@pytest.mark.slow  # 20 s: 2 x 30 toy episodes, the rollout planner compiled
def test_the_rollout_planner_probes_where_certainty_equivalence_never_moves():
    """The unknown-gain-sign toy: CE-MPC (gain estimate 0) sees no effect of any input;
    rollouts through the belief MDP see that a push reveals the sign. 30 seeds."""
    problem = UnknownGainSign()
    planners = {"rollout": _rollout_planner(problem), "mpc": MPCPlanner(problem, MPCSettings(5))}
    totals = {
        k: np.array([gain_sign_episode(problem, p, s) for s in range(30)])
        for k, p in planners.items()
    }
    gap = totals["rollout"].mean() - totals["mpc"].mean()
    se = math.hypot(*(v.std(ddof=1) / math.sqrt(v.size) for v in totals.values()))
    assert gap > 2 * se, ({k: v.mean() for k, v in totals.items()}, se)


def test_rollout_decisions_are_reproducible_and_report_their_candidates():
    problem = UnknownGainSign()
    planner = _rollout_planner(problem)
    belief = problem.prior(2.0)
    u1, info1 = planner.act(belief, np.random.default_rng(5))
    u2, info2 = planner.act(belief, np.random.default_rng(5))
    assert u1.tolist() == u2.tolist()
    stats = info1["tree"]
    np.testing.assert_array_equal(stats.root_q, info2["tree"].root_q)
    assert stats.root_actions.shape == (8, 1) and stats.root_n.tolist() == [8] * 8
    assert stats.chosen == int(np.argmax(stats.root_q))
    np.testing.assert_array_equal(u1, stats.root_actions[stats.chosen])
    assert np.all(np.abs(stats.root_actions) <= 1.0)
    # The first candidate is the base policy's own input: CE-MPC's at the belief mean (0).
    assert stats.root_actions[0].tolist() == [0.0]


@pytest.mark.parametrize(
    "kwargs", [{"candidates": 0}, {"uniform": 8}, {"samples": 0}, {"horizon": 0},
               {"perturbation": -1.0}, {"perturbation": math.nan}, {"discount": 1.0}],
)  # fmt: skip
def test_rollout_settings_are_validated(kwargs):
    with pytest.raises(ValueError):
        RolloutSettings(**kwargs)


def test_the_search_can_return_the_most_visited_root_action():
    model = drift_to_zero(sigma=0.5)
    belief = GaussianBelief(np.array([2.0]), np.eye(1))
    chosen = {}
    for root_choice in ("q", "visits"):
        settings = SearchSettings(iterations=200, depth=4, exploration=1.0, discount=0.9,
                                  exploration_scale="q-range", root_choice=root_choice)  # fmt: skip
        planner = TreeSearchPlanner(model, uniform_actions(), immediate_reward_value(model, 0.9),
                                    settings)  # fmt: skip
        u, info = planner.act(belief, np.random.default_rng(4))
        stats = info["tree"]
        chosen[root_choice] = stats.chosen
        np.testing.assert_array_equal(u, stats.root_actions[stats.chosen])
    stats_n, stats_q = stats.root_n, stats.root_q  # the same tree both times (same seed)
    assert chosen["q"] == int(np.argmax(stats_q))
    most = np.flatnonzero(stats_n == stats_n.max())
    assert chosen["visits"] == most[np.argmax(stats_q[most])]
    with pytest.raises(ValueError, match="root_choice"):
        SearchSettings(root_choice="best")
