"""The explicit dual MPC (planners.dual_mpc): on the unknown-gain-sign toy it probes where
certainty equivalence never moves; its decisions are noise-free scores, reproducible from
the seed; on the push it runs as a named planner."""

import math

import numpy as np
import pytest
from toy_problems import UnknownGainSign, gain_sign_episode

from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import Scenario
from planners.actions import mpc_mean_actions
from planners.dual_mpc import DualMPCPlanner, DualMPCSettings
from planners.leaf_values import mpc_plan_value
from planners.mpc import MPCPlanner, MPCSettings

SEEDS = range(100, 130)  # dual MPC's defaults were not chosen on any of them


def _dual(problem, **settings):
    base = mpc_mean_actions(1, 1, 5)
    value = mpc_plan_value(problem.model, 1, 1, 5, 0.95)
    defaults = {"candidates": 8, "uniform": 3, "discount": 0.95, "rollout_depth": 3}
    return DualMPCPlanner(problem.model, base, value, DualMPCSettings(**(defaults | settings)))


def test_dual_mpc_probes_where_certainty_equivalence_never_moves():
    problem = UnknownGainSign()
    planners = {"dual": _dual(problem), "mpc": MPCPlanner(problem, MPCSettings(5))}
    totals = {k: np.array([gain_sign_episode(problem, p, s) for s in SEEDS])
              for k, p in planners.items()}  # fmt: skip
    gap = totals["dual"] - totals["mpc"]  # paired by seed
    assert gap.mean() > 2 * gap.std(ddof=1) / math.sqrt(gap.size), totals
    assert np.median(gap) > 0


def test_the_information_term_is_what_makes_it_probe():
    problem = UnknownGainSign()
    belief = problem.prior(2.0)
    u, info = _dual(problem).act(belief, np.random.default_rng(3))
    assert abs(u[0]) > 0.1  # a push: it reveals the gain's sign
    assert info["info_penalty"] < info["ce_info_penalty"]
    # Without the information term no candidate is worth more than standing still at
    # theta_hat = 0, so the first of the equals, CE-MPC's own zero input, is kept.
    u0, info0 = _dual(problem, weight=0.0).act(belief, np.random.default_rng(3))
    assert u0.tolist() == [0.0] and info0["tree"].chosen == 0


def test_dual_mpc_decisions_are_reproducible_and_report_their_candidates():
    problem = UnknownGainSign()
    planner = _dual(problem)
    belief = problem.prior(2.0)
    u1, info1 = planner.act(belief, np.random.default_rng(5))
    u2, info2 = planner.act(belief, np.random.default_rng(5))
    assert u1.tolist() == u2.tolist()
    stats = info1["tree"]
    np.testing.assert_array_equal(stats.root_q, info2["tree"].root_q)
    assert stats.root_actions.shape == (8, 1) and stats.chosen == int(np.argmax(stats.root_q))
    assert stats.root_actions[0].tolist() == [0.0]  # CE-MPC's own input comes first
    assert np.all(np.abs(stats.root_actions) <= 1.0)


@pytest.mark.parametrize(
    "kwargs", [{"candidates": 0}, {"uniform": 16}, {"perturbation": -1.0},
               {"weight": math.nan}, {"weight": -1.0}, {"discount": 1.0},
               {"rollout_depth": -1}],
)  # fmt: skip
def test_dual_mpc_settings_are_validated(kwargs):
    with pytest.raises(ValueError):
        DualMPCSettings(**kwargs)


def test_dual_mpc_runs_on_the_push_and_counts_its_plans():
    scenario = Scenario(steps=3, dual_candidates=6, dual_uniform=2)
    result = run_episode(scenario, build_policy("dual-mpc", scenario))
    assert np.all(np.isfinite(result.action)) and np.all(np.abs(result.action) <= 5.0)
    # 6 candidates and 23 shifted means (1 + 2 x 11 components) valued a decision; CE-MPC
    # planned its own input and each candidate's closed-loop steps.
    assert result.planner_info[0]["value_plans"] == 6 + 1 + 2 * 11
    assert result.planner_info[0]["mpc_steps"] == 1 + 6 * scenario.dual_rollout_depth
