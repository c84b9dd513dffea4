"""Action proposals for tree search (``next_action`` in MCTS.jl's terms), as compiled
plug-ins.

The paper's proposal (Section "Implementation Details") is epsilon-greedy: with probability
0.8 an action drawn uniformly from the input box, each input independently, otherwise the
certainty-equivalent MPC action for a hyperstate sampled from the node's belief. Each piece
is a :class:`~planners.tree_search.Plugin`, and :func:`mixed_actions` combines any two, so
other proposals (the bounding heuristic) plug in the same way.

The kernels that call the model's kernels or other plug-ins are templates
(:mod:`planners.specialise`): written out into the search that uses them and inlined there,
so that the whole search is one cached kernel.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planners.base import ModelValues, Plugin, TreeModel
from planners.l1_simplex import OPTIMAL, model_check, new_workspace, solve_kernel
from planners.specialise import specialise, template
from planners.tree_search import zero_input


@njit(inline="always")
def uniform_action(params, model, mean, cov, rng):
    """Every input drawn independently and uniformly from the model's input box."""
    low, high = model.u_low, model.u_high
    return low + (high - low) * rng.random(low.size)


def uniform_actions() -> Plugin:
    """The uniform proposal."""
    return Plugin(uniform_action, ())


@njit(inline="always")
def diagonal_action(params, model, mean, cov, rng):
    """One uniform number for all inputs: a point on the input box's main diagonal."""
    low, high = model.u_low, model.u_high
    return low + (high - low) * rng.random()


def diagonal_actions() -> Plugin:
    """The random proposal of the authors' code, which drew one number for all three
    inputs (``fRange*(2*rand()-1)*ones(nu)``): kept to reproduce it, not as a default."""
    return Plugin(diagonal_action, ())


@njit(cache=True)
def psd_cholesky(cov):
    """A lower-triangular ``L`` with ``L L^T = cov`` for a positive semi-definite ``cov``:
    Cholesky's method, where a pivot that is not positive (a direction without variance,
    or rounding below zero) leaves its column zero instead of failing."""
    n = cov.shape[0]
    root = np.zeros((n, n))
    for j in range(n):
        pivot = cov[j, j]
        for k in range(j):
            pivot -= root[j, k] * root[j, k]
        if pivot <= 1e-300:
            continue
        d = np.sqrt(pivot)
        root[j, j] = d
        for i in range(j + 1, n):
            s = cov[i, j]
            for k in range(j):
                s -= root[i, k] * root[j, k]
            root[i, j] = s / d
    return root


@njit(cache=True)
def sample_belief(mean, cov, rng):
    """A draw from ``N(mean, cov)`` (through :func:`psd_cholesky`)."""
    return mean + psd_cholesky(cov) @ rng.standard_normal(mean.size)


@template
def plan_mpc(work, model, state):
    """Plan certainty-equivalent MPC exactly (compiled simplex) on the model's linearisation
    at the hyperstate ``state``: the plan in ``work.inputs`` and ``work.states``; returns
    the linearisation's L1 weights and whether the plan is certified optimal (False for a
    model that is not finite, or a failed solve)."""
    a, b, x0, wx, wu, umax = model.linearise(model.data, state)
    if model_check(a, b, x0, wx, wu, umax) != 0:
        return x0, wx, wu, False
    status = solve_kernel(
        a, b, x0, wx, wu, umax, work.tab, work.fwork, work.iwork, work.powers,
        work.max_iter, work.inputs, work.states, work.info,
    )  # fmt: skip
    return x0, wx, wu, status == OPTIMAL


@template
def mpc_action(params, model, mean, cov, rng):
    """MPC's first input on the model's linearisation at a hyperstate sampled from the
    belief (the authors' code's proposal, ``SMPC_2D.jl``); the zero input (clipped to the
    box) when the plan fails. ``params[-1]`` counts calls and failures."""
    work, counts = params
    counts[0] += 1
    if plan_mpc(work, model, sample_belief(mean, cov, rng))[3]:
        return work.inputs[0].copy()
    counts[1] += 1
    return zero_input(model.u_low, model.u_high)


def mpc_actions(states: int, inputs: int, horizon: int) -> Plugin:
    """The MPC proposal for a model whose linearisation has ``states`` states and
    ``inputs`` inputs, planning ``horizon`` steps ahead. Its ``params[-1]`` is the array
    ``[calls, failures]``, counted over the plug-in's life."""
    return Plugin(mpc_action, (new_workspace(states, inputs, horizon), np.zeros(2, np.int64)))


@template
def mpc_mean_action(params, model, mean, cov, rng):
    """Certainty-equivalent MPC's first input: planned at the belief's mean (as the ``mpc``
    baseline plans); the zero input when the plan fails. ``params[-1]`` counts calls and
    failures."""
    work, counts = params
    counts[0] += 1
    if plan_mpc(work, model, mean)[3]:
        return work.inputs[0].copy()
    counts[1] += 1
    return zero_input(model.u_low, model.u_high)


def mpc_mean_actions(states: int, inputs: int, horizon: int) -> Plugin:
    """Certainty-equivalent MPC as a policy plug-in (the base policy of rollouts), with the
    counters of :func:`mpc_actions`."""
    work = new_workspace(states, inputs, horizon)
    return Plugin(mpc_mean_action, (work, np.zeros(2, np.int64)))


@template
def mixed_action(params, model, mean, cov, rng, *, primary, alternative):
    """The alternative proposal with the given probability, otherwise the primary one."""
    probability, primary_params, alternative_params = params
    if rng.random() < probability:
        return alternative(alternative_params, model, mean, cov, rng)
    return primary(primary_params, model, mean, cov, rng)


def mixed_actions(primary: Plugin, alternative: Plugin, probability: float) -> Plugin:
    """``alternative`` with probability ``probability``, otherwise ``primary``: the paper's
    proposal is ``mixed_actions(uniform_actions(), mpc_actions(6, 3, 12), 0.2)``."""
    if not 0.0 <= probability <= 1.0:
        raise ValueError(f"probability must be in [0, 1], got {probability}")
    params = (float(probability), primary.params, alternative.params)
    return Plugin(mixed_action, params, (("primary", primary), ("alternative", alternative)))


@template
def _propose(model, params, mean, cov, rng, *, proposal):
    return proposal(params, model, mean, cov, rng)


def propose(
    plugin: Plugin, model: TreeModel, mean: np.ndarray, cov: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """The action ``plugin`` proposes at the belief ``N(mean, cov)`` of ``model``, called
    from Python as a search calls it (to test or inspect a proposal)."""
    kernel = specialise(_propose, {"proposal": plugin}, model)
    return kernel(ModelValues.of(model), plugin.params, mean, cov, rng)
