"""Policies from outside the benchmark as planners (``dualctrl_sim.external_policies``):
a callable ``observation -> input`` sees exactly the env's observations, and runs from the
command line and sweep specs; a missing model is one clear error."""

import numpy as np
import pytest
from cli_helpers import dualctrl

from dualctrl_sim.domains import ConfigError
from dualctrl_sim.env import BeliefObservation, BoxPushEnv
from dualctrl_sim.episode import run_episode
from dualctrl_sim.experiments.spec import load_spec
from dualctrl_sim.observation import view_names
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import Scenario


def test_a_policy_as_planner_sees_the_env_observations():
    """`user_policy:RECORDER` run by the benchmark is called with exactly the observations
    the belief wrapper gives an agent that acts as it does, and earns the same rewards."""
    from user_policy import RECORDER, push_to_goal

    scenario = Scenario(seed=4, steps=20)
    result = run_episode(scenario, build_policy("user_policy:RECORDER", scenario))
    env = BeliefObservation(BoxPushEnv(steps=20))
    observation, _ = env.reset(seed=4)
    observations, rewards = [observation], []
    for _ in range(20):
        observation, reward, *_ = env.step(push_to_goal(observation))
        observations.append(observation)
        rewards.append(reward)
    np.testing.assert_array_equal(RECORDER.seen, observations[:-1])
    np.testing.assert_array_equal(result.reward, rewards)
    assert np.all(result.decision_time_s > 0)
    np.testing.assert_array_equal(observations[0][:9], np.zeros(9))  # no measurement yet
    assert len(view_names(scenario, "belief")) == observations[0].size


def test_outside_policies_in_the_cli_and_in_specs(tmp_path):
    p = dualctrl("run", "--planner", "user_policy:push_to_goal", "--steps", "5", "--out", tmp_path)
    assert p.returncode == 0, p.stderr
    assert "planner user_policy:push_to_goal" in p.stdout
    spec = tmp_path / "spec.toml"
    for planners, error in (
        ('["mpc", "user_policy:push_to_goal"]', None),
        ('["sb3:no/model.zip"]', "planners: planner sb3: no model file no/model.zip"),
        ('["user_policy:nothing_here"]', "module 'user_policy' has no class 'nothing_here'"),
    ):
        spec.write_text(f'[sweep]\nname = "s"\nseed = 1\ntrials = 1\nplanners = {planners}\n')
        if error is None:
            load_spec(spec)
        else:
            with pytest.raises(ConfigError, match=error):
                load_spec(spec)
