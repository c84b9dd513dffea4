"""Videos of episodes: what a video is made from (an episode's arrays, in memory or saved),
and the renderer that draws every frame and encodes it into an mp4, written atomically."""

from __future__ import annotations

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
from dualctrl_sim.results import publish
from dualctrl_sim.scenario import ConfigError

REPLAY_ARRAYS = ("true_hyperstate", "belief_mean", "belief_cov")


class Replay(Protocol):
    """What a video needs of an episode (an ``EpisodeResult`` or a ``SavedEpisode``):
    ``steps + 1`` rows of the true hyperstate, the belief mean and the belief covariance."""

    @property
    def true_hyperstate(self) -> np.ndarray: ...

    @property
    def belief_mean(self) -> np.ndarray: ...

    @property
    def belief_cov(self) -> np.ndarray: ...


@dataclass(frozen=True)
class SavedEpisode:
    """The arrays of a saved episode that a video needs (see ``load_episode_arrays``)."""

    true_hyperstate: np.ndarray
    belief_mean: np.ndarray
    belief_cov: np.ndarray


def load_episode_arrays(path: str | Path) -> SavedEpisode:
    """Read back what ``render_episode`` needs of an episode saved by
    ``EpisodeResult.save``: ``path`` is its folder or the ``arrays.npz`` in it."""
    path = Path(path)
    file = path / "arrays.npz" if path.is_dir() else path
    if not file.is_file():
        raise ConfigError(f"{file}: no such file (expected the folder of a saved episode)")
    try:
        with np.load(file, allow_pickle=False) as arrays:
            found = {name: arrays[name] for name in REPLAY_ARRAYS if name in arrays}
    except (AttributeError, OSError, ValueError, zipfile.BadZipFile) as exc:
        # AttributeError: a plain .npy (an array, not an archive, has no context manager)
        raise ConfigError(f"{file}: not a saved episode ({one_line(exc)})") from None
    missing = [name for name in REPLAY_ARRAYS if name not in found]
    if missing:
        raise ConfigError(f"{file}: not a saved episode (no array {missing[0]!r})")
    episode = SavedEpisode(**found)
    check_replay(episode)
    return episode


def check_replay(replay: Replay) -> None:
    """ConfigError unless the arrays of ``replay`` have consistent shapes, at least one
    row, and a finite true hyperstate."""
    true, mean, cov = (np.asarray(getattr(replay, name)) for name in REPLAY_ARRAYS)
    n = len(true)
    expected = {"true_hyperstate": (n, N_HYPER), "belief_mean": (n, N_HYPER)}
    expected["belief_cov"] = (n, N_HYPER, N_HYPER)
    for name, array in zip(REPLAY_ARRAYS, (true, mean, cov), strict=True):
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


def frame_rows(replay: Replay) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, float, str]]:
    """(true hyperstate, belief mean, ellipse semi-axes, ellipse angle, label) of every
    frame, ready for ``FrameRenderer.draw``."""
    n = len(replay.true_hyperstate)
    labels = [f"step {k}/{n - 1}" for k in range(n)]
    ellipses = ellipse_axes(np.asarray(replay.belief_cov))
    return zip(replay.true_hyperstate, replay.belief_mean, *ellipses, labels, strict=True)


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
