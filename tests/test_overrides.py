"""A value a user gives is checked wherever it comes from, even where a later source
overrides it; the settings' physical limits and the rules between fields."""

import json

import gymnasium
import pytest

import dualctrl_sim  # noqa: F401  (registers the environment)
from dualctrl_sim.cli import main
from dualctrl_sim.scenario import ConfigError, build_scenario, check_settings


def _fails(argv, capsys, out) -> str:
    """Run ``dualctrl ARGV`` in-process; it must fail with one line, exit 2, no output."""
    with pytest.raises(SystemExit) as stop:
        main([*map(str, argv), "--out", str(out)])
    assert stop.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert not out.exists()
    return lines[0]


@pytest.mark.parametrize(
    ("config", "args", "message"),
    [
        ('steps = "ten"\n', ["--steps", "3"], "--config CONFIG: steps: expected an integer"),
        (None, ["--set", "steps=nan", "--steps", "3"], "--set: steps: expected an integer"),
        (None, ["--set", "steps={a=1}", "--steps", "3"], "--set: steps: expected an integer"),
        (
            None,
            ["--set", "process_noise=nan", "--process-noise", "0.1"],
            "--set: process_noise: must be in [0, 100]",
        ),
        (
            None,
            [
                "--truth",
                "mujoco",
                "--knob",
                "coulomb_friction=-1",
                "--set",
                "mujoco_coulomb_friction=0.1",
            ],
            "--knob: mujoco_coulomb_friction: must be a non-negative number",
        ),
        ('reward_preset = "nope"\n', ["--reward-preset", "paper"], "reward_preset: expected one"),
        ("no_such_field = 1\n", ["--steps", "3"], "unknown setting 'no_such_field'"),
    ],
)
def test_an_overridden_bad_value_is_still_an_error(tmp_path, capsys, config, args, message):
    argv = ["run", *args]
    if config is not None:
        path = tmp_path / "bad.toml"
        path.write_text(config)
        argv += ["--config", path]
    line = _fails(argv, capsys, tmp_path / "never")
    assert message.replace("CONFIG", str(tmp_path / "bad.toml")) in line, line


def test_an_overridden_bad_config_value_fails_the_gymnasium_env(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("process_noise = -1.0\n")
    with pytest.raises(ConfigError, match=r"config .*process_noise: must be in"):
        gymnasium.make("dualctrl/BoxPush-v0", config=str(path), process_noise=0.01)


def test_sources_that_set_one_field_each_of_a_pair_are_not_refused_alone(tmp_path, capsys):
    # rollout_uniform must be below rollout_candidates: each source alone is in its domain.
    path = tmp_path / "pair.toml"
    path.write_text("rollout_uniform = 20\n")
    argv = ["run", "--config", path, "--rollout-candidates", "24", "--steps", "1", "--quiet"]
    assert main([*map(str, argv), "--out", str(tmp_path / "o")]) == 0


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("process_noise", 1e308, "process_noise: must be in [0, 100]"),
        ("meas_noise", 101.0, "meas_noise: must be in [0, 100]"),
        ("filter_meas_noise", 1e3, "filter_meas_noise: must be in (0, 100]"),
        ("init_state_mean", [1e308, 1, 1, 1, 1, 1], "init_state_mean[0]: must be in [-100, 100]"),
        ("init_state_std", [0, 0, 0, 0, 0, 1e150], "init_state_std[5]: must be in [0, 100]"),
        ("param_prior_mean", 1e150, "param_prior_mean: must be in [-100, 100]"),
        ("truth_drift_multiplier", 1e6, "truth_drift_multiplier: must be in [0, 100]"),
    ],
)
def test_values_past_the_physical_limits_are_refused(field, value, message):
    with pytest.raises(ConfigError) as error:
        build_scenario({field: value})
    assert message in str(error.value)
    with pytest.raises(ConfigError):
        check_settings({field: value}, "--set")


def test_goal_hold_steps_beyond_the_episode_is_refused_but_the_default_adapts():
    with pytest.raises(ConfigError, match="goal_hold_steps: must be at most steps"):
        build_scenario({"steps": 50, "goal_hold_steps": 60})
    short = build_scenario({"steps": 5})  # the default 10 holds over the whole episode
    assert short.goal_hold_steps == 10 and short.replace(seed=1).steps == 5


def test_the_reward_preset_option_overrides_the_config_weights(tmp_path, capsys):
    path = tmp_path / "weights.toml"
    path.write_text("reward_velocity = 7.0\n")
    out = tmp_path / "run"
    argv = ["run", "--config", path, "--reward-preset", "paper", "--steps", "1", "--quiet"]
    assert main([*map(str, argv), "--out", str(out)]) == 0
    weights = json.loads((out / "summary.json").read_text())["scenario"]
    assert (weights["reward_position"], weights["reward_velocity"]) == (2.5, 50.0)
