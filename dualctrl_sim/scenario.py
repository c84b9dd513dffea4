"""The scenario: every setting of one episode, each defined once, as a validated frozen
dataclass (TOML-loadable).

Every field is declared with :func:`setting`: its default, its domain
(:mod:`dualctrl_sim.domains`) and a one-line doc, and, for the settings the command line
offers directly, the option's name and group. Validation, the command-line options and the
field reference (``docs/fields.md``, written by ``scripts/field_reference.py``) are all
built from these declarations.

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

from dualctrl_sim.domains import (
    Choice,
    ConfigError,
    Domain,
    Flag,
    Integer,
    PerComponent,
    Real,
    Text,
    Vector,
    components,
)
from dualctrl_sim.estimators.base import (
    BACKENDS,
    MEASUREMENT_TIMINGS,
    PF_PROPOSALS,
    FilterModel,
    UKFSettings,
)
from dualctrl_sim.estimators.ukf import UKF
from dualctrl_sim.model import (
    DISCRETISATIONS,
    INPUT_NAMES,
    MEASUREMENTS,
    N_HYPER,
    N_INPUT,
    N_PARAM,
    N_STATE,
    PARAM_NAMES,
    REWARD_PRESETS,
    SENSOR_SETS,
    RewardWeights,
    measured_channels,
)
from planners.base import GaussianBelief
from planners.dual_mpc import DualMPCSettings
from planners.rollout import RolloutSettings
from planners.tree_search import (
    EXPANSION_VALUES,
    EXPLORATION_SCALES,
    PAPER_ALPHA,
    PAPER_ITERATIONS,
    PAPER_K_ACTION,
    PAPER_K_STATE,
    ROOT_CHOICES,
    SearchSettings,
)

__all__ = ["ConfigError", "Scenario", "build_scenario", "check_settings", "load_toml", "read_toml"]

TRUTHS = ("linear", "mujoco")
TREE_OBSERVATIONS = ("noisy", "authors")
LEAF_VALUES = ("immediate", "rollout", "mpc", "mpc-rollout")
RANDOM_ACTIONS = ("independent", "diagonal")
# Which side of the initial parameter error is drawn from the prior: the true parameters
# (the paper: "drawn from N(1, 0.5)"; the filter starts at the prior mean), or the filter's
# estimate (the authors' code: the truth starts at the prior mean, all ones).
INITIAL_DRAWS = ("truth", "estimate")
BOUND_FALLBACKS = ("last", "smallest")  # planners.bounding.FALLBACKS
BELIEF_REWARDS = ("mean", "expected")
MPC_SOLVERS = ("simplex", "osqp")
ESTIMATORS = ("ukf", "iukf", "ekf", "pf")  # built by dualctrl_sim.estimators.factory.make_estimator
# An episode keeps (steps + 1) 11 x 11 covariances and more per step: this many steps
# take about 100 MB, which every machine the benchmark runs on can hold.
MAX_STEPS = 100_000

# Command-line groups of the options built from the fields (in this order in --help).
OPTION_GROUPS = {
    "world": "the world",
    "episode": "the episode",
    "tree": "tree search (mcts, qmdp; defaults: the paper's)",
    "bounding": "probabilistic bounding heuristic (mcts, qmdp; the paper's Algorithm 2; "
    "off by default)",
    "rollout": "the rollout planner (rollout)",
    "dual": "the explicit dual MPC (dual-mpc; beyond the paper)",
}

# Physical upper limits, where a larger value cannot mean anything for a box pushed about on
# a floor a few metres wide, and would only make the numerics run away: a variance per step
# (the noises, the priors' spreads) of 100 is a standard deviation of 10 m (or kg, rad/s)
# every 0.1 s; a multiplier of the process noise of 100 makes a 1e-2 noise 1 per step; an
# initial state 100 m (m/s, rad) from the goal, or a prior mean of 100 kg, is off the floor.
MAX_VARIANCE = 100.0
MAX_NOISE_FACTOR = 100.0
MAX_INITIAL = 100.0

_POSITIVE = Real(0.0, low_open=True)
_NON_NEGATIVE = Real(0.0)
_UNIT = Real(0.0, 1.0)
_VARIANCE = Real(0.0, MAX_VARIANCE)
_POSITIVE_VARIANCE = Real(0.0, MAX_VARIANCE, low_open=True)
_NOISE_FACTOR = Real(0.0, MAX_NOISE_FACTOR)


def setting(
    default: Any, domain: Domain, doc: str, *, option: str | None = None, group: str = ""
) -> Any:
    """A scenario field: its ``default``, ``domain`` and one-line ``doc``; ``option`` names
    its command-line option (``--option-name``) in ``group``, for the settings offered
    there directly (every field is reachable through ``--config`` and ``--set``)."""
    metadata = {"domain": domain, "doc": doc, "option": option, "group": group}
    return dataclasses.field(default=default, metadata=metadata)


@dataclass(frozen=True)
class Scenario:
    """All settings of an episode. Noise levels are variances per step."""

    seed: int = setting(
        0, Integer(0), "the seed every random stream of an episode derives from",
        option="seed", group="world",
    )  # fmt: skip
    steps: int = setting(
        50, Integer(1, MAX_STEPS), "control steps of an episode", option="steps", group="episode"
    )
    dt: float = setting(
        0.1, Real(0.0, 1.0, low_open=True), "the control period (s); the paper's 0.1"
    )
    discretisation: str = setting(
        "euler", Choice(DISCRETISATIONS),
        "how the model steps the continuous physics over dt: the paper's explicit Euler step, "
        "the exact step under a zero-order-held input, or the authors' code's step (friction "
        "on the rotation too, dt^2 input terms; docs/FIDELITY.md)",
        option="discretisation", group="world",
    )  # fmt: skip
    u_max: float | tuple[float, ...] = setting(
        5.0, PerComponent(N_INPUT, Real(0.0, 1e6), INPUT_NAMES),
        "the bound on each input's magnitude (N, N, N m): one for all, or one each (a bound "
        "of 0 switches an input off: [5, 5, 0] pushes without the direct torque); at least "
        "one positive",
    )  # fmt: skip
    truth: str = setting(
        "linear", Choice(TRUTHS), "the ground truth: the paper's model or the MuJoCo world",
        option="truth", group="world",
    )  # fmt: skip
    process_noise: float = setting(
        0.01, _VARIANCE,
        "process noise variance per step on every hyperstate component (the paper's noise "
        "axis)",
        option="process_noise", group="episode",
    )  # fmt: skip
    param_drift_factor: float = setting(
        1.0, _NOISE_FACTOR, "the parameters drift by process_noise times this (paper: 1)"
    )
    param_lower_bound: float | tuple[float, ...] = setting(
        0.0625, PerComponent(N_PARAM, Real(-MAX_INITIAL, MAX_INITIAL), PARAM_NAMES),
        "the parameters are truncated from below at this bound (the paper's lower bound): "
        "one for all, or one each; mass, friction and inertia's positive, the offsets' may "
        "be negative (a signed offset)",
        option="param_lower_bound", group="episode",
    )  # fmt: skip
    param_upper_bound: float | tuple[float, ...] = setting(
        math.inf,
        PerComponent(N_PARAM, Real(-MAX_INITIAL, allow_inf=True, inf_means="no bound"),
                     PARAM_NAMES),
        "the parameters are truncated from above at this bound (inf: none; friction also at "
        "friction_max): one for all, or one each; above the lower bound",
    )  # fmt: skip
    friction_max: float = setting(3.0, _POSITIVE, "friction is truncated from above at this value")
    param_change_step: int = setting(
        0, Integer(0, 1_000_000),
        "the worlds multiply the true parameters by param_change_factor at the end of this "
        "control step (1: the first; 0: never), a change the filter is not told of (a "
        "payload picked up: the mass doubles); beyond the paper",
    )  # fmt: skip
    param_change_factor: float | tuple[float, ...] = setting(
        1.0, PerComponent(N_PARAM, Real(0.0, 100.0), PARAM_NAMES),
        "what param_change_step multiplies the true parameters by: one factor for all, or "
        "one each ([2, 1, 1, 1, 1]: the mass doubles); truncated to the bounds after",
    )  # fmt: skip
    param_change_ramp: int = setting(
        0, Integer(0, 1_000_000),
        "spread the change over this many steps from param_change_step on, by an equal "
        "factor each (0 or 1: at once)",
    )  # fmt: skip
    param_prior_mean: float | tuple[float, ...] = setting(
        1.0, PerComponent(N_PARAM, Real(-MAX_INITIAL, MAX_INITIAL), PARAM_NAMES),
        "the mean of the parameters' prior N(mean, var), truncated (the filter's prior too): "
        "one for all, or one each (0 for an offset: its sign unknown); mass, friction and "
        "inertia's positive",
    )  # fmt: skip
    param_prior_var: float | tuple[float, ...] = setting(
        0.5, PerComponent(N_PARAM, _POSITIVE_VARIANCE, PARAM_NAMES),
        "the variance of the parameters' prior: one for all, or one each",
    )  # fmt: skip
    initial_draw: str = setting(
        "truth", Choice(INITIAL_DRAWS),
        "which side of the initial parameter error is drawn from the prior: the true "
        "parameters (the paper) or the filter's estimate (the authors' code)",
    )  # fmt: skip
    init_state_mean: tuple[float, ...] = setting(
        (1.0, 1.0, 1.0, 1.0, 1.0, 1.0), Vector(N_STATE, Real(-MAX_INITIAL, MAX_INITIAL)),
        "the mean of the initial physical state [px, py, ptheta, vx, vy, omega]",
    )  # fmt: skip
    init_state_std: tuple[float, ...] = setting(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), Vector(N_STATE, Real(0.0, MAX_INITIAL)),
        "the standard deviation of each initial physical state component",
    )  # fmt: skip
    belief_state_var: float = setting(
        0.5,
        _VARIANCE,
        "the filter's initial state estimate is off by N(0, this) per component",
    )
    sensors: str = setting(
        "full", Choice(tuple(SENSOR_SETS)),
        "the measured channels of h, for the truth, the filter and the tree alike: all nine "
        "(the paper), all but the accelerations, or the contact point's position and the "
        "angle; the com sets measure the centre of mass instead of the contact point (beyond "
        "the paper: the pose then says nothing of the offset)",
        option="sensors", group="world",
    )  # fmt: skip
    measurement: str = setting(
        "contact", Choice(MEASUREMENTS),
        "the measurement model h, for the truth, the filter and the tree alike: the paper's "
        "contact-point kinematics, or the authors' code's (the centre of mass's accelerations "
        "instead of the contact point's; linear truth only)",
        option="measurement", group="world",
    )  # fmt: skip
    meas_noise: float = setting(
        0.0, _VARIANCE, "the truth's measurement noise variance (paper: none)"
    )
    truth_drift_multiplier: float = setting(
        1.0,
        _NOISE_FACTOR,
        "the truth's parameters drift this many times faster than the filter assumes",
    )
    state_bound: float = setting(
        5.0, _POSITIVE,
        "the desired bound on the true state's norm (positions and velocities): the "
        "out-of-bound fraction and the bounding heuristic use it (Table II: 4, 5, 6); the "
        "option --bound also turns the heuristic on",
        option="bound", group="bounding",
    )  # fmt: skip
    goal_radius: float = setting(
        0.5, _POSITIVE,
        "success: the true position within this distance of the goal (m) after each of the "
        "last goal_hold_steps steps",
    )  # fmt: skip
    goal_hold_steps: int = setting(
        10, Integer(1, MAX_STEPS), "success: how many final steps the goal region is held"
    )
    filter_meas_noise: float = setting(
        1e-6, _POSITIVE_VARIANCE, "the filter's measurement noise variance R"
    )
    measurement_timing: str = setting(
        "after", Choice(MEASUREMENT_TIMINGS),
        "when the robot measures, for the truth, the filter and the tree alike: the state after "
        "the step, h(xi_t+1, u_t) (the paper's Algorithm 1), or before it, h(xi_t, u_t) (the "
        "authors' code)",
        option="measurement_timing", group="world",
    )  # fmt: skip
    estimator: str = setting(
        "ukf", Choice(ESTIMATORS),
        "the episode's estimator of the hyperstate, and the tree's where it can be (docs/"
        "estimators.md): the paper's UKF, an iterated UKF, an EKF or a particle filter",
        option="estimator", group="episode",
    )  # fmt: skip
    iukf_iterations: int = setting(
        5, Integer(1, 100), "iukf: iterations of the posterior linearisation per update"
    )
    iukf_line_search: bool = setting(
        True, Flag(),
        "iukf: damp each iteration by a line search on the posterior cost (off: the plain "
        "iterated posterior linearisation)",
    )  # fmt: skip
    iukf_project_bounds: bool = setting(
        False, Flag(),
        "iukf: truncate each line-search step's parameters to their bounds before scoring it",
    )  # fmt: skip
    pf_particles: int = setting(1000, Integer(10, 1_000_000), "pf: the number of particles")
    pf_shrinkage: float = setting(
        0.98, Real(0.0, 1.0, low_open=True, high_open=True),
        "pf: Liu-West's shrinkage a of the parameters toward their mean at each resampling "
        "(the kernel's variance is 1 - a^2 times theirs)",
    )  # fmt: skip
    pf_resample_threshold: float = setting(
        0.5, _UNIT, "pf: resample when the effective sample size falls below this share of N"
    )
    pf_proposal: str = setting(
        "bootstrap", Choice(PF_PROPOSALS),
        "pf: how particles are drawn: from the model (bootstrap) or from the UKF's posterior "
        "of a step from each particle (unscented: uses the measurement; measured after the "
        "step only; about 10 us a particle)",
    )  # fmt: skip
    reward_position: float = setting(
        REWARD_PRESETS["code"][0], _NON_NEGATIVE,
        "reward weight on |position| and |angle| (the authors' code: 50)",
    )  # fmt: skip
    reward_velocity: float = setting(
        REWARD_PRESETS["code"][1], _NON_NEGATIVE,
        "reward weight on |velocity| and |angular velocity| (the code: 0.3)",
    )  # fmt: skip
    reward_input: float = setting(
        REWARD_PRESETS["code"][2], _NON_NEGATIVE, "reward weight on |input| (the code: 2.5)"
    )
    reward_angle_factor: float = setting(
        1.0, Real(0.0, 1e6),
        "the angle's and the angular velocity's reward weights are this times the "
        "position's and the velocity's (1: the paper's, one weight for both; beyond the "
        "paper, e.g. a reorientation task that weighs the angle more)",
    )  # fmt: skip
    ukf_alpha: float = setting(
        0.9, Real(0.0, 1.0, low_open=True), "the UKF's sigma-point spread alpha (Merwe)"
    )
    ukf_beta: float = setting(
        2.0, _NON_NEGATIVE, "the UKF's beta (2: optimal for a Gaussian prior)"
    )
    ukf_kappa: float = setting(
        0.0,
        Real(-N_HYPER, low_open=True),
        f"the UKF's kappa; above -{N_HYPER} so that the sigma-point weights are defined",
    )
    ukf_backend: str = setting(
        "fast", Choice(BACKENDS),
        "the episode filter's implementation: compiled, or filterpy (the reference)",
        option="ukf_backend", group="episode",
    )  # fmt: skip
    ukf_truncate_sigma_points: bool = setting(
        True, Flag(),
        "the UKF evaluates f and h at its sigma points with their parameters truncated to the "
        "bounds (false: raw, as the authors' code; estimator 'ukf' only)",
    )  # fmt: skip
    mpc_horizon: int = setting(
        12, Integer(1, 100), "the MPC horizon (steps)", option="horizon", group="episode"
    )
    mpc_torque_coupling: bool = setting(
        True, Flag(),
        "MPC's linear model (and the tree's MPC proposals) has the torque the forces make "
        "about the centre of mass through the offset (false: the authors' code's, none)",
    )  # fmt: skip
    mpc_solver: str = setting(
        "simplex", Choice(MPC_SOLVERS),
        "the MPC baselines' LP solver: the exact compiled simplex, or OSQP (docs/simplex.md)",
        option="mpc_solver", group="episode",
    )  # fmt: skip
    cautious_noise_factor: float = setting(
        2.0, Real(0.0, MAX_NOISE_FACTOR, low_open=True),
        "mpc-cautious: the filter's process noise times this",
        option="cautious_factor", group="episode",
    )  # fmt: skip
    belief_reward: str = setting(
        "mean",
        Choice(BELIEF_REWARDS),
        "a belief's reward in the planners' belief MDP: R at the belief mean (the paper's "
        "approximation) or R's expectation over the belief (a POMDP's belief reward)",
    )
    terminal_cov_trace: float = setting(
        1000.0,
        _POSITIVE,
        "a belief whose covariance trace exceeds this is terminal",
    )
    tree_iterations: int = setting(
        PAPER_ITERATIONS, Integer(1, 10_000_000), "search iterations per decision",
        option="iterations", group="tree",
    )  # fmt: skip
    tree_depth: int = setting(
        12, Integer(1, 1000), "the depth limit of the tree", option="depth", group="tree"
    )
    tree_exploration: float = setting(
        27.0, _NON_NEGATIVE, "the UCB exploration constant c",
        option="exploration", group="tree",
    )  # fmt: skip
    tree_k_action: float = setting(
        PAPER_K_ACTION, _POSITIVE,
        "action widening k_a (16.85: 22 actions after 3000 visits)",
        option="k_action", group="tree",
    )  # fmt: skip
    tree_alpha_action: float = setting(PAPER_ALPHA, _UNIT, "action widening exponent alpha_a")
    tree_k_state: float = setting(
        PAPER_K_STATE, _POSITIVE,
        "state widening k_s (3.83: 5 beliefs after 3000 visits)",
        option="k_state", group="tree",
    )  # fmt: skip
    tree_alpha_state: float = setting(PAPER_ALPHA, _UNIT, "state widening exponent alpha_s")
    tree_discount: float = setting(
        0.99, Real(0.0, 1.0, low_open=True, high_open=True),
        "the discount factor (the paper: 0.99; the authors' code: 0.95)",
        option="discount", group="tree",
    )  # fmt: skip
    tree_time_budget_ms: float = setting(
        math.inf, Real(0.0, low_open=True, allow_inf=True, inf_means="no budget"),
        "a wall-clock cap per decision (ms)", option="time_budget_ms", group="tree",
    )  # fmt: skip
    tree_mpc_probability: float = setting(
        0.2, _UNIT, "the share of new actions proposed by MPC (else uniform)"
    )
    tree_exploration_scale: str = setting(
        "absolute", Choice(EXPLORATION_SCALES),
        "what the exploration constant multiplies: 1 (the paper; c in units of reward) or the "
        "spread of the node's Q values (the same search at any reward scale)",
        option="exploration_scale", group="tree",
    )  # fmt: skip
    tree_root_choice: str = setting(
        "q", Choice(ROOT_CHOICES),
        "the action a search returns: the root's of highest Q (the paper, MCTS.jl) or the "
        "most visited (ties to the higher Q)",
        option="root_choice", group="tree",
    )  # fmt: skip
    tree_leaf_value: str = setting(
        "immediate", Choice(LEAF_VALUES),
        "a new leaf's value: R(b, 0) / (1 - discount) (the paper), a random rollout to the "
        "depth, the discounted return of the CE-MPC plan from the leaf's mean, or "
        "tree_rollout_depth closed-loop CE-MPC steps through the belief MDP and then that",
        option="leaf_value", group="tree",
    )  # fmt: skip
    tree_rollout_depth: int = setting(
        3, Integer(0, 1000), "closed-loop MPC steps of the mpc-rollout leaf value",
        option="rollout_depth", group="tree",
    )  # fmt: skip
    tree_random_actions: str = setting(
        "independent", Choice(RANDOM_ACTIONS),
        "random proposals: each input uniform (the paper), or one number for all inputs "
        "(the authors' code)",
    )  # fmt: skip
    tree_simulated_observation: str = setting(
        "noisy", Choice(TREE_OBSERVATIONS),
        "the tree's simulated observation: the scenario's measurement of a belief sample "
        "with process and sensor noise, or the authors' code's h(f(sample)) without noise, "
        "whatever the measurement's timing",
    )  # fmt: skip
    tree_expansion_value: str = setting(
        "mcts.jl", Choice(EXPANSION_VALUES),
        "what an expansion returns up the path: r + discount V (MCTS.jl), or r + V "
        "undiscounted, the node not updated, 0 where the depth runs out (MCTS.jl v0.2.0, "
        "which the authors' code ran)",
    )  # fmt: skip
    tree_bounding: bool = setting(
        False, Flag(),
        "the probabilistic bounding heuristic (Algorithm 2) on the tree's new actions "
        "(--bound turns it on)",
    )  # fmt: skip
    tree_bound_confidence: float = setting(
        0.95, Real(0.0, 1.0, low_open=True, high_open=True),
        "confidence of the bound, 1 - alpha", option="confidence", group="bounding",
    )  # fmt: skip
    tree_bound_actions: int = setting(
        50, Integer(1, 100_000), "candidate actions tried per proposal, n_u",
        option="bound_actions", group="bounding",
    )  # fmt: skip
    tree_bound_samples: int = setting(
        1000, Integer(1, 10_000_000),
        "points of the belief's confidence ellipsoid per proposal, n_b",
        option="bound_samples", group="bounding",
    )  # fmt: skip
    tree_bound_fallback: str = setting(
        "last", Choice(BOUND_FALLBACKS),
        "when no candidate meets the bound: the last one (the paper) or the one of smallest "
        "bound",
        option="bound_fallback", group="bounding",
    )  # fmt: skip
    rollout_candidates: int = setting(
        RolloutSettings.candidates, Integer(2, 10_000),
        "candidate first inputs per decision (the CE-MPC input among them)",
        option="rollout_candidates", group="rollout",
    )  # fmt: skip
    rollout_uniform: int = setting(
        RolloutSettings.uniform, Integer(0, 10_000),
        "of the candidates, how many are uniform draws from the input box (the rest "
        "perturbations of the CE-MPC input); below rollout_candidates",
        option="rollout_uniform", group="rollout",
    )  # fmt: skip
    rollout_perturbation: float = setting(
        RolloutSettings.perturbation, Real(0.0, 100.0),
        "standard deviation of the perturbations, in units of u_max",
        option="rollout_perturbation", group="rollout",
    )  # fmt: skip
    rollout_samples: int = setting(
        RolloutSettings.samples, Integer(1, 10_000),
        "closed-loop rollouts per candidate (common random numbers across candidates)",
        option="rollout_samples", group="rollout",
    )  # fmt: skip
    rollout_horizon: int = setting(
        RolloutSettings.horizon, Integer(1, 1000),
        "steps per rollout (the candidate's own first), then the CE-MPC plan's value",
        option="rollout_horizon", group="rollout",
    )  # fmt: skip
    rollout_confidence: float = setting(
        RolloutSettings.confidence, Real(0.0, 100.0),
        "a candidate replaces the CE-MPC input only if it beats it by this many standard "
        "errors of the paired difference (0: the best mean wins)",
        option="rollout_confidence", group="rollout",
    )  # fmt: skip
    rollout_discount: float = setting(
        RolloutSettings.discount, Real(0.0, 1.0, low_open=True, high_open=True),
        "the rollout planner's discount factor", option="rollout_discount", group="rollout",
    )  # fmt: skip
    dual_candidates: int = setting(
        DualMPCSettings.candidates, Integer(1, 10_000),
        "dual MPC's candidate first inputs per decision (the CE-MPC input among them)",
        option="dual_candidates", group="dual",
    )  # fmt: skip
    dual_uniform: int = setting(
        DualMPCSettings.uniform, Integer(0, 10_000),
        "of dual MPC's candidates, how many are uniform draws from the input box (the rest "
        "perturbations of the CE-MPC input); below dual_candidates",
        option="dual_uniform", group="dual",
    )  # fmt: skip
    dual_perturbation: float = setting(
        DualMPCSettings.perturbation, Real(0.0, 100.0),
        "standard deviation of dual MPC's perturbations, in units of u_max",
        option="dual_perturbation", group="dual",
    )  # fmt: skip
    dual_weight: float = setting(
        DualMPCSettings.weight, Real(0.0, 1e6),
        "the weight of dual MPC's information term: the predicted posterior variance of "
        "each component, weighted by the CE value's spread over one standard deviation of "
        "it (docs/planners.md; 0: no value on information)",
        option="dual_weight", group="dual",
    )  # fmt: skip
    dual_discount: float = setting(
        DualMPCSettings.discount, Real(0.0, 1.0, low_open=True, high_open=True),
        "dual MPC's discount of the CE value after the first step",
        option="dual_discount", group="dual",
    )  # fmt: skip
    dual_rollout_depth: int = setting(
        DualMPCSettings.rollout_depth, Integer(0, 1000),
        "closed-loop CE-MPC steps (with the predicted observation) after each of dual MPC's "
        "candidates, before the CE plan's value (0: the value right after the candidate)",
        option="dual_rollout_depth", group="dual",
    )  # fmt: skip
    # The MuJoCo world: its scene and its mismatch knobs (each off by default, which is the
    # paper's physics; docs/FIDELITY.md).
    mujoco_scene: str = setting(
        "",
        Text("a path to an MJCF scene file, or empty"),
        "the MuJoCo scene (world and video); empty: the bundled assets/scene.xml",
    )
    mujoco_substeps: int = setting(
        20, Integer(1, 100_000), "RK4 substeps of the MuJoCo world per control period"
    )
    mujoco_coulomb_friction: float = setting(
        0.0, _NON_NEGATIVE, "knob: the floor's Coulomb friction coefficient"
    )
    mujoco_pusher_mass: float = setting(
        0.0, _NON_NEGATIVE, "knob: > 0 makes the pusher a body of this mass (kg)"
    )
    mujoco_grip_timeconst: float = setting(
        0.0,
        _NON_NEGATIVE,
        "knob: > 0 makes the grip a spring of this time constant (s; needs a pusher body)",
    )
    mujoco_push_only: float = setting(
        0.0, _UNIT, "knob: the share of the pulling force the contact cannot transmit"
    )
    mujoco_actuator_lag: float = setting(
        0.0, _NON_NEGATIVE, "knob: time constant of a first-order lag on the inputs (s)"
    )
    mujoco_sensor_bias: float = setting(0.0, Real(), "knob: a bias added to every measured channel")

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
            exploration_scale=self.tree_exploration_scale,
            root_choice=self.tree_root_choice,
            expansion_value=self.tree_expansion_value,
        )

    def rollout_settings(self) -> RolloutSettings:
        """The rollout planner's settings of this scenario."""
        return RolloutSettings(
            candidates=self.rollout_candidates,
            uniform=self.rollout_uniform,
            perturbation=self.rollout_perturbation,
            samples=self.rollout_samples,
            horizon=self.rollout_horizon,
            discount=self.rollout_discount,
            confidence=self.rollout_confidence,
        )

    def dual_mpc_settings(self) -> DualMPCSettings:
        """The dual MPC's settings of this scenario."""
        return DualMPCSettings(
            candidates=self.dual_candidates,
            uniform=self.dual_uniform,
            perturbation=self.dual_perturbation,
            discount=self.dual_discount,
            weight=self.dual_weight,
            rollout_depth=self.dual_rollout_depth,
        )

    def __post_init__(self) -> None:
        _validate(self)

    # -- derived objects -------------------------------------------------------------------

    @property
    def reward_weights(self) -> RewardWeights:
        """The reward weights as a RewardWeights object."""
        return RewardWeights(
            self.reward_position, self.reward_velocity, self.reward_input,
            self.reward_angle_factor,
        )  # fmt: skip

    @property
    def param_lower(self) -> np.ndarray:
        """Lower truncation bound of each parameter."""
        return np.array(components(self.param_lower_bound, N_PARAM))

    @property
    def param_upper(self) -> np.ndarray:
        """Upper truncation bound of each parameter (friction also at ``friction_max``)."""
        upper = np.array(components(self.param_upper_bound, N_PARAM))
        upper[1] = min(upper[1], self.friction_max)
        return upper

    @property
    def param_prior(self) -> tuple[np.ndarray, np.ndarray]:
        """The parameters' prior: each one's mean and variance (before truncation)."""
        return (
            np.array(components(self.param_prior_mean, N_PARAM)),
            np.array(components(self.param_prior_var, N_PARAM)),
        )

    @property
    def channels(self) -> tuple[int, ...]:
        """The measured channels of h (indices into ``model.OBS_NAMES``)."""
        return measured_channels(self.sensors, self.measurement)

    @property
    def u_bound(self) -> np.ndarray:
        """Per-input magnitude bound."""
        return np.array(components(self.u_max, N_INPUT))

    def process_cov(self, factor: float = 1.0) -> np.ndarray:
        """Process noise covariance of the hyperstate (parameters drift by the same)."""
        diag = np.concatenate(
            [
                np.full(N_STATE, self.process_noise),
                np.full(N_PARAM, self.process_noise * self.param_drift_factor),
            ]
        )
        return np.diag(diag * factor)

    def filter_model(self, noise_factor: float = 1.0) -> FilterModel:
        """What the scenario's filter assumes; ``noise_factor`` inflates its process noise
        (cautious MPC)."""
        return FilterModel(
            self.dt,
            self.process_cov(noise_factor),
            self.filter_meas_noise * np.eye(len(self.channels)),
            self.param_lower,
            self.param_upper,
            UKFSettings(self.ukf_alpha, self.ukf_beta, self.ukf_kappa),
            self.discretisation,
            self.channels,
            self.measurement_timing,
            self.ukf_truncate_sigma_points,
        )

    def make_ukf(self, backend: str | None = None, noise_factor: float = 1.0) -> UKF:
        """The scenario's filter (its ``ukf_backend`` unless ``backend`` says otherwise)."""
        return UKF(self.filter_model(noise_factor), backend or self.ukf_backend)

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
            params = np.clip(self.param_prior[0], self.param_lower, self.param_upper)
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
        prior_mean, prior_var = self.param_prior
        if self.initial_draw == "truth":
            mean[N_STATE:] = prior_mean
        else:
            mean[N_STATE:] = self._draw_params(rng)
        cov = np.diag(np.concatenate([np.full(N_STATE, self.belief_state_var), prior_var]))
        return GaussianBelief(mean, cov)

    def _draw_params(self, rng: np.random.Generator) -> np.ndarray:
        """Parameters from the prior N(param_prior_mean, param_prior_var), truncated."""
        prior_mean, prior_var = self.param_prior
        params = prior_mean + np.sqrt(prior_var) * rng.standard_normal(N_PARAM)
        return np.clip(params, self.param_lower, self.param_upper)

    # -- I/O -------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of every field (JSON/TOML friendly)."""
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in dataclasses.fields(self)
        }

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated like any user input, but for the rules
        on what a user sets explicitly: a copy carries every field)."""
        return _construct(self.to_dict() | changes)


# ---------------------------------------------------------------------------------------
# The fields' declarations, and construction from user input with one-line errors.
# ---------------------------------------------------------------------------------------

FIELDS: dict[str, dataclasses.Field] = {f.name: f for f in dataclasses.fields(Scenario)}
# Command-line option -> scenario field, for the fields the command line offers directly.
SCENARIO_OPTIONS = {f.metadata["option"]: f.name for f in FIELDS.values() if f.metadata["option"]}


def field_domain(name: str) -> Domain:
    """The domain of the scenario field ``name``."""
    return FIELDS[name].metadata["domain"]


def field_doc(name: str) -> str:
    """The one-line doc of the scenario field ``name``."""
    return FIELDS[name].metadata["doc"]


def build_scenario(values: dict[str, Any]) -> Scenario:
    """A Scenario from a flat dict of settings (TOML keys or CLI options).

    ``reward_preset = "code" | "paper"`` expands to the three reward weights; giving both a
    preset and explicit weights is an error, as is any unknown key. A ``goal_hold_steps``
    given explicitly must not exceed ``steps`` (its default holds the goal over the last
    min(10, steps) steps, so that a short episode keeps a meaning of success).
    """
    scenario = _construct(values)
    hold = values.get("goal_hold_steps")
    if hold is not None and scenario.goal_hold_steps > scenario.steps:
        raise ConfigError(
            f"goal_hold_steps: must be at most steps ({scenario.steps}): success asks the goal "
            f"to be held over that many final steps, got {scenario.goal_hold_steps}"
        )
    return scenario


def _construct(values: dict[str, Any]) -> Scenario:
    """``build_scenario``'s Scenario from a flat dict, every field checked."""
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
    unknown = sorted(set(values) - set(FIELDS))
    if unknown:
        raise ConfigError(
            f"unknown setting {unknown[0]!r} (known: {', '.join(sorted(FIELDS))}, reward_preset)"
        )
    return Scenario(**{k: field_domain(k).convert(k, v) for k, v in values.items()})


def check_settings(values: dict[str, Any], source: str) -> None:
    """ConfigError, naming ``source`` (e.g. ``--config FILE``, ``--set``), unless every
    setting of ``values`` is known and in its field's domain on its own. A command checks
    each source of settings this way before merging them, so a bad value is an error even
    where a later source overrides it. (The rules that tie fields together are checked on
    the merged settings only: a source may set one field of a pair and another source the
    other.)"""
    try:
        for name, value in values.items():
            if name == "reward_preset":
                if not isinstance(value, str) or value not in REWARD_PRESETS:
                    raise ConfigError(
                        f"reward_preset: expected one of {sorted(REWARD_PRESETS)}, got {value!r}"
                    )
                continue
            if name not in FIELDS:
                raise ConfigError(f"unknown setting {name!r} (docs/fields.md lists them)")
            domain = field_domain(name)
            domain.check(name, domain.convert(name, value))
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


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
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a UTF-8 text file (a TOML file is text)") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror or exc}") from None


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
    """Every field in its domain, then the few rules that tie fields together."""
    for name, f in FIELDS.items():
        f.metadata["domain"].check(name, getattr(s, name))
    # A zero mass or inertia makes the model singular, so the lower bound must be positive
    # (its domain) and below the friction cap.
    lower, upper = s.param_lower, s.param_upper
    prior_mean, _ = s.param_prior
    for k in range(3):  # mass, friction and inertia are positive; the offsets may not be
        if not lower[k] > 0.0:
            raise ConfigError(
                f"param_lower_bound[{PARAM_NAMES[k]}]: must be positive, got {lower[k]}"
            )
        if not prior_mean[k] > 0.0:
            raise ConfigError(
                f"param_prior_mean[{PARAM_NAMES[k]}]: must be positive, got {prior_mean[k]}"
            )
    if lower[1] >= s.friction_max:
        raise ConfigError("param_lower_bound must be below friction_max")
    for k in range(N_PARAM):
        if not lower[k] < upper[k]:
            raise ConfigError(
                f"param_upper_bound[{PARAM_NAMES[k]}]: must be above the lower bound "
                f"({lower[k]}), got {upper[k]}"
            )
    if not np.any(s.u_bound > 0.0):
        raise ConfigError("u_max: at least one input's bound must be positive, got all 0")
    if s.mujoco_grip_timeconst > 0 and s.mujoco_pusher_mass == 0:
        raise ConfigError(
            "mujoco_grip_timeconst needs mujoco_pusher_mass > 0 (a compliant grip holds a "
            "pusher body of its own)"
        )
    if s.ukf_backend == "filterpy" and s.measurement_timing != "after":
        raise ConfigError(
            "ukf_backend 'filterpy' measures after the step only; use the fast UKF with "
            "measurement_timing 'before'"
        )
    if s.ukf_backend == "filterpy" and s.estimator != "ukf":
        raise ConfigError(
            f"ukf_backend 'filterpy' is a UKF; it cannot run estimator {s.estimator!r}"
        )
    if s.truth == "mujoco" and s.measurement != "contact":
        raise ConfigError(
            "measurement 'authors' is measured by the linear truth only; the MuJoCo world's "
            "sensors measure the contact point (measurement 'contact')"
        )
    if not s.ukf_truncate_sigma_points and (s.estimator != "ukf" or s.ukf_backend != "fast"):
        raise ConfigError(
            "ukf_truncate_sigma_points = false is a setting of the compiled UKF (estimator "
            "'ukf', ukf_backend 'fast')"
        )
    if s.pf_proposal == "unscented" and s.measurement_timing != "after":
        raise ConfigError(
            "pf_proposal 'unscented' measures after the step only (measurement_timing 'after')"
        )
    if s.estimator == "ekf" and s.discretisation != "euler":
        raise ConfigError(
            "estimator 'ekf' has the Jacobians of the Euler step only; use discretisation "
            "'euler' or another estimator"
        )
    for planner in ("rollout", "dual"):  # the planners over CE-MPC's candidates
        uniform, count = getattr(s, f"{planner}_uniform"), getattr(s, f"{planner}_candidates")
        if uniform >= count:
            raise ConfigError(
                f"{planner}_uniform: must be below {planner}_candidates ({count}: one "
                f"candidate is the CE-MPC input), got {uniform}"
            )
    try:
        s.search_settings()
        s.rollout_settings()
        s.dual_mpc_settings()
    except ValueError as exc:  # pragma: no cover - the fields' domains are at least as strict
        raise ConfigError(str(exc)) from None
