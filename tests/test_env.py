"""The Gymnasium environment and its belief wrapper: Gymnasium's own checks on both worlds,
registration, vector envs, the same worlds and rewards as the benchmark's episodes bit for
bit, reset options, settings, one-line errors and an unstable world."""

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from dualctrl_sim.domains import ConfigError
from dualctrl_sim.env import ENV_ID, BeliefObservation, BoxPushEnv
from dualctrl_sim.episode import episode_streams, run_episode
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import Scenario

# What check_env says of any env with these spaces: the input box is [-5, 5], not [-1, 1];
# the measurements are unbounded; and of a wrapped env, that it is wrapped.
EXPECTED_WARNINGS = (
    "symmetric and normalized space",
    "minimum value is -infinity",
    "maximum value is infinity",
    "is different from the unwrapped version",
)
# A world that blows up within a few steps of full inputs (one substep, a stiff grip).
FRAGILE = {
    "truth": "mujoco",
    "mujoco_substeps": 1,
    "param_lower_bound": 0.0375,
    "pusher_mass": 0.2,
    "grip_timeconst": 0.02,
}


@pytest.mark.parametrize("belief", [False, True], ids=["measurement", "belief"])
@pytest.mark.parametrize("truth", ["linear", "mujoco"])
def test_gymnasium_env_checker_passes(truth, belief, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # nothing may be left in the working folder
    env = gymnasium.make(ENV_ID, truth=truth, steps=5)
    if belief:
        env = BeliefObservation(env)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env if belief else env.unwrapped)  # the render check makes an rgb_array env
    unexpected = [str(w.message) for w in caught if not _expected(str(w.message))]
    assert unexpected == []
    env.close()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("estimator", ["iukf", "ekf", "pf"])
def test_the_belief_wrapper_runs_every_estimator_and_passes_the_checker(estimator):
    """The wrapper's belief comes from the scenario's estimator; the particle filter draws
    from the episode's estimator stream, so reset(seed) still fixes everything."""
    env = BeliefObservation(gymnasium.make(ENV_ID, estimator=estimator, pf_particles=200, steps=5))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    assert [str(w.message) for w in caught if not _expected(str(w.message))] == []
    first, _ = env.reset(seed=2)
    stepped = [env.step(np.ones(3))[0] for _ in range(3)]
    again, _ = env.reset(seed=2)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(stepped, [env.step(np.ones(3))[0] for _ in range(3)])


def _expected(message: str) -> bool:
    return any(text in message for text in EXPECTED_WARNINGS)


def test_registered_without_importing_the_package_first():
    code = (
        "import gymnasium; env = gymnasium.make('dualctrl_sim:dualctrl/BoxPush-v0', steps=3); "
        "print(env.reset(seed=1)[0].shape, env.observation_space.shape)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["(9,)", "(9,)"]


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vector_envs_run_seeded_sub_envs_on_their_own_worlds(mode):
    envs = gymnasium.make_vec(
        ENV_ID, num_envs=2, vectorization_mode=mode, wrappers=[BeliefObservation], steps=3
    )
    observations, info = envs.reset(seed=5)
    assert observations.shape == (2, 31)
    for i, seed in enumerate((5, 6)):  # sub-env i is seeded with seed + i
        initial = Scenario().draw_initial_hyperstate(episode_streams(seed, 0)["initial"])
        np.testing.assert_array_equal(info["true_hyperstate"][i], initial)
    for _ in range(3):
        observations, rewards, terminated, truncated, info = envs.step(np.ones((2, 3)))
    assert truncated.all() and not terminated.any() and np.isfinite(rewards).all()
    envs.close()


@pytest.mark.parametrize("truth", ["linear", "mujoco"])
def test_the_env_stepped_by_mpc_on_its_belief_is_the_benchmark_episode(truth):
    """The env with its belief wrapper, driven by the mpc planner on the wrapper's belief,
    gives `dualctrl run --planner mpc --seed 11` (episodes 0 and 1) bit for bit."""
    scenario = Scenario(truth=truth, seed=11)
    env = BeliefObservation(gymnasium.make(ENV_ID, truth=truth))
    for episode in (0, 1):  # the second reset takes the seed's next episode
        expected = run_episode(scenario, build_policy("mpc", scenario), episode=episode)
        _, info = env.reset(seed=11) if episode == 0 else env.reset()
        assert (info["seed"], info["episode"]) == (11, episode)
        # A fresh planner, as each benchmark episode has: a reset one keeps OSQP's
        # workspace, whose solves then differ in the last digits.
        planner = build_policy("mpc", scenario).planner
        states, means, rewards, inputs = [info["true_hyperstate"]], [env.belief.mean], [], []
        truncated = False
        while not truncated:
            u, _ = planner.act(env.belief, np.random.default_rng(0))
            _, reward, terminated, truncated, info = env.step(u)
            assert not terminated
            states.append(info["true_hyperstate"])
            means.append(env.belief.mean)
            rewards.append(reward)
            inputs.append(info["input"])
        np.testing.assert_array_equal(rewards, expected.reward)
        np.testing.assert_array_equal(states, expected.true_hyperstate)
        np.testing.assert_array_equal(means, expected.belief_mean)
        np.testing.assert_array_equal(inputs, expected.action)


def test_reset_options_choose_the_episode_and_an_unseeded_reset_takes_the_next():
    env = BoxPushEnv()
    first = env.reset(seed=4)[1]["true_hyperstate"]
    following = env.reset()[1]
    chosen = env.reset(seed=4, options={"episode": 1})[1]
    assert following["episode"] == chosen["episode"] == 1
    np.testing.assert_array_equal(following["true_hyperstate"], chosen["true_hyperstate"])
    assert not np.array_equal(first, chosen["true_hyperstate"])
    prior = Scenario().initial_belief(first, _after_initial_draw(4))
    env.reset(seed=4)
    np.testing.assert_array_equal(env.prior.mean, prior.mean)


def _after_initial_draw(seed):
    """The initial stream of episode 0 of ``seed`` after the true hyperstate is drawn."""
    rng = episode_streams(seed, 0)["initial"]
    Scenario().draw_initial_hyperstate(rng)
    return rng


def test_settings_a_config_file_and_knobs_set_the_scenario(tmp_path):
    config = tmp_path / "s.toml"
    config.write_text('steps = 7\nsensors = "pose"\nprocess_noise = 0.02\n')
    env = BoxPushEnv(config=config, steps=9, truth="mujoco", actuator_lag=0.05)
    s = env.scenario
    assert (s.steps, s.sensors, s.process_noise, s.mujoco_actuator_lag) == (9, "pose", 0.02, 0.05)
    assert env.observation_space.shape == (3,)
    assert BeliefObservation(env).observation_space.shape == (25,)
    observation, info = env.reset(seed=0)
    assert info["channels"] == env.observation_names == ("cx", "cy", "ptheta")
    assert observation.shape == (3,)
    assert BeliefObservation(env).observation_names[3:5] == ("mean_px", "mean_py")


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"bogus": 1}, "unknown setting 'bogus'"),
        ({"steps": 0}, "steps"),
        ({"truth": "nowhere"}, "truth"),
        ({"actuator_lag": 0.05}, "knob actuator_lag acts on the MuJoCo world only"),
        ({"actuator_lag": 0.05, "mujoco_actuator_lag": 0.1}, "both given"),
        ({"config": "no/such.toml"}, "config file not found"),
        ({"render_mode": "text"}, "render_mode 'text' is not offered; use 'rgb_array'"),
        # gymnasium.make would wrap the env in a pygame window; the entry point refuses
        ({"render_mode": "human"}, "render_mode 'human' is not offered; use 'rgb_array'"),
        ({"render_mode": "rgb_array_list"}, "render_mode 'rgb_array_list' is not offered"),
    ],
)
def test_bad_settings_are_one_clear_error(settings, message):
    with pytest.raises(ConfigError, match=message) as error:
        BoxPushEnv(**settings)
    assert "\n" not in str(error.value)
    with pytest.raises(ConfigError, match=message):
        gymnasium.make(ENV_ID, **settings)


def test_bad_resets_and_steps_are_clear_errors():
    env = BoxPushEnv(steps=1)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(3))
    for options in ({"bogus": 1}, {"episode": -1}, {"episode": 1.5}):
        with pytest.raises(ConfigError, match="reset option"):
            env.reset(options=options)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="3 finite numbers"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    assert env.step(np.array([9.0, -9.0, 0.0]))[4]["input"].tolist() == [5.0, -5.0, 0.0]
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(np.zeros(3))


def test_an_unstable_world_terminates_the_episode(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    env = BeliefObservation(BoxPushEnv(**FRAGILE))
    env.reset(seed=3)
    for _ in range(2):
        observation, _, terminated, _, info = env.step(np.array([5.0, -5.0, 5.0]))
        assert not terminated
    belief = env.belief
    last, reward, terminated, truncated, info = env.step(np.array([5.0, -5.0, 5.0]))
    assert terminated and not truncated and np.isfinite(reward)
    assert "went unstable in control step 3" in info["unstable"]
    np.testing.assert_array_equal(last, observation)
    assert env.belief is belief
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(np.zeros(3))
