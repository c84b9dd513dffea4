"""The benchmark's world as a Gymnasium environment, and a wrapper that runs the benchmark's
filter beside it, so that agents from the Gymnasium ecosystem meet the same worlds as the
planners.

``BoxPushEnv`` (registered as ``dualctrl/BoxPush-v0`` when ``dualctrl_sim`` is imported):

- observation: the measured channels (``dualctrl_sim.observation``, the ``measurement``
  view); at reset, before any measurement, all zeros;
- action: ``[Fx, Fy, T]`` in ``Box(-u_max, u_max)``; an input outside the box is clipped,
  as the episode clips a planner's;
- reward: the benchmark's per-step reward of the applied input on the true state before the
  step (as ``EpisodeLog.record`` scores it), so an episode's return is ``dualctrl run``'s
  total reward;
- truncated after ``steps`` steps; terminated only when the world goes unstable (the MuJoCo
  world's ``UnstableSimulation``: ``info["unstable"]`` says why, the observation repeats the
  last one);
- ``reset(seed=S, options={"episode": k})`` starts the world of ``dualctrl run --seed S
  --episode k``: the same streams (``episode.episode_streams``), drawn in the same order as
  ``run_episode``. ``reset()`` without a seed starts the next episode of the last seed (the
  scenario's ``seed`` before any), so a seed fixes a whole sequence of episodes; seed vector
  envs explicitly (``envs.reset(seed=S)`` seeds sub-env ``i`` with ``S + i``), or all their
  sub-envs run the same worlds;
- info: ``true_hyperstate``, ``step`` (steps taken), ``channels`` (the measurement's channel
  names), ``input`` (the input applied, after a step), and at reset ``seed`` and
  ``episode``;
- ``render_mode="rgb_array"``: the true state drawn by the video renderer
  (``dualctrl_sim.render``; off-screen EGL or OSMesa, e.g. ``MUJOCO_GL=egl``).

``BeliefObservation`` appends the benchmark's belief (``belief`` view: mean and standard
deviations) to the observation, so an agent acts on the belief MDP, as the planners do.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, SupportsFloat

import gymnasium
import numpy as np

from dualctrl_sim.episode import episode_streams
from dualctrl_sim.estimators.factory import make_estimator
from dualctrl_sim.model import N_INPUT, reward_compiled
from dualctrl_sim.observation import (
    belief_view,
    channel_names,
    measurement_view,
    no_measurement,
    view_names,
    view_space,
)
from dualctrl_sim.scenario import (
    FIELDS,
    ConfigError,
    Scenario,
    build_scenario,
    check_settings,
    load_toml,
)
from dualctrl_sim.truth import make_truth
from dualctrl_sim.truth.knobs import KNOBS
from dualctrl_sim.truth.mujoco import UnstableSimulation
from planners.base import GaussianBelief

ENV_ID = "dualctrl/BoxPush-v0"
RESET_OPTIONS = ("episode",)


def env_scenario(config: str | Path | None, settings: dict[str, Any]) -> Scenario:
    """The scenario of an env: the TOML file ``config`` (if any), then ``settings``: scenario
    fields, ``reward_preset``, or mismatch knobs by their names (``truth/knobs.py``). Every
    error is one ConfigError line."""
    values = load_toml(config) if config is not None else {}
    # The keyword arguments override the file; its values must be valid all the same.
    check_settings(values, f"{ENV_ID}: config {config}")
    knobs = {name: value for name, value in settings.items() if name in KNOBS}
    unknown = sorted(set(settings) - set(FIELDS) - set(KNOBS) - {"reward_preset"})
    if unknown:
        raise ConfigError(
            f"{ENV_ID}: unknown setting {unknown[0]!r}; give scenario fields (docs/fields.md), "
            f"reward_preset, config (a TOML file) or knobs ({', '.join(KNOBS)})"
        )
    for name in knobs:
        if KNOBS[name].field in settings:
            raise ConfigError(f"{ENV_ID}: knob {name} and field {KNOBS[name].field} both given")
    fields = {name: value for name, value in settings.items() if name not in KNOBS}
    values |= fields | {KNOBS[name].field: value for name, value in knobs.items()}
    scenario = build_scenario(values)
    for name in knobs:
        if KNOBS[name].field.startswith("mujoco_") and scenario.truth != "mujoco":
            raise ConfigError(f"{ENV_ID}: knob {name} acts on the MuJoCo world only; set truth")
    return scenario


def check_render_mode(render_mode: Any) -> None:
    """ConfigError unless ``render_mode`` is None or ``rgb_array``, the one mode offered (no
    window: the benchmark renders off-screen)."""
    if render_mode not in (None, *BoxPushEnv.metadata["render_modes"]):
        raise ConfigError(
            f"{ENV_ID}: render_mode {render_mode!r} is not offered; use 'rgb_array' (frames as "
            "arrays, off-screen) or None"
        )


def make_env(**kwargs: Any) -> BoxPushEnv:
    """The registered entry point: a ``BoxPushEnv``, after checking its ``render_mode``.
    Given the class itself, ``gymnasium.make`` would answer ``render_mode="human"`` by
    wrapping the env in its pygame window, which this benchmark does not ship; a plain
    function has no metadata to read, so the mode reaches the check."""
    check_render_mode(kwargs.get("render_mode"))
    return BoxPushEnv(**kwargs)


class BoxPushEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """The box push of one scenario as a Gymnasium environment (see the module's doc).

    ``config``: a TOML scenario file; ``settings``: scenario fields (``truth``, ``steps``,
    ``sensors``, ...), ``reward_preset`` or knobs by name (``actuator_lag=0.05``), over it.
    ``width``, ``height``, ``camera``: the rendered frames. ``observation_names`` names the
    observation's entries; ``prior`` is the filter's initial belief of the episode."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        render_mode: str | None = None,
        config: str | Path | None = None,
        width: int = 640,
        height: int = 480,
        camera: str = "overview",
        **settings: Any,
    ) -> None:
        from dualctrl_sim.render import RenderOptions

        check_render_mode(render_mode)
        self.scenario = scenario = env_scenario(config, settings)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": 1.0 / scenario.dt}
        self._render_options = RenderOptions(width, height, camera=camera)
        self._renderer: Any = None  # a render.draw.FrameRenderer, made at the first frame
        self.observation_space = view_space(scenario, "measurement")
        self.observation_names = view_names(scenario, "measurement")
        self.action_space = gymnasium.spaces.Box(
            -scenario.u_bound, scenario.u_bound, (N_INPUT,), dtype=np.float64
        )
        self._world = make_truth(scenario)
        self._state_w = scenario.reward_weights.state_vector()
        self._input_w = scenario.reward_weights.input_vector()
        self._channels = channel_names(scenario)
        self._seed, self._next_episode = scenario.seed, 0
        self._t = 0
        self._over = True  # no episode yet
        self._xi = np.zeros(0)
        self._observation = no_measurement(scenario)
        self.prior: GaussianBelief | None = None
        self.estimator_rng = np.random.default_rng(0)  # the episode's estimator stream

    # -- the Gymnasium API -----------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start episode ``options["episode"]`` (default: the next one) of ``seed`` (default:
        the last one): the world of ``dualctrl run --seed SEED --episode EPISODE``. The
        observation is all zeros: no measurement has been taken yet. ``prior`` is then the
        filter's initial belief, drawn as the benchmark's episode draws it."""
        super().reset(seed=seed)
        if seed is not None:
            self._seed, self._next_episode = seed, 0
        episode = self._episode_option(options or {})
        self._next_episode = episode + 1
        rngs = episode_streams(self._seed, episode)
        self.estimator_rng = rngs["estimator"]
        initial = self.scenario.draw_initial_hyperstate(rngs["initial"])
        self.prior = self.scenario.initial_belief(initial, rngs["initial"])
        self._world.reset(rngs["truth"], initial)
        self._xi = self._world.state()
        self._t, self._over = 0, False
        self._observation = no_measurement(self.scenario)
        info = self._info() | {"seed": self._seed, "episode": episode}
        return measurement_view(self._observation), info

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply ``action`` (clipped to the input box) for one control period."""
        if self._over:
            raise RuntimeError(f"{ENV_ID}: the episode is over (or not started); call reset()")
        u = self._input(action)
        reward = float(reward_compiled(self._xi, u, self._state_w, self._input_w))
        try:
            observation = self._world.step(u)
        except UnstableSimulation as exc:
            self._over = True
            info = self._info() | {"input": u, "unstable": str(exc)}
            return measurement_view(self._observation), reward, True, False, info
        self._t += 1
        self._xi = self._world.state()
        self._observation = observation
        self._over = self._t >= self.scenario.steps
        return measurement_view(observation), reward, False, self._over, self._info() | {"input": u}

    def render(self) -> np.ndarray | None:
        """The current frame (height x width x 3, uint8) if ``render_mode`` is "rgb_array"."""
        if self.render_mode is None:
            return None
        return self.frame()

    def close(self) -> None:
        """Free the renderer's OpenGL contexts, if a frame was drawn."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- beyond the API --------------------------------------------------------------------

    def frame(self, belief: GaussianBelief | None = None) -> np.ndarray:
        """The true state as an RGB image, with ``belief`` drawn over it if given (the
        video's ghost box, estimated contact point and 95% position ellipse)."""
        from dualctrl_sim.render import ellipse_axes

        if self._xi.size == 0:
            raise RuntimeError(f"{ENV_ID}: no state to draw before the first reset()")
        if self._renderer is None:
            from dualctrl_sim.render import gl_backend
            from dualctrl_sim.render.draw import FrameRenderer, prepare_scene

            options = self._render_options
            prepared = prepare_scene(options)
            self._renderer = FrameRenderer(prepared, options, gl_backend())
        if belief is None:
            mean, semi_axes, angle = np.full_like(self._xi, np.nan), np.full(2, np.nan), np.nan
        else:
            axes, angles = ellipse_axes(belief.cov[None])
            mean, semi_axes, angle = belief.mean, axes[0], float(angles[0])
        self._renderer.make_current()
        label = f"step {self._t}/{self.scenario.steps}"
        pixels = self._renderer.draw(self._xi, mean, semi_axes, angle, label)
        return np.flipud(pixels).copy()  # OpenGL reads rows bottom-up

    def _input(self, action: np.ndarray) -> np.ndarray:
        """The action as the applied input: 3 finite numbers, clipped to the input box."""
        u = np.asarray(action, dtype=np.float64)
        if u.shape != (N_INPUT,) or not np.all(np.isfinite(u)):
            raise ValueError(f"{ENV_ID}: expected {N_INPUT} finite numbers, got {action!r}")
        return np.clip(u, -self.scenario.u_bound, self.scenario.u_bound)

    def _episode_option(self, options: dict[str, Any]) -> int:
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ConfigError(f"{ENV_ID}: unknown reset option {unknown[0]!r} (known: episode)")
        episode = options.get("episode", self._next_episode)
        if isinstance(episode, bool) or not isinstance(episode, int | np.integer) or episode < 0:
            raise ConfigError(f"{ENV_ID}: reset option episode must be an integer >= 0")
        return int(episode)

    def _info(self) -> dict[str, Any]:
        return {"true_hyperstate": self._xi.copy(), "step": self._t, "channels": self._channels}


class BeliefObservation(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """Runs the benchmark's estimator (the scenario's, ``estimators.make_estimator``) beside a
    ``BoxPushEnv``, from the prior the env drew at reset (a particle filter drawing from the
    episode's estimator stream), updated with each step's applied input and measurement,
    and appends the belief to the observation (the ``belief`` view: measurement, mean,
    standard deviations). ``belief`` is the current belief, what a planner would decide on;
    when the world goes unstable it is left as it was. Rendering draws it over the truth.
    ``observation_names``: ``cx ... alpha, mean_px ... mean_rby, std_px ... std_rby``."""

    def __init__(self, env: gymnasium.Env) -> None:
        gymnasium.utils.RecordConstructorArgs.__init__(self)  # so that its spec remakes it
        gymnasium.Wrapper.__init__(self, env)
        base = env.unwrapped
        if not isinstance(base, BoxPushEnv):
            raise ConfigError(f"BeliefObservation wraps a {ENV_ID} env, not {type(base).__name__}")
        self._base = base
        self._filter = make_estimator(base.scenario)
        self.observation_space = view_space(base.scenario, "belief")
        self.observation_names = view_names(base.scenario, "belief")
        self.belief: GaussianBelief | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env; the belief starts at its prior."""
        observation, info = self.env.reset(seed=seed, options=options)
        self.belief = self._base.prior
        self._filter.start(self.belief, self._base.estimator_rng)
        return belief_view(observation, self.belief), info

    def step(
        self, action: np.ndarray
    ) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and update the belief with the applied input and the measurement."""
        observation, reward, terminated, truncated, info = self.env.step(action)
        if "unstable" not in info:
            self.belief = self._filter.step(self.belief, info["input"], observation).belief
        return belief_view(observation, self.belief), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame with the belief drawn over the truth (``rgb_array`` only)."""
        if self.render_mode is None:
            return None
        return self._base.frame(self.belief)
