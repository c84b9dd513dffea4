"""The authors'-code preset (configs/authors_code.toml): each of its knobs does what the
authors' code did (SSM.jl, UKF.jl, MPC_2D.jl, POMDP_2D.jl, MCTS.jl v0.2.0's DPW) and changes
nothing else; the default scenario is the paper's."""

import math
from pathlib import Path

import numpy as np
import pytest
from toy_problems import drift_to_zero

from dualctrl_sim.domains import ConfigError
from dualctrl_sim.episode import run_episode
from dualctrl_sim.estimators.base import AFTER, BEFORE
from dualctrl_sim.estimators.ukf import ukf_step
from dualctrl_sim.model import (
    AUTHORS,
    EULER,
    N_OBS,
    OBS_NAMES,
    f_authors_reference,
    h_compiled,
    h_reference,
    linear_dynamics,
    linear_dynamics_authors,
    measured_channels,
    step_compiled,
)
from dualctrl_sim.policies import build_policy
from dualctrl_sim.problem import BoxPushProblem, _simulated_observation
from dualctrl_sim.scenario import Scenario, build_scenario, load_toml
from planners.actions import uniform_actions
from planners.base import GaussianBelief
from planners.leaf_values import immediate_reward_value
from planners.mcts import mcts_settings
from planners.tree_search import SearchSettings, TreeSearchPlanner

PRESET = Path(__file__).parent.parent / "configs" / "authors_code.toml"
DT = 0.1


def random_hyperstates(count: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(count):
        xi = rng.normal(1.0, 0.7, 11)
        xi[6:9] = np.abs(xi[6:9]) + 0.1
        cases.append((xi, rng.uniform(-5.0, 5.0, 3)))
    return cases


def ssm_order(xi: np.ndarray) -> np.ndarray:
    """The authors' hyperstate order ``[vx, vy, omega, px, py, theta, m, mu, J, rx, ry]``."""
    return np.concatenate([xi[3:6], xi[0:3], xi[6:]])


def authors_step(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """SSM.jl's ``f`` written out row by row, in the authors' order."""
    vx, vy, w, px, py, th, m, mu, inertia, rx, ry = x
    first, second = dt * mu / m, (dt * mu) ** 2 / m
    torque = (
        (math.cos(th) * rx - math.sin(th) * ry) * u[1]
        - (math.sin(th) * rx + math.cos(th) * ry) * u[0]
        + u[2]
    )
    return np.array([
        (1 - first) * vx + dt / m * u[0],
        (1 - first) * vy + dt / m * u[1],
        (1 - first) * w + dt / inertia * torque,
        (dt - second) * vx + px + dt**2 / (2 * m) * u[0],
        (dt - second) * vy + py + dt**2 / (2 * m) * u[1],
        (dt - second) * w + th + dt**2 / (2 * inertia) * torque,
        m, mu, inertia, rx, ry,
    ])  # fmt: skip


def authors_measurement(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """SSM.jl's ``h`` written out row by row, in the authors' order: ``C x + D u + r``."""
    vx, vy, w, px, py, th, m, mu, inertia, rbx, rby = x
    rx = math.cos(th) * rbx - math.sin(th) * rby
    ry = math.sin(th) * rbx + math.cos(th) * rby
    return np.array([
        vx - ry * w, vy + rx * w, w, px + rx, py + ry, th,
        -mu / m * vx + u[0] / m,
        -mu / m * vy + u[1] / m,
        -mu / m * w + (-ry * u[0] + rx * u[1] + u[2]) / inertia,
    ])  # fmt: skip


def test_the_authors_step_is_ssm_jl():
    for xi, u in random_hyperstates(50):
        expected = authors_step(ssm_order(xi), u, DT)
        np.testing.assert_allclose(ssm_order(f_authors_reference(xi, u, DT)), expected, atol=1e-12)
        np.testing.assert_allclose(ssm_order(step_compiled(xi, u, DT, AUTHORS)), expected,
                                   atol=1e-12)  # fmt: skip


def test_the_authors_measurement_is_ssm_jl_in_the_papers_channel_order():
    channels = measured_channels("full", "authors")
    # SSM.jl's rows in our order: position, angle, contact velocity, angular rate, accelerations
    to_ours = [3, 4, 5, 0, 1, 2, 6, 7, 8]
    for xi, u in random_hyperstates(50, seed=1):
        expected = authors_measurement(ssm_order(xi), u)[to_ours]
        np.testing.assert_allclose(h_compiled(xi, u)[list(channels)], expected, atol=1e-12)
        np.testing.assert_allclose(h_reference(xi, u)[list(channels)], expected, atol=1e-12)
    assert [OBS_NAMES[c] for c in channels][6:] == ["ax", "ay", "alpha_f"]
    # The paper's channels are the first nine, as before; sensor sets map onto both models.
    assert measured_channels("full", "contact") == tuple(range(9))
    assert measured_channels("no-accel", "authors") == tuple(range(6))
    assert measured_channels("pose", "authors") == (0, 1, 2)
    assert N_OBS == 16


def test_the_authors_linear_model_is_their_step_at_a_frozen_estimate():
    for xi, u in random_hyperstates(20, seed=2):
        a, b = linear_dynamics_authors(xi, DT)
        np.testing.assert_allclose(a @ xi[:6] + b @ u, f_authors_reference(xi, u, DT)[:6],
                                   atol=1e-12)  # fmt: skip


def test_mpc_without_torque_coupling_drops_only_the_offsets_terms():
    xi = random_hyperstates(1, seed=3)[0][0]
    for discretisation in ("euler", "zoh", "authors"):
        coupled = BoxPushProblem(build_scenario({"discretisation": discretisation}))
        plain = BoxPushProblem(
            build_scenario({"discretisation": discretisation, "mpc_torque_coupling": False})
        )
        with_, without = coupled.linear_model(xi), plain.linear_model(xi)
        np.testing.assert_array_equal(with_.a, without.a)
        assert np.any(with_.b[5, :2] != 0.0)
        np.testing.assert_array_equal(without.b[[2, 5], :2], 0.0)
        keep = np.ones_like(with_.b, dtype=bool)
        keep[[2, 5], :2] = False
        np.testing.assert_array_equal(with_.b[keep], without.b[keep])
    _, b = linear_dynamics(xi, DT)
    np.testing.assert_array_equal(BoxPushProblem(Scenario()).linear_model(xi).b, b)


def test_the_truth_steps_and_measures_as_the_knobs_say():
    from dualctrl_sim.truth import make_truth

    for discretisation, measurement in (("authors", "contact"), ("euler", "authors")):
        scenario = build_scenario({
            "discretisation": discretisation, "measurement": measurement,
            "measurement_timing": "before", "process_noise": 0.0,
        })  # fmt: skip
        xi, u = random_hyperstates(1, seed=4)[0]
        truth = make_truth(scenario)
        truth.reset(np.random.default_rng(0), xi.copy())
        z = truth.step(u)
        flag = AUTHORS if discretisation == "authors" else EULER
        np.testing.assert_allclose(truth.state(), step_compiled(xi, u, DT, flag), atol=1e-12)
        np.testing.assert_allclose(z, h_compiled(xi, u)[list(scenario.channels)], atol=1e-12)


def _sample_inputs(seed: int = 5):
    rng = np.random.default_rng(seed)
    xi, u = random_hyperstates(1, seed=seed)[0]
    mean = xi.copy()
    mean[6:] = [1.0, 0.5, 1.0, 0.3, 0.2]
    cov = np.diag(np.full(11, 1e-3))
    normals = rng.standard_normal(2 * 11 + 9)
    return mean, cov, u, normals


def test_the_authors_simulated_observation_is_h_of_f_of_a_sample_without_noise():
    mean, cov, u, normals = _sample_inputs()
    lower, upper = np.full(5, 0.0625), np.array([np.inf, 3.0, np.inf, np.inf, np.inf])
    channels = np.arange(9)
    noise = np.full(11, 0.1)
    args = (DT, noise, np.full(9, 0.1), lower, upper, EULER, channels)
    sample = mean + np.linalg.cholesky(cov) @ normals[:11]
    expected = h_compiled(step_compiled(sample, u, DT, EULER), u)[:9]
    for timing in (AFTER, BEFORE):
        z = _simulated_observation(mean, cov, u, normals, *args, timing, True)
        np.testing.assert_allclose(z, expected, atol=1e-12)
        other = normals.copy()
        other[11:] += 1.0  # process and sensor noise: not drawn on
        np.testing.assert_array_equal(
            _simulated_observation(mean, cov, u, other, *args, timing, True), z
        )
        noisy = _simulated_observation(mean, cov, u, normals, *args, timing, False)
        assert not np.allclose(noisy, z)


def test_untruncated_sigma_points_change_the_ukf_only_where_a_point_leaves_the_bounds():
    mean, cov, u, _ = _sample_inputs()
    problem = BoxPushProblem(build_scenario({"process_noise": 1e-6}))
    d = problem._data
    z = h_compiled(step_compiled(mean, u, DT, EULER), u)[:9]

    def update(cov, truncate):
        return ukf_step(mean, cov, u, z, d.dt, d.q, d.r, d.wm, d.wc, d.gamma, d.lower, d.upper,
                        EULER, d.channels, AFTER, truncate)  # fmt: skip

    for a, b in zip(update(cov, True)[:2], update(cov, False)[:2], strict=True):
        np.testing.assert_array_equal(a, b)  # every sigma point inside the bounds
    wide = np.diag(np.full(11, 0.5))  # the paper's prior: sigma points reach negative masses
    assert not np.allclose(update(wide, True)[0], update(wide, False)[0])


def _legacy_search(expansion_value: str, iterations: int):
    settings = SearchSettings(iterations=iterations, depth=1, exploration=1.0, discount=0.9,
                              expansion_value=expansion_value)  # fmt: skip
    model = drift_to_zero(sigma=0.0)
    planner = TreeSearchPlanner(model, uniform_actions(), immediate_reward_value(model, 0.9),
                                mcts_settings(settings))  # fmt: skip
    planner.export_tree = True
    start = GaussianBelief(np.array([3.0]), np.array([[0.01]]))
    return planner.act(start, np.random.default_rng(0))[1]["tree"]


def test_the_expansion_value_of_mcts_jl_0_2():
    # Today's MCTS.jl: the expansion's node is updated with r + discount V(child).
    stats = _legacy_search("mcts.jl", 1)
    child = stats.tree.belief_mean[1, 0]  # belief nodes come first, the root at 0
    np.testing.assert_array_equal(stats.root_n, [1])
    np.testing.assert_allclose(stats.root_q, [-3.0 + 0.9 * -abs(child) / (1 - 0.9)])
    # v0.2.0: the expansion updates nothing; the second visit reaches the depth, worth 0.
    stats = _legacy_search("mcts.jl-0.2", 1)
    np.testing.assert_array_equal(stats.root_n, [0])
    np.testing.assert_array_equal(stats.root_q, [0.0])
    stats = _legacy_search("mcts.jl-0.2", 2)
    np.testing.assert_array_equal(stats.root_n, [1])
    np.testing.assert_allclose(stats.root_q, [-3.0])


def test_the_preset_sets_every_knob_and_runs():
    preset = load_toml(PRESET)
    scenario = build_scenario(preset | {"steps": 3, "tree_iterations": 30})
    assert scenario.discretisation == "authors" and scenario.measurement == "authors"
    assert scenario.measurement_timing == "before" and scenario.initial_draw == "estimate"
    assert not scenario.ukf_truncate_sigma_points and not scenario.mpc_torque_coupling
    assert scenario.tree_simulated_observation == "authors"
    assert scenario.tree_expansion_value == "mcts.jl-0.2"
    assert scenario.tree_discount == 0.95 and scenario.tree_random_actions == "diagonal"
    for planner in ("mpc", "mcts"):
        result = run_episode(scenario, build_policy(planner, scenario))
        assert np.isfinite(result.summary()["total_reward"])
    defaults = Scenario()
    assert defaults.discretisation == "euler" and defaults.measurement == "contact"
    assert defaults.ukf_truncate_sigma_points and defaults.mpc_torque_coupling
    assert defaults.tree_simulated_observation == "noisy"
    assert defaults.tree_expansion_value == "mcts.jl"


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"truth": "mujoco", "measurement": "authors"}, "linear truth only"),
        ({"ukf_truncate_sigma_points": False, "estimator": "iukf"}, "compiled UKF"),
        ({"ukf_truncate_sigma_points": False, "ukf_backend": "filterpy"}, "compiled UKF"),
        ({"estimator": "ekf", "discretisation": "authors"}, "Euler step only"),
        ({"measurement": "centre"}, "measurement"),
        ({"tree_expansion_value": "0.2"}, "tree_expansion_value"),
        ({"tree_simulated_observation": "exact"}, "tree_simulated_observation"),
    ],
)
def test_bad_preset_settings_are_refused_in_one_line(settings, message):
    with pytest.raises(ConfigError, match=message):
        build_scenario(settings)


def _episode(planner: str, **changes) -> dict[str, np.ndarray]:
    scenario = build_scenario({"steps": 8, "seed": 4, "tree_iterations": 40, **changes})
    arrays = run_episode(scenario, build_policy(planner, scenario), episode=2).arrays()
    return {k: v for k, v in arrays.items() if k != "decision_time_s" and v.dtype.kind == "f"}


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray], keys=None) -> bool:
    return all(np.array_equal(a[k], b[k], equal_nan=True) for k in keys or a)


def test_each_knob_changes_only_what_it_says():
    mpc = _episode("mpc")
    # The tree's knobs leave an MPC episode as it was, to the bit.
    for knob, value in (("tree_simulated_observation", "authors"),
                        ("tree_expansion_value", "mcts.jl-0.2")):  # fmt: skip
        assert _same(_episode("mpc", **{knob: value}), mpc)
    # The oracle plans on the truth: the filter's sigma points change its belief only.
    oracle = _episode("mpc-oracle")
    raw = _episode("mpc-oracle", ukf_truncate_sigma_points=False)
    assert _same(raw, oracle, ("true_hyperstate", "action", "reward", "observation"))
    assert not _same(raw, oracle, ("belief_mean",))
    # MPC's coupling changes its inputs, not the world's response to a given input.
    uncoupled = _episode("mpc", mpc_torque_coupling=False)
    assert not _same(uncoupled, mpc, ("action",))
    # A tree knob changes a tree planner's decisions.
    mcts = _episode("mcts")
    assert not _same(_episode("mcts", tree_expansion_value="mcts.jl-0.2"), mcts, ("action",))
    assert not _same(_episode("mcts", tree_simulated_observation="authors"), mcts, ("action",))
