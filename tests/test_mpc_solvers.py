"""The MPC baselines' LP solver (the scenario's ``mpc_solver``): the exact simplex by
default, OSQP as a checked option whose answers agree with the simplex's optimum."""

import pytest

from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import ConfigError, Scenario, build_scenario
from planners.l1_simplex import SimplexL1MPC
from planners.mpc import L1MPC, MPCSettings, rollout

BASELINES = ("mpc", "mpc-oracle", "mpc-cautious")


@pytest.mark.parametrize("name", BASELINES)
def test_baselines_solve_with_the_scenarios_solver(name):
    assert Scenario().mpc_solver == "simplex"
    assert isinstance(build_policy(name, Scenario()).planner.mpc, SimplexL1MPC)
    osqp = build_policy(name, build_scenario({"mpc_solver": "osqp"})).planner.mpc
    assert isinstance(osqp, L1MPC)
    assert osqp.settings.horizon == Scenario().mpc_horizon


def test_unknown_solver_is_a_config_error():
    with pytest.raises(ConfigError, match=r"mpc_solver: expected one of \['simplex', 'osqp'\]"):
        build_scenario({"mpc_solver": "ecos"})


@pytest.mark.parametrize("preset", ["code", "paper"])
def test_osqp_agrees_with_the_simplex_along_an_episode(preset):
    # The beliefs of a simplex-MPC episode, each planned on by both solvers (OSQP warm
    # started from the previous belief's solution, as in closed loop). OSQP's objective is
    # the simplex's optimum to OSQP's tolerance (eps_rel 3e-4; measured over 4 episodes
    # within -1.8e-3 and +6.5e-4), its plan, rolled out, never costs less than the
    # optimum (measured up to 7% more: OSQP's states satisfy the dynamics to its
    # tolerance only), and it sometimes fails where the simplex never does.
    scenario = build_scenario({"reward_preset": preset})
    episode = run_episode(scenario, build_policy("mpc", scenario))
    assert episode.planner_fallbacks == 0
    problem = BoxPushProblem(scenario)
    simplex, osqp = SimplexL1MPC(), L1MPC(MPCSettings())
    for mean in episode.belief_mean[:-1]:
        model = problem.linear_model(mean)
        exact, approximate = simplex.solve(model), osqp.solve(model)
        assert exact.solved
        if not approximate.solved:
            continue
        scale = max(1.0, exact.objective)
        assert abs(approximate.objective - exact.objective) <= 2e-3 * scale
        assert rollout(model, approximate.inputs)[1] >= exact.objective - 1e-9 * scale
    assert simplex.fallbacks == 0
    assert osqp.fallbacks <= 0.2 * scenario.steps
