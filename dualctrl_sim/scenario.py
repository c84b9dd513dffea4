"""The scenario: every setting of one episode, as a validated frozen dataclass (TOML-loadable).

Defaults follow the paper where it says, the authors' code where the paper is silent or
contradicts itself (see docs/FIDELITY.md). The initial-state distribution, which the paper
only calls "random", defaults to the authors' fixed start (all ones: position (1, 1), angle
1 rad, velocities 1) with a per-component standard deviation knob.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.model import N_HYPER, N_OBS, N_PARAM, N_STATE, REWARD_PRESETS, RewardWeights
from dualctrl_sim.ukf import BACKENDS, UKF, UKFSettings
from planners.base import GaussianBelief
from planners.tree_search import (
    PAPER_ALPHA,
    PAPER_ITERATIONS,
    PAPER_K_ACTION,
    PAPER_K_STATE,
    SearchSettings,
)

TRUTHS = ("linear", "mujoco")
DISCRETISATIONS = ("euler", "zoh")
LEAF_VALUES = ("immediate", "rollout")
RANDOM_ACTIONS = ("independent", "diagonal")
# Which side of the initial parameter error is drawn from the prior: the true parameters
# (the paper: "drawn from N(1, 0.5)"; the filter starts at the prior mean), or the filter's
# estimate (the authors' code: the truth starts at the prior mean, all ones).
INITIAL_DRAWS = ("truth", "estimate")
BOUND_FALLBACKS = ("last", "smallest")  # planners.bounding.FALLBACKS


# CLI option -> scenario field, for the options that map one to one.
SCENARIO_OPTIONS = {
    "truth": "truth",
    "discretisation": "discretisation",
    "steps": "steps",
    "seed": "seed",
    "process_noise": "process_noise",
    "param_lower_bound": "param_lower_bound",
    "reward_preset": "reward_preset",
    "horizon": "mpc_horizon",
    "cautious_factor": "cautious_noise_factor",
    "ukf_backend": "ukf_backend",
    "iterations": "tree_iterations",
    "depth": "tree_depth",
    "exploration": "tree_exploration",
    "k_action": "tree_k_action",
    "k_state": "tree_k_state",
    "discount": "tree_discount",
    "time_budget_ms": "tree_time_budget_ms",
    "bound": "state_bound",
    "confidence": "tree_bound_confidence",
    "bound_actions": "tree_bound_actions",
    "bound_samples": "tree_bound_samples",
    "bound_fallback": "tree_bound_fallback",
}


class ConfigError(ValueError):
    """A user-supplied setting is unknown or invalid (reported as one line, exit code 2)."""


@dataclass(frozen=True)
class Scenario:
    """All settings of an episode. Noise levels are variances per step."""

    seed: int = 0
    steps: int = 50
    dt: float = 0.1
    # How the model turns the continuous physics into a step of dt: "euler" (the paper's
    # explicit Euler step) or "zoh" (the exact step under a zero-order-held input).
    discretisation: str = "euler"
    u_max: float = 5.0
    truth: str = "linear"
    # Process noise variance on every hyperstate component (the paper's noise axis); the
    # parameters drift by the same amount times ``param_drift_factor`` (paper: 1).
    process_noise: float = 0.01
    param_drift_factor: float = 1.0
    # Parameter truncation: every parameter >= param_lower_bound; friction <= friction_max.
    param_lower_bound: float = 0.0625
    friction_max: float = 3.0
    # Initial parameters ~ N(param_prior_mean, param_prior_var) truncated; the filter's prior.
    param_prior_mean: float = 1.0
    param_prior_var: float = 0.5
    initial_draw: str = "truth"  # drawn from the prior: "truth" (the paper) or "estimate" (code)
    # Initial physical state ~ N(init_state_mean, diag(init_state_std^2)).
    init_state_mean: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    init_state_std: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # The filter's initial state estimate is off by N(0, belief_state_var) per component.
    belief_state_var: float = 0.5
    meas_noise: float = 0.0  # the truth's measurement noise variance (paper: none)
    # The truth's parameters drift this many times faster than the filter assumes (1: as
    # the filter assumes; a mismatch knob for either truth).
    truth_drift_multiplier: float = 1.0
    # The desired bound on the norm of the true state (positions and velocities); an
    # episode's out-of-bound fraction counts the steps beyond it (the paper's Table II
    # compares 4, 5 and 6).
    state_bound: float = 5.0
    # Success: the true position within goal_radius of the goal (m) after each of the last
    # goal_hold_steps steps (the goal region reached and held).
    goal_radius: float = 0.5
    goal_hold_steps: int = 10
    filter_meas_noise: float = 1e-6  # the filter's R (authors' code: 1e-6)
    reward_position: float = REWARD_PRESETS["code"][0]
    reward_velocity: float = REWARD_PRESETS["code"][1]
    reward_input: float = REWARD_PRESETS["code"][2]
    ukf_alpha: float = 0.9
    ukf_beta: float = 2.0
    ukf_kappa: float = 0.0
    ukf_backend: str = "fast"
    mpc_horizon: int = 12
    mpc_solver: str = "simplex"  # the MPC baselines' LP solver: "simplex" (exact) or "osqp"
    cautious_noise_factor: float = 2.0  # mpc-cautious: the filter's process noise x factor
    terminal_cov_trace: float = 1000.0  # a belief with a larger covariance trace is terminal
    # Tree search (mcts, qmdp): MCTS.jl's DPW settings; defaults are the paper's tuned ones.
    tree_iterations: int = PAPER_ITERATIONS
    tree_depth: int = 12
    tree_exploration: float = 27.0
    tree_k_action: float = PAPER_K_ACTION  # 22 actions per belief after 3000 visits
    tree_alpha_action: float = PAPER_ALPHA
    tree_k_state: float = PAPER_K_STATE  # 5 beliefs per action after 3000 visits
    tree_alpha_state: float = PAPER_ALPHA
    tree_discount: float = 0.99  # the paper; the authors' code used 0.95
    tree_time_budget_ms: float = math.inf  # wall-clock cap per decision (inf: none)
    tree_mpc_probability: float = 0.2  # share of new actions proposed by MPC (else uniform)
    tree_leaf_value: str = "immediate"  # immediate: R(b, 0) / (1 - discount); rollout
    # Random proposals: each input uniform (the paper), or one number for all inputs
    # (the authors' code: points on the input box's diagonal).
    tree_random_actions: str = "independent"
    # The probabilistic bounding heuristic (the paper's Algorithm 2) on the tree's new
    # actions: accept the first of tree_bound_actions candidates whose next state's norm is
    # within state_bound with this confidence (tree_bound_samples points of the belief's
    # confidence ellipsoid); off by default.
    tree_bounding: bool = False
    tree_bound_confidence: float = 0.95
    tree_bound_actions: int = 50
    tree_bound_samples: int = 1000
    tree_bound_fallback: str = "last"  # no candidate accepted: the last (paper) or "smallest"

    # MuJoCo truth: the scene and its mismatch knobs (docs/FIDELITY.md; each off by default,
    # which is the paper's physics).
    mujoco_scene: str = ""  # an MJCF scene file; "": the bundled assets/scene.xml
    mujoco_substeps: int = 20  # RK4 substeps per control period
    mujoco_coulomb_friction: float = 0.0  # floor Coulomb friction coefficient
    mujoco_pusher_mass: float = 0.0  # kg; > 0 makes the pusher a body of its own
    mujoco_grip_timeconst: float = 0.0  # s; > 0 makes the grip a spring of this time constant
    mujoco_push_only: float = 0.0  # share of the pulling force the contact cannot transmit
    mujoco_actuator_lag: float = 0.0  # s; time constant of a first-order lag on the inputs
    mujoco_sensor_bias: float = 0.0  # added to every measured channel

    def search_settings(self) -> SearchSettings:
        """The tree-search settings of this scenario."""
        return SearchSettings(
            iterations=self.tree_iterations,
            depth=self.tree_depth,
            exploration=self.tree_exploration,
            k_action=self.tree_k_action,
            alpha_action=self.tree_alpha_action,
            k_state=self.tree_k_state,
            alpha_state=self.tree_alpha_state,
            discount=self.tree_discount,
            time_budget_ms=self.tree_time_budget_ms,
        )

    def __post_init__(self) -> None:
        _validate(self)

    # -- derived objects -------------------------------------------------------------------

    @property
    def reward_weights(self) -> RewardWeights:
        """The reward weights as a RewardWeights object."""
        return RewardWeights(self.reward_position, self.reward_velocity, self.reward_input)

    @property
    def param_lower(self) -> np.ndarray:
        """Lower truncation bound of each parameter."""
        return np.full(N_PARAM, self.param_lower_bound)

    @property
    def param_upper(self) -> np.ndarray:
        """Upper truncation bound of each parameter (only friction is capped)."""
        upper = np.full(N_PARAM, np.inf)
        upper[1] = self.friction_max
        return upper

    @property
    def u_bound(self) -> np.ndarray:
        """Per-input magnitude bound."""
        return np.full(3, self.u_max)

    def process_cov(self, factor: float = 1.0) -> np.ndarray:
        """Process noise covariance of the hyperstate (parameters drift by the same)."""
        diag = np.concatenate(
            [
                np.full(N_STATE, self.process_noise),
                np.full(N_PARAM, self.process_noise * self.param_drift_factor),
            ]
        )
        return np.diag(diag * factor)

    def make_ukf(self, backend: str | None = None, noise_factor: float = 1.0) -> UKF:
        """The scenario's filter; ``noise_factor`` inflates its process noise (cautious MPC)."""
        return UKF(
            self.dt,
            self.process_cov(noise_factor),
            self.filter_meas_noise * np.eye(N_OBS),
            self.param_lower,
            self.param_upper,
            UKFSettings(self.ukf_alpha, self.ukf_beta, self.ukf_kappa),
            backend or self.ukf_backend,
            self.discretisation,
        )

    # -- initial conditions ----------------------------------------------------------------

    def draw_initial_hyperstate(self, rng: np.random.Generator) -> np.ndarray:
        """The true initial hyperstate: state from the initial-state distribution, parameters
        from the truncated prior (``initial_draw = "truth"``) or at its mean ("estimate")."""
        state = np.asarray(self.init_state_mean) + np.asarray(
            self.init_state_std
        ) * rng.standard_normal(N_STATE)
        if self.initial_draw == "truth":
            params = self._draw_params(rng)
        else:
            params = np.clip(
                np.full(N_PARAM, self.param_prior_mean), self.param_lower, self.param_upper
            )
        return np.concatenate([state, params])

    def initial_belief(
        self, true_hyperstate: np.ndarray, rng: np.random.Generator
    ) -> GaussianBelief:
        """The filter's prior: state estimate off by N(0, belief_state_var), parameters at the
        prior mean (``initial_draw = "truth"``) or drawn from the truncated prior
        ("estimate"); covariance diag(belief_state_var, param_prior_var)."""
        mean = np.empty(N_HYPER)
        mean[:N_STATE] = true_hyperstate[:N_STATE] + math.sqrt(
            self.belief_state_var
        ) * rng.standard_normal(N_STATE)
        if self.initial_draw == "truth":
            mean[N_STATE:] = self.param_prior_mean
        else:
            mean[N_STATE:] = self._draw_params(rng)
        cov = np.diag(
            np.concatenate(
                [np.full(N_STATE, self.belief_state_var), np.full(N_PARAM, self.param_prior_var)]
            )
        )
        return GaussianBelief(mean, cov)

    def _draw_params(self, rng: np.random.Generator) -> np.ndarray:
        """Parameters from the prior N(param_prior_mean, param_prior_var), truncated."""
        params = self.param_prior_mean + math.sqrt(self.param_prior_var) * rng.standard_normal(
            N_PARAM
        )
        return np.clip(params, self.param_lower, self.param_upper)

    # -- I/O -------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of every field (JSON/TOML friendly)."""
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in dataclasses.fields(self)
        }

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated like any user input)."""
        return build_scenario(self.to_dict() | changes)


# ---------------------------------------------------------------------------------------
# Construction from user input, with one-line errors.
# ---------------------------------------------------------------------------------------

_FIELDS = {f.name: f for f in dataclasses.fields(Scenario)}


def _coerce(name: str, value: Any) -> Any:
    """Convert a TOML/CLI value to the field's type, or raise ConfigError."""
    default = _FIELDS[name].default
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{name}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple) or len(value) != len(default):
            raise ConfigError(f"{name}: expected a list of {len(default)} numbers, got {value!r}")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"{name}: expected a list of {len(default)} numbers, got {value!r}")
        return tuple(float(v) for v in value)
    raise ConfigError(f"{name}: unsupported setting")  # pragma: no cover - all fields typed


def build_scenario(values: dict[str, Any]) -> Scenario:
    """A Scenario from a flat dict of settings (TOML keys or CLI options).

    ``reward_preset = "code" | "paper"`` expands to the three reward weights; giving both a
    preset and explicit weights is an error, as is any unknown key.
    """
    values = dict(values)
    preset = values.pop("reward_preset", None)
    if preset is not None:
        if preset not in REWARD_PRESETS:
            raise ConfigError(
                f"reward_preset: expected one of {sorted(REWARD_PRESETS)}, got {preset!r}"
            )
        clash = [k for k in ("reward_position", "reward_velocity", "reward_input") if k in values]
        if clash:
            raise ConfigError(f"reward_preset and {clash[0]} both given; use one or the other")
        pos, vel, inp = REWARD_PRESETS[preset]
        values |= {"reward_position": pos, "reward_velocity": vel, "reward_input": inp}
    unknown = sorted(set(values) - set(_FIELDS))
    if unknown:
        raise ConfigError(
            f"unknown setting {unknown[0]!r} (known: {', '.join(sorted(_FIELDS))}, reward_preset)"
        )
    return Scenario(**{k: _coerce(k, v) for k, v in values.items()})


def read_toml(path: str | Path, what: str = "config file") -> dict[str, Any]:
    """A TOML file's contents; ``what`` names the file in the one-line error if it cannot be
    read."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise ConfigError(f"{what} is a folder, not a file: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


def load_toml(path: str | Path) -> dict[str, Any]:
    """The settings of a TOML file as a flat dict (one clear error if it cannot be read)."""
    data = read_toml(path)
    nested = [k for k, v in data.items() if isinstance(v, dict)]
    if nested:
        raise ConfigError(
            f"{path}: unknown table [{nested[0]}]; scenario settings are top-level keys"
        )
    return data


def _validate(s: Scenario) -> None:
    def positive(name: str) -> None:
        value = getattr(s, name)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{name}: must be a positive number, got {value!r}")

    def non_negative(name: str) -> None:
        value = getattr(s, name)
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"{name}: must be a non-negative number, got {value!r}")

    # A zero mass or inertia makes the model singular, so the lower bound must be positive.
    for name in ("dt", "u_max", "param_prior_var", "filter_meas_noise", "ukf_alpha",
                 "cautious_noise_factor", "terminal_cov_trace", "friction_max",
                 "param_lower_bound", "state_bound", "goal_radius"):  # fmt: skip
        positive(name)
    for name in ("goal_hold_steps", "tree_bound_actions", "tree_bound_samples"):
        if getattr(s, name) < 1:
            raise ConfigError(f"{name}: must be at least 1, got {getattr(s, name)}")
    if not 0 < s.tree_bound_confidence < 1:
        raise ConfigError(
            f"tree_bound_confidence: must be in (0, 1), got {s.tree_bound_confidence}"
        )
    for name in ("process_noise", "param_drift_factor", "belief_state_var",
                 "meas_noise", "truth_drift_multiplier", "mujoco_coulomb_friction",
                 "mujoco_pusher_mass", "mujoco_grip_timeconst", "mujoco_actuator_lag",
                 "reward_position", "reward_velocity", "reward_input"):  # fmt: skip
        non_negative(name)
    if s.steps < 1:
        raise ConfigError(f"steps: must be at least 1, got {s.steps}")
    if s.mpc_horizon < 1:
        raise ConfigError(f"mpc_horizon: must be at least 1, got {s.mpc_horizon}")
    if s.mpc_solver not in ("simplex", "osqp"):
        raise ConfigError(f"mpc_solver: expected one of ['simplex', 'osqp'], got {s.mpc_solver!r}")
    if s.seed < 0:
        raise ConfigError(f"seed: must be non-negative, got {s.seed}")
    try:
        s.search_settings()
    except ValueError as exc:
        raise ConfigError(f"tree_{exc}") from None  # its fields are the tree_* settings
    if not 0 <= s.tree_mpc_probability <= 1:
        raise ConfigError(f"tree_mpc_probability: must be in [0, 1], got {s.tree_mpc_probability}")
    if s.tree_random_actions not in RANDOM_ACTIONS:
        raise ConfigError(
            f"tree_random_actions: expected one of {list(RANDOM_ACTIONS)}, "
            f"got {s.tree_random_actions!r}"
        )
    if s.tree_bound_fallback not in BOUND_FALLBACKS:
        raise ConfigError(
            f"tree_bound_fallback: expected one of {list(BOUND_FALLBACKS)}, "
            f"got {s.tree_bound_fallback!r}"
        )
    if s.initial_draw not in INITIAL_DRAWS:
        raise ConfigError(
            f"initial_draw: expected one of {list(INITIAL_DRAWS)}, got {s.initial_draw!r}"
        )
    if s.tree_leaf_value not in LEAF_VALUES:
        raise ConfigError(
            f"tree_leaf_value: expected one of {list(LEAF_VALUES)}, got {s.tree_leaf_value!r}"
        )
    if not math.isfinite(s.mujoco_sensor_bias):
        raise ConfigError(
            f"mujoco_sensor_bias: must be a finite number, got {s.mujoco_sensor_bias}"
        )
    if not 0 <= s.mujoco_push_only <= 1:
        raise ConfigError(f"mujoco_push_only: must be in [0, 1], got {s.mujoco_push_only}")
    if s.mujoco_substeps < 1:
        raise ConfigError(f"mujoco_substeps: must be at least 1, got {s.mujoco_substeps}")
    if s.mujoco_grip_timeconst > 0 and s.mujoco_pusher_mass == 0:
        raise ConfigError(
            "mujoco_grip_timeconst needs mujoco_pusher_mass > 0 (a compliant grip holds a "
            "pusher body of its own)"
        )
    if s.discretisation not in DISCRETISATIONS:
        raise ConfigError(
            f"discretisation: expected one of {list(DISCRETISATIONS)}, got {s.discretisation!r}"
        )
    if s.truth not in TRUTHS:
        raise ConfigError(f"truth: expected one of {list(TRUTHS)}, got {s.truth!r}")
    if s.ukf_backend not in BACKENDS:
        raise ConfigError(f"ukf_backend: expected one of {list(BACKENDS)}, got {s.ukf_backend!r}")
    if s.param_lower_bound >= s.friction_max:
        raise ConfigError("param_lower_bound must be below friction_max")
    if any(v < 0 or not math.isfinite(v) for v in s.init_state_std):
        raise ConfigError(
            f"init_state_std: must be non-negative numbers, got {list(s.init_state_std)}"
        )
    if not all(math.isfinite(v) for v in s.init_state_mean):
        raise ConfigError(f"init_state_mean: must be finite numbers, got {list(s.init_state_mean)}")
