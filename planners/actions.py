"""Action proposals for tree search (``next_action`` in MCTS.jl's terms).

The paper's proposal (Section "Implementation Details") is epsilon-greedy: with probability
0.8 an action drawn uniformly from the input box, otherwise the certainty-equivalent MPC
action for a hyperstate sampled from the node's belief. Each piece is a callable
``(belief, rng) -> u`` so that others (the bounding heuristic) plug in the same way.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from planners.base import GaussianBelief, LinearisableProblem, LinearL1Model
from planners.mpc import MPCSolution
from planners.tree_search import ActionGenerator


class UniformActions:
    """Every input drawn independently and uniformly from ``[u_low, u_high]``."""

    def __init__(self, u_low: np.ndarray, u_high: np.ndarray) -> None:
        self.u_low = np.asarray(u_low, dtype=float)
        self.width = np.asarray(u_high, dtype=float) - self.u_low
        if not np.all(np.isfinite(self.width)) or np.any(self.width < 0):
            raise ValueError("uniform actions need a finite, non-empty input box")

    def __call__(self, belief: GaussianBelief, rng: np.random.Generator) -> np.ndarray:
        """A uniform draw from the input box (``belief`` is unused)."""
        return self.u_low + self.width * rng.random(self.u_low.size)


class MPCSolver(Protocol):
    """What :class:`MPCActions` needs of an MPC solver (``planners.mpc.L1MPC`` or any
    other exact solver of the same LP)."""

    def solve(self, model: LinearL1Model) -> MPCSolution:
        """Plan on ``model``."""
        ...


def sample_belief(belief: GaussianBelief, rng: np.random.Generator) -> np.ndarray:
    """A draw from ``N(mean, cov)``; a covariance that is not numerically positive
    definite is sampled through its eigen-decomposition with negative eigenvalues zeroed."""
    z = rng.standard_normal(belief.mean.size)
    try:
        return belief.mean + np.linalg.cholesky(belief.cov) @ z
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(belief.cov)
        return belief.mean + v @ (np.sqrt(np.maximum(w, 0.0)) * z)


class MPCActions:
    """The first input of certainty-equivalent MPC planned at a hyperstate sampled from the
    belief (the problem maps the sample to its linear model, truncating it to its domain).
    ``calls`` counts the solves; ``solver.fallbacks`` those that failed."""

    def __init__(self, problem: LinearisableProblem, solver: MPCSolver) -> None:
        self.problem = problem
        self.solver = solver
        self.calls = 0

    def __call__(self, belief: GaussianBelief, rng: np.random.Generator) -> np.ndarray:
        """MPC's first input at a sample of ``belief``."""
        self.calls += 1
        return self.solver.solve(self.problem.linear_model(sample_belief(belief, rng))).u0


class MixedActions:
    """``alternative`` with probability ``probability``, otherwise ``primary``: the paper's
    epsilon-greedy proposal is ``MixedActions(UniformActions(...), MPCActions(...), 0.2)``."""

    def __init__(
        self, primary: ActionGenerator, alternative: ActionGenerator, probability: float
    ) -> None:
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"probability must be in [0, 1], got {probability}")
        self.primary = primary
        self.alternative = alternative
        self.probability = probability

    def __call__(self, belief: GaussianBelief, rng: np.random.Generator) -> np.ndarray:
        """One proposal from either generator."""
        if rng.random() < self.probability:
            return self.alternative(belief, rng)
        return self.primary(belief, rng)
