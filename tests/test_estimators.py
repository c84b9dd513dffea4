"""The estimators: on a linear-Gaussian case of the model the UKF, the iterated UKF and the
EKF are the Kalman filter and the particle filter agrees within its Monte Carlo error; the
EKF's Jacobians are the model's derivatives; the measurement's timing changes the truth,
the filter and the tree together; every estimator is deterministic from the seed."""

import numpy as np
import pytest

from dualctrl_sim.episode import run_episode
from dualctrl_sim.estimators.base import FilterModel, UKFSettings
from dualctrl_sim.estimators.ekf import EKF
from dualctrl_sim.estimators.iukf import IteratedUKF
from dualctrl_sim.estimators.jacobians import f_jacobian, h_jacobian
from dualctrl_sim.estimators.pf import ParticleFilter
from dualctrl_sim.estimators.ukf import UKF
from dualctrl_sim.model import EULER, f_reference, h_compiled, h_reference, step_compiled
from dualctrl_sim.policies import build_policy
from dualctrl_sim.problem import BoxPushProblem, _simulated_observation, noise_size
from dualctrl_sim.scenario import ESTIMATORS, Scenario
from dualctrl_sim.truth import make_truth
from planners.base import GaussianBelief

DT = 0.1
# Parameters (m, mu_v, J, rbx, rby) known to 1e-15 and a zero contact offset make the model
# linear-Gaussian in the state: f and h are then affine, and every filter should be the
# Kalman filter.
FIXED = 1e-30
PARAMS = np.array([1.3, 0.7, 0.9, 0.0, 0.0])
LOWER = np.array([0.0625, 0.0625, 0.0625, -np.inf, -np.inf])
UPPER = np.array([np.inf, 3.0, np.inf, np.inf, np.inf])


def linear_model(timing="after", prior_var=0.5, q=0.01, r=1e-2):
    cov_q = np.diag([q] * 6 + [FIXED] * 5)
    return FilterModel(DT, cov_q, r * np.eye(9), LOWER, UPPER, UKFSettings(), "euler",
                       tuple(range(9)), timing), prior_var  # fmt: skip


def linear_prior(prior_var):
    mean = np.concatenate([[0.5, -0.3, 0.2, 0.1, -0.4, 0.3], PARAMS])
    return GaussianBelief(mean, np.diag([prior_var] * 6 + [FIXED] * 5))


def kalman_step(belief, u, z, model):
    """The textbook Kalman filter of the affine model (its matrices: the Jacobians)."""
    q, r = model.process_cov, model.meas_cov
    a = f_jacobian(belief.mean, u, DT)

    def update(mean, cov):
        h = h_jacobian(mean, u)[:9]
        s = h @ cov @ h.T + r
        k = cov @ h.T @ np.linalg.inv(s)
        return mean + k @ (z - h_reference(mean, u)[:9]), cov - k @ s @ k.T

    def predict(mean, cov):
        return f_reference(mean, u, DT), a @ cov @ a.T + q

    if model.measurement_timing == "after":
        mean, cov = update(*predict(belief.mean, belief.cov))
    else:
        mean, cov = predict(*update(belief.mean, belief.cov))
    return GaussianBelief(mean, 0.5 * (cov + cov.T))


def linear_run(model, prior, steps, seed):
    """Inputs and observations of the affine model's truth, drawn from the prior."""
    rng = np.random.default_rng(seed)
    xi = rng.multivariate_normal(prior.mean, prior.cov)
    q_std = np.sqrt(np.diag(model.process_cov))
    inputs, observations = [], []
    for _ in range(steps):
        u = rng.uniform(-3, 3, 3)
        nxt = f_reference(xi, u, DT) + q_std * rng.standard_normal(11)
        seen = xi if model.measurement_timing == "before" else nxt
        observations.append(
            h_reference(seen, u)[:9] + np.sqrt(model.meas_cov[0, 0]) * rng.standard_normal(9)
        )
        inputs.append(u)
        xi = nxt
    return inputs, observations


@pytest.mark.parametrize("timing", ["after", "before"])
@pytest.mark.parametrize("make", [
    lambda m: UKF(m), lambda m: IteratedUKF(m, 4), lambda m: IteratedUKF(m, 4, False),
    lambda m: IteratedUKF(m, 4, True, True),
    lambda m: EKF(m),
], ids=["ukf", "iukf", "iukf-undamped", "iukf-projected", "ekf"])  # fmt: skip
def test_gaussian_filters_equal_the_kalman_filter_on_a_linear_gaussian_case(make, timing):
    model, prior_var = linear_model(timing)
    prior = linear_prior(prior_var)
    inputs, observations = linear_run(model, prior, 15, seed=3)
    estimator = make(model)
    estimator.start(prior, np.random.default_rng(0))
    ours, reference = prior, prior
    for u, z in zip(inputs, observations, strict=True):
        ours = estimator.step(ours, u, z).belief
        reference = kalman_step(reference, u, z, model)
        np.testing.assert_allclose(ours.mean, reference.mean, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ours.cov, reference.cov, rtol=0, atol=1e-9)


def test_particle_filter_agrees_with_the_kalman_filter_within_its_monte_carlo_error():
    model, prior_var = linear_model(prior_var=0.01, q=0.01, r=1.0)
    prior = linear_prior(prior_var)
    inputs, observations = linear_run(model, prior, 5, seed=4)
    pf = ParticleFilter(model, 20_000, shrinkage=0.98, threshold=0.5)
    pf.start(prior, np.random.default_rng(11))
    ours, reference = prior, prior
    for u, z in zip(inputs, observations, strict=True):
        step = pf.step(ours, u, z)
        ours, reference = step.belief, kalman_step(reference, u, z, model)
        assert 0 < step.ess <= 20_000
        sd = np.sqrt(np.diag(reference.cov)[:6])
        # The weighted mean's standard error is sd / sqrt(ESS); 5 of them is a generous bound.
        assert np.all(np.abs(ours.mean[:6] - reference.mean[:6]) < 5 * sd / np.sqrt(step.ess))
        np.testing.assert_allclose(np.diag(ours.cov)[:6], sd**2, rtol=0.15)


def test_the_unscented_proposal_keeps_the_particles_where_the_bootstrap_ones_collapse():
    """A precise measurement (R 1e-4 beside a process noise of 1e-2): the bootstrap cloud
    falls outside the likelihood (ESS 1, the fit 13 standard deviations off), the unscented
    proposal keeps most particles alive from the second step on and agrees with the Kalman
    filter within its Monte Carlo error."""
    model, prior_var = linear_model(prior_var=0.01, q=0.01, r=1e-4)
    prior = linear_prior(prior_var)
    inputs, observations = linear_run(model, prior, 5, seed=4)
    filters = {kind: ParticleFilter(model, 1000, 0.98, 0.5, kind)
               for kind in ("bootstrap", "unscented")}  # fmt: skip
    beliefs = dict.fromkeys(filters, prior)
    for pf in filters.values():
        pf.start(prior, np.random.default_rng(11))
    reference = prior
    for t, (u, z) in enumerate(zip(inputs, observations, strict=True)):
        reference = kalman_step(reference, u, z, model)
        steps = {}
        for kind, pf in filters.items():
            steps[kind] = pf.step(beliefs[kind], u, z)
            beliefs[kind] = steps[kind].belief
        assert steps["bootstrap"].ess < 5
        ours = steps["unscented"]
        sd = np.sqrt(np.diag(reference.cov)[:6])
        error = np.abs(ours.belief.mean[:6] - reference.mean[:6])
        assert np.all(error < 5 * sd / np.sqrt(ours.ess))
        if t > 0:  # the first step starts from the prior's draws, far wider than the posterior
            assert ours.ess > 0.5 * 1000
            np.testing.assert_allclose(np.diag(ours.belief.cov)[:6], sd**2, rtol=0.2)


def test_the_unscented_proposal_runs_an_episode_deterministically_from_the_seed():
    scenario = Scenario(estimator="pf", pf_proposal="unscented", steps=6, seed=3,
                        pf_particles=100)  # fmt: skip
    runs = [run_episode(scenario, build_policy("mpc", scenario)) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].belief_mean, runs[1].belief_mean)
    assert np.all(np.isfinite(runs[0].belief_mean))
    with pytest.raises(ValueError, match="after the step only"):
        ParticleFilter(linear_model("before")[0], 10, 0.98, 0.5, "unscented")


def test_the_undamped_iterated_ukf_with_one_iteration_is_the_ukf():
    scenario = Scenario()
    rng = np.random.default_rng(5)
    ukf = UKF(scenario.filter_model())
    iukf = IteratedUKF(scenario.filter_model(), 1, line_search=False)
    for _ in range(20):
        mean = np.concatenate([rng.normal(0, 1, 6), rng.uniform(0.6, 2.0, 5)])
        belief = GaussianBelief(mean, np.diag(rng.uniform(1e-3, 0.05, 11)))
        u = rng.uniform(-5, 5, 3)
        z = h_reference(f_reference(mean + rng.normal(0, 0.05, 11), u, DT), u)[:9]
        a, b = ukf.step(belief, u, z), iukf.step(belief, u, z)
        np.testing.assert_allclose(b.belief.mean, a.belief.mean, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(b.belief.cov, a.belief.cov, rtol=1e-8, atol=1e-14)
        assert b.nis == pytest.approx(a.nis, rel=1e-8)


def test_iterated_ukf_fits_a_precise_nonlinear_measurement_better_than_the_ukf():
    """Where the prior is wide and the measurement precise, the iterated update's mean
    explains the measurement; the UKF's, linearised over the prior, does not."""
    scenario = Scenario()
    rng = np.random.default_rng(6)
    ukf, iukf = UKF(scenario.filter_model()), IteratedUKF(scenario.filter_model(), 5)
    ratios = []
    for _ in range(20):
        truth = np.concatenate([rng.normal(0, 1, 6), rng.uniform(0.6, 2.0, 5)])
        belief = GaussianBelief(truth + rng.normal(0, 0.3, 11), np.eye(11) * 0.09)
        u = rng.uniform(-5, 5, 3)
        z = h_reference(f_reference(truth, u, DT), u)[:9]
        ukf_misfit, iukf_misfit = (
            np.linalg.norm(z - h_reference(f.step(belief, u, z).belief.mean, u)[:9])
            for f in (ukf, iukf)
        )
        ratios.append(iukf_misfit / ukf_misfit)
    assert np.median(ratios) < 0.2


def test_jacobians_are_the_models_derivatives():
    rng = np.random.default_rng(7)
    eps = 1e-6
    for _ in range(30):
        xi = np.concatenate([rng.normal(0, 1, 6), rng.uniform(0.2, 2.0, 3), rng.normal(0, 1, 2)])
        u = rng.uniform(-5, 5, 3)
        for fun, jac in ((f_reference, f_jacobian(xi, u, DT)), (h_reference, h_jacobian(xi, u))):
            args = (u, DT) if fun is f_reference else (u,)
            columns = [
                (fun(xi + eps * e, *args) - fun(xi - eps * e, *args)) / (2 * eps)
                for e in np.eye(11)
            ]
            np.testing.assert_allclose(jac, np.column_stack(columns), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("truth", ["linear", "mujoco"])
def test_measured_before_the_step_the_truth_observes_the_state_the_input_acted_on(truth):
    rng = np.random.default_rng(8)
    u = np.array([1.0, -2.0, 0.5])
    after, before = (
        make_truth(Scenario(truth=truth, process_noise=0.0, measurement_timing=timing))
        for timing in ("after", "before")
    )
    initial = Scenario().draw_initial_hyperstate(rng)
    for world in (after, before):
        world.reset(np.random.default_rng(0), initial)
    z_before, z_after = before.step(u), after.step(u)
    np.testing.assert_allclose(z_before, h_reference(initial, u)[:9], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(z_after, h_reference(after.state(), u)[:9], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(before.state(), after.state(), rtol=0, atol=1e-12)


def test_the_trees_simulated_observation_follows_the_timing():
    """With no noise drawn, the tree observes h of the sampled hyperstate when measuring
    before the step, and h of its step when measuring after."""
    mean = np.concatenate([np.full(6, 0.3), np.ones(5)])
    u = np.array([2.0, 1.0, -1.0])
    for timing, seen in (("before", mean), ("after", step_compiled(mean, u, DT, EULER))):
        d = BoxPushProblem(Scenario(measurement_timing=timing))._data
        z = _simulated_observation(
            mean, np.eye(11) * 0.01, u, np.zeros(noise_size(9)), d.dt, d.noise_std,
            d.meas_std, d.lower, d.upper, d.discretisation, d.channels, d.timing,
            d.authors_observation,
        )  # fmt: skip
        np.testing.assert_allclose(z, h_compiled(seen, u)[:9], rtol=0, atol=1e-12)


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_every_estimator_runs_an_episode_deterministically_from_the_seed(estimator):
    scenario = Scenario(estimator=estimator, steps=8, seed=3, pf_particles=300)
    runs = [run_episode(scenario, build_policy("mpc", scenario)) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].belief_mean, runs[1].belief_mean)
    np.testing.assert_array_equal(runs[0].belief_cov, runs[1].belief_cov)
    assert np.all(np.isfinite(runs[0].belief_mean))
