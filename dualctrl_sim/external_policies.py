"""Policies from outside the benchmark as planners: a Stable-Baselines3 model, or any
callable ``observation -> action``, run in the episode like every planner (timed, checked,
stored, reported).

Planner names:

- ``sb3:PATH.zip``: a model saved by Stable-Baselines3's ``model.save`` (PPO by default);
  ``sb3:ALGORITHM:PATH.zip`` names another algorithm of ``stable_baselines3`` or
  ``sb3_contrib`` (``sb3:SAC:model.zip``, ``sb3:RecurrentPPO:model.zip``). It sees the
  Gymnasium env's observation (``dualctrl_sim.observation``): the ``measurement`` view if its
  observation space has the measurement's size, the ``belief`` view (``BeliefObservation``'s)
  if it has that one's. A ``VecNormalize`` saved beside it as ``PATH.vecnormalize.pkl``
  normalises its observations as in training. It acts deterministically, its recurrent state
  (if any) carried through the episode. Needs the ``rl`` extra.
- ``package.module:function``: any callable that is not a class (a class is a planner,
  ``policies.user_planner_class``), called with the ``belief`` view; the measurement is its
  first ``len(channels)`` entries. An object with a ``reset()`` method is reset at the start
  of each episode.

The planner keeps the last measurement the episode showed it (``ObservingPlanner``) and
builds the view with the same functions as the env, so a policy sees in the benchmark what
it saw in training.
"""

from __future__ import annotations

import functools
import importlib
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.observation import (
    VIEWS,
    belief_view,
    measurement_view,
    no_measurement,
    view_space,
)
from dualctrl_sim.scenario import ConfigError, Scenario
from planners.base import GaussianBelief

SB3_PREFIX = "sb3:"
SB3_DEFAULT_ALGORITHM = "PPO"
SB3_MODULES = ("stable_baselines3", "sb3_contrib")
NORMALISER_SUFFIX = ".vecnormalize.pkl"
RL_EXTRA = "pip install 'dualctrl[rl]'"


class ObservationPolicyPlanner:
    """A policy on one view of the observation (``observation.VIEWS``) as a planner
    (``planners.base.ObservingPlanner``): ``act`` builds the view from the last measurement
    and the belief and asks ``policy`` for the input."""

    def __init__(self, policy: Callable[[np.ndarray], Any], view: str, scenario: Scenario) -> None:
        if view not in VIEWS:
            raise ValueError(f"unknown view {view!r} (known: {VIEWS})")
        self.policy, self.view = policy, view
        self._none = no_measurement(scenario)
        self._measurement = self._none

    def reset(self) -> None:
        """No measurement yet; the policy's own reset, if it has one."""
        self._measurement = self._none
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset()

    def observe(self, observation: np.ndarray) -> None:
        """Keep the step's measurement for the next decision."""
        self._measurement = np.array(observation, dtype=np.float64)

    def act(
        self, belief: GaussianBelief, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """The policy's input for the view of the last measurement and ``belief``."""
        if self.view == "belief":
            observation = belief_view(self._measurement, belief)
        else:
            observation = measurement_view(self._measurement)
        return np.asarray(self.policy(observation), dtype=np.float64), {}


class SB3Policy:
    """A Stable-Baselines3 model as a deterministic policy ``observation -> action``,
    normalising the observation with ``normaliser`` (a ``VecNormalize``) if given, and
    carrying a recurrent policy's state from one call to the next until ``reset``."""

    def __init__(self, model: Any, normaliser: Any = None) -> None:
        self.model, self.normaliser = model, normaliser
        self._state: Any = None
        self._start = True

    def reset(self) -> None:
        """A new episode: forget the recurrent state."""
        self._state, self._start = None, True

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        if self.normaliser is not None:
            observation = self.normaliser.normalize_obs(observation)
        action, self._state = self.model.predict(
            observation,
            state=self._state,
            episode_start=np.array([self._start]),
            deterministic=True,
        )
        self._start = False
        return action


def outside_planner(name: str, scenario: Scenario) -> ObservationPolicyPlanner | None:
    """The planner of an outside policy named ``name`` (see the module's doc), or None if
    ``name`` names none (a built-in or a planner class). ConfigError if it names one that
    cannot be loaded or does not fit the scenario."""
    if name.startswith(SB3_PREFIX):
        algorithm, path = sb3_target(name)
        model, normaliser = load_sb3(algorithm, path)
        return ObservationPolicyPlanner(
            SB3Policy(model, normaliser), _sb3_view(name, model, scenario), scenario
        )
    policy = _callable(name)
    if policy is None:
        return None
    return ObservationPolicyPlanner(policy, "belief", scenario)


def is_outside_policy(name: str) -> bool:
    """Whether ``name`` names an outside policy, checked now as far as it can be without a
    scenario (an ``sb3:`` model is loaded). ConfigError if it names one that cannot be
    loaded."""
    if name.startswith(SB3_PREFIX):
        load_sb3(*sb3_target(name))
        return True
    return _callable(name) is not None


def sb3_target(name: str) -> tuple[str, Path]:
    """(algorithm, path) of an ``sb3:[ALGORITHM:]PATH`` planner name."""
    rest = name.removeprefix(SB3_PREFIX)
    algorithm, sep, path = rest.partition(":")
    if not sep or not algorithm.isidentifier():
        algorithm, path = SB3_DEFAULT_ALGORITHM, rest
    if not path:
        raise ConfigError(f"planner {name!r}: expected sb3:PATH.zip or sb3:ALGORITHM:PATH.zip")
    return algorithm, Path(path)


def load_sb3(algorithm: str, path: Path) -> tuple[Any, Any]:
    """The model saved at ``path`` by ``algorithm``'s ``save``, and the ``VecNormalize``
    saved beside it (None if there is none); loaded once per process and file version."""
    if not path.is_file():
        raise ConfigError(f"planner sb3: no model file {path}")
    stat = path.stat()
    return _load_sb3(algorithm, path.resolve(), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=8)
def _load_sb3(algorithm: str, path: Path, mtime_ns: int, size: int) -> tuple[Any, Any]:
    """``load_sb3`` for one version of the file (its modification time and size)."""
    cls = _sb3_algorithm(algorithm)
    try:
        model = cls.load(path, device="cpu")
    except Exception as exc:
        raise ConfigError(f"planner sb3: cannot load {path} as {algorithm}: {exc}") from None
    normaliser = None
    stats = normaliser_path(path)
    if stats.is_file():
        try:
            with stats.open("rb") as fh:
                normaliser = pickle.load(fh)
        except Exception as exc:
            raise ConfigError(f"planner sb3: cannot read {stats}: {exc}") from None
    return model, normaliser


def normaliser_path(model_path: Path) -> Path:
    """Where the observation normaliser of the model at ``model_path`` is kept."""
    return model_path.with_name(model_path.name.removesuffix(".zip") + NORMALISER_SUFFIX)


def _sb3_algorithm(name: str) -> type:
    """The algorithm class ``name`` of stable_baselines3 or, failing that, sb3_contrib."""
    try:
        from stable_baselines3.common.base_class import BaseAlgorithm
    except ImportError:
        raise ConfigError(f"planner sb3: Stable-Baselines3 is not installed ({RL_EXTRA})") from None
    for module_name in SB3_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue
        cls = getattr(module, name, None)
        if isinstance(cls, type) and issubclass(cls, BaseAlgorithm):
            return cls
    raise ConfigError(
        f"planner sb3: no algorithm {name!r} in {' or '.join(SB3_MODULES)} (installed ones)"
    )


def _sb3_view(name: str, model: Any, scenario: Scenario) -> str:
    """The view whose space has the shape of ``model``'s observation space; its action
    space must be the input box's shape."""
    shape = getattr(model.observation_space, "shape", None)
    for view in VIEWS:
        if shape == view_space(scenario, view).shape:
            break
    else:
        sizes = {view: view_space(scenario, view).shape[0] for view in VIEWS}
        raise ConfigError(
            f"planner {name!r}: the model observes shape {shape}, but the scenario "
            f"(sensors = {scenario.sensors!r}) shows a policy {sizes['measurement']} numbers "
            f"(the env's measurement) or {sizes['belief']} (BeliefObservation's)"
        )
    action_shape = getattr(model.action_space, "shape", None)
    if action_shape != scenario.u_bound.shape:
        raise ConfigError(
            f"planner {name!r}: the model's actions have shape {action_shape}, "
            f"not the input's {scenario.u_bound.shape}"
        )
    return view


def _callable(name: str) -> Callable[[np.ndarray], Any] | None:
    """The callable, not a class, that a ``package.module:attribute`` name names, or None."""
    module_name, sep, attribute = name.partition(":")
    if not sep:
        return None
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        return None  # policies.user_planner_class says why
    target = getattr(module, attribute, None)
    if target is None or isinstance(target, type) or not callable(target):
        return None
    return target
