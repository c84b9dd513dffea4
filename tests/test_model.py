"""The compiled model equals the plain-Python reference; conventions hold."""

import math

import numpy as np
import pytest

from dualctrl_sim.model import (
    N_STATE,
    RewardWeights,
    f_compiled,
    f_reference,
    h_compiled,
    h_reference,
    linear_dynamics,
    reward_compiled,
    reward_reference,
)


def random_cases(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        xi = rng.normal(0, 2, 11)
        xi[6:9] = rng.uniform(0.05, 3, 3)  # m, mu, J
        yield xi, rng.uniform(-5, 5, 3)


def test_f_and_h_compiled_equal_reference():
    for xi, u in random_cases(500):
        np.testing.assert_allclose(
            f_compiled(xi, u, 0.1), f_reference(xi, u, 0.1), rtol=1e-13, atol=1e-13
        )
        np.testing.assert_allclose(h_compiled(xi, u), h_reference(xi, u), rtol=1e-13, atol=1e-12)


def test_reward_compiled_equals_reference_and_presets():
    w = RewardWeights.preset("paper")
    assert (w.position, w.velocity, w.input) == (2.5, 50.0, 0.3)
    assert RewardWeights() == RewardWeights.preset("code")
    for xi, u in random_cases(100):
        ref = reward_reference(xi, u, w)
        assert reward_compiled(xi, u, w.state_vector(), w.input_vector()) == pytest.approx(
            ref, rel=1e-14
        )
    with pytest.raises(ValueError, match="unknown reward preset"):
        RewardWeights.preset("nope")


def test_linearisation_reproduces_f_on_the_state():
    for xi, u in random_cases(200, seed=1):
        a, b = linear_dynamics(xi, 0.1)
        np.testing.assert_allclose(
            a @ xi[:N_STATE] + b @ u, f_reference(xi, u, 0.1)[:N_STATE], atol=1e-12
        )


def test_offset_sign_convention_and_friction():
    # Box at rest, angle 90 deg, body-frame offset (+1, 0): the contact point is at world +y.
    xi = np.array([0, 0, math.pi / 2, 0, 0, 0, 2.0, 0.5, 0.25, 1.0, 0.0])
    z = h_reference(xi, np.zeros(3))
    assert z[0] == pytest.approx(0.0, abs=1e-12) and z[1] == pytest.approx(1.0)
    # A +x push at a contact point above the centre turns the box clockwise: torque r x F < 0.
    nxt = f_reference(xi, np.array([1.0, 0.0, 0.0]), 0.1)
    assert nxt[5] == pytest.approx(0.1 * (-1.0) / 0.25)
    assert nxt[3] == pytest.approx(0.1 * 1.0 / 2.0)
    # Viscous friction decelerates a moving box: v' = v (1 - dt mu / m).
    moving = xi.copy()
    moving[3] = 2.0
    assert f_reference(moving, np.zeros(3), 0.1)[3] == pytest.approx(2.0 * (1 - 0.1 * 0.5 / 2.0))


def test_measurement_is_the_contact_point_kinematics():
    xi = np.array([0.3, -0.2, 0.4, 0.5, -1.0, 0.7, 1.3, 0.4, 0.8, 0.2, -0.3])
    u = np.array([1.0, -2.0, 0.5])
    z = h_reference(xi, u)

    # Finite-difference check: the contact point moves at the measured velocity.
    def contact(x):
        c, s = math.cos(x[2]), math.sin(x[2])
        return np.array([x[0] + c * x[9] - s * x[10], x[1] + s * x[9] + c * x[10]])

    eps = 1e-6
    drift = xi.copy()
    drift[[0, 1, 2]] += eps * xi[[3, 4, 5]]
    np.testing.assert_allclose((contact(drift) - contact(xi)) / eps, z[3:5], rtol=1e-5)
