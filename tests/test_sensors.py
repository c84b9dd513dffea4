"""The sensors axis: which channels of h are measured changes the truth's observation, the
filter's measurement model and the belief MDP's generative model together."""

import numpy as np
import pytest

from dualctrl_sim.episode import run_episode
from dualctrl_sim.model import OBS_NAMES, SENSOR_SETS, h_reference
from dualctrl_sim.policies import build_policy
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.truth import make_truth
from planners.base import GaussianBelief


@pytest.mark.parametrize("truth", ["linear", "mujoco"])
@pytest.mark.parametrize("sensors", list(SENSOR_SETS))
def test_the_truth_measures_the_chosen_channels_of_h(sensors, truth):
    chosen = Scenario(truth=truth, sensors=sensors)
    channels = list(SENSOR_SETS[sensors])
    start = chosen.draw_initial_hyperstate(np.random.default_rng(0))
    u = np.array([1.0, -0.5, 0.2])
    world = make_truth(chosen)
    world.reset(np.random.default_rng(1), start)
    z = world.step(u)
    assert z.shape == (len(channels),)
    if truth == "linear":
        np.testing.assert_allclose(z, h_reference(world.state(), u)[channels], rtol=1e-12)
        return
    # The MuJoCo world: each channel is the same sensor whatever set it is read in.
    full = make_truth(Scenario(truth=truth))
    full.reset(np.random.default_rng(1), start)
    z_full = full.step(u)
    for i, k in enumerate(channels):
        if k < 9:
            assert z[i] == z_full[k], OBS_NAMES[k]
    # The centre's position and velocity are the box's own state.
    state = world.state()
    for i, k in enumerate(channels):
        if k >= 12:
            assert z[i] == pytest.approx(state[[0, 1, 3, 4][k - 12]], abs=1e-9), OBS_NAMES[k]


def test_the_centre_of_mass_sensors_agree_between_the_two_worlds():
    """Same start, same input: the linear and the MuJoCo world read the centre's position,
    velocity and acceleration, the angle and its rates alike, within what sets the worlds
    apart (an Euler step against 20 RK4 substeps over 0.1 s: the position's Euler error is
    about dt^2 a / 2, 1 cm here)."""
    errors = {}
    for sensors in ("com", "full"):  # the contact point's sensors: the worlds' known error
        scenarios = [Scenario(truth=t, sensors=sensors, process_noise=0.0, meas_noise=0.0)
                     for t in ("linear", "mujoco")]  # fmt: skip
        start = np.array([1.0, 1.0, 0.5, 0.3, -0.2, 0.4, 1.0, 0.5, 0.5, 0.3, 0.2])  # benign
        readings = []
        for s in scenarios:
            world = make_truth(s)
            world.reset(np.random.default_rng(4), start)
            readings.append(world.step(np.array([2.0, -1.0, 0.0])))
        errors[sensors] = np.abs(readings[0] - readings[1]) / (np.abs(readings[0]) + 1.0)
    names = [OBS_NAMES[k] for k in SENSOR_SETS["com"]]
    assert np.all(errors["com"] < 0.02), dict(zip(names, errors["com"].round(4), strict=True))
    # The angle, its rates and the angular acceleration are the same sensors in both sets.
    np.testing.assert_array_equal(errors["com"][[2, 5, 8]], errors["full"][[2, 5, 8]])


@pytest.mark.parametrize("sensors", ["no-accel", "pose"])
def test_the_filter_and_the_generative_model_use_the_same_channels(sensors):
    s = Scenario(sensors=sensors, filter_meas_noise=1e-4)
    nz = len(SENSOR_SETS[sensors])
    ukf = s.make_ukf()
    assert ukf.r.shape == (nz, nz) and ukf.channels.tolist() == list(SENSOR_SETS[sensors])
    problem = BoxPushProblem(s)
    assert problem.noise_size == 2 * 11 + nz
    assert problem.tree_model().noise_size == problem.noise_size
    assert problem.filter_model.channels == s.channels
    # Fewer channels teach less: a step of the generative model leaves more uncertainty.
    belief = s.initial_belief(s.draw_initial_hyperstate(np.random.default_rng(2)),
                              np.random.default_rng(3))  # fmt: skip
    u = np.array([2.0, 1.0, 0.5])
    fewer, _ = problem.generate(belief, u, np.random.default_rng(4))
    full_problem = BoxPushProblem(s.replace(sensors="full"))
    more, _ = full_problem.generate(belief, u, np.random.default_rng(4))
    assert np.trace(fewer.cov) > np.trace(more.cov)
    assert isinstance(fewer, GaussianBelief)


@pytest.mark.parametrize("sensors", ["no-accel", "pose"])
def test_an_episode_records_what_it_measured(tmp_path, sensors):
    s = Scenario(steps=5, sensors=sensors, meas_noise=1e-4, filter_meas_noise=1e-4)
    result = run_episode(s, build_policy("mpc", s))
    assert result.observation.shape == (5, len(SENSOR_SETS[sensors]))
    arrays = result.arrays()
    assert list(arrays["observation_columns"]) == [OBS_NAMES[k] for k in SENSOR_SETS[sensors]]
    assert np.all(np.isfinite(result.belief_mean))
