"""The fast UKF equals filterpy's; repairs, truncation and the divergence criterion."""

import numpy as np
import pytest

from dualctrl_sim.estimators.base import FilterModel, divergence_statistic
from dualctrl_sim.estimators.ukf import UKF
from dualctrl_sim.model import f_reference, h_reference
from dualctrl_sim.scenario import Scenario
from planners.base import GaussianBelief


def random_problem(rng):
    """A belief whose sigma points keep mass and inertia positive, a true hyperstate drawn
    from it, an input and the observation it produces."""
    mean = np.concatenate([rng.normal(0, 1.5, 6), rng.uniform(0.6, 2.0, 5)])
    g = rng.normal(size=(11, 11))
    cov = g @ g.T
    cov *= rng.uniform(1e-3, 0.02) / np.max(np.linalg.eigvalsh(cov))
    cov += rng.uniform(1e-5, 1e-3) * np.eye(11)
    u = rng.uniform(-5, 5, 3)
    xi = rng.multivariate_normal(mean, cov)
    z = h_reference(f_reference(xi, u, 0.1), u)[:9]
    return GaussianBelief(mean, cov), u, z


@pytest.mark.parametrize(
    "scenario",
    [
        Scenario(),
        Scenario(process_noise=0.03, filter_meas_noise=1e-3),
        Scenario(discretisation="zoh"),
        Scenario(discretisation="zoh", filter_meas_noise=1e-3),
        Scenario(sensors="no-accel", filter_meas_noise=1e-4),
        Scenario(sensors="pose", filter_meas_noise=1e-2),
        Scenario(sensors="pose", discretisation="zoh"),
    ],
)
def test_fast_path_equals_filterpy(scenario):
    fast, ref = scenario.make_ukf("fast"), scenario.make_ukf("filterpy")
    rng = np.random.default_rng(42)
    for _ in range(250):
        belief, u, z = random_problem(rng)
        z = z[list(scenario.channels)]
        a, b = fast.step(belief, u, z), ref.step(belief, u, z)
        scale_m = max(1.0, np.max(np.abs(b.belief.mean)))
        np.testing.assert_allclose(a.belief.mean, b.belief.mean, rtol=1e-8, atol=1e-8 * scale_m)
        scale_c = np.max(np.abs(b.belief.cov))
        np.testing.assert_allclose(a.belief.cov, b.belief.cov, rtol=1e-8, atol=1e-8 * scale_c)
        assert a.repairs == b.repairs


def test_a_non_pd_covariance_is_repaired_and_counted():
    s = Scenario()
    ukf = s.make_ukf()
    belief, u, z = random_problem(np.random.default_rng(0))
    bad = belief.cov.copy()
    bad[0, 0] = -0.5  # indefinite
    out = ukf.step(GaussianBelief(belief.mean, bad), u, z)
    assert out.repairs >= 1
    np.linalg.cholesky(out.belief.cov)  # positive definite
    np.testing.assert_array_equal(out.belief.cov, out.belief.cov.T)
    assert bad[0, 0] == -0.5  # the caller's array is untouched


def test_parameter_means_are_truncated_at_the_lower_bound():
    s = Scenario(param_lower_bound=0.5)
    ukf = s.make_ukf()
    mean = np.concatenate([np.zeros(6), [0.55, 0.55, 0.55, 0.55, 0.55]])
    cov = np.eye(11) * 0.05
    u = np.array([2.0, 1.0, 0.5])
    # The observation of a much lighter, smaller-offset box pulls the estimates below 0.5.
    truth = np.concatenate([np.zeros(6), [0.1, 0.1, 0.1, 0.1, 0.1]])
    z = h_reference(f_reference(truth, u, 0.1), u)[:9]
    out = ukf.step(GaussianBelief(mean, cov), u, z).belief
    assert np.all(out.mean[6:] >= 0.5)
    assert np.any(out.mean[6:] == 0.5)


def test_divergence_statistic():
    cov = np.diag([4.0, 1.0, 0.25])
    assert divergence_statistic(np.array([0.0, 0.0, 3.0]), cov) == pytest.approx(6.0)
    assert divergence_statistic(np.array([2.0, 0.0, 0.0]), cov) == pytest.approx(1.0)
    # Rotated: the error along a thin eigen-direction counts, not the raw components.
    rot = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    cov2 = rot @ np.diag([1.0, 0.01]) @ rot.T
    err = rot @ np.array([0.0, 0.6])  # 6 sigma along the thin axis
    assert divergence_statistic(err, cov2) == pytest.approx(6.0)
    assert np.max(np.abs(err) / np.sqrt(np.diag(cov2))) < 5.0  # per-component test would miss it
    assert divergence_statistic(np.array([np.nan, 0.0]), cov2) == np.inf  # a blown-up filter


def test_unknown_backend_rejected():
    with pytest.raises(ValueError, match="unknown UKF backend"):
        UKF(FilterModel(0.1, np.eye(11), np.eye(9), np.zeros(5), np.ones(5)), backend="gpu")
