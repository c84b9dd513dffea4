"""Scenario validation and initial conditions."""

from pathlib import Path

import numpy as np
import pytest

from dualctrl_sim.model import N_STATE
from dualctrl_sim.scenario import ConfigError, Scenario, build_scenario, load_toml
from planners.tree_search import SearchSettings

CONFIGS = Path(__file__).parent.parent / "configs"


def test_defaults_follow_the_paper_and_code():
    s = Scenario()
    assert (s.dt, s.steps, s.u_max, s.mpc_horizon) == (0.1, 50, 5.0, 12)
    assert (s.reward_position, s.reward_velocity, s.reward_input) == (50.0, 0.3, 2.5)
    np.testing.assert_array_equal(np.diag(s.process_cov()), np.full(11, 0.01))
    tree = s.search_settings()
    assert tree == SearchSettings()
    assert (tree.iterations, tree.depth, tree.exploration, tree.discount) == (3000, 12, 27.0, 0.99)
    assert round(tree.k_action * 3000**tree.alpha_action) == 22
    assert round(tree.k_state * 3000**tree.alpha_state) == 5
    assert (s.tree_mpc_probability, s.tree_leaf_value) == (0.2, "immediate")


def test_the_paper_config_file_is_the_defaults():
    assert build_scenario(load_toml(CONFIGS / "paper.toml")) == Scenario()


def test_reward_preset_expands_and_clashes():
    assert build_scenario({"reward_preset": "paper"}).reward_velocity == 50.0
    with pytest.raises(ConfigError, match="both given"):
        build_scenario({"reward_preset": "paper", "reward_input": 1.0})


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"stepz": 3}, "unknown setting 'stepz'"),
        ({"steps": 0}, "steps: must be at least 1"),
        ({"steps": 2.5}, "steps: expected an integer"),
        ({"process_noise": -1.0}, r"process_noise: must be in \[0, 100\]"),
        ({"param_lower_bound": 0.0}, r"param_lower_bound\[m\]: must be positive, got 0.0"),
        ({"param_prior_mean": [1, 0, 1, 0, 0]}, r"param_prior_mean\[mu_v\]: must be positive"),
        ({"param_upper_bound": [9, 9, 9, 0.01, 9]}, r"param_upper_bound\[rbx\]: must be above"),
        ({"process_noise": "high"}, "process_noise: expected a number"),
        ({"truth": "reality"}, "truth: expected one of"),
        ({"init_state_mean": [1, 2]}, "init_state_mean: expected a list of 6"),
        ({"reward_preset": "best"}, "reward_preset: expected one of"),
        ({"tree_depth": 0}, "tree_depth: must be at least 1"),
        ({"tree_alpha_state": 1.5}, r"tree_alpha_state: must be in \[0, 1\]"),
        ({"tree_k_action": -1.0}, "tree_k_action: must be a positive number"),
        ({"tree_mpc_probability": 1.2}, r"tree_mpc_probability: must be in \[0, 1\]"),
        ({"tree_random_actions": "gaussian"}, "tree_random_actions: expected one of"),
    ],
)
def test_bad_values_are_rejected_with_one_clear_message(values, message):
    with pytest.raises(ConfigError, match=message):
        build_scenario(values)


def test_toml_loading(tmp_path):
    good = tmp_path / "s.toml"
    good.write_text("process_noise = 0.02\nsteps = 10\n")
    assert build_scenario(load_toml(good)).process_noise == 0.02
    bad = tmp_path / "bad.toml"
    bad.write_text("steps = = 3\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_toml(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_toml(tmp_path / "missing.toml")
    table = tmp_path / "t.toml"
    table.write_text("[mpc]\nhorizon = 3\n")
    with pytest.raises(ConfigError, match=r"unknown table \[mpc\]"):
        load_toml(table)


def test_initial_parameters_are_truncated_and_belief_is_the_prior():
    s = Scenario(param_lower_bound=0.9)
    rng = np.random.default_rng(0)
    draws = np.array([s.draw_initial_hyperstate(rng) for _ in range(2000)])
    assert draws[:, 6:].min() == pytest.approx(0.9)
    assert draws[:, 7].max() <= s.friction_max
    np.testing.assert_array_equal(draws[:, :6], np.ones((2000, 6)))  # default start: all ones
    belief = s.initial_belief(draws[0], rng)
    np.testing.assert_array_equal(belief.mean[6:], np.ones(5))
    np.testing.assert_array_equal(np.diag(belief.cov), np.full(11, 0.5))


def test_initial_parameters_follow_the_prior_when_untruncated():
    s = Scenario(param_lower_bound=1e-9)
    rng = np.random.default_rng(1)
    p = np.array([s.draw_initial_hyperstate(rng)[6:] for _ in range(20000)])
    assert abs(p[:, 0].mean() - 1.0) < 0.02  # a bound near 0 is ~1.4 sigma: mean barely shifts
    assert abs(np.median(p[:, 2]) - 1.0) < 0.02


def test_initial_draw_chooses_which_side_of_the_parameter_error_is_random():
    paper, code = Scenario(), Scenario(initial_draw="estimate")
    for seed in range(20):
        rng = np.random.default_rng(seed)
        xi = paper.draw_initial_hyperstate(rng)
        belief = paper.initial_belief(xi, rng)
        assert np.all(belief.mean[N_STATE:] == 1.0) and np.all(xi[N_STATE:] >= 0.0625)
        rng = np.random.default_rng(seed)
        xi_code = code.draw_initial_hyperstate(rng)
        belief_code = code.initial_belief(xi_code, rng)
        assert np.all(xi_code[N_STATE:] == 1.0)  # the authors' code: the truth at all ones
        assert np.all(belief_code.mean[N_STATE:] >= 0.0625)
        assert not np.allclose(belief_code.mean[N_STATE:], 1.0)
        np.testing.assert_array_equal(belief_code.cov, belief.cov)
    with pytest.raises(ConfigError, match="initial_draw: expected one of"):
        Scenario(initial_draw="both")
