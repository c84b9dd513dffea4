"""The linear truth: the paper's model plus truncated process noise."""

import numpy as np
import pytest

from dualctrl_sim.model import f_reference, f_zoh_reference, h_reference
from dualctrl_sim.scenario import Scenario
from dualctrl_sim.truth import make_truth


@pytest.mark.parametrize(
    "discretisation, step, rtol", [("euler", f_reference, 1e-14), ("zoh", f_zoh_reference, 1e-13)]
)
def test_noise_free_truth_is_the_model(discretisation, step, rtol):
    s = Scenario(process_noise=0.0, discretisation=discretisation)
    truth = make_truth(s)
    xi0 = s.draw_initial_hyperstate(np.random.default_rng(0))
    truth.reset(np.random.default_rng(1), xi0)
    u = np.array([1.0, -2.0, 0.3])
    z = truth.step(u)
    expected = step(xi0, u, s.dt)
    np.testing.assert_allclose(truth.state(), expected, rtol=rtol)
    np.testing.assert_allclose(z, h_reference(expected, u)[:9], rtol=1e-13)


def test_parameters_drift_and_stay_above_the_lower_bound():
    s = Scenario(process_noise=0.05, param_lower_bound=0.3)
    truth = make_truth(s)
    xi0 = s.draw_initial_hyperstate(np.random.default_rng(0))
    truth.reset(np.random.default_rng(2), xi0)
    params = []
    for _ in range(300):
        truth.step(np.zeros(3))
        params.append(truth.state()[6:])
    params = np.array(params)
    assert params.min() >= 0.3
    assert np.any(params == 0.3)  # the bound is reached and holds
    steps = np.diff(params, axis=0)
    free = (
        np.all(params[1:] > 0.3, axis=1)
        & np.all(params[:-1] > 0.3, axis=1)
        & np.all(params[1:, 1:2] < 3.0, axis=1)
    )
    # Away from the bounds the drift is N(0, process_noise) per step.
    assert abs(steps[free].std() - np.sqrt(0.05)) < 0.03


def test_same_rng_same_world():
    s = Scenario()
    xi0 = s.draw_initial_hyperstate(np.random.default_rng(0))
    runs = []
    for _ in range(2):
        truth = make_truth(s)
        truth.reset(np.random.default_rng(7), xi0)
        runs.append([truth.step(np.array([1.0, 0.0, 0.0])) for _ in range(5)])
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))


@pytest.mark.parametrize("truth_kind", ["linear", "mujoco"])
def test_sensor_noise_leaves_the_worlds_drift_as_it_was(truth_kind):
    # Noisy sensors draw from a stream of their own, so a world with the sensor-noise knob
    # on is the same world (the same drift) as without it: stress tests compare like with like.
    states = {}
    for meas_noise in (0.0, 1e-2):
        s = Scenario(truth=truth_kind, process_noise=0.01, meas_noise=meas_noise)
        truth = make_truth(s)
        truth.reset(np.random.default_rng(3), s.draw_initial_hyperstate(np.random.default_rng(0)))
        observations = [truth.step(np.array([0.5, -0.5, 0.1])) for _ in range(20)]
        states[meas_noise] = (truth.state(), np.array(observations))
    np.testing.assert_array_equal(states[0.0][0], states[1e-2][0])
    assert not np.allclose(states[0.0][1], states[1e-2][1])
