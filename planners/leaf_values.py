"""Value estimates for new leaves of a tree search (``estimate_value`` in MCTS.jl's terms),
as compiled plug-ins.

The authors' default is the reward of the leaf belief under the zero input, as if it were
received forever: ``R(b, 0) / (1 - discount)``. A rollout estimator is the usual
alternative: follow a proposal policy for the remaining depth with the problem's
generative model, then add that tail value.

The kernels that receive the model are inlined into the compiled search
(``inline="always"``): numba cannot cache them (they take functions as arguments), and each
separately compiled layer would optimise again all the code it calls, adding seconds to a
process's first decision.
"""

from __future__ import annotations

from numba import njit

from planners.base import TreeModel
from planners.tree_search import Plugin, zero_input


@njit(inline="always")
def immediate_value(params, model, mean, cov, remaining, rng):
    """``R(b, 0) / (1 - discount)``."""
    scale, zero = params
    return scale * model.reward(model.data, mean, zero)


def immediate_reward_value(model: TreeModel, discount: float) -> Plugin:
    """The leaf's reward with the zero input (clipped to the box), received forever."""
    return Plugin(immediate_value, (1.0 / (1.0 - discount), zero_input(model.u_low, model.u_high)))


@njit(inline="always")
def rollout_value(params, model, mean, cov, remaining, rng):
    """The discounted return of the policy over ``remaining`` steps of the generative
    model, plus the immediate-reward value where the rollout ends (0 at a terminal)."""
    discount, scale, zero, policy, policy_params = params
    total, weight = 0.0, 1.0
    for _ in range(remaining):
        if model.is_terminal(model.data, mean, cov):
            return total
        u = policy(policy_params, model, mean, cov, rng)
        normals = rng.standard_normal(model.noise_size)
        mean, cov, r = model.generate(model.data, mean, cov, u, normals)
        total += weight * r
        weight *= discount
    if model.is_terminal(model.data, mean, cov):
        return total
    return total + weight * scale * model.reward(model.data, mean, zero)


def rollout_value_estimate(model: TreeModel, policy: Plugin, discount: float) -> Plugin:
    """Rollouts of ``policy`` (a ``next_action`` plug-in), so a rollout of depth 0 is
    :func:`immediate_reward_value`."""
    zero = zero_input(model.u_low, model.u_high)
    params = (float(discount), 1.0 / (1.0 - discount), zero, policy.kernel, policy.params)
    return Plugin(rollout_value, params)
