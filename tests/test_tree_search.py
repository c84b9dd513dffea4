"""MCTS-DPW and QMDP tree search on toy belief MDPs with known answers."""

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from toy_problems import UnknownGainSign, drift_to_zero, finite_actions, gain_sign_episode

from planners.actions import (
    diagonal_actions,
    mixed_actions,
    mpc_actions,
    propose,
    psd_cholesky,
    uniform_actions,
)
from planners.base import GaussianBelief, Planner, Plugin
from planners.leaf_values import immediate_reward_value, leaf_value, rollout_value_estimate
from planners.mcts import mcts_settings
from planners.mpc import MPCPlanner, MPCSettings
from planners.qmdp import qmdp_settings
from planners.tree_search import (
    PAPER_K_ACTION,
    PAPER_K_STATE,
    SearchSettings,
    TreeSearch,
    TreeSearchPlanner,
    widening_constant,
)

PLANNERS = {"mcts": mcts_settings, "qmdp": qmdp_settings}
START = GaussianBelief(np.array([3.0]), np.array([[0.01]]))


def toy_planner(kind, model, settings, actions=None):
    actions = actions or uniform_actions()
    value = immediate_reward_value(model, settings.discount)
    return TreeSearchPlanner(model, actions, value, PLANNERS[kind](settings))


def call(plugin, *args):
    """Call a plug-in from Python, as the search calls it (a proposal with four
    arguments, a leaf value with five)."""
    if len(args) == 4:
        return propose(plugin, *args)
    return leaf_value(plugin, *args)


def widening_counts(k: float, alpha: float, visits: int, first_always: bool = False) -> int:
    """Children after ``visits`` visits when a child is added at each visit where
    ``children <= k N^alpha`` (N the visits so far), or where there is none yet."""
    children = 0
    for n in range(visits):
        if children <= k * n**alpha or (first_always and children == 0):
            children += 1
    return children


@pytest.mark.parametrize("kind", PLANNERS)
def test_chooses_the_known_best_first_action(kind):
    settings = SearchSettings(iterations=400, depth=6, exploration=3.0, discount=0.9)
    planner = toy_planner(kind, drift_to_zero(), settings, finite_actions([-1, 0, 1]))
    u, info = planner.act(START, np.random.default_rng(0))
    np.testing.assert_array_equal(u, [-1.0])
    stats = info["tree"]
    assert sorted(stats.root_actions[:, 0]) == [-1.0, 0.0, 1.0]  # repeats were skipped
    assert stats.iterations == 400


@pytest.mark.parametrize("kind", PLANNERS)
@pytest.mark.parametrize(
    "k_action, alpha_action, k_state, alpha_state",
    [(PAPER_K_ACTION, 1 / 30, PAPER_K_STATE, 1 / 30), (1.5, 0.5, 1.0, 0.4), (3.0, 0.25, 2.0, 0.0)],
)
def test_children_follow_the_widening_law_exactly(
    kind, k_action, alpha_action, k_state, alpha_state
):
    settings = SearchSettings(
        iterations=600, depth=5, exploration=2.0, discount=0.95, k_action=k_action,
        alpha_action=alpha_action, k_state=k_state, alpha_state=alpha_state,
    )  # fmt: skip
    planner = toy_planner(kind, drift_to_zero(), settings)
    planner.export_tree = True
    _, info = planner.act(START, np.random.default_rng(1))
    tree = info["tree"].tree
    children = np.bincount(tree.parent[tree.parent >= 0], minlength=len(tree.n))
    checked_actions = 0
    for i in range(len(tree.n)):
        if not tree.is_action[i]:
            assert children[i] == widening_counts(k_action, alpha_action, tree.n[i])
        elif kind == "mcts" or tree.depth[i] == 1:
            expected = widening_counts(k_state, alpha_state, tree.n[i], first_always=True)
            assert children[i] == expected
            checked_actions += 1
        else:  # QMDP below the root: deterministic, one successor per action
            assert children[i] == 1
    assert checked_actions > 10
    assert children[0] > 5  # the root did widen


@pytest.mark.parametrize("kind", PLANNERS)
def test_root_action_is_the_one_of_highest_q(kind):
    differs_from_most_visited = 0
    for seed in range(6):
        settings = SearchSettings(iterations=200, depth=4, exploration=8.0, discount=0.9)
        planner = toy_planner(kind, drift_to_zero(sigma=1.0), settings)
        u, info = planner.act(START, np.random.default_rng(seed))
        stats = info["tree"]
        assert stats.chosen == int(np.argmax(stats.root_q))
        np.testing.assert_array_equal(u, stats.root_actions[stats.chosen])
        differs_from_most_visited += stats.chosen != int(np.argmax(stats.root_n))
    assert differs_from_most_visited > 0  # max-Q is a real choice, not max-N in disguise


@pytest.mark.parametrize("kind", PLANNERS)
def test_same_seed_same_action_and_tree(kind):
    settings = SearchSettings(iterations=300, depth=6, exploration=3.0, discount=0.95)
    runs = []
    for _ in range(2):
        planner = toy_planner(kind, UnknownGainSign().model, settings)
        planner.export_tree = True
        runs.append(planner.act(UnknownGainSign().prior(2.0), np.random.default_rng(7)))
    (u1, i1), (u2, i2) = runs
    np.testing.assert_array_equal(u1, u2)
    s1, s2 = i1["tree"], i2["tree"]
    for field in ("iterations", "belief_nodes", "action_nodes", "max_depth", "chosen"):
        assert getattr(s1, field) == getattr(s2, field)
    for field in ("root_actions", "root_n", "root_q"):
        np.testing.assert_array_equal(getattr(s1, field), getattr(s2, field))
    for field in ("parent", "depth", "n", "q", "action", "belief_mean"):
        np.testing.assert_array_equal(getattr(s1.tree, field), getattr(s2.tree, field))


def test_tree_statistics_describe_the_search():
    settings = SearchSettings(iterations=500, depth=3, exploration=3.0, discount=0.95)
    planner = toy_planner("mcts", drift_to_zero(), settings)
    assert isinstance(planner, Planner)
    _, info = planner.act(START, np.random.default_rng(2))
    stats = info["tree"]
    assert stats.tree is None  # only on request
    assert stats.iterations == 500
    assert 1 <= stats.max_depth <= 3
    assert stats.root_n.sum() == 500  # every iteration passes through one root action
    assert stats.belief_nodes > 1 and stats.action_nodes >= stats.root_actions.shape[0]
    assert stats.search_time_s > 0 and info["search_time_ms"] == 1e3 * stats.search_time_s
    planner.export_tree = True
    _, info = planner.act(START, np.random.default_rng(2))
    tree = info["tree"].tree
    assert len(tree.n) == stats.belief_nodes + stats.action_nodes
    assert tree.parent[0] == -1 and tree.n[0] == 500
    assert np.all(np.isnan(tree.q[~tree.is_action])) and np.all(np.isfinite(tree.q[tree.is_action]))
    assert tree.depth.max() == 2 * stats.max_depth


def test_qmdp_is_a_belief_update_only_below_the_root():
    settings = SearchSettings(iterations=400, depth=6, exploration=3.0, discount=0.95)
    planner = toy_planner("qmdp", UnknownGainSign().model, settings)
    planner.export_tree = True
    _, info = planner.act(UnknownGainSign().prior(2.0), np.random.default_rng(3))
    tree = info["tree"].tree
    beliefs = np.flatnonzero(~tree.is_action)
    first = beliefs[tree.depth[beliefs] == 2]
    deeper = beliefs[tree.depth[beliefs] > 2]
    assert len(first) > 5 and len(deeper) > 5
    # Below the first step the gain estimate never changes: the mean is taken as the truth.
    for i in deeper:
        ancestor = i
        while tree.depth[ancestor] > 2:
            ancestor = tree.parent[tree.parent[ancestor]]
        assert tree.belief_mean[i, 1] == tree.belief_mean[ancestor, 1]


def test_time_budget_stops_the_search_early():
    settings = SearchSettings(iterations=10**7, depth=6, time_budget_ms=30.0)
    planner = toy_planner("mcts", drift_to_zero(), settings)
    _, info = planner.act(START, np.random.default_rng(0))
    assert 1 <= info["tree"].iterations < 10**7
    assert info["tree"].search_time_s < 1.0


def test_terminal_root_gives_the_zero_input():
    planner = toy_planner("mcts", drift_to_zero(terminal=True), SearchSettings(iterations=20))
    u, info = planner.act(START, np.random.default_rng(0))
    np.testing.assert_array_equal(u, [0.0])
    assert info["fallback"] and info["tree"].root_actions.shape == (0, 1)


def test_information_gathering_beats_certainty_equivalence():
    """The paper's central claim on a case small enough to test: with the gain's sign
    unknown, planning over beliefs probes and then steers, while certainty-equivalent MPC
    (gain estimate 0) never moves. 30 seeds; differences in standard errors."""
    problem = UnknownGainSign()
    settings = SearchSettings(
        iterations=300, depth=6, exploration=2.0, discount=0.95, k_action=4.0,
        alpha_action=0.3, k_state=2.0, alpha_state=0.3,
    )  # fmt: skip
    planners = {
        "mcts": toy_planner("mcts", problem.model, settings),
        "qmdp": toy_planner("qmdp", problem.model, settings),
        "mpc": MPCPlanner(problem, MPCSettings(horizon=6)),
    }
    totals = {
        k: np.array([gain_sign_episode(problem, p, s) for s in range(30)])
        for k, p in planners.items()
    }
    mean = {k: v.mean() for k, v in totals.items()}
    se = {k: v.std(ddof=1) / math.sqrt(v.size) for k, v in totals.items()}
    for kind in ("mcts", "qmdp"):
        gap = mean[kind] - mean["mpc"]
        assert gap > 2 * math.hypot(se[kind], se["mpc"]), (kind, mean, se)
    assert mean["mcts"] >= mean["qmdp"] - se["mcts"], (mean, se)


def test_mixed_actions_mix_in_proportion():
    problem = UnknownGainSign()
    mpc = mpc_actions(1, 1, 4)
    mixed = mixed_actions(uniform_actions(), mpc, 0.2)
    rng = np.random.default_rng(0)
    mean, cov = np.array([2.0, 1.0]), np.diag([1e-4, 1e-4])
    draws = np.array([call(mixed, problem.model, mean, cov, rng)[0] for _ in range(500)])
    calls, failures = mpc.params[-1]
    assert calls == pytest.approx(100, abs=30) and failures == 0
    assert np.all((draws >= -1) & (draws <= 1))
    # MPC on a sample with gain ~1 from x = 2 pushes at the bound: u = -1.
    assert np.sum(draws == -1.0) >= calls
    with pytest.raises(ValueError):
        mixed_actions(uniform_actions(), mpc, 1.5)


def test_mpc_proposal_is_the_exact_mpc_action_at_a_belief_sample():
    problem = UnknownGainSign()
    mean, cov = np.array([2.0, 0.5]), np.diag([0.01, 0.04])
    u = call(mpc_actions(1, 1, 6), problem.model, mean, cov, np.random.default_rng(4))
    sample = mean + np.linalg.cholesky(cov) @ np.random.default_rng(4).standard_normal(2)
    expected = MPCPlanner(problem, MPCSettings(horizon=6)).act(GaussianBelief(sample, cov), None)[0]
    np.testing.assert_allclose(u, expected, atol=1e-3)


def test_belief_samples_use_a_cholesky_factor_that_tolerates_singular_covariances():
    rng = np.random.default_rng(5)
    g = rng.standard_normal((11, 11))
    pd = g @ g.T + 0.1 * np.eye(11)
    np.testing.assert_allclose(psd_cholesky(pd), np.linalg.cholesky(pd), rtol=1e-10, atol=1e-12)
    singular = g[:, :4] @ g[:, :4].T  # rank 4
    root = psd_cholesky(singular)
    np.testing.assert_allclose(root @ root.T, singular, atol=1e-8)
    assert np.all(np.isfinite(psd_cholesky(-np.eye(3))))  # not even PSD: zero, not a crash


def test_uniform_actions_draw_each_input_independently():
    model = drift_to_zero()._replace(u_low=np.full(3, -5.0), u_high=np.full(3, 5.0))
    plugin = uniform_actions()
    rng = np.random.default_rng(0)
    draws = np.array([call(plugin, model, START.mean, START.cov, rng) for _ in range(400)])
    assert np.all(np.abs(draws) <= 5)
    assert np.abs(np.corrcoef(draws.T) - np.eye(3)).max() < 0.2  # not one number for all three
    assert draws.std(axis=0) == pytest.approx(np.full(3, 10 / math.sqrt(12)), rel=0.15)


def test_diagonal_actions_reproduce_the_authors_random_proposal():
    model = drift_to_zero()._replace(u_low=np.full(3, -5.0), u_high=np.full(3, 5.0))
    rng = np.random.default_rng(0)
    draws = np.array(
        [call(diagonal_actions(), model, START.mean, START.cov, rng) for _ in range(200)]
    )
    np.testing.assert_array_equal(draws[:, 0], draws[:, 1])
    np.testing.assert_array_equal(draws[:, 0], draws[:, 2])
    assert draws.min() < -4 and draws.max() > 4


def test_leaf_values():
    model = drift_to_zero(sigma=0.0)
    rng = np.random.default_rng(0)
    value = immediate_reward_value(model, 0.9)
    assert call(value, model, START.mean, START.cov, 5, rng) == pytest.approx(-30.0)
    rollout = rollout_value_estimate(model, finite_actions([-1]), 0.5)
    # Rewards -3, -2, -1 along the rollout, then the tail at x = 0 is worth 0.
    expected = -3 - 0.5 * 2 - 0.25 * 1
    assert call(rollout, model, START.mean, START.cov, 3, rng) == pytest.approx(expected)
    assert call(rollout, model, START.mean, START.cov, 0, rng) == pytest.approx(-6.0)


def test_kernels_must_be_compiled():
    model = drift_to_zero()
    with pytest.raises(TypeError, match="numba-compiled"):
        TreeSearch(model._replace(reward=lambda d, m, u: 0.0), uniform_actions(),
                   immediate_reward_value(model, 0.9))  # fmt: skip
    with pytest.raises(TypeError, match="next_action"):
        TreeSearch(model, Plugin(lambda *a: None, ()), immediate_reward_value(model, 0.9))


@pytest.mark.parametrize(
    "kwargs",
    [{"iterations": 0}, {"depth": 0}, {"discount": 1.0}, {"k_action": 0.0}, {"alpha_state": 2.0},
     {"exploration": -1.0}, {"time_budget_ms": 0.0}, {"exploration": math.nan}],
)  # fmt: skip
def test_settings_are_validated(kwargs):
    with pytest.raises(ValueError):
        SearchSettings(**kwargs)


def test_paper_widening_constants():
    assert widening_constant(22, 3000, 1 / 30) == pytest.approx(16.85, abs=0.01)
    assert round(PAPER_K_STATE, 2) == 3.83
    assert widening_counts(PAPER_K_ACTION, 1 / 30, 3000) == 22


def test_no_planner_module_imports_the_simulator():
    """The one rule: planners know nothing of boxes (imports run dualctrl_sim -> planners)."""
    for path in (Path(__file__).parent.parent / "planners").glob("*.py"):
        tree = ast.parse(path.read_text())
        names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        assert not any(name.split(".")[0] == "dualctrl_sim" for name in names), path.name
