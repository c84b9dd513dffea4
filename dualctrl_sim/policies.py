"""Named policies (planner + what it observes + how its filter is tuned), and loading of a
user's own planner class given as ``package.module:ClassName``."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import ConfigError, Scenario
from planners.base import Planner
from planners.mpc import MPCPlanner, MPCSettings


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
    return MPCPlanner(problem, MPCSettings(horizon=problem.scenario.mpc_horizon))


POLICIES: dict[str, Callable[[BoxPushProblem], PolicySetup]] = {
    "mpc": lambda p: PolicySetup("mpc", _mpc(p)),
    "mpc-oracle": lambda p: PolicySetup("mpc-oracle", _mpc(p), observes_truth=True),
    "mpc-cautious": lambda p: PolicySetup(
        "mpc-cautious", _mpc(p), filter_noise_factor=p.scenario.cautious_noise_factor
    ),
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
