"""L1 MPC: OSQP's LP optimum against HiGHS, a toy with a known answer, bounds, fallbacks."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np
import pytest
from scipy.optimize import linprog

from planners.base import GaussianBelief, LinearL1Model, Planner
from planners.mpc import L1MPC, MPCPlanner, MPCSettings, rollout

DT = 0.1
NOMINAL_STATE_WEIGHTS = np.array([50.0, 50.0, 50.0, 0.3, 0.3, 0.3])
NOMINAL_INPUT_WEIGHTS = np.full(3, 2.5)


def push_model(
    rng: np.random.Generator, random_weights: bool = False, offsets: bool = True
) -> LinearL1Model:
    """A random planar push: states [px, py, theta, vx, vy, omega], inputs [Fx, Fy, T].

    Positions integrate velocities; velocities decay by ``1 - dt mu / m`` (omega by
    ``1 - dt mu / J``) and get ``dt / m F``, omega ``dt / J (T + cx Fx + cy Fy)``.
    """
    m, mu, inertia = rng.uniform(0.3, 2.0, 3)
    cx, cy = rng.uniform(-1.0, 1.0, 2) if offsets else (0.0, 0.0)
    a = np.eye(6)
    a[[0, 1, 2], [3, 4, 5]] = DT
    a[[3, 4, 5], [3, 4, 5]] = 1 - DT * mu / np.array([m, m, inertia])
    b = np.zeros((6, 3))
    b[3, 0] = b[4, 1] = DT / m
    b[5] = DT / inertia * np.array([cx, cy, 1.0])
    if random_weights:
        state_weights, input_weights = rng.uniform(0.1, 50.0, 6), rng.uniform(0.1, 5.0, 3)
    else:
        state_weights, input_weights = NOMINAL_STATE_WEIGHTS, NOMINAL_INPUT_WEIGHTS
    return LinearL1Model(
        a=a,
        b=b,
        x0=rng.uniform(-3.0, 3.0, 6),
        state_weights=state_weights,
        input_weights=input_weights,
        u_max=np.full(3, 5.0),
    )


def highs(mpc: L1MPC, model: LinearL1Model):
    """The same LP solved by HiGHS."""
    lp = mpc.lp_matrices(model)
    result = linprog(lp.c, A_eq=lp.a_eq, b_eq=lp.b_eq, bounds=lp.bounds, method="highs")
    assert result.status == 0, result.message
    return result


def test_osqp_matches_highs_on_random_pushes():
    rng = np.random.default_rng(20240611)
    mpc = L1MPC()  # one solver for all instances: the in-place update path is under test
    horizon = mpc.settings.horizon
    for i in range(60):
        model = push_model(rng, random_weights=i % 3 == 2)
        solution = mpc.solve(model)
        reference = highs(mpc, model)
        assert solution.solved, (i, solution.status)
        assert abs(solution.objective - reference.fun) <= 1e-3 * max(1.0, abs(reference.fun)), i
        assert solution.inputs.shape == (horizon, 3)
        assert solution.states.shape == (horizon, 6)
        assert np.all(np.abs(solution.inputs) <= model.u_max)
        np.testing.assert_array_equal(solution.u0, solution.inputs[0])
        # The LP is the MPC problem: HiGHS's inputs, rolled out, cost what HiGHS says.
        parts = reference.x.reshape(horizon, -1)
        _, cost = rollout(model, parts[:, :3] - parts[:, 3:6])
        assert cost == pytest.approx(reference.fun, rel=1e-7, abs=1e-7)
    assert mpc.fallbacks == 0
    assert mpc.rebuilds == 0


def double_integrator(x0: np.ndarray, u_max: float = 1.0) -> LinearL1Model:
    """p' = p + v, v' = v + u, |u| <= u_max; weights 1 on p, 0.1 on v, 0.01 on u."""
    return LinearL1Model(
        a=np.array([[1.0, 1.0], [0.0, 1.0]]),
        b=np.array([[0.0], [1.0]]),
        x0=x0,
        state_weights=np.array([1.0, 0.1]),
        input_weights=np.array([0.01]),
        u_max=np.array([u_max]),
    )


@dataclass
class DoubleIntegratorProblem:
    """A 1-D toy problem: the linear model at an estimate is the double integrator from it."""

    def linear_model(self, estimate: np.ndarray) -> LinearL1Model:
        return double_integrator(np.asarray(estimate, dtype=float))


def test_double_integrator_known_answer():
    # From p = 3 at rest over 3 steps: brake twice (p = 3, 2, 0), then push back to cut |v|.
    # The optimum u = (-1, -1, 1) lies on the grid below, so brute force finds it exactly.
    model = double_integrator(np.array([3.0, 0.0]))
    grid = np.linspace(-1.0, 1.0, 5)
    costs = {u: rollout(model, np.array(u)[:, None])[1] for u in itertools.product(grid, repeat=3)}
    best = min(costs, key=costs.get)
    assert best == (-1.0, -1.0, 1.0)
    assert costs[best] == pytest.approx(5.43)

    mpc = L1MPC(MPCSettings(horizon=3))
    solution = mpc.solve(model)
    assert solution.solved
    assert solution.objective == pytest.approx(costs[best], rel=1e-3)
    # ADMM's inputs are accurate to its tolerance, not to the vertex.
    np.testing.assert_allclose(solution.inputs[:, 0], best, atol=1e-2)

    planner = MPCPlanner(DoubleIntegratorProblem(), MPCSettings(horizon=3))
    assert isinstance(planner, Planner)
    u, info = planner.act(GaussianBelief(np.array([3.0, 0.0]), np.eye(2)), np.random.default_rng(0))
    np.testing.assert_allclose(u, [-1.0], atol=1e-2)
    assert not info["fallback"]


def test_tight_input_bounds_are_respected():
    rng = np.random.default_rng(7)
    mpc = L1MPC()
    for _ in range(5):
        model = replace(push_model(rng), u_max=np.array([0.5, 0.2, 0.1]))
        solution = mpc.solve(model)
        assert solution.solved
        assert np.all(np.abs(solution.inputs) <= model.u_max)
        reference = highs(mpc, model)
        assert abs(solution.objective - reference.fun) <= 1e-3 * max(1.0, abs(reference.fun))


def test_failed_solve_falls_back_to_zero_input():
    rng = np.random.default_rng(3)
    model = push_model(rng)
    mpc = L1MPC(MPCSettings(max_iter=1, polish=False))
    solution = mpc.solve(model)
    assert not solution.solved
    assert solution.status == "maximum iterations reached"
    np.testing.assert_array_equal(solution.u0, np.zeros(3))
    np.testing.assert_array_equal(solution.inputs, np.zeros((mpc.settings.horizon, 3)))
    assert solution.objective == pytest.approx(rollout(model, solution.inputs)[1])
    assert mpc.fallbacks == 1


def test_non_finite_model_falls_back_and_leaves_the_solver_usable():
    rng = np.random.default_rng(4)
    good = push_model(rng)
    mpc = L1MPC()
    assert mpc.solve(good).solved
    bad = replace(good, a=np.where(np.eye(6) > 0, np.nan, good.a))
    solution = mpc.solve(bad)
    assert not solution.solved
    assert solution.status == "non-finite model"
    np.testing.assert_array_equal(solution.u0, np.zeros(3))
    assert mpc.fallbacks == 1
    again = mpc.solve(good)
    reference = highs(mpc, good)
    assert again.solved
    assert abs(again.objective - reference.fun) <= 1e-3 * max(1.0, abs(reference.fun))


def test_planner_reports_fallback():
    planner = MPCPlanner(
        DoubleIntegratorProblem(), MPCSettings(horizon=3, max_iter=1, polish=False)
    )
    u, info = planner.act(GaussianBelief(np.array([3.0, 0.0]), np.eye(2)), np.random.default_rng(0))
    np.testing.assert_array_equal(u, [0.0])
    assert info["fallback"] is True
    assert planner.mpc.fallbacks == 1


@dataclass
class PushProblem:
    """A push whose model does not depend on the estimate beyond its starting state."""

    model: LinearL1Model

    def linear_model(self, estimate: np.ndarray) -> LinearL1Model:
        return replace(self.model, x0=np.asarray(estimate, dtype=float))


def test_planner_acts_on_the_model_at_the_belief_mean():
    rng = np.random.default_rng(5)
    problem = PushProblem(push_model(rng))
    mean = rng.uniform(-2.0, 2.0, 6)
    planner = MPCPlanner(problem)
    u, info = planner.act(GaussianBelief(mean, 0.1 * np.eye(6)), rng)
    expected = L1MPC().solve(problem.linear_model(mean))
    np.testing.assert_allclose(u, expected.u0, atol=1e-9)
    assert set(info) == {"solve_time_ms", "status", "fallback", "objective", "iterations"}
    assert info["objective"] == pytest.approx(expected.objective)
    assert info["status"] == expected.status
    assert info["fallback"] is False
    assert info["solve_time_ms"] > 0
    planner.reset()
    u_again, _ = planner.act(GaussianBelief(mean, 0.1 * np.eye(6)), rng)
    assert np.all(np.abs(u_again) <= problem.model.u_max)


def test_new_nonzero_entries_rebuild_the_problem():
    rng = np.random.default_rng(6)
    mpc = L1MPC()
    first = push_model(rng, offsets=False)  # omega row of B is zero for the forces
    assert mpc.solve(first).solved
    second = push_model(rng)
    solution = mpc.solve(second)
    assert mpc.rebuilds == 1
    reference = highs(mpc, second)
    assert abs(solution.objective - reference.fun) <= 1e-3 * max(1.0, abs(reference.fun))
    with pytest.raises(ValueError, match="dimensions"):
        mpc.solve(double_integrator(np.zeros(2)))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"horizon": 0},
        {"eps_abs": 0.0},
        {"eps_rel": -1e-4},
        {"eps_abs": float("nan")},
        {"max_iter": 0},
    ],
)
def test_settings_are_validated(kwargs):
    with pytest.raises(ValueError):
        MPCSettings(**kwargs)


def test_inconsistent_model_is_rejected():
    model = double_integrator(np.zeros(2))
    with pytest.raises(ValueError, match="shape"):
        L1MPC().solve(replace(model, x0=np.zeros(3)))
    with pytest.raises(ValueError, match="non-negative"):
        L1MPC().solve(replace(model, input_weights=np.array([-1.0])))
