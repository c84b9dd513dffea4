"""Small belief MDPs with known answers, for testing the planners away from the box.

``DriftToZero``: a 1-D state observed exactly up to noise; the belief mean moves by the
input plus a random innovation; the reward is ``-|x|``. From ``x = 3`` with inputs in
``{-1, 0, 1}`` the best first action is ``-1``.

``UnknownGainSign``: ``x' = x + theta u + w``, ``z = x' + v``, with the gain ``theta``
unknown (prior ``N(0, 1)``, truly +1 or -1). The hyperstate ``(x, theta)`` has an exact
Kalman filter (the step is linear in it once ``u`` is known). Certainty-equivalent MPC
plans with ``theta_hat = 0``, so it sees no effect of any input and never moves (or
learns); a planner over beliefs sees that pushing once reveals the sign.
"""

from __future__ import annotations

import numpy as np

from planners.base import GaussianBelief, LinearL1Model


class DriftToZero:
    """A 1-D belief MDP: ``mean' = mean + u + sigma eps``, covariance fixed, reward ``-|x|``."""

    u_low = np.array([-1.0])
    u_high = np.array([1.0])

    def __init__(self, sigma: float = 0.1) -> None:
        self.sigma = sigma

    def generate(self, belief, u, rng):
        mean = belief.mean + u + self.sigma * rng.standard_normal(1)
        return GaussianBelief(mean, belief.cov), self.reward(belief, u)

    def propagate_mean(self, belief, u):
        return GaussianBelief(belief.mean + u, belief.cov)

    def reward(self, belief, u):
        return -abs(float(belief.mean[0]))

    def is_terminal(self, belief):
        return False


class FiniteActions:
    """Proposes one of a fixed set of actions uniformly (repeats are skipped by the tree)."""

    def __init__(self, actions) -> None:
        self.actions = [np.array([a], dtype=float) for a in actions]

    def __call__(self, belief, rng):
        return self.actions[int(rng.integers(len(self.actions)))]


class UnknownGainSign:
    """The unknown-gain-sign system as a belief MDP (exact Kalman filter on ``(x, theta)``)
    and a linearisable problem for certainty-equivalent MPC."""

    u_low = np.array([-1.0])
    u_high = np.array([1.0])

    def __init__(
        self, process_var: float = 0.01, meas_var: float = 0.01, input_weight: float = 0.1
    ) -> None:
        self.q = np.diag([process_var, 0.0])
        self.r = meas_var
        self.input_weight = input_weight

    def prior(self, x0: float) -> GaussianBelief:
        return GaussianBelief(np.array([x0, 0.0]), np.diag([1e-4, 1.0]))

    def update(self, belief: GaussianBelief, u: np.ndarray, z: float) -> GaussianBelief:
        """Kalman predict with ``F = [[1, u], [0, 1]]`` and update with ``H = [1, 0]``."""
        f = np.array([[1.0, float(u[0])], [0.0, 1.0]])
        mean = f @ belief.mean
        cov = f @ belief.cov @ f.T + self.q
        s = cov[0, 0] + self.r
        gain = cov[:, 0] / s
        mean = mean + gain * (z - mean[0])
        cov = cov - np.outer(gain, cov[0])
        return GaussianBelief(mean, 0.5 * (cov + cov.T))

    def observe(self, x: float, theta: float, u: np.ndarray, rng) -> tuple[float, float]:
        """One true step from ``(x, theta)``: the next state and its noisy observation."""
        nxt = x + theta * float(u[0]) + np.sqrt(self.q[0, 0]) * rng.standard_normal()
        return nxt, nxt + np.sqrt(self.r) * rng.standard_normal()

    def generate(self, belief, u, rng):
        x, theta = belief.mean + np.linalg.cholesky(belief.cov) @ rng.standard_normal(2)
        _, z = self.observe(x, theta, u, rng)
        return self.update(belief, u, z), self.reward(belief, u)

    def propagate_mean(self, belief, u):
        x, theta = belief.mean
        return GaussianBelief(np.array([x + theta * float(u[0]), theta]), belief.cov)

    def reward(self, belief, u):
        return -abs(float(belief.mean[0])) - self.input_weight * abs(float(u[0]))

    def is_terminal(self, belief):
        return False

    def linear_model(self, estimate) -> LinearL1Model:
        return LinearL1Model(
            a=np.eye(1),
            b=np.array([[float(estimate[1])]]),
            x0=np.array([float(estimate[0])]),
            state_weights=np.ones(1),
            input_weights=np.array([self.input_weight]),
            u_max=self.u_high.copy(),
        )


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
        total += -abs(x) - problem.input_weight * abs(float(u[0]))
        x, z = problem.observe(x, theta, u, world)
        belief = problem.update(belief, u, z)
    return total
