"""Policies from outside the benchmark as planners (``dualctrl_sim.external_policies``):
a callable ``observation -> input`` sees exactly the env's observations, and runs from the
command line and sweep specs; a missing model is one clear error; and (slow) a PPO model
from scripts/train_ppo.py acts in the benchmark as on the env, in run, sweep and stress."""

import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import dualctrl

from dualctrl_sim.domains import ConfigError
from dualctrl_sim.env import BeliefObservation, BoxPushEnv
from dualctrl_sim.episode import run_episode
from dualctrl_sim.experiments.spec import load_spec
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.external_policies import normaliser_path
from dualctrl_sim.policies import build_policy
from dualctrl_sim.scenario import Scenario

ROOT = Path(__file__).parents[1]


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
    assert len(env.observation_names) == observations[0].size


def test_outside_policies_in_the_cli_and_in_specs(tmp_path, monkeypatch):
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
    monkeypatch.chdir(tmp_path)  # no model here: the evaluation spec says only that
    with pytest.raises(ConfigError, match=r"planner sb3: no model file docs/results/ppo/ppo\.zip$"):
        load_spec(ROOT / "configs" / "ppo_eval.toml")


@pytest.mark.slow
def test_a_ppo_model_from_the_training_script_is_a_planner_everywhere(tmp_path, monkeypatch):
    """scripts/train_ppo.py for a few hundred steps; its model as ``sb3:PATH`` acts in the
    benchmark as it acts on the env (normalised observations, deterministic), and runs in
    ``dualctrl run``, ``sweep`` and ``stress``."""
    sb3 = pytest.importorskip("stable_baselines3")
    model = tmp_path / "ppo.zip"
    train = subprocess.run(
        [sys.executable, ROOT / "scripts" / "train_ppo.py", "--timesteps", "512", "--n-envs",
         "2", "--n-steps", "128", "--batch-size", "64", "--seed", "1", "--out", model,
         "--no-progress"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert train.returncode == 0, train.stderr
    assert model.is_file() and normaliser_path(model).is_file()
    assert json.loads(model.with_suffix(".json").read_text())["timesteps"] == 512
    name = f"sb3:{model}"

    scenario = Scenario(seed=5, steps=20)
    result = run_episode(scenario, build_policy(name, scenario))
    ppo = sb3.PPO.load(model, device="cpu")
    with normaliser_path(model).open("rb") as fh:
        normaliser = pickle.load(fh)
    env = BeliefObservation(BoxPushEnv(steps=20))
    observation, _ = env.reset(seed=5)
    rewards = []
    for _ in range(20):
        action, _ = ppo.predict(normaliser.normalize_obs(observation), deterministic=True)
        observation, reward, *_ = env.step(action)
        rewards.append(reward)
    np.testing.assert_array_equal(result.reward, rewards)
    assert np.all(result.decision_time_s > 0)

    for bad, error in (
        (Scenario(sensors="pose"), r"observes shape \(31,\).* 3 numbers .* or 25"),
        (f"sb3:SAC:{model}", "cannot load .* as SAC"),
        (f"sb3:Nope:{model}", "no algorithm 'Nope'"),
    ):
        planner, s = (name, bad) if isinstance(bad, Scenario) else (bad, scenario)
        with pytest.raises(ConfigError, match=error):
            build_policy(planner, s)

    run = dualctrl("run", "--planner", name, "--steps", "5", "--out", tmp_path / "run")
    assert run.returncode == 0, run.stderr
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        f'[sweep]\nname = "ppo"\nseed = 1\ntrials = 2\nplanners = ["mpc", "{name}"]\n'
        "shared_worlds = true\n[scenario]\nsteps = 5\n"
    )
    p = dualctrl("sweep", sweep, "--db", tmp_path / "sweep.sqlite", "--workers", "1", "--quiet")
    assert p.returncode == 0, p.stderr
    stress = tmp_path / "stress.toml"
    stress.write_text(
        f'[stress]\nname = "ppo"\nseed = 1\ntrials = 1\nplanners = ["{name}"]\n'
        'knobs = ["actuator_lag"]\nseverities = ["mild"]\n[scenario]\nsteps = 5\n'
    )
    p = dualctrl("stress", stress, "--db", tmp_path / "stress.sqlite", "--workers", "1")
    assert p.returncode == 0, p.stderr
    assert "2 episodes, 0 already stored, 2 run and stored" in p.stdout
    with ResultsStore(tmp_path / "sweep.sqlite") as store:
        rows = [r for r in store.episodes() if r["planner"] == name]
    assert len(rows) == 2 and all(r["status"] == "ok" and r["decision_ms_max"] > 0 for r in rows)

    where = tmp_path / "docs" / "results" / "ppo"  # where configs/ppo_eval.toml looks
    where.mkdir(parents=True)
    for path in (model, normaliser_path(model)):
        shutil.copy(path, where / path.name)
    monkeypatch.chdir(tmp_path)
    spec = load_spec(ROOT / "configs" / "ppo_eval.toml")
    assert (spec.trials, len(spec.planners), spec.shared_worlds) == (100, 4, True)


def test_the_committed_ppo_baseline_acts_as_it_acts_on_the_env(monkeypatch):
    """docs/results/ppo/ppo.zip (the model configs/ppo_eval.toml evaluates) is a planner:
    deterministic, its inputs those it gives the belief wrapper's observations."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from dualctrl_sim.external_policies import SB3Policy

    monkeypatch.chdir(ROOT)
    scenario = Scenario(seed=6, steps=6)
    runs = [run_episode(scenario, build_policy("sb3:docs/results/ppo/ppo.zip", scenario))
            for _ in range(2)]  # fmt: skip
    np.testing.assert_array_equal(runs[0].action, runs[1].action)
    model = ROOT / "docs" / "results" / "ppo" / "ppo.zip"
    with normaliser_path(model).open("rb") as fh:
        policy = SB3Policy(PPO.load(model, device="cpu"), pickle.load(fh))
    env = BeliefObservation(BoxPushEnv(steps=6))
    observation, _ = env.reset(seed=6)
    for t in range(6):
        action = policy(observation)
        np.testing.assert_allclose(np.clip(action, -5, 5), runs[0].action[t], rtol=0, atol=1e-12)
        observation, *_ = env.step(action)
