"""The box-pushing problem behind the planner protocols: G(b, u), reward, linear model."""

import numpy as np
import pytest

from dualctrl_sim.model import f_reference, linear_dynamics, reward_reference
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import Scenario
from planners.base import GaussianBelief


def prior_belief(s):
    xi0 = s.draw_initial_hyperstate(np.random.default_rng(0))
    return s.initial_belief(xi0, np.random.default_rng(1))


def test_generate_is_a_ukf_step_on_a_sampled_observation():
    s = Scenario()
    problem = BoxPushProblem(s)
    belief = prior_belief(s)
    u = np.array([3.0, -1.0, 0.5])
    nxt, r = problem.generate(belief, u, np.random.default_rng(2))
    assert r == pytest.approx(reward_reference(belief.mean, u, s.reward_weights))
    assert np.trace(nxt.cov) < np.trace(belief.cov)  # an observation was absorbed
    np.linalg.cholesky(nxt.cov)
    assert np.all(nxt.mean[6:] >= s.param_lower_bound)
    # The predicted position follows the model from the prior mean, up to the belief spread.
    assert np.allclose(nxt.mean[:2], f_reference(belief.mean, u, s.dt)[:2], atol=3.0)
    again, _ = problem.generate(belief, u, np.random.default_rng(2))
    np.testing.assert_array_equal(again.mean, nxt.mean)  # seeded: same draw, same belief
    other, _ = problem.generate(belief, u, np.random.default_rng(3))
    assert not np.array_equal(other.mean, nxt.mean)  # a random transition


def test_terminal_beliefs():
    s = Scenario(terminal_cov_trace=10.0)
    problem = BoxPushProblem(s)
    assert not problem.is_terminal(GaussianBelief(np.ones(11), np.eye(11) * 0.5))
    assert problem.is_terminal(GaussianBelief(np.ones(11), np.eye(11) * 1.0))


def test_linear_model_at_an_estimate():
    s = Scenario()
    problem = BoxPushProblem(s)
    xi = np.array([0.5, -0.3, 0.2, 0.1, 0.0, -0.4, 1.2, 0.7, 0.9, 0.3, 0.2])
    model = problem.linear_model(xi)
    a, b = linear_dynamics(xi, s.dt)
    np.testing.assert_array_equal(model.a, a)
    np.testing.assert_array_equal(model.b, b)
    np.testing.assert_array_equal(model.x0, xi[:6])
    np.testing.assert_array_equal(model.state_weights, [50, 50, 50, 0.3, 0.3, 0.3])
    np.testing.assert_array_equal(model.u_max, [5, 5, 5])


def test_linear_model_truncates_an_estimate_outside_the_bounds():
    s = Scenario()
    problem = BoxPushProblem(s)
    xi = np.array([0.5, -0.3, 0.2, 0.1, 0.0, -0.4, -1.0, 0.7, 0.9, 0.3, -0.2])
    inside = xi.copy()
    inside[6] = inside[10] = s.param_lower_bound
    model = problem.linear_model(xi)
    a, b = linear_dynamics(inside, s.dt)
    np.testing.assert_array_equal(model.a, a)
    np.testing.assert_array_equal(model.b, b)
    assert xi[6] == -1.0  # the caller's array is left alone


def test_propagate_mean_steps_the_mean_and_keeps_the_covariance():
    s = Scenario()
    problem = BoxPushProblem(s)
    belief = prior_belief(s)
    u = np.array([1.0, -2.0, 0.5])
    nxt = problem.propagate_mean(belief, u)
    # The compiled step equals the plain-Python one to rounding (it multiplies by 1/m where
    # the reference divides, and the compiler may fuse operations differently per build).
    np.testing.assert_allclose(nxt.mean, f_reference(belief.mean, u, s.dt), rtol=1e-14, atol=1e-15)
    assert nxt.cov is belief.cov
