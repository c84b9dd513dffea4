"""The zero-order-hold discretisation: its accuracy against the continuous physics, the
compiled step against the reference, its linearisation, and its use by the filter, the
belief MDP, the linear truth and an episode."""

import math

import numpy as np
import pytest
from test_ukf import random_problem

from dualctrl_sim.episode import run_episode
from dualctrl_sim.estimators.base import FilterModel
from dualctrl_sim.estimators.ukf import UKF
from dualctrl_sim.model import (
    EULER,
    N_STATE,
    OM,
    PX,
    PY,
    RBX,
    VX,
    VY,
    ZOH,
    accelerations_reference,
    discretisation_flag,
    f_compiled,
    f_reference,
    f_zoh_compiled,
    f_zoh_reference,
    linear_dynamics_zoh,
    step_compiled,
)
from dualctrl_sim.policies import build_policy
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import Scenario

DT = 0.1
VELOCITIES = [VX, VY, OM]
TRANSLATION = [PX, PY, VX, VY]


def scenario_like_hyperstates(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Hyperstates drawn like the scenario's (parameters from its truncated prior, any
    angle, velocities ~ N(0, 1)) and inputs uniform in the input box."""
    s = Scenario()
    rng = np.random.default_rng(seed)
    xi = np.empty((n, 11))
    xi[:, :2] = rng.standard_normal((n, 2))
    xi[:, 2] = rng.uniform(-math.pi, math.pi, n)
    xi[:, 3:6] = rng.standard_normal((n, 3))
    params = s.param_prior_mean + math.sqrt(s.param_prior_var) * rng.standard_normal((n, 5))
    xi[:, 6:] = np.clip(params, s.param_lower, s.param_upper)
    return xi, rng.uniform(-s.u_max, s.u_max, (n, 3))


def ode_step(xi: np.ndarray, u: np.ndarray, dt: float, substeps: int = 1000) -> np.ndarray:
    """The continuous physics ``m a = F - mu_v v``, ``J alpha = T + R(theta) r_b x F``
    integrated by classical RK4 over ``dt`` with ``u`` held (rows are independent cases)."""
    m, mu, inertia, rbx, rby = xi[:, 6:].T

    def rate(x: np.ndarray) -> np.ndarray:
        c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
        rx, ry = c * rbx - s * rby, s * rbx + c * rby
        torque = u[:, 2] + rx * u[:, 1] - ry * u[:, 0]
        accel = (u[:, :2] - mu[:, None] * x[:, 3:5]) / m[:, None]
        return np.column_stack([x[:, 3:6], accel, torque / inertia])

    x = xi[:, :N_STATE].copy()
    h = dt / substeps
    for _ in range(substeps):
        k1 = rate(x)
        k2 = rate(x + 0.5 * h * k1)
        k3 = rate(x + 0.5 * h * k2)
        k4 = rate(x + h * k3)
        x += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def velocity_change_errors(step, xi: np.ndarray, u: np.ndarray, ode: np.ndarray) -> np.ndarray:
    """``|dv_model - dv_ode| / |dv_ode|`` per case (rows) and velocity (vx, vy, omega)."""
    model = np.array([step(x, v, DT) for x, v in zip(xi, u, strict=True)])
    change_ode = ode[:, VELOCITIES] - xi[:, VELOCITIES]
    return np.abs(model[:, VELOCITIES] - ode[:, VELOCITIES]) / np.abs(change_ode)


@pytest.fixture(scope="module")
def ode_errors() -> dict[str, np.ndarray]:
    """Both steps' velocity-change errors against the ODE on 300 scenario-like cases."""
    xi, u = scenario_like_hyperstates(300, seed=0)
    ode = ode_step(xi, u, DT)
    steps = {"zoh": f_zoh_reference, "euler": f_reference}
    return {name: velocity_change_errors(step, xi, u, ode) for name, step in steps.items()}


def test_fine_rk4_is_converged():
    xi, u = scenario_like_hyperstates(50, seed=1)
    np.testing.assert_allclose(ode_step(xi, u, DT), ode_step(xi, u, DT, 2000), atol=1e-11)


def test_zoh_translation_is_exact(ode_errors):
    assert np.max(ode_errors["zoh"][:, :2]) < 1e-11


def test_zoh_rotation_error_is_the_turn_within_the_step(ode_errors):
    """What remains is the angular acceleration's effect on the angle within each of the
    step's turn intervals: under 1% at the 95th percentile, the aim. The bounds are the
    measured figures plus about 15% (seed 0: median 0.038%, p95 0.47%, max 2.4%; seeds 0-4:
    p95 0.34-0.51%)."""
    omega = ode_errors["zoh"][:, 2]
    assert np.median(omega) < 0.00045
    assert np.percentile(omega, 95) < 0.0055
    assert np.max(omega) < 0.028


def test_zoh_beats_euler(ode_errors):
    """Euler's figures on the same cases (seed 0: median 5.1% on v, 3.3% on omega; p95 112%
    and 75%: the step is unstable where dt mu_v / m > 2)."""
    zoh, euler = ode_errors["zoh"], ode_errors["euler"]
    assert np.all(np.median(euler, axis=0) > 0.03)
    assert np.all(np.median(euler, axis=0) > 4.0 * np.median(zoh, axis=0))
    assert np.all(np.percentile(euler, 95, axis=0) > 4.0 * np.percentile(zoh, 95, axis=0))


def compile_cases(n: int, seed: int):
    """Hyperstates over a wide range, with turn and decay arguments on both sides of the
    series thresholds, exactly zero, and tiny."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        xi = rng.normal(0, 2, 11)
        xi[6:9] = rng.uniform(0.05, 3, 3)
        xi[5] = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-9, 2)
        if k % 7 == 0:
            xi[5] = 0.0
        if k % 11 == 0:
            xi[7] = 0.0  # no friction: phi1 = 1, phi2 = 1/2
        yield xi, rng.uniform(-5, 5, 3)


def test_zoh_compiled_equals_reference():
    for xi, u in compile_cases(600, seed=2):
        expected = f_zoh_reference(xi, u, DT)
        np.testing.assert_allclose(f_zoh_compiled(xi, u, DT), expected, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("x", [0.1, 0.5])
def test_zoh_is_continuous_across_the_series_thresholds(x):
    """The reference switches to its series at |x| = 0.1, the compiled step at 0.5."""
    xi = np.array([0.3, -0.2, 0.4, 0.5, -1.0, 0.0, 1.0, 0.0, 0.8, 0.2, -0.3])
    u = np.array([1.0, -2.0, 0.5])
    for step in (f_zoh_reference, f_zoh_compiled):
        sides = []
        for arg in (x * (1 - 1e-12), x * (1 + 1e-12)):
            case = xi.copy()
            case[OM] = arg / DT  # the turn omega dt
            case[7] = arg * case[6] / DT  # the decay dt mu_v / m
            sides.append(step(case, u, DT))
        np.testing.assert_allclose(sides[0], sides[1], rtol=1e-11, atol=1e-13)


def test_zoh_without_coupling_or_friction_is_constant_acceleration():
    xi = np.array([0.3, -0.2, 0.4, 0.5, -1.0, 0.0, 1.3, 0.0, 0.8, 0.0, 0.0])  # r_b = 0
    u = np.array([1.0, -2.0, 0.5])
    accel = np.array(accelerations_reference(xi, u))
    for out in (f_zoh_reference(xi, u, DT), f_zoh_compiled(xi, u, DT)):
        np.testing.assert_allclose(out[VELOCITIES], xi[VELOCITIES] + accel * DT, rtol=1e-14)
        np.testing.assert_allclose(
            out[:3], xi[:3] + xi[VELOCITIES] * DT + accel * DT**2 / 2, rtol=1e-14
        )


def test_step_compiled_selects_the_discretisation():
    xi, u = next(compile_cases(1, seed=3))
    np.testing.assert_array_equal(step_compiled(xi, u, DT, EULER), f_compiled(xi, u, DT))
    np.testing.assert_array_equal(step_compiled(xi, u, DT, ZOH), f_zoh_compiled(xi, u, DT))
    assert discretisation_flag("euler") == EULER and discretisation_flag("zoh") == ZOH
    with pytest.raises(ValueError, match="unknown discretisation"):
        discretisation_flag("rk4")


def test_zoh_linearisation_matches_the_step():
    """Exact on the translation. The rotation freezes the angle in the torque coupling: exact
    when there is no coupling (r_b = 0), and equal to first order when the box hardly turns
    within the step (omega = 0 over a step of 1e-4 s)."""
    for xi, u in compile_cases(200, seed=4):
        a, b = linear_dynamics_zoh(xi, DT)
        linear, exact = a @ xi[:N_STATE] + b @ u, f_zoh_reference(xi, u, DT)
        np.testing.assert_allclose(linear[TRANSLATION], exact[TRANSLATION], atol=1e-12)
        uncoupled = xi.copy()
        uncoupled[RBX:] = 0.0
        a, b = linear_dynamics_zoh(uncoupled, DT)
        np.testing.assert_allclose(
            a @ uncoupled[:N_STATE] + b @ u, f_zoh_reference(uncoupled, u, DT)[:N_STATE], atol=1e-12
        )
        still = xi.copy()
        still[OM] = 0.0
        a, b = linear_dynamics_zoh(still, 1e-4)
        linear, exact = a @ still[:N_STATE] + b @ u, f_zoh_reference(still, u, 1e-4)
        np.testing.assert_allclose(linear[OM], exact[OM], rtol=1e-6, atol=1e-12)


def test_the_zoh_filter_differs_from_the_euler_one():
    zoh = Scenario(discretisation="zoh").make_ukf("fast")
    euler = Scenario().make_ukf("fast")
    belief, u, z = random_problem(np.random.default_rng(42))
    assert not np.allclose(zoh.step(belief, u, z).belief.mean, euler.step(belief, u, z).belief.mean)


def test_the_scenarios_filter_steps_by_its_discretisation():
    for name in ("euler", "zoh"):
        for backend in ("fast", "filterpy"):
            assert Scenario(discretisation=name).make_ukf(backend).discretisation == name
    with pytest.raises(ValueError, match="unknown discretisation"):
        UKF(FilterModel(0.1, np.eye(11), np.eye(9), np.zeros(5), np.ones(5), discretisation="rk4"))


def test_belief_mdp_steps_and_linearises_by_zoh():
    s = Scenario(discretisation="zoh")
    problem = BoxPushProblem(s)
    assert problem.filter_model.discretisation == "zoh"
    xi0 = s.draw_initial_hyperstate(np.random.default_rng(0))
    belief = s.initial_belief(xi0, np.random.default_rng(1))
    u = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(
        problem.propagate_mean(belief, u).mean, f_zoh_reference(belief.mean, u, s.dt), rtol=1e-13
    )
    model = problem.linear_model(belief.mean)
    a, b = linear_dynamics_zoh(belief.mean, s.dt)
    np.testing.assert_array_equal(model.a, a)
    np.testing.assert_array_equal(model.b, b)
    nxt, _ = problem.generate(belief, u, np.random.default_rng(2))
    euler, _ = BoxPushProblem(Scenario()).generate(belief, u, np.random.default_rng(2))
    assert np.all(np.isfinite(nxt.cov)) and not np.allclose(nxt.mean, euler.mean)


def test_an_mpc_episode_runs_under_zoh_and_differs_from_euler():
    results = {}
    for name in ("euler", "zoh"):
        s = Scenario(steps=4, discretisation=name)
        results[name] = run_episode(s, build_policy("mpc", s))
        assert np.all(np.isfinite(results[name].belief_cov))
        assert np.all(np.isfinite(results[name].reward))
    euler, zoh = results["euler"], results["zoh"]
    np.testing.assert_array_equal(euler.true_hyperstate[0], zoh.true_hyperstate[0])
    assert not np.allclose(euler.action, zoh.action)  # MPC plans on the ZOH model
    assert not np.allclose(euler.true_hyperstate[1:], zoh.true_hyperstate[1:])
