"""Named policies (planner + what it observes + how its filter is tuned), and loading of a
user's own planner class given as ``package.module:ClassName``."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from dualctrl_sim.external_policies import outside_planner
from dualctrl_sim.model import N_HYPER, N_INPUT, N_STATE
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import ConfigError, Scenario
from planners.actions import (
    diagonal_actions,
    mixed_actions,
    mpc_actions,
    mpc_mean_actions,
    uniform_actions,
)
from planners.base import GaussianBelief, Planner, Plugin
from planners.bounding import bounded_actions
from planners.dual_mpc import DualMPCPlanner
from planners.l1_simplex import SimplexL1MPC
from planners.leaf_values import (
    immediate_reward_value,
    mpc_plan_value,
    mpc_rollout_value_estimate,
    rollout_value_estimate,
)
from planners.mcts import mcts_settings
from planners.mpc import L1MPC, MPCPlanner, MPCSettings
from planners.qmdp import qmdp_settings
from planners.rollout import RolloutPlanner
from planners.tree_search import SearchSettings, TreeSearchPlanner

# What of the true hyperstate an oracle is handed in place of its belief: all of it (the
# paper's MPC oracle), or the parameters or the physical state alone (the references that
# split the oracle's margin into what knowing each is worth).
KNOWN = {
    "nothing": slice(0, 0),
    "everything": slice(0, N_HYPER),
    "parameters": slice(N_STATE, N_HYPER),
    "state": slice(0, N_STATE),
}


@dataclass(frozen=True)
class PolicySetup:
    """A planner and how the episode feeds it: ``knows`` which part of the true hyperstate
    replaces the belief's (``KNOWN``; "everything" for the oracle), ``filter_noise_factor``
    inflates the process noise of the episode's UKF (cautious MPC)."""

    name: str
    planner: Planner
    knows: str = "nothing"
    filter_noise_factor: float = 1.0

    def seen(self, belief: GaussianBelief, truth: np.ndarray) -> GaussianBelief:
        """What the planner decides on: the belief, with the known part of the truth in
        place of its mean (and no uncertainty left about it)."""
        part = KNOWN[self.knows]
        if part.stop == part.start:
            return belief
        mean, cov = belief.mean.copy(), belief.cov.copy()
        mean[part] = truth[part]
        cov[part, :] = 0.0
        cov[:, part] = 0.0
        return GaussianBelief(mean, cov)


def _mpc(problem: BoxPushProblem) -> MPCPlanner:
    """Certainty-equivalent MPC over the scenario's ``mpc_horizon``, its LP solved by the
    scenario's ``mpc_solver``: the exact compiled simplex (the default) or OSQP."""
    scenario = problem.scenario
    solver = {"simplex": SimplexL1MPC, "osqp": L1MPC}[scenario.mpc_solver]
    return MPCPlanner(problem, MPCSettings(horizon=scenario.mpc_horizon), solver)


def _tree(
    problem: BoxPushProblem, configure: Callable[[SearchSettings], SearchSettings]
) -> TreeSearchPlanner:
    """A tree planner as in the paper: new actions random in the input box (as
    ``tree_random_actions`` says), or with probability ``tree_mpc_probability`` MPC's at a
    hyperstate sampled from the node's belief; leaves valued by ``tree_leaf_value`` (a
    rollout follows the random proposal). With ``tree_bounding`` the probabilistic bounding
    heuristic filters those proposals (as the authors' code did)."""
    scenario = problem.scenario
    settings = configure(scenario.search_settings())
    model = problem.tree_model()
    random = diagonal_actions() if scenario.tree_random_actions == "diagonal" else uniform_actions()
    mpc = mpc_actions(N_STATE, N_INPUT, scenario.mpc_horizon)
    actions = mixed_actions(random, mpc, scenario.tree_mpc_probability)
    counters = {}
    if scenario.tree_bounding:
        actions = _bounding(problem, actions)
        bound_counts = actions.params[-1]  # [calls, accepted, exhausted]
        counters = {
            "bound_accepted": lambda: int(bound_counts[1]),
            "bound_exhausted": lambda: int(bound_counts[2]),
        }
    value = _leaf_value(problem, random, settings.discount)
    planner = TreeSearchPlanner(model, actions, value, settings)
    counters |= _counted("mpc_proposal", mpc.params[-1])
    if scenario.tree_leaf_value in ("mpc", "mpc-rollout"):
        counters |= _counted("leaf_plan", value.params[-1])
    planner.counters = counters
    return planner


def _leaf_value(problem: BoxPushProblem, random: Plugin, discount: float) -> Plugin:
    """The leaf value the scenario's ``tree_leaf_value`` names (a random rollout follows the
    random proposal; the MPC values plan ``mpc_horizon`` steps)."""
    scenario, model = problem.scenario, problem.tree_model()
    kind, horizon = scenario.tree_leaf_value, scenario.mpc_horizon
    if kind == "rollout":
        return rollout_value_estimate(model, random, discount)
    if kind == "mpc":
        return mpc_plan_value(model, N_STATE, N_INPUT, horizon, discount)
    if kind == "mpc-rollout":
        return mpc_rollout_value_estimate(
            model, N_STATE, N_INPUT, horizon, scenario.tree_rollout_depth, discount
        )
    return immediate_reward_value(model, discount)


def _counted(name: str, counts: np.ndarray) -> dict[str, Callable[[], int]]:
    """The running counts ``[plans, failures]`` of a plug-in that plans MPC, as counters
    ``name + "s"`` and ``name + "_failures"``."""
    return {f"{name}s": lambda: int(counts[0]), f"{name}_failures": lambda: int(counts[1])}


def _over_ce_mpc(
    problem: BoxPushProblem, kind: type, settings: Any, value_name: str
) -> RolloutPlanner | DualMPCPlanner:
    """A planner of ``kind`` over certainty-equivalent MPC at the belief mean, valuing a
    belief by the MPC plan's value at its mean (counted as ``value_name``)."""
    scenario, model = problem.scenario, problem.tree_model()
    base = mpc_mean_actions(N_STATE, N_INPUT, scenario.mpc_horizon)
    value = mpc_plan_value(model, N_STATE, N_INPUT, scenario.mpc_horizon, settings.discount)
    planner = kind(model, base, value, settings)
    planner.counters = _counted("mpc_step", base.params[-1]) | _counted(
        value_name, value.params[-1]
    )
    return planner


def _rollout(problem: BoxPushProblem) -> RolloutPlanner:
    """The rollout planner over certainty-equivalent MPC, its rollouts ended by the MPC
    plan's value."""
    return _over_ce_mpc(problem, RolloutPlanner, problem.scenario.rollout_settings(), "tail_plan")


def _dual_mpc(problem: BoxPushProblem) -> DualMPCPlanner:
    """The explicit dual MPC over certainty-equivalent MPC."""
    return _over_ce_mpc(problem, DualMPCPlanner, problem.scenario.dual_mpc_settings(), "value_plan")


def _bounding(problem: BoxPushProblem, candidates: Plugin) -> Plugin:
    """The bounding heuristic on ``candidates``: the norm of the next positions and
    velocities within ``state_bound`` at ``tree_bound_confidence``, the belief's samples
    truncated at the parameter bounds, the process noise on the state as the noise."""
    scenario = problem.scenario
    free = np.full(N_STATE, np.inf)
    return bounded_actions(
        candidates,
        bounded=np.arange(N_STATE),
        lower=np.concatenate([-free, scenario.param_lower]),
        upper=np.concatenate([free, scenario.param_upper]),
        noise_cov=scenario.process_cov()[:N_STATE, :N_STATE],
        bound=scenario.state_bound,
        confidence=scenario.tree_bound_confidence,
        max_actions=scenario.tree_bound_actions,
        samples=scenario.tree_bound_samples,
        fallback=scenario.tree_bound_fallback,
    )


POLICIES: dict[str, Callable[[BoxPushProblem], PolicySetup]] = {
    "mpc": lambda p: PolicySetup("mpc", _mpc(p)),
    "mpc-oracle": lambda p: PolicySetup("mpc-oracle", _mpc(p), knows="everything"),
    "mpc-param-oracle": lambda p: PolicySetup("mpc-param-oracle", _mpc(p), knows="parameters"),
    "mpc-state-oracle": lambda p: PolicySetup("mpc-state-oracle", _mpc(p), knows="state"),
    "mpc-cautious": lambda p: PolicySetup(
        "mpc-cautious", _mpc(p), filter_noise_factor=p.scenario.cautious_noise_factor
    ),
    "mcts": lambda p: PolicySetup("mcts", _tree(p, mcts_settings)),
    "qmdp": lambda p: PolicySetup("qmdp", _tree(p, qmdp_settings)),
    "rollout": lambda p: PolicySetup("rollout", _rollout(p)),
    "dual-mpc": lambda p: PolicySetup("dual-mpc", _dual_mpc(p)),
}


def build_policy(name: str, scenario: Scenario) -> PolicySetup:
    """The policy called ``name``: a built-in one, or ``package.module:ClassName`` — a class
    implementing ``planners.base.Planner``, constructed as ``ClassName(problem)`` with the
    scenario's ``BoxPushProblem`` (which also carries ``problem.scenario``); or a policy
    from outside (``dualctrl_sim.external_policies``: ``sb3:PATH.zip``, or
    ``package.module:function`` for a callable that is not a class)."""
    problem = BoxPushProblem(scenario)
    if name in POLICIES:
        return POLICIES[name](problem)
    outside = outside_planner(name, scenario)  # sb3:PATH.zip, package.module:function
    if outside is not None:
        return PolicySetup(name, outside)
    cls = user_planner_class(name)
    try:
        planner = cls(problem)
    except Exception as exc:
        raise ConfigError(f"planner {name!r}: construction failed: {exc}") from None
    if not isinstance(planner, Planner):
        raise ConfigError(f"planner {name!r}: needs act(belief, rng) and reset() methods")
    return PolicySetup(name, planner)


def user_planner_class(name: str) -> type:
    """The class a ``package.module:ClassName`` planner name names (imported now, so that a
    name that cannot be resolved is one ConfigError before any work)."""
    if ":" not in name:
        raise ConfigError(
            f"unknown planner {name!r}; choose from {sorted(POLICIES)} "
            "or give package.module:ClassName"
        )
    module_name, _, class_name = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(f"planner {name!r}: cannot import {module_name!r} ({exc})") from None
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise ConfigError(f"planner {name!r}: module {module_name!r} has no class {class_name!r}")
    return cls
