"""The MuJoCo truth: the scene is the paper's continuous physics in matched mode, its sensors
are the model's measurement, the parameters drift as in the linear truth, and each mismatch
knob moves the physics the way docs/FIDELITY.md says."""

import numpy as np
import pytest

from dualctrl_sim.model import OM, VX, VY, f_reference, h_reference
from dualctrl_sim.scenario import ConfigError, Scenario
from dualctrl_sim.truth import make_truth
from dualctrl_sim.truth.mujoco import UnstableSimulation

QUIET = {"truth": "mujoco", "process_noise": 0.0}
START = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.2, 0.8, 1.1, 0.9, 1.05])
AT_REST = np.concatenate([np.zeros(6), START[6:]])  # at the origin, angle 0, not moving
VELOCITIES = [VX, VY, OM]


def world(start=START, **knobs):
    truth = make_truth(Scenario(**(QUIET | knobs)))
    truth.reset(np.random.default_rng(0), start)
    return truth


def continuous_step(xi, u, dt=0.1, substeps=2000):
    """The paper's continuous physics integrated finely (Euler at dt / 2000)."""
    for _ in range(substeps):
        xi = f_reference(xi, u, dt / substeps)
    return xi


def random_starts(count, seed):
    rng = np.random.default_rng(seed)
    s = Scenario()
    for _ in range(count):
        xi = s.draw_initial_hyperstate(rng)
        xi[:6] = rng.uniform(-1.5, 1.5, 6)
        yield xi, rng.uniform(-5, 5, 3)


def test_state_round_trips_through_the_scene():
    np.testing.assert_array_equal(world().state(), START)


def test_matched_mode_is_the_continuous_physics():
    truth = make_truth(Scenario(**QUIET))
    for xi, u in random_starts(30, seed=1):
        truth.reset(np.random.default_rng(0), xi)
        truth.step(u)
        expected = continuous_step(xi, u)
        change = np.linalg.norm(expected[VELOCITIES] - xi[VELOCITIES])
        error = np.linalg.norm(truth.state()[VELOCITIES] - expected[VELOCITIES])
        assert error <= 2e-3 * change + 1e-6  # what remains is the fine Euler reference's
        np.testing.assert_allclose(truth.state()[:3], expected[:3], atol=1e-3)


def test_sensors_are_the_models_measurement():
    truth = make_truth(Scenario(**QUIET))
    for xi, u in random_starts(10, seed=2):
        truth.reset(np.random.default_rng(0), xi)
        z = truth.step(u)
        np.testing.assert_allclose(z, h_reference(truth.state(), u)[:9], rtol=1e-9, atol=1e-9)


def test_parameters_drift_exactly_as_in_the_linear_truth():
    s = Scenario(process_noise=0.05, param_lower_bound=0.3)
    linear, mujoco = make_truth(s), make_truth(s.replace(truth="mujoco"))
    for truth in (linear, mujoco):
        truth.reset(np.random.default_rng(5), START)
    for _ in range(40):
        u = np.array([0.5, -0.5, 0.1])
        linear.step(u)
        mujoco.step(u)
        np.testing.assert_array_equal(mujoco.state()[6:], linear.state()[6:])
    assert mujoco.state()[6:].min() >= 0.3


def test_mass_edits_reach_the_dynamics():
    truth = world()  # built at mass 1.2, then given 2.4: mj_setConst must take the edit
    heavier = np.concatenate([START[:6], [2.4], START[7:]])
    truth.reset(np.random.default_rng(0), heavier)
    u = np.array([3.0, 0.0, 0.0])
    truth.step(u)
    expected = continuous_step(heavier, u)[VX] - START[VX]
    assert truth.state()[VX] - START[VX] == pytest.approx(expected, rel=2e-3)


def test_same_rng_same_world():
    s = Scenario(truth="mujoco", meas_noise=1e-4)
    runs = []
    for _ in range(2):
        truth = make_truth(s)
        truth.reset(np.random.default_rng(3), START)
        runs.append([truth.step(np.array([1.0, 0.0, 0.0])) for _ in range(5)])
    np.testing.assert_array_equal(runs[0], runs[1])


# -- knobs: each moves the physics in its documented direction -----------------------------


def velocity_change(truth, u, steps=1):
    before = truth.state()[VELOCITIES]
    for _ in range(steps):
        truth.step(u)
    return truth.state()[VELOCITIES] - before


def test_coulomb_friction_slows_a_sliding_box_and_holds_a_lightly_pushed_one():
    coast = np.zeros(3)
    free = np.linalg.norm(world().state()[[VX, VY]] + velocity_change(world(), coast)[:2])
    rubbed = world(mujoco_coulomb_friction=0.3)
    slowed = np.linalg.norm(rubbed.state()[[VX, VY]] + velocity_change(rubbed, coast)[:2])
    assert slowed < free - 0.1  # about mu g dt = 0.29 m/s less
    resting = make_truth(Scenario(**QUIET, mujoco_coulomb_friction=0.5))
    resting.reset(np.random.default_rng(0), AT_REST)
    resting.step(np.array([0.5, 0.0, 0.0]))  # under mu m g = 5.9 N: static friction holds
    assert np.abs(resting.state()[[VX, VY]]).max() < 1e-3


def test_pusher_mass_makes_the_same_force_move_the_box_less():
    push = np.array([4.0, -3.0, 0.0])
    matched = np.linalg.norm(velocity_change(world(AT_REST), push)[:2])
    tiny = np.linalg.norm(velocity_change(world(AT_REST, mujoco_pusher_mass=1e-4), push)[:2])
    heavy = np.linalg.norm(velocity_change(world(AT_REST, mujoco_pusher_mass=0.5), push)[:2])
    assert tiny == pytest.approx(matched, rel=2e-3)
    assert heavy < 0.9 * matched


def test_a_compliant_grip_delays_the_push():
    push = np.array([4.0, -3.0, 0.0])
    rigid = np.linalg.norm(velocity_change(world(AT_REST, mujoco_pusher_mass=0.1), push)[:2])
    soft = world(AT_REST, mujoco_pusher_mass=0.1, mujoco_grip_timeconst=0.1)
    assert np.linalg.norm(velocity_change(soft, push)[:2]) < 0.8 * rigid


def test_push_only_contact_cannot_pull():
    at_rest = AT_REST  # angle 0: the offset points along (0.9, 1.05)
    outward = START[9:11] / np.linalg.norm(START[9:11])
    for share, expected in ((0.0, 1.0), (1.0, 0.0)):
        truth = make_truth(Scenario(**QUIET, mujoco_push_only=share))
        truth.reset(np.random.default_rng(0), at_rest)
        truth.step(np.concatenate([3.0 * outward, [0.0]]))  # pull straight out
        pulled = truth.state()[[VX, VY]] @ outward
        free = make_truth(Scenario(**QUIET))
        free.reset(np.random.default_rng(0), at_rest)
        free.step(np.concatenate([3.0 * outward, [0.0]]))
        assert pulled == pytest.approx(expected * (free.state()[[VX, VY]] @ outward), abs=1e-9)
    pusher = make_truth(Scenario(**QUIET, mujoco_push_only=1.0))
    pusher.reset(np.random.default_rng(0), at_rest)
    pusher.step(np.concatenate([-3.0 * outward, [0.0]]))  # pushing passes in full
    free.reset(np.random.default_rng(0), at_rest)
    free.step(np.concatenate([-3.0 * outward, [0.0]]))
    np.testing.assert_allclose(pusher.state(), free.state(), atol=1e-12)


def test_actuator_lag_delays_the_input():
    push = np.array([4.0, -3.0, 2.0])
    matched = np.abs(velocity_change(world(AT_REST), push))
    lagged = np.abs(velocity_change(world(AT_REST, mujoco_actuator_lag=0.1), push))
    assert np.all(lagged < 0.7 * matched)


def test_sensor_bias_offsets_every_channel():
    u = np.array([1.0, 2.0, 0.5])
    np.testing.assert_allclose(
        world(mujoco_sensor_bias=0.05).step(u) - world().step(u), 0.05, atol=1e-12
    )


def test_sensor_noise_has_the_configured_variance():
    u = np.array([1.0, 2.0, 0.5])
    clean = world().step(u)
    truth = make_truth(Scenario(**QUIET, meas_noise=1e-4))
    samples = []
    for k in range(200):
        truth.reset(np.random.default_rng(k), START)
        samples.append(truth.step(u) - clean)
    assert np.std(samples) == pytest.approx(1e-2, rel=0.1)


def test_drift_multiplier_speeds_up_the_parameters_drift():
    def drift_std(multiplier):
        truth = make_truth(
            Scenario(truth="mujoco", process_noise=1e-4, truth_drift_multiplier=multiplier)
        )
        truth.reset(np.random.default_rng(4), START)
        params = [truth.state()[6:]]
        for _ in range(200):
            truth.step(np.zeros(3))
            params.append(truth.state()[6:])
        return np.diff(params, axis=0).std()

    assert drift_std(9.0) / drift_std(1.0) == pytest.approx(3.0, rel=0.15)


def test_fewer_substeps_integrate_more_coarsely():
    errors = {}
    for substeps in (20, 1):
        truth = make_truth(Scenario(**QUIET, mujoco_substeps=substeps))
        total = 0.0
        for xi, u in random_starts(20, seed=6):
            truth.reset(np.random.default_rng(0), xi)
            truth.step(u)
            total += np.linalg.norm(truth.state()[VELOCITIES] - continuous_step(xi, u)[VELOCITIES])
        errors[substeps] = total
    assert errors[1] > 10 * errors[20]


# -- bad scenes ------------------------------------------------------------------------------


def test_bad_scene_path_and_content_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such file") as missing:
        make_truth(Scenario(truth="mujoco", mujoco_scene=str(tmp_path / "nope.xml")))
    broken = tmp_path / "broken.xml"
    broken.write_text("<mujoco><worldbody><body>")
    with pytest.raises(ConfigError, match="invalid MJCF") as invalid:
        make_truth(Scenario(truth="mujoco", mujoco_scene=str(broken)))
    other = tmp_path / "other.xml"
    other.write_text(
        '<mujoco><worldbody><body name="box"><geom size="1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ConfigError, match="no joint named 'box_x'") as incomplete:
        make_truth(Scenario(truth="mujoco", mujoco_scene=str(other)))
    for error in (missing, invalid, incomplete):
        assert "\n" not in str(error.value)


def test_a_blown_up_integration_stops_with_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo's default would append to MUJOCO_LOG.TXT here
    truth = make_truth(Scenario(**QUIET, mujoco_substeps=1))
    fragile = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0625, 3.0, 0.0625, 0.1, 0.1])
    truth.reset(np.random.default_rng(0), fragile)
    with pytest.raises(UnstableSimulation, match="went unstable in control step"):
        for _ in range(50):
            truth.step(np.array([5.0, -5.0, 5.0]))
    assert list(tmp_path.iterdir()) == []
