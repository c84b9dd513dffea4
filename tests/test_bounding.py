"""The probabilistic bounding heuristic: the ellipsoid sampler, the chi-square scaling, the
acceptance rule on a toy with a known answer, and its effect on box-pushing episodes."""

import json
import math

import imageio.v3 as iio
import numpy as np
import pytest
from cli_helpers import dualctrl
from scipy import stats
from toy_problems import drift_to_zero

from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import ConfigError, Scenario
from planners.actions import propose, uniform_actions
from planners.bounding import (
    bounded_actions,
    confidence_scale,
    ellipsoid_samples,
    noise_bound,
)


def _spd(p: int, seed: int) -> np.ndarray:
    g = np.random.default_rng(seed).standard_normal((p, p))
    return g @ g.T + 0.2 * np.eye(p)


def _whitened(points: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Points mapped to the unit-covariance frame: the ellipsoid becomes a ball."""
    return np.linalg.solve(np.linalg.cholesky(cov), (points - mean).T).T


@pytest.mark.parametrize("p", [2, 3, 11])
def test_ellipsoid_samples_are_uniform_inside_the_ellipsoid_and_cover_it(p):
    mean, cov, scale = np.arange(p, dtype=float), _spd(p, p), 2.5
    points = ellipsoid_samples(mean, cov, scale, 20000, np.random.default_rng(p))
    ball = _whitened(points, mean, cov) / scale
    radius = np.linalg.norm(ball, axis=1)
    assert radius.max() <= 1 + 1e-9  # inside
    assert radius.max() > 0.99  # reaches the boundary
    # Uniform in a ball: radius^p is uniform on [0, 1], and the directions are isotropic.
    assert stats.kstest(radius**p, "uniform").pvalue > 1e-3
    np.testing.assert_allclose(ball.mean(axis=0), 0, atol=0.03)
    np.testing.assert_allclose(np.cov(ball.T), np.eye(p) / (p + 2), atol=0.01)
    # Every orthant of the first three axes is hit in proportion (chi-square test).
    orthant = (ball[:, : min(p, 3)] > 0) @ (1 << np.arange(min(p, 3)))
    counts = np.bincount(orthant, minlength=2 ** min(p, 3))
    assert stats.chisquare(counts).pvalue > 1e-3


def test_a_singular_covariance_gives_its_flat_ellipsoid():
    cov = np.diag([1.0, 0.0, 4.0])
    points = ellipsoid_samples(np.zeros(3), cov, 1.0, 2000, np.random.default_rng(1))
    assert np.all(points[:, 1] == 0)
    assert np.all(points[:, 0] ** 2 + points[:, 2] ** 2 / 4 <= 1 + 1e-12)


@pytest.mark.parametrize(("p", "confidence"), [(1, 0.95), (6, 0.95), (11, 0.95), (11, 0.9)])
def test_the_chi_square_scaling_matches_scipy_and_holds_the_confidence(p, confidence):
    scale = confidence_scale(confidence, p)
    assert scale**2 == pytest.approx(stats.chi2.ppf(confidence, p), rel=1e-12)
    # A Gaussian draw lies in the region with probability `confidence`.
    cov = _spd(p, 7)
    draws = np.random.default_rng(8).multivariate_normal(np.zeros(p), cov, 40000)
    inside = np.mean(np.sum(_whitened(draws, np.zeros(p), cov) ** 2, axis=1) <= scale**2)
    assert inside == pytest.approx(confidence, abs=4 * math.sqrt(confidence * 0.05 / 40000) + 0.002)
    with pytest.raises(ValueError):
        confidence_scale(1.0, p)


def test_the_noise_bound_is_the_confidence_regions_longest_semi_axis():
    cov = np.diag([0.01, 0.04, 0.01])
    expected = 0.2 * math.sqrt(stats.chi2.ppf(0.95, 3))
    assert noise_bound(cov, 0.95) == pytest.approx(expected)
    points = ellipsoid_samples(
        np.zeros(3), cov, confidence_scale(0.95, 3), 20000, np.random.default_rng(2)
    )
    longest = np.linalg.norm(points, axis=1).max()
    assert expected * 0.97 < longest <= expected


def _drift_proposal(bound: float, lower: float = -np.inf, **options):
    """The heuristic on the drift-to-zero toy (x' = x + u, u in [-1, 1]), one bounded
    component, noise variance 1e-4."""
    return bounded_actions(
        uniform_actions(), np.array([0]), np.array([lower]), np.array([np.inf]),
        np.eye(1) * 1e-4, bound, **options,
    )  # fmt: skip


def _proposals(plugin, mean: float, var: float, count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    mean_v, cov = np.array([mean]), np.eye(1) * var
    model = drift_to_zero()
    return np.array([propose(plugin, model, mean_v, cov, rng)[0] for _ in range(count)])


def test_accepted_actions_keep_the_next_state_within_the_bound():
    # From x = 2 (sd 0.01) a bound of 1.5 needs |2 + u| + spread + noise share <= 1.5.
    plugin = _drift_proposal(1.5)
    u = _proposals(plugin, 2.0, 1e-4, 300)
    share = 0.01 * confidence_scale(0.95, 1) * 2  # belief's spread + the noise's share
    assert np.all(u <= 1.5 - share - 2.0 + 1e-12)
    assert u.max() > 1.5 - share - 2.0 - 0.02  # and all of the allowed range is used
    calls, accepted, exhausted = plugin.params[-1]
    assert calls == accepted == 300 and exhausted == 0


def test_when_no_action_meets_the_bound_the_fallback_decides():
    last = _drift_proposal(0.5)  # from x = 2 nothing reaches 0.5
    u_last = _proposals(last, 2.0, 1e-4, 200)
    assert last.params[-1].tolist() == [200, 0, 200]
    assert u_last.min() >= -1 and u_last.max() <= 1 and u_last.mean() == pytest.approx(0, abs=0.15)
    smallest = _drift_proposal(0.5, fallback="smallest")
    u_smallest = _proposals(smallest, 2.0, 1e-4, 200)
    # The best of 50 uniform candidates: close to -1.
    assert np.all(u_smallest < -0.6) and np.median(u_smallest) < -0.95


def test_belief_points_outside_the_bounds_are_dropped():
    # Every point of the belief lies below the component's lower bound: none is kept, so
    # no candidate can be judged and each call is exhausted after one candidate.
    plugin = _drift_proposal(10.0, lower=5.0)
    _proposals(plugin, 2.0, 1e-4, 50)
    assert plugin.params[-1].tolist() == [50, 0, 50]
    # With the bound below the mean half the points are kept, and all candidates fit.
    plugin = _drift_proposal(10.0, lower=2.0)
    _proposals(plugin, 2.0, 1e-4, 50)
    assert plugin.params[-1].tolist() == [50, 50, 0]


def test_invalid_settings_are_refused():
    with pytest.raises(ValueError, match="fallback"):
        _drift_proposal(1.0, fallback="first")
    with pytest.raises(ValueError, match="bound"):
        _drift_proposal(0.0)
    with pytest.raises(ValueError, match="noise_cov"):
        bounded_actions(uniform_actions(), np.array([0]), np.zeros(1), np.ones(1), np.eye(2), 1.0)
    for field, value in [("tree_bound_confidence", 1.0), ("tree_bound_actions", 0),
                         ("tree_bound_samples", 0), ("tree_bound_fallback", "first")]:  # fmt: skip
        with pytest.raises(ConfigError, match=field):
            Scenario().replace(**{field: value})


@pytest.mark.slow  # 71 s on a fresh clone: 12 tree episodes, the plug-in compiled (uncacheable)
def test_with_the_heuristic_fewer_steps_leave_the_bound():
    # Small trees (as the paper's 300 nodes) on a tight bound; the same worlds with and
    # without the heuristic.
    fractions = {}
    for bounding in (False, True):
        totals = []
        for seed in range(6):
            scenario = Scenario(seed=seed, steps=30, tree_iterations=100, state_bound=4.0,
                                param_lower_bound=0.1, tree_bounding=bounding,
                                tree_bound_samples=200)  # fmt: skip
            result = run_episode(scenario, build_policy("mcts", scenario))
            totals.append(result.out_of_bound_fraction)
            if bounding:
                info = result.planner_info
                assert sum(i["bound_accepted"] for i in info) > 0
        fractions[bounding] = np.mean(totals)
    assert fractions[True] < fractions[False], fractions


@pytest.mark.slow  # 23-61 s: the command compiles the bounded search (uncacheable) afresh
def test_the_command_line_turns_the_heuristic_on(tmp_path):
    out = tmp_path / "run"
    done = dualctrl("run", "--planner", "mcts", "--bound", "4.5", "--confidence", "0.9",
                    "--iterations", "30", "--steps", "3", "--out", out, "--quiet")  # fmt: skip
    assert done.returncode == 0, done.stderr
    scenario = json.loads((out / "summary.json").read_text())["scenario"]
    assert scenario["tree_bounding"] and scenario["state_bound"] == 4.5
    assert scenario["tree_bound_confidence"] == 0.9
    refused = dualctrl("run", "--planner", "mpc", "--bound", "4", "--out", tmp_path / "no")
    assert refused.returncode == 2 and refused.stderr.count("\n") == 1
    assert "tree planners" in refused.stderr and not (tmp_path / "no").exists()


@pytest.mark.slow  # 36 s: a sweep worker compiles the bounded search again
def test_the_report_sets_table_ii_beside_the_paper(tmp_path):
    spec = tmp_path / "bounding.toml"
    spec.write_text(
        '[sweep]\nname = "bounding"\nseed = 1\ntrials = 2\nplanners = ["mcts"]\n'
        'paper_figure = "bounding"\nshared_worlds = true\n'
        "[scenario]\nsteps = 6\ntree_iterations = 20\ntree_bound_samples = 50\n"
        "param_lower_bound = 0.1\n"
        "[grid]\nstate_bound = [5.0, 4.0]\ntree_bounding = [false, true]\n"
    )
    db, out = tmp_path / "b.sqlite", tmp_path / "report"
    swept = dualctrl("sweep", spec, "--db", db, "--workers", "1", "--quiet")
    assert swept.returncode == 0, swept.stderr
    reported = dualctrl("report", "--db", db, "--out", out)
    assert reported.returncode == 0, reported.stderr
    text = (out / "report.md").read_text()
    assert "### The paper's Table II" in text and "(bounding_bounding.png)" in text
    rows = [line for line in text.splitlines() if line.startswith(("| 5 |", "| 4 |"))]
    assert len(rows) == 2
    # Ours, the paper's 6.3% and 2.2% at bound 5, and the paper's heuristic reward.
    assert "| 6.3% |" in rows[0] and "| 2.2% |" in rows[0] and "-153.3" in rows[0]
    assert rows[1].count("%") == 4 and "27.3%" in rows[1]
    # Shared worlds pair the two cells of a bound trial by trial: 2 trials each.
    assert all(" pp (lower in " in row and " of 2) |" in row for row in rows)
    image = iio.imread(out / "bounding_bounding.png")
    assert image.ndim == 3 and image.shape[0] > 300
