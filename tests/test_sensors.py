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
    full = Scenario(truth=truth)
    chosen = Scenario(truth=truth, sensors=sensors)
    channels = list(SENSOR_SETS[sensors])
    start = full.draw_initial_hyperstate(np.random.default_rng(0))
    worlds = [make_truth(s) for s in (full, chosen)]
    for world in worlds:
        world.reset(np.random.default_rng(1), start)
    u = np.array([1.0, -0.5, 0.2])
    z_full, z_chosen = (world.step(u) for world in worlds)
    assert z_chosen.shape == (len(channels),)
    np.testing.assert_array_equal(z_chosen, z_full[channels])
    if truth == "linear":
        np.testing.assert_allclose(z_full, h_reference(worlds[0].state(), u)[:9], rtol=1e-12)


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
