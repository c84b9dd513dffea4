"""The compiled simplex for the L1 MPC LP: HiGHS's optimum on random pushes (explosive ones,
zero weights and infinite bounds included), over horizons 4 to 24, both discretisations
and both reward presets (every answer certified or reported as a failure), a known answer,
bounds, fallbacks."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import linprog
from test_mpc import double_integrator

from dualctrl_sim.bench import MPC_CLASSES, MPC_HORIZONS, mpc_instances
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import Scenario
from planners.base import LinearL1Model
from planners.l1_simplex import SimplexL1MPC
from planners.mpc import L1MPC, MPCSettings, rollout

PROBLEM = BoxPushProblem(Scenario())
LOWER = 0.0625  # the scenario's lower bound on every parameter


def random_push(rng: np.random.Generator, i: int) -> LinearL1Model:
    """The push's linear model at a random estimate: hyperstate ~ N(1, 0.5), parameters
    clipped to >= 0.0625 (friction to <= 3). Every fourth has the smallest mass and a large
    friction (velocities multiplied by ``1 - dt mu / m < -1`` per step: explosive), every
    third a state of magnitude up to 10, every fifth some weights zero, every seventh
    infinite input bounds, every eleventh small or zero ones."""
    estimate = rng.normal(1.0, np.sqrt(0.5), 11)
    estimate[6:] = np.maximum(estimate[6:], LOWER)
    estimate[7] = min(estimate[7], 3.0)
    if i % 4 == 1:
        estimate[6], estimate[7] = LOWER, rng.uniform(1.7, 3.0)
    if i % 4 == 2:
        estimate[8] = LOWER
    if i % 3 == 0:
        estimate[:6] = rng.uniform(-10.0, 10.0, 6)
    model = PROBLEM.linear_model(estimate)
    if i % 5 == 4:
        model = replace(
            model,
            state_weights=model.state_weights * (rng.random(6) < 0.5),
            input_weights=model.input_weights * (rng.random(3) < 0.5),
        )
    if i % 7 == 3:
        model = replace(model, u_max=np.full(3, np.inf))
    if i % 11 == 5:
        model = replace(model, u_max=rng.uniform(0.0, 1.0, 3) * (rng.random(3) < 0.8))
    return model


# HiGHS's default feasibility tolerances (1e-7) let its objective fall a few 1e-7 below the
# optimum on some explosive instances (below the simplex's certified dual bound); tighter
# ones make it a reference to 1e-7.
TIGHT = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


def highs(model: LinearL1Model, horizon: int = 12) -> float:
    """The LP optimum by HiGHS, on the LP that L1MPC hands OSQP."""
    lp = L1MPC(MPCSettings(horizon=horizon)).lp_matrices(model)
    result = linprog(
        lp.c, A_eq=lp.a_eq, b_eq=lp.b_eq, bounds=lp.bounds, method="highs", options=TIGHT
    )
    assert result.status == 0, result.message
    return float(result.fun)


def assert_consistent(model: LinearL1Model, solution) -> None:
    """A solved plan: within the bounds, and its rollout is the states and the objective."""
    assert solution.solved, solution.status
    assert solution.status == "optimal"
    assert np.all(np.abs(solution.inputs) <= model.u_max)
    np.testing.assert_array_equal(solution.u0, solution.inputs[0])
    states, cost = rollout(model, solution.inputs)
    assert cost == pytest.approx(solution.objective, rel=1e-9, abs=1e-9)
    scale = np.abs(states).max(axis=1, keepdims=True) + 1.0
    np.testing.assert_allclose(solution.states / scale, states / scale, rtol=0, atol=1e-10)


def test_matches_highs_on_random_pushes():
    rng = np.random.default_rng(20240612)
    mpc = SimplexL1MPC()
    explosive = zero_weights = unbounded = 0
    for i in range(240):
        model = random_push(rng, i)
        solution = mpc.solve(model)
        assert_consistent(model, solution)
        assert solution.inputs.shape == (12, 3)
        assert solution.states.shape == (12, 6)
        reference = highs(model)
        error = abs(solution.objective - reference)
        assert error <= 1e-7 * abs(reference) + 1e-9, (i, solution.objective, reference)
        explosive += model.a[3, 3] < -1.0
        zero_weights += bool(np.any(model.state_weights == 0) or np.any(model.input_weights == 0))
        unbounded += bool(np.all(np.isinf(model.u_max)))
    assert explosive >= 50 and zero_weights >= 30 and unbounded >= 20
    assert mpc.fallbacks == 0
    assert mpc.rebuilds == 0


def compare_with_highs(count: int, seed: int, classes=MPC_CLASSES) -> dict:
    """Solve ``count`` instances of ``mpc_instances``; every certified answer must be
    HiGHS's optimum to 1e-7 and its dual bound must not exceed it. Returns the failures per
    class, the worst relative difference and the number of instances per class."""
    solvers = {h: SimplexL1MPC(MPCSettings(horizon=h)) for h in MPC_HORIZONS}
    failures: dict = {}
    sizes: dict = {}
    worst = 0.0
    for key, model in mpc_instances(count, seed, classes):
        horizon = key[0]
        mpc = solvers[horizon]
        solution = mpc.solve(model)
        reference = highs(model, horizon)
        sizes[key] = sizes.get(key, 0) + 1
        if not solution.solved:
            assert solution.status == "duality gap too large (numerical failure)", key
            failures[key] = failures.get(key, 0) + 1
            continue
        assert_consistent(model, solution)
        scale = max(1.0, abs(reference))
        difference = abs(solution.objective - reference) / scale
        assert difference <= 1e-7, (key, solution.objective, reference)
        assert mpc.last_info["dual_bound"] <= reference + 1e-9 * scale, key
        worst = max(worst, difference)
    assert sum(s.fallbacks for s in solvers.values()) == sum(failures.values())
    return {"failures": failures, "worst": worst, "sizes": sizes}


def test_explosive_long_horizons_are_exact_or_reported():
    # Mass near its lower bound and a large friction make the Euler model explosive; over
    # 20 and 24 steps its condensed LP spans some 14 orders of magnitude. The simplex used
    # to certify plans far from HiGHS's optimum here (a roundoff allowance that grew with
    # those magnitudes, added to the tolerance). Now every answer is HiGHS's optimum or a
    # counted failure, where no plan in doubles came within the certificate's 1e-9 (of the
    # 2000 instances below: 11 of 62 at horizon 24 with the code's weights, 1 of 62 with
    # the paper's, 3 of 62 at horizon 20 with the code's, none with the paper's).
    explosive = [c for c in MPC_CLASSES if c[0] >= 20 and c[1] and c[2] == "euler"]
    result = compare_with_highs(80, seed=20, classes=explosive)
    assert sum(result["failures"].values()) <= 8, result["failures"]


def test_matches_highs_or_fails_across_classes():
    # 8 instances of each of the 32 classes (horizon x low mass or not x discretisation x
    # reward preset); the 2000 instances below are a slow test.
    result = compare_with_highs(256, seed=0)
    assert all(key[0] >= 20 and key[1] for key in result["failures"]), result["failures"]
    assert sum(result["failures"].values()) <= 3, result["failures"]


@pytest.mark.slow  # about 20 s: run by .ci/run after the default suite
def test_matches_highs_or_fails_on_2000_instances():
    # As scripts/simplex_benchmark.py --highs 2000 prints: 15 failures (0.75%), all at
    # horizons 20 and 24 with low mass under Euler; certified answers within 2e-9 of
    # HiGHS's optimum (HiGHS's own accuracy).
    result = compare_with_highs(2000, seed=0)
    assert all(key[0] >= 20 and key[1] for key in result["failures"]), result["failures"]
    assert sum(result["failures"].values()) <= 20, result["failures"]
    assert set(result["sizes"]) == set(MPC_CLASSES)


def test_degenerate_instances():
    # Integer states, half of them zero: many predicted states are exactly zero at every
    # vertex, runs of degenerate steps, and a few solves that go over to Bland's rule (rare
    # under devex pricing: with this seed, one of the 130).
    rng = np.random.default_rng(5)
    mpc = SimplexL1MPC()
    bland = 0
    for i in range(130):
        model = random_push(rng, i)
        model = replace(model, x0=np.round(model.x0) * (rng.random(6) < 0.5))
        solution = mpc.solve(model)
        assert_consistent(model, solution)
        reference = highs(model)
        assert abs(solution.objective - reference) <= 1e-7 * abs(reference) + 1e-9, i
        bland += mpc.last_info["bland_steps"] > 0
    assert bland > 0, "these instances are meant to exercise Bland's rule"
    assert mpc.fallbacks == 0


def test_double_integrator_known_answer():
    # From p = 3 at rest over 3 steps: brake twice (p = 3, 2, 0), then push back to cut |v|
    # (as in test_mpc): the optimum u = (-1, -1, 1) costs 5.43, and it is a vertex.
    model = double_integrator(np.array([3.0, 0.0]))
    grid = np.linspace(-1.0, 1.0, 5)
    costs = {u: rollout(model, np.array(u)[:, None])[1] for u in itertools.product(grid, repeat=3)}
    assert min(costs, key=costs.get) == (-1.0, -1.0, 1.0)

    mpc = SimplexL1MPC(MPCSettings(horizon=3))
    solution = mpc.solve(model)
    assert_consistent(model, solution)
    assert solution.objective == pytest.approx(5.43, rel=1e-12)
    np.testing.assert_allclose(solution.inputs[:, 0], [-1.0, -1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(solution.states, [[3.0, -1.0], [2.0, -2.0], [0.0, -1.0]])
    assert solution.iterations > 0


def test_infinite_input_bounds():
    # Unbounded, the double integrator stops dead in two steps: u = (-3, 3) reaches p = 0,
    # v = 0 at step 2 (p_1 = 3 cannot be helped), cost 3 + 0.3 + 0.06 = 3.36.
    model = double_integrator(np.array([3.0, 0.0]), u_max=np.inf)
    solution = SimplexL1MPC(MPCSettings(horizon=3)).solve(model)
    assert_consistent(model, solution)
    assert solution.objective == pytest.approx(highs(model, horizon=3), rel=1e-12)
    assert solution.objective == pytest.approx(3.36, rel=1e-12)
    np.testing.assert_allclose(solution.inputs[:, 0], [-3.0, 3.0, 0.0], atol=1e-12)

    rng = np.random.default_rng(11)
    mpc = SimplexL1MPC()
    for i in range(20):
        model = replace(random_push(rng, 4 * i + 1), u_max=np.full(3, np.inf))  # explosive
        solution = mpc.solve(model)
        assert_consistent(model, solution)
        reference = highs(model)
        assert abs(solution.objective - reference) <= 1e-7 * abs(reference) + 1e-9, i
    assert mpc.fallbacks == 0


def test_trivial_and_tight_instances():
    rng = np.random.default_rng(5)
    mpc = SimplexL1MPC()
    model = random_push(rng, 1)
    # At rest at the origin, doing nothing costs nothing.
    solution = mpc.solve(replace(model, x0=np.zeros(6)))
    assert_consistent(replace(model, x0=np.zeros(6)), solution)
    assert solution.objective == 0.0
    np.testing.assert_array_equal(solution.inputs, 0.0)
    # No weights: everything is optimal, and the zero input is the answer.
    free = replace(model, state_weights=np.zeros(6), input_weights=np.zeros(3))
    solution = mpc.solve(free)
    assert_consistent(free, solution)
    assert solution.objective == 0.0
    # Zero bounds fix the inputs; tight ones are respected.
    for u_max in ([0.0, 0.0, 0.0], [0.5, 0.0, 0.1], [0.05, 0.02, 0.01]):
        tight = replace(model, u_max=np.array(u_max))
        solution = mpc.solve(tight)
        assert_consistent(tight, solution)
        reference = highs(tight)
        assert abs(solution.objective - reference) <= 1e-7 * abs(reference) + 1e-9
    assert mpc.fallbacks == 0


def test_non_finite_model_falls_back_and_leaves_the_solver_usable():
    rng = np.random.default_rng(4)
    good = random_push(rng, 0)
    mpc = SimplexL1MPC()
    assert mpc.solve(good).solved
    for bad in (
        replace(good, a=np.where(np.eye(6) > 0, np.nan, good.a)),
        replace(good, b=np.full((6, 3), np.inf)),
        replace(good, u_max=np.array([np.nan, 1.0, 1.0])),
    ):
        solution = mpc.solve(bad)
        assert not solution.solved
        assert solution.status == "non-finite model"
        assert solution.iterations == 0
        np.testing.assert_array_equal(solution.u0, np.zeros(3))
        np.testing.assert_array_equal(solution.inputs, np.zeros((12, 3)))
    assert mpc.fallbacks == 3
    again = mpc.solve(good)
    assert_consistent(good, again)
    assert again.objective == pytest.approx(highs(good), rel=1e-7)


def test_iteration_limit_falls_back_to_zero_input():
    model = random_push(np.random.default_rng(3), 0)
    mpc = SimplexL1MPC()
    mpc.solve(model)  # allocates the work arrays for these dimensions
    mpc._work = mpc._work._replace(max_iter=1)
    solution = mpc.solve(model)
    assert not solution.solved
    assert solution.status == "iteration limit reached"
    np.testing.assert_array_equal(solution.inputs, np.zeros((12, 3)))
    assert solution.objective == pytest.approx(rollout(model, solution.inputs)[1])
    assert mpc.fallbacks == 1
    mpc.reset()


def test_invalid_models_raise():
    model = double_integrator(np.array([1.0, 0.0]))
    mpc = SimplexL1MPC(MPCSettings(horizon=3))
    with pytest.raises(ValueError, match="state_weights"):
        mpc.solve(replace(model, state_weights=np.array([-1.0, 0.1])))
    with pytest.raises(ValueError, match="x0"):
        mpc.solve(replace(model, x0=np.zeros(3)))
    with pytest.raises(ValueError, match="u_max"):
        mpc.solve(replace(model, u_max=np.array([-np.inf])))
