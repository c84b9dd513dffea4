"""Value estimates for new leaves of a tree search (``estimate_value`` in MCTS.jl's terms).

The authors' default is the reward of the leaf belief under the zero input, as if it were
received forever: ``R(b, 0) / (1 - discount)``. A rollout estimator is the usual
alternative: follow a policy for the remaining depth with the problem's generative model.
"""

from __future__ import annotations

import numpy as np

from planners.base import BeliefMDP, GaussianBelief
from planners.tree_search import ActionGenerator


class ImmediateRewardValue:
    """``R(b, 0) / (1 - discount)``: the leaf's reward with the zero input, forever."""

    def __init__(self, problem: BeliefMDP, discount: float) -> None:
        self.problem = problem
        self.scale = 1.0 / (1.0 - discount)
        self.zero = np.clip(np.zeros_like(problem.u_low), problem.u_low, problem.u_high)

    def __call__(self, belief: GaussianBelief, remaining: int, rng: np.random.Generator) -> float:
        """The leaf's value (``remaining`` and ``rng`` are unused)."""
        return self.scale * self.problem.reward(belief, self.zero)


class RolloutValue:
    """The discounted return of ``policy`` over the remaining depth, simulated with the
    problem's generative model, plus the immediate-reward value at the rollout's end (so a
    rollout of depth 0 is :class:`ImmediateRewardValue`)."""

    def __init__(self, problem: BeliefMDP, policy: ActionGenerator, discount: float) -> None:
        self.problem = problem
        self.policy = policy
        self.discount = discount
        self.tail = ImmediateRewardValue(problem, discount)

    def __call__(self, belief: GaussianBelief, remaining: int, rng: np.random.Generator) -> float:
        """One rollout's discounted return from ``belief``."""
        total, weight = 0.0, 1.0
        for _ in range(remaining):
            if self.problem.is_terminal(belief):
                return total
            belief, r = self.problem.generate(belief, self.policy(belief, rng), rng)
            total += weight * r
            weight *= self.discount
        if self.problem.is_terminal(belief):
            return total
        return total + weight * self.tail(belief, 0, rng)
