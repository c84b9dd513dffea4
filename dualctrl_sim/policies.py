"""Named policies (planner + what it observes + how its filter is tuned), and loading of a
user's own planner class given as ``package.module:ClassName``."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dualctrl_sim.model import N_INPUT, N_STATE
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import ConfigError, Scenario
from planners.actions import diagonal_actions, mixed_actions, mpc_actions, uniform_actions
from planners.base import Planner
from planners.bounding import bounded_actions
from planners.l1_simplex import SimplexL1MPC
from planners.leaf_values import immediate_reward_value, rollout_value_estimate
from planners.mcts import MCTSPlanner
from planners.mpc import L1MPC, MPCPlanner, MPCSettings
from planners.qmdp import QMDPPlanner
from planners.tree_search import Plugin, TreeSearchPlanner


@dataclass(frozen=True)
class PolicySetup:
    """A planner and how the episode feeds it: ``observes_truth`` hands it the true
    hyperstate instead of the belief (the oracle); ``filter_noise_factor`` inflates the
    process noise of the episode's UKF (cautious MPC)."""

    name: str
    planner: Planner
    observes_truth: bool = False
    filter_noise_factor: float = 1.0


def _mpc(problem: BoxPushProblem) -> MPCPlanner:
    """Certainty-equivalent MPC over the scenario's ``mpc_horizon``, its LP solved by the
    scenario's ``mpc_solver``: the exact compiled simplex (the default) or OSQP."""
    scenario = problem.scenario
    solver = {"simplex": SimplexL1MPC, "osqp": L1MPC}[scenario.mpc_solver]
    return MPCPlanner(problem, MPCSettings(horizon=scenario.mpc_horizon), solver)


def _tree(
    problem: BoxPushProblem, planner_class: type[MCTSPlanner] | type[QMDPPlanner]
) -> TreeSearchPlanner:
    """A tree planner as in the paper: new actions random in the input box (as
    ``tree_random_actions`` says), or with probability ``tree_mpc_probability`` MPC's at a
    hyperstate sampled from the node's belief; leaves valued by ``tree_leaf_value`` (a
    rollout follows the random proposal). With ``tree_bounding`` the probabilistic bounding
    heuristic filters those proposals (as the authors' code did)."""
    scenario = problem.scenario
    settings = scenario.search_settings()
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
    if scenario.tree_leaf_value == "rollout":
        value = rollout_value_estimate(model, random, settings.discount)
    else:
        value = immediate_reward_value(model, settings.discount)
    planner = planner_class(model, actions, value, settings)
    counts = mpc.params[-1]  # [calls, failures] of the MPC proposal
    planner.counters = {
        "mpc_proposals": lambda: int(counts[0]),
        "mpc_proposal_failures": lambda: int(counts[1]),
    } | counters
    return planner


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
    "mpc-oracle": lambda p: PolicySetup("mpc-oracle", _mpc(p), observes_truth=True),
    "mpc-cautious": lambda p: PolicySetup(
        "mpc-cautious", _mpc(p), filter_noise_factor=p.scenario.cautious_noise_factor
    ),
    "mcts": lambda p: PolicySetup("mcts", _tree(p, MCTSPlanner)),
    "qmdp": lambda p: PolicySetup("qmdp", _tree(p, QMDPPlanner)),
}


def build_policy(name: str, scenario: Scenario) -> PolicySetup:
    """The policy called ``name``: a built-in one, or ``package.module:ClassName`` — a class
    implementing ``planners.base.Planner``, constructed as ``ClassName(problem)`` with the
    scenario's ``BoxPushProblem`` (which also carries ``problem.scenario``)."""
    problem = BoxPushProblem(scenario)
    if name in POLICIES:
        return POLICIES[name](problem)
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
    if cls is None:
        raise ConfigError(f"planner {name!r}: module {module_name!r} has no {class_name!r}")
    try:
        planner = cls(problem)
    except Exception as exc:
        raise ConfigError(f"planner {name!r}: construction failed: {exc}") from None
    if not isinstance(planner, Planner):
        raise ConfigError(f"planner {name!r}: needs act(belief, rng) and reset() methods")
    return PolicySetup(name, planner)
