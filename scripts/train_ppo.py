"""Train Stable-Baselines3's PPO on the belief MDP: a learned baseline for the benchmark.

The agent acts in the Gymnasium env ``dualctrl/BoxPush-v0`` under ``BeliefObservation``, so
it sees what the planners see (the measurement, the UKF belief's mean and standard
deviations) and earns the benchmark's reward, at the paper's default condition unless
``--config`` names another. VecNormalize normalises the observations and the rewards in
training; its observation statistics are saved beside the model, and the ``sb3:`` planner
applies them, so the model runs in the benchmark as it ran here:

    .venv/bin/python scripts/train_ppo.py --timesteps 5000000 --seed 0 --out runs/ppo/ppo.zip
    .venv/bin/dualctrl run --planner sb3:runs/ppo/ppo.zip --seed 3
    .venv/bin/dualctrl sweep configs/ppo_eval.toml --db runs/ppo_eval.sqlite --workers 2

Writes OUT (the model), OUT without ``.zip`` plus ``.vecnormalize.pkl`` (the normaliser) and
plus ``.json`` (this run's settings, time and last returns). Training worlds: sub-env ``i``
plays the episodes of seed ``seed + i`` in turn (``dualctrl run --seed SEED+i --episode
k``); sweep specs draw 63-bit episode seeds, so evaluation worlds are not training worlds.
Needs the ``rl`` extra: ``pip install torch==2.13.0 -e '.[rl]'``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize
from tqdm import tqdm

from dualctrl_sim.env import ENV_ID, BeliefObservation, env_scenario
from dualctrl_sim.external_policies import normaliser_path
from dualctrl_sim.results import package_versions, publish
from dualctrl_sim.scenario import ConfigError


@dataclass(frozen=True)
class Config:
    """One training run. The PPO settings are Stable-Baselines3's defaults but for
    ``n_steps`` (2048 transitions per update from ``n_envs`` envs) and the batch size."""

    out: Path = Path("runs/ppo/ppo.zip")
    timesteps: int = 5_000_000  # about 45-55 min at 1,500-1,950 steps/s (2 cores)
    seed: int = 0
    config: Path | None = None  # a scenario TOML; default: the paper's default condition
    n_envs: int = 8
    n_steps: int = 256
    batch_size: int = 256
    n_epochs: int = 10
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    net_arch: tuple[int, ...] = (64, 64)
    threads: int = 1  # torch's; the env steps in this process too
    progress: bool = True
    # Training only (TrainingGuard): the learner's reward is floored here, and an episode
    # whose observation leaves this box is cut short.
    reward_floor: float = -2_000.0
    observation_limit: float = 1_000.0


class ProgressBar(BaseCallback):
    """A tqdm bar over the training's steps, showing the median return (the benchmark's total
    reward, unfloored) of the last 100 episodes that ran to their end (TrainingGuard's cut
    episodes are not counted): the median, because a world whose Euler step is unstable
    scores millions below the rest and would swamp a mean."""

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.locals["total_timesteps"], unit="step", smoothing=0.05)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        if self.model.ep_info_buffer and self.n_calls % 50 == 0:
            self.bar.set_postfix(median_ret=f"{median_return(self.model):.0f}", refresh=False)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


class TrainingGuard(gymnasium.Wrapper):
    """Keeps a world whose Euler step is unstable (friction far above the mass: ``mu_v dt /
    m > 2``, a few percent of the paper's draws) from wrecking the training: its states and
    rewards grow without bound (to -1e8 a step), and one such episode dominates
    VecNormalize's running statistics, so that every other observation and reward
    normalises to about zero and the policy stops learning (the median return fell from
    -20,000 to -80,000 within 300,000 steps without this guard). The learner's reward is
    floored at ``floor`` (MPC scores about -70 a step, a random policy -350), and the
    episode is cut (truncated) once an observation leaves ``[-limit, limit]``. Evaluation
    through the benchmark (``sb3:`` planner) sees the worlds as they are."""

    def __init__(self, env: gymnasium.Env, floor: float, limit: float) -> None:
        super().__init__(env)
        self.floor, self.limit = floor, limit

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        if not np.all(np.abs(observation) <= self.limit):
            truncated = True
        return observation, max(float(reward), self.floor), terminated, truncated, info


def mean_return(model: PPO) -> float:
    """The mean return of the episodes in the model's episode buffer (the last 100)."""
    return float(np.mean([info["r"] for info in model.ep_info_buffer]))


def median_return(model: PPO) -> float:
    """The median return of the episodes in the model's episode buffer (the last 100)."""
    return float(np.median([info["r"] for info in model.ep_info_buffer]))


def train(cfg: Config) -> dict[str, object]:
    """Train, save the model and its normaliser beside each other, and return the run's
    record (also saved beside them as JSON)."""
    torch.set_num_threads(cfg.threads)
    settings = {} if cfg.config is None else {"config": str(cfg.config)}

    def wrap(env: gymnasium.Env) -> gymnasium.Env:
        return TrainingGuard(BeliefObservation(env), cfg.reward_floor, cfg.observation_limit)

    env = make_vec_env(ENV_ID, cfg.n_envs, seed=cfg.seed, wrapper_class=wrap, env_kwargs=settings)
    env = VecNormalize(env, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=cfg.gamma)
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=cfg.n_steps,
        batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs,
        learning_rate=cfg.learning_rate,
        gamma=cfg.gamma,
        gae_lambda=cfg.gae_lambda,
        clip_range=cfg.clip_range,
        ent_coef=cfg.ent_coef,
        policy_kwargs={"net_arch": list(cfg.net_arch)},
        seed=cfg.seed,
        device="cpu",
    )
    start = time.perf_counter()
    model.learn(cfg.timesteps, callback=ProgressBar() if cfg.progress else None)
    seconds = time.perf_counter() - start
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    _save(cfg.out, model.save)
    _save(normaliser_path(cfg.out), env.save)
    record = {
        "config": {k: _plain(v) for k, v in dataclasses.asdict(cfg).items()},
        "seconds": seconds,
        "steps_per_second": model.num_timesteps / seconds,
        "timesteps": model.num_timesteps,
        "mean_return_last_100": mean_return(model) if model.ep_info_buffer else None,
        "median_return_last_100": median_return(model) if model.ep_info_buffer else None,
        "versions": package_versions() | {"torch": torch.__version__},
    }
    record_path = cfg.out.with_name(cfg.out.name.removesuffix(".zip") + ".json")
    _save(record_path, lambda p: p.write_text(json.dumps(record, indent=2) + "\n"))
    return record


def _save(path: Path, write) -> None:
    """``write(temp)`` to a temp file beside ``path``, then rename it into place."""
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        publish(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _plain(value: object) -> object:
    return str(value) if isinstance(value, Path) else value


def parse_args() -> Config:
    """The run's Config from the command line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    defaults = Config()
    parser.add_argument("--out", type=Path, default=defaults.out, help="the model (.zip)")
    parser.add_argument("--timesteps", type=int, default=defaults.timesteps)
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--config", type=Path, help="a scenario TOML (default: the defaults)")
    parser.add_argument("--n-envs", type=int, default=defaults.n_envs)
    parser.add_argument("--n-steps", type=int, default=defaults.n_steps, help="per env")
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--threads", type=int, default=defaults.threads, help="torch threads")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args()
    if args.out.suffix != ".zip":
        parser.error(f"--out: expected a path ending in .zip, got {args.out}")
    if min(args.timesteps, args.n_envs, args.n_steps, args.batch_size, args.threads) < 1:
        parser.error("--timesteps, --n-envs, --n-steps, --batch-size, --threads must be >= 1")
    if args.config is not None:
        try:
            env_scenario(args.config, {})
        except ConfigError as exc:
            parser.error(str(exc))
    return dataclasses.replace(
        defaults,
        out=args.out,
        timesteps=args.timesteps,
        seed=args.seed,
        config=args.config,
        n_envs=args.n_envs,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        threads=args.threads,
        progress=not args.no_progress,
    )


if __name__ == "__main__":
    result = train(parse_args())
    print(
        f"{result['timesteps']} steps in {result['seconds']:.0f} s "
        f"({result['steps_per_second']:.0f} steps/s); mean return of the last 100 episodes "
        f"{result['mean_return_last_100']}"
    )
