"""Value estimates for new leaves of a tree search (``estimate_value`` in MCTS.jl's terms),
as compiled plug-ins.

The authors' default is the reward of the leaf belief under the zero input, as if it were
received forever: ``R(b, 0) / (1 - discount)``. A rollout estimator is the usual
alternative: follow a proposal policy for the remaining depth with the problem's
generative model, then add that tail value. Two values use MPC inside the search (this
benchmark's addition, beyond the paper): the discounted return of the certainty-equivalent
MPC plan from the leaf belief's mean (:func:`mpc_plan_value`), and a closed-loop MPC
rollout through the generative model, belief updates included, ended by that plan value
(:func:`mpc_rollout_value_estimate`).

The kernels that call the model's kernels or other plug-ins are templates
(:mod:`planners.specialise`): written out into the search that uses them and inlined there,
so that the whole search is one cached kernel.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planners.actions import plan_mpc
from planners.base import ModelValues, Plugin, TreeModel
from planners.l1_simplex import new_workspace
from planners.specialise import specialise, template
from planners.tree_search import zero_input


@template
def immediate_value(params, model, mean, cov, remaining, rng):
    """``R(b, 0) / (1 - discount)``."""
    scale, zero = params
    return scale * model.reward(model.data, mean, cov, zero)


def immediate_reward_value(model: TreeModel, discount: float) -> Plugin:
    """The leaf's reward with the zero input (clipped to the box), received forever."""
    return Plugin(immediate_value, (1.0 / (1.0 - discount), zero_input(model.u_low, model.u_high)))


@template
def rollout_value(params, model, mean, cov, remaining, rng, *, policy):
    """The discounted return of the policy over ``remaining`` steps of the generative
    model, plus the immediate-reward value where the rollout ends (0 at a terminal)."""
    discount, scale, zero, policy_params = params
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
    return total + weight * scale * model.reward(model.data, mean, cov, zero)


def rollout_value_estimate(model: TreeModel, policy: Plugin, discount: float) -> Plugin:
    """Rollouts of ``policy`` (a ``next_action`` plug-in), so a rollout of depth 0 is
    :func:`immediate_reward_value`."""
    zero = zero_input(model.u_low, model.u_high)
    params = (float(discount), 1.0 / (1.0 - discount), zero, policy.params)
    return Plugin(rollout_value, params, (("policy", policy),))


@njit(inline="always")
def _plan_return(work, x0, wx, wu, discount, tail_scale):
    """The discounted return of the MPC plan in ``work`` from the state ``x0`` under the L1
    reward ``-(wx.|x| + wu.|u|)`` of its linearisation: the ``H`` planned steps, then the
    final state's reward with the zero input received forever (``tail_scale = 1 / (1 -
    discount)``, the paper's leaf value, at the plan's end)."""
    inputs, states = work.inputs, work.states
    horizon = inputs.shape[0]
    total, weight = 0.0, 1.0
    for k in range(horizon):
        x = x0 if k == 0 else states[k - 1]
        cost = 0.0
        for i in range(x.shape[0]):
            cost += wx[i] * abs(x[i])
        for i in range(inputs.shape[1]):
            cost += wu[i] * abs(inputs[k, i])
        total -= weight * cost
        weight *= discount
    cost = 0.0
    for i in range(x0.shape[0]):
        cost += wx[i] * abs(states[horizon - 1, i])
    return total - weight * tail_scale * cost


@template
def _mpc_value_at(work, model, mean, cov, discount, tail_scale, zero, counts):
    """The MPC plan's discounted return from ``mean`` (0 at a terminal belief); where the
    plan fails, the immediate-reward value, counted in ``counts[1]``."""
    if model.is_terminal(model.data, mean, cov):
        return 0.0
    counts[0] += 1
    x0, wx, wu, ok = plan_mpc(work, model, mean)
    if ok:
        return _plan_return(work, x0, wx, wu, discount, tail_scale)
    counts[1] += 1
    return tail_scale * model.reward(model.data, mean, cov, zero)


@template
def mpc_value(params, model, mean, cov, remaining, rng):
    """The discounted return of the certainty-equivalent MPC plan from the leaf's mean."""
    work, discount, tail_scale, zero, counts = params
    return _mpc_value_at(work, model, mean, cov, discount, tail_scale, zero, counts)


def mpc_plan_value(
    model: TreeModel, states: int, inputs: int, horizon: int, discount: float
) -> Plugin:
    """A leaf valued by the certainty-equivalent MPC plan of ``horizon`` steps at the leaf
    belief's mean, for a model whose linearisation has ``states`` states and ``inputs``
    inputs: its discounted return under the linearisation's L1 reward, plus the final
    state's reward received forever. ``params[-1]`` counts plans and failed plans (valued
    as :func:`immediate_reward_value` values them)."""
    params = (new_workspace(states, inputs, horizon), float(discount), 1.0 / (1.0 - discount),
              zero_input(model.u_low, model.u_high), np.zeros(2, np.int64))  # fmt: skip
    return Plugin(mpc_value, params)


@template
def mpc_rollout_value(params, model, mean, cov, remaining, rng):
    """``depth`` closed-loop steps of certainty-equivalent MPC through the generative model
    (each step planned at the current belief's mean, the belief updated), then the MPC
    plan's value at the belief reached; 0 from a terminal belief on."""
    work, depth, discount, tail_scale, zero, counts = params
    total, weight = 0.0, 1.0
    for _ in range(depth):
        if model.is_terminal(model.data, mean, cov):
            return total
        counts[0] += 1
        u = zero
        if plan_mpc(work, model, mean)[3]:
            u = work.inputs[0].copy()
        else:
            counts[1] += 1
        normals = rng.standard_normal(model.noise_size)
        mean, cov, r = model.generate(model.data, mean, cov, u, normals)
        total += weight * r
        weight *= discount
    end = _mpc_value_at(work, model, mean, cov, discount, tail_scale, zero, counts)
    return total + weight * end


def mpc_rollout_value_estimate(
    model: TreeModel, states: int, inputs: int, horizon: int, depth: int, discount: float
) -> Plugin:
    """A leaf valued by ``depth`` closed-loop MPC steps through the belief MDP, then the
    MPC plan's value (:func:`mpc_plan_value`); depth 0 is that plan value. ``params[-1]``
    counts plans and failed plans (a failed step applies the zero input)."""
    if depth < 0:
        raise ValueError(f"depth must be non-negative, got {depth}")
    params = (new_workspace(states, inputs, horizon), int(depth), float(discount),
              1.0 / (1.0 - discount), zero_input(model.u_low, model.u_high),
              np.zeros(2, np.int64))  # fmt: skip
    return Plugin(mpc_rollout_value, params)


@template
def _value(model, params, mean, cov, remaining, rng, *, estimate):
    return estimate(params, model, mean, cov, remaining, rng)


def leaf_value(
    plugin: Plugin,
    model: TreeModel,
    mean: np.ndarray,
    cov: np.ndarray,
    remaining: int,
    rng: np.random.Generator,
) -> float:
    """The value ``plugin`` gives a leaf ``N(mean, cov)`` of ``model`` with ``remaining``
    levels of depth left, called from Python as a search calls it."""
    kernel = specialise(_value, {"estimate": plugin}, model)
    return kernel(ModelValues.of(model), plugin.params, mean, cov, remaining, rng)
