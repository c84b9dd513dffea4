"""Videos of episodes: what a video is made from (an episode's arrays, in memory or saved),
and the renderer that draws every frame with its overlay text and encodes it into an mp4,
written atomically.

A saved episode is its folder's ``arrays.npz`` and ``summary.json``: the video needs the
true hyperstate and the belief; the rewards (``reward`` in ``arrays.npz``) and the
planner's name (``planner`` in ``summary.json``) are shown when present, so an episode saved
without them still renders, with the planner shown as "?" and no reward lines.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from dualctrl_sim.model import N_HYPER
from dualctrl_sim.render.base import RenderError, RenderOptions, one_line
from dualctrl_sim.render.draw import FrameRenderer, ellipse_axes, prepare_scene
from dualctrl_sim.render.encode import Encoder
from dualctrl_sim.render.gl import gl_backend
from dualctrl_sim.render.overlay import FrameText, header_lines, table_lines
from dualctrl_sim.results import publish
from dualctrl_sim.scenario import ConfigError

REPLAY_ARRAYS = ("true_hyperstate", "belief_mean", "belief_cov")


class Replay(Protocol):
    """What a video needs of an episode (an ``EpisodeResult`` or a ``SavedEpisode``):
    ``steps + 1`` rows of the true hyperstate, the belief mean and the belief covariance,
    and what its overlay shows when known (None if not): the ``steps`` rewards and the
    planner's name."""

    @property
    def true_hyperstate(self) -> np.ndarray: ...

    @property
    def belief_mean(self) -> np.ndarray: ...

    @property
    def belief_cov(self) -> np.ndarray: ...

    @property
    def reward(self) -> np.ndarray | None: ...

    @property
    def planner(self) -> str | None: ...


@dataclass(frozen=True)
class SavedEpisode:
    """What a video needs of a saved episode (see ``load_episode_arrays``)."""

    true_hyperstate: np.ndarray
    belief_mean: np.ndarray
    belief_cov: np.ndarray
    reward: np.ndarray | None = None
    planner: str | None = None


def load_episode_arrays(path: str | Path) -> SavedEpisode:
    """Read back what ``render_episode`` needs of an episode saved by
    ``EpisodeResult.save``: ``path`` is its folder or the ``arrays.npz`` in it; the
    rewards and the planner's name are None where the episode lacks them."""
    path = Path(path)
    file = path / "arrays.npz" if path.is_dir() else path
    if not file.is_file():
        raise ConfigError(f"{file}: no such file (expected the folder of a saved episode)")
    try:
        with np.load(file, allow_pickle=False) as arrays:
            found = {name: arrays[name] for name in (*REPLAY_ARRAYS, "reward") if name in arrays}
    except (AttributeError, OSError, ValueError, zipfile.BadZipFile) as exc:
        # AttributeError: a plain .npy (an array, not an archive, has no context manager)
        raise ConfigError(f"{file}: not a saved episode ({one_line(exc)})") from None
    missing = [name for name in REPLAY_ARRAYS if name not in found]
    if missing:
        raise ConfigError(f"{file}: not a saved episode (no array {missing[0]!r})")
    episode = SavedEpisode(**found, planner=_planner_name(file.parent / "summary.json"))
    check_replay(episode)
    return episode


def _planner_name(summary: Path) -> str | None:
    """The planner's name in a saved episode's summary; None without the file or the
    name, ConfigError if the file is not JSON."""
    try:
        data = json.loads(summary.read_bytes())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{summary}: not a saved episode's summary ({one_line(exc)})") from None
    name = data.get("planner") if isinstance(data, dict) else None
    return name if isinstance(name, str) else None


def check_replay(replay: Replay) -> None:
    """ConfigError unless the arrays of ``replay`` have consistent shapes (one reward per
    step, if any), at least one row, and a finite true hyperstate."""
    arrays = {name: np.asarray(getattr(replay, name)) for name in REPLAY_ARRAYS}
    true = arrays["true_hyperstate"]
    n = len(true)
    expected = {"true_hyperstate": (n, N_HYPER), "belief_mean": (n, N_HYPER)}
    expected["belief_cov"] = (n, N_HYPER, N_HYPER)
    if replay.reward is not None:
        arrays["reward"], expected["reward"] = np.asarray(replay.reward), (n - 1,)
    for name, array in arrays.items():
        if n < 1 or array.shape != expected[name]:
            raise ConfigError(
                f"episode {name}: expected shape {expected[name]} with at least one row, "
                f"got {array.shape}"
            )
    bad = np.flatnonzero(~np.isfinite(true).all(axis=1))
    if bad.size:
        raise ConfigError(f"episode true_hyperstate: not finite at row {bad[0]}")


class VideoRenderer:
    """A scene, camera and OpenGL context ready to film episodes, made up front so that a
    bad scene or camera, or no working OpenGL, fails before a long episode runs (ConfigError,
    RenderError), and reused by every ``write``. ``close()`` frees the contexts; it is a
    context manager too."""

    def __init__(self, options: RenderOptions | None = None) -> None:
        self.options = options or RenderOptions()
        prepared = prepare_scene(self.options)
        self._frames = FrameRenderer(prepared, self.options, gl_backend())

    def __enter__(self) -> VideoRenderer:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Free the render contexts (idempotent)."""
        if self._frames is not None:
            self._frames.close()
            self._frames = None

    def write(self, result: Replay, path: str | Path) -> Path:
        """Write the episode as an h264 mp4 at ``path`` (atomically: a temp file in the
        same folder, renamed into place; nothing is left behind on failure) and return the
        path. One frame per row of the true hyperstate (``steps + 1``) at the options' fps."""
        if self._frames is None:
            raise RenderError("video: the renderer is closed")
        path = Path(path)
        if path.suffix.lower() != ".mp4":
            raise ConfigError(f"video: expected a path ending in .mp4, got {path}")
        check_replay(result)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        tmp = Path(name)
        try:
            film(self._frames, Encoder(tmp, self.options), result)
            publish(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return path


def render_episode(result: Replay, path: str | Path, options: RenderOptions | None = None) -> Path:
    """Write the episode as an h264 mp4 at ``path`` with a ``VideoRenderer`` of its own
    (see ``VideoRenderer.write``) and return the path."""
    with VideoRenderer(options) as renderer:
        return renderer.write(result, path)


def frame_rows(
    replay: Replay,
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, float, FrameText]]:
    """(true hyperstate, belief mean, ellipse semi-axes, ellipse angle, overlay text) of
    every frame, ready for ``FrameRenderer.draw``."""
    true, mean, cov = (np.asarray(getattr(replay, name)) for name in REPLAY_ARRAYS)
    steps = len(true) - 1
    if replay.reward is None:
        rewards = cumulative = [None] * (steps + 1)
    else:
        reward = np.asarray(replay.reward, dtype=float)
        rewards = [None, *reward.tolist()]  # frame 0 is before any step
        cumulative = [0.0, *np.cumsum(reward).tolist()]
    texts = [
        FrameText(
            header_lines(replay.planner, k, steps, rewards[k], cumulative[k]),
            table_lines(true[k], mean[k], cov[k]),
        )
        for k in range(steps + 1)
    ]
    return zip(true, mean, *ellipse_axes(cov), texts, strict=True)


def film(renderer: FrameRenderer, encoder: Encoder, replay: Replay) -> None:
    """Draw every frame of ``replay`` and feed it to ``encoder`` as it is drawn."""
    try:
        renderer.make_current()
        for row in frame_rows(replay):
            encoder.write(renderer.draw(*row))
    except BaseException:
        encoder.abort()
        raise
    encoder.finish()
