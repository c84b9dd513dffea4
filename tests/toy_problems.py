"""Small belief MDPs with known answers, for testing the planners away from the box, as
compiled tree models (``planners.base.TreeModel``).

``drift_to_zero``: a 1-D state; the belief mean moves by the input plus a random
innovation; the reward is ``-|x|`` (times a scale). From ``x = 3`` with inputs in
``{-1, 0, 1}`` the best first action is ``-1``.

``double_integrator``: position and velocity under a force, the belief mean stepped
deterministically (Euler, ``dt``), the reward ``-(w_x.|x| + w_u |u|)``: its linearisation
is exact, so the MPC leaf value can be checked against a linear program.

``unknown_gain_sign``: ``x' = x + theta u + w``, ``z = x' + v``, with the gain ``theta``
unknown (prior ``N(0, 1)``, truly +1 or -1). The hyperstate ``(x, theta)`` has an exact
Kalman filter (the step is linear in it once ``u`` is known). Certainty-equivalent MPC
plans with ``theta_hat = 0``, so it sees no effect of any input and never moves (or
learns); a planner over beliefs sees that pushing once reveals the sign.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planners.base import GaussianBelief, LinearL1Model, Plugin, TreeModel

UNIT_BOX = (np.array([-1.0]), np.array([1.0]))


# -- drift to zero ---------------------------------------------------------------------


@njit(cache=True)
def _drift_generate(data, mean, cov, u, normals):
    return mean + u + data[0] * normals[:1], cov.copy(), -data[1] * abs(mean[0])


@njit(cache=True)
def _drift_propagate(data, mean, cov, u):
    return mean + u, -data[1] * abs(mean[0])


@njit(cache=True)
def _never_terminal(data, mean, cov):
    return False


@njit(cache=True)
def _always_terminal(data, mean, cov):
    return True


@njit(cache=True)
def _drift_reward(data, mean, cov, u):
    return -data[1] * abs(mean[0])


@njit(cache=True)
def _drift_linearise(data, x):
    return np.eye(1), np.eye(1), x.copy(), np.full(1, data[1]), np.zeros(1), np.ones(1)


def drift_to_zero(sigma: float = 0.1, terminal: bool = False, scale: float = 1.0) -> TreeModel:
    """The drift-to-zero toy with innovation ``sigma`` and every reward times ``scale``
    (every belief terminal if asked)."""
    is_terminal = _always_terminal if terminal else _never_terminal
    return TreeModel((float(sigma), float(scale)), _drift_generate, _drift_propagate,
                     is_terminal, _drift_reward, _drift_linearise, *UNIT_BOX, 1)  # fmt: skip


# -- double integrator -------------------------------------------------------------------


@njit(cache=True)
def _integrator_linearise(data, x):
    dt, wx, wu = data
    a = np.array([[1.0, dt], [0.0, 1.0]])
    b = np.array([[0.0], [dt]])
    return a, b, x.copy(), np.full(2, wx), np.full(1, wu), np.ones(1)


@njit(cache=True)
def _integrator_reward(data, mean, cov, u):
    return -data[1] * (abs(mean[0]) + abs(mean[1])) - data[2] * abs(u[0])


@njit(cache=True)
def _integrator_generate(data, mean, cov, u, normals):
    a, b, _, _, _, _ = _integrator_linearise(data, mean)
    return a @ mean + b @ u, cov.copy(), _integrator_reward(data, mean, cov, u)


@njit(cache=True)
def _integrator_propagate(data, mean, cov, u):
    a, b, _, _, _, _ = _integrator_linearise(data, mean)
    return a @ mean + b @ u, _integrator_reward(data, mean, cov, u)


def double_integrator(dt: float = 0.2, wx: float = 1.0, wu: float = 0.1) -> TreeModel:
    """The 1-D double integrator with inputs in [-1, 1]."""
    return TreeModel((float(dt), float(wx), float(wu)), _integrator_generate,
                     _integrator_propagate, _never_terminal, _integrator_reward,
                     _integrator_linearise, *UNIT_BOX, 1)  # fmt: skip


@njit
def finite_action(params, model, mean, cov, rng):
    return params[0][int(rng.random() * params[0].shape[0])].copy()


def finite_actions(actions) -> Plugin:
    """Proposes one of a fixed set of 1-D actions uniformly (repeats are skipped)."""
    return Plugin(finite_action, (np.array(actions, dtype=float).reshape(-1, 1),))


# -- unknown gain sign -------------------------------------------------------------------


@njit(cache=True)
def gain_update(data, mean, cov, u, z):
    """Kalman predict with ``F = [[1, u], [0, 1]]`` and update with ``H = [1, 0]``."""
    process_var, meas_var = data[0], data[1]
    f = np.array([[1.0, u[0]], [0.0, 1.0]])
    m = f @ mean
    p = f @ cov @ f.T
    p[0, 0] += process_var
    s = p[0, 0] + meas_var
    gain = p[:, 0] / s
    m = m + gain * (z - m[0])
    p = p - np.outer(gain, p[0])
    return m, 0.5 * (p + p.T)


@njit(cache=True)
def gain_observe(data, x, theta, u, rng):
    """One true step from ``(x, theta)``: the next state and its noisy observation."""
    return _gain_observe_with(data, x, theta, u, rng.standard_normal(2))


@njit(cache=True)
def _gain_observe_with(data, x, theta, u, normals):
    nxt = x + theta * u[0] + np.sqrt(data[0]) * normals[0]
    return nxt, nxt + np.sqrt(data[1]) * normals[1]


@njit(cache=True)
def _gain_reward(data, mean, cov, u):
    return -abs(mean[0]) - data[2] * abs(u[0])


@njit(cache=True)
def _gain_generate(data, mean, cov, u, normals):
    x, theta = mean + np.linalg.cholesky(cov) @ normals[:2]
    _, z = _gain_observe_with(data, x, theta, u, normals[2:])
    m, p = gain_update(data, mean, cov, u, z)
    return m, p, _gain_reward(data, mean, cov, u)


@njit(cache=True)
def _gain_propagate(data, mean, cov, u):
    return np.array([mean[0] + mean[1] * u[0], mean[1]]), _gain_reward(data, mean, cov, u)


@njit(cache=True)
def _gain_linearise(data, x):
    return (np.eye(1), np.array([[x[1]]]), x[:1].copy(), np.ones(1), np.array([data[2]]),
            np.ones(1))  # fmt: skip


class UnknownGainSign:
    """The unknown-gain-sign system: its tree model, its exact filter, and a linearisable
    problem for certainty-equivalent MPC."""

    def __init__(
        self, process_var: float = 0.01, meas_var: float = 0.01, input_weight: float = 0.1
    ) -> None:
        self.data = (process_var, meas_var, input_weight)
        self.model = TreeModel(self.data, _gain_generate, _gain_propagate, _never_terminal,
                               _gain_reward, _gain_linearise, *UNIT_BOX, 4)  # fmt: skip

    def prior(self, x0: float) -> GaussianBelief:
        return GaussianBelief(np.array([x0, 0.0]), np.diag([1e-4, 1.0]))

    def linear_model(self, estimate) -> LinearL1Model:
        return LinearL1Model(*_gain_linearise(self.data, np.asarray(estimate, dtype=float)))


def gain_sign_episode(problem: UnknownGainSign, planner, seed: int, steps: int = 10) -> float:
    """Total true reward of one episode: ``x0 = 2``, the true gain's sign drawn from the
    seed; the planner acts on the Kalman belief."""
    rng = np.random.default_rng(seed)
    world, planner_rng = (np.random.default_rng(s) for s in rng.integers(2**32, size=2))
    theta = 1.0 if rng.random() < 0.5 else -1.0
    x = 2.0
    belief = problem.prior(x)
    planner.reset()
    total = 0.0
    for _ in range(steps):
        u, _ = planner.act(belief, planner_rng)
        total += _gain_reward(problem.data, np.array([x]), np.zeros((1, 1)), u)
        x, z = gain_observe(problem.data, x, theta, u, world)
        belief = GaussianBelief(*gain_update(problem.data, belief.mean, belief.cov, u, z))
    return total
