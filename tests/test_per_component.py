"""Per-input bounds and per-parameter priors and bounds reach every component: the truths,
each estimator, MPC, the tree search, the rollout planner and the dual MPC, the
Gymnasium spaces and the MuJoCo world, each group read through its one home. The settings
of the classic dual-control situation: push only (the torque's bound 0) and a contact
offset whose sign is unknown."""

import re
from pathlib import Path

import numpy as np
import pytest

from dualctrl_sim.env import make_env
from dualctrl_sim.episode import episode_streams, run_episode
from dualctrl_sim.estimators.factory import make_estimator
from dualctrl_sim.model import N_STATE
from dualctrl_sim.policies import build_policy
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.truth import make_truth
from planners.base import GaussianBelief

RB = slice(N_STATE + 3, N_STATE + 5)  # the offset's two components in the hyperstate
# Push only, offsets signed with a prior centred on 0 and bounds of their own.
SIGNED = {
    "u_max": (5.0, 5.0, 0.0),
    "param_prior_mean": (1.0, 1.0, 1.0, 0.0, 0.0),
    "param_prior_var": (0.5, 0.5, 0.5, 0.25, 0.25),
    "param_lower_bound": (0.0625, 0.0625, 0.0625, -1.0, -1.0),
    "param_upper_bound": (np.inf, np.inf, np.inf, 0.6, 0.6),
}


def _scenario(**more) -> Scenario:
    return Scenario(**(SIGNED | more))


def test_the_prior_and_the_bounds_are_each_parameters_own():
    s = _scenario()
    assert s.u_bound.tolist() == [5.0, 5.0, 0.0]
    assert s.param_lower.tolist() == [0.0625, 0.0625, 0.0625, -1.0, -1.0]
    assert s.param_upper.tolist() == [np.inf, 3.0, np.inf, 0.6, 0.6]  # friction_max too
    drawn = np.array([s.draw_initial_hyperstate(np.random.default_rng(i))[RB] for i in range(200)])
    assert drawn.min() == -1.0 and drawn.max() == 0.6  # truncated at each one's bounds
    assert (drawn < 0).mean() > 0.3  # signed: about half the worlds push the other way
    belief = s.initial_belief(s.draw_initial_hyperstate(np.random.default_rng(0)),
                              np.random.default_rng(1))  # fmt: skip
    assert belief.mean[RB].tolist() == [0.0, 0.0]
    assert np.diag(belief.cov)[RB].tolist() == [0.25, 0.25]


@pytest.mark.parametrize("truth", ["linear", "mujoco"])
def test_each_truth_keeps_a_negative_offset_within_its_bounds(truth):
    s = _scenario(truth=truth, process_noise=1e-2, steps=30)
    world = make_truth(s)
    start = s.draw_initial_hyperstate(np.random.default_rng(0))
    start[RB] = [-0.9, -0.9]
    world.reset(episode_streams(0, 0)["truth"], start)
    offsets = []
    for _ in range(30):
        world.step(np.array([1.0, 0.5, 0.0]))
        offsets.append(world.state()[RB])
    offsets = np.array(offsets)
    assert offsets.min() >= -1.0 and offsets.max() <= 0.6
    assert offsets.mean() < -0.5  # negative, and not clipped at the paper's 0.0625


@pytest.mark.parametrize("kind", ["ukf", "iukf", "ekf", "pf"])
def test_each_estimator_holds_each_parameters_bounds(kind):
    s = _scenario(estimator=kind)
    estimator = make_estimator(s)
    mean = np.concatenate([np.zeros(N_STATE), [1.0, 1.0, 1.0, -0.8, 0.55]])
    belief = GaussianBelief(mean, np.diag(np.full(11, 0.05)))
    estimator.start(belief, np.random.default_rng(0))
    truth = mean.copy()
    truth[RB] = [-0.95, 0.59]
    world = make_truth(s)
    world.reset(np.random.default_rng(2), truth)
    u = np.array([2.0, 1.0, 0.0])
    for _ in range(5):
        z = world.step(u)
        belief = estimator.step(belief, u, z).belief
    rb = belief.mean[RB]
    assert -1.0 <= rb[0] < -0.3 and 0.3 < rb[1] <= 0.6, rb


@pytest.mark.parametrize("planner", ["mpc", "mcts", "qmdp", "rollout", "dual-mpc"])
def test_every_planner_pushes_without_the_torque_it_may_not_use(planner):
    s = _scenario(steps=4, tree_iterations=60, rollout_samples=2, rollout_horizon=3)
    result = run_episode(s, build_policy(planner, s))
    assert np.all(result.action[:, 2] == 0.0)
    assert np.all(np.abs(result.action[:, :2]) <= 5.0) and np.any(result.action[:, :2] != 0)


def test_the_tree_and_mpc_models_carry_the_bounds():
    problem = BoxPushProblem(_scenario())
    model = problem.tree_model()
    assert model.u_high.tolist() == [5.0, 5.0, 0.0] and model.u_low.tolist() == [-5, -5, 0]
    estimate = np.concatenate([np.zeros(N_STATE), [1.0, 1.0, 1.0, -2.0, 0.9]])
    linear = problem.linear_model(estimate)
    assert linear.u_max.tolist() == [5.0, 5.0, 0.0]
    assert linear.x0.shape == (N_STATE,)


def test_the_gymnasium_spaces_follow_the_bounds():
    env = make_env(u_max=[5.0, 5.0, 0.0])
    assert env.action_space.high.tolist() == [5.0, 5.0, 0.0]
    assert env.action_space.low.tolist() == [-5.0, -5.0, 0.0]
    env.close()


def test_the_mujoco_world_puts_the_contact_at_a_negative_offset():
    s = _scenario(truth="mujoco")
    world = make_truth(s)
    start = s.draw_initial_hyperstate(np.random.default_rng(0))
    start[RB] = [-0.4, 0.3]
    world.reset(np.random.default_rng(0), start)
    assert world.state()[RB].tolist() == pytest.approx([-0.4, 0.3])


@pytest.mark.parametrize("kind", ["ukf", "iukf", "ekf"])
def test_centre_of_mass_sensors_say_nothing_of_the_offset_without_a_push(kind):
    """At rest and unpushed, the contact point's pose reveals the offset (it is p + R r_b);
    the centre's pose does not, so the offset's variance stays where the prior put it."""
    variances = {}
    for sensors in ("pose", "com-pose"):
        s = Scenario(estimator=kind, sensors=sensors, process_noise=1e-6, meas_noise=1e-2,
                     filter_meas_noise=1e-2, param_lower_bound=(0.0625,) * 3 + (-2.0, -2.0),
                     param_upper_bound=2.0)  # fmt: skip
        estimator = make_estimator(s)
        truth = np.concatenate([np.zeros(N_STATE), [1.0, 1.0, 1.0, 0.4, -0.3]])
        belief = GaussianBelief(truth.copy(), np.diag(np.full(11, 1e-4)))
        belief.cov[RB, RB] = 0.25
        belief.mean[RB] = 0.0
        estimator.start(belief, np.random.default_rng(0))
        world = make_truth(s)
        world.reset(np.random.default_rng(1), truth)
        for _ in range(5):
            z = world.step(np.zeros(3))
            belief = estimator.step(belief, np.zeros(3), z).belief
        variances[sensors] = np.diag(belief.cov)[RB]
    assert np.all(variances["pose"] < 0.05)  # learnt from the pose alone
    assert np.all(variances["com-pose"] > 0.2)  # nothing learnt


@pytest.mark.parametrize("truth", ["linear", "mujoco"])
def test_a_payload_doubles_the_mass_at_its_step_only(truth):
    s = Scenario(truth=truth, process_noise=0.0, param_change_step=4,
                 param_change_factor=(2.0, 1.0, 1.0, 1.0, 1.0))  # fmt: skip
    world = make_truth(s)
    start = s.draw_initial_hyperstate(np.random.default_rng(0))
    world.reset(np.random.default_rng(1), start)
    masses = []
    for _ in range(8):
        world.step(np.array([0.5, 0.5, 0.0]))
        masses.append(world.state()[N_STATE])
    assert masses[:3] == [start[N_STATE]] * 3  # steps 1-3: as it started
    assert masses[3:] == [pytest.approx(2 * start[N_STATE])] * 5  # from step 4 on: doubled
    assert world.state()[N_STATE + 1 :].tolist() == pytest.approx(start[N_STATE + 1 :].tolist())


def test_a_ramp_spreads_the_change_over_its_steps():
    s = Scenario(process_noise=0.0, param_change_step=2, param_change_factor=4.0,
                 param_change_ramp=2, param_upper_bound=100.0, friction_max=100.0)  # fmt: skip
    world = make_truth(s)
    start = s.draw_initial_hyperstate(np.random.default_rng(0))
    world.reset(np.random.default_rng(1), start)
    params = []
    for _ in range(4):
        world.step(np.zeros(3))
        params.append(world.state()[N_STATE:])
    np.testing.assert_allclose(params[0], start[N_STATE:])
    np.testing.assert_allclose(params[1], 2 * start[N_STATE:])  # half the change, in log
    np.testing.assert_allclose(params[2], 4 * start[N_STATE:])
    np.testing.assert_allclose(params[3], 4 * start[N_STATE:])


def test_the_angle_weight_reaches_the_episode_mpc_the_tree_and_the_env():
    s = Scenario(reward_angle_factor=4.0)
    weights = s.reward_weights.state_vector()
    assert weights.tolist() == [50.0, 50.0, 200.0, 0.3, 0.3, pytest.approx(1.2)]
    problem = BoxPushProblem(s)
    estimate = np.concatenate([np.zeros(N_STATE), np.ones(5)])
    assert problem.linear_model(estimate).state_weights.tolist() == weights.tolist()
    mean = np.zeros(11)
    mean[2] = 1.0  # one radian off, nothing else
    assert problem.reward(GaussianBelief(mean, np.eye(11)), np.zeros(3)) == -200.0
    env = make_env(reward_angle_factor=4.0, steps=1)
    env.reset(seed=0)
    assert env._state_w.tolist() == weights.tolist()
    env.close()


# The raw fields of each group, and the one home (a Scenario property) that hands it down.
GROUPS = {
    "u_max": "u_bound",
    "param_prior_mean": "param_prior",
    "param_prior_var": "param_prior",
    "param_lower_bound": "param_lower",
    "param_upper_bound": "param_upper",
    "sensors": "channels",
    "reward_position": "reward_weights",
    "reward_velocity": "reward_weights",
    "reward_input": "reward_weights",
    "reward_angle_factor": "reward_weights",
}


def test_each_group_of_settings_is_read_through_its_one_home():
    root = Path(__file__).parents[1]
    raw = re.compile(r"\b(?:scenario|s|sc)\.(" + "|".join(GROUPS) + r")\b(?!\s*=)")
    readers = {}
    for path in [*root.glob("dualctrl_sim/**/*.py"), *root.glob("planners/**/*.py")]:
        if path.name == "scenario.py":
            continue
        # A message may name a field; code reads the group's home.
        for line in path.read_text().splitlines():
            for field in raw.findall(line):
                if not re.search(r"\{" + r"[^}]*\." + field, line):
                    readers.setdefault(f"{path.relative_to(root)}", set()).add(field)
    assert readers == {}, {k: {f: GROUPS[f] for f in v} for k, v in readers.items()}
