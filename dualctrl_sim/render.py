"""Off-screen videos of episodes, written as h264 mp4.

A video is a kinematic replay: each frame poses the scene's box at a row of the true
hyperstate (joints from the pose, contact site and pusher moved to the true offset) and
draws the belief over it, so the estimate is seen to lag or track the truth: a translucent
ghost of the box at the belief mean's pose (2% larger, so the two never z-fight when they
coincide), the estimated contact point (a translucent yellow halo), a line from the
estimated centre to it, and the belief's 95% position ellipse flat on the floor. A contact
point can lie inside the box, so a pin rises from each one, true (blue) and estimated
(yellow), to above the box. The step is written in the top left corner. Floor reflections
are off: barely visible in the bundled scene, they cost 40% of a frame on software GL.

The OpenGL backend is chosen once per process (``gl_backend``): MUJOCO_GL alone when it is
set, else EGL, else OSMesa with a one-line notice on stderr. Each candidate is first tried in
a short subprocess, because PyOpenGL fixes its platform at its first import (a failed EGL
attempt here would rule out OSMesa for good) and a broken driver may crash rather than raise.

Frames go to ffmpeg (imageio-ffmpeg's binary) through a pipe as they are drawn, bottom-up
as OpenGL reads them (ffmpeg flips them), so encoding runs in parallel on another core and
no frame is copied in Python.
"""

from __future__ import annotations

import contextlib
import ctypes.util
import functools
import importlib
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Protocol

import imageio_ffmpeg
import mujoco
import numpy as np

from dualctrl_sim.geometry import position_ellipse_axes
from dualctrl_sim.model import N_HYPER, PX, PY, RBX, RBY, TH
from dualctrl_sim.results import publish
from dualctrl_sim.scenario import ConfigError, Scenario
from dualctrl_sim.scene import (
    BOX_BODY,
    BOX_JOINTS,
    CONTACT_SITE,
    PUSHER_GEOM,
    load_model,
    scene_path,
)

MAX_SIDE = 4096  # pixels; bigger frames are no use here and strain software GL
MAX_FPS = 1000.0
CONFIDENCE = 0.95  # probability mass of the drawn position ellipse
GHOST_SCALE = 1.02  # the ghost is this much larger than the box
GHOST_RGBA = np.array((0.75, 0.95, 1.0, 0.35), dtype=np.float32)
ESTIMATE_RGBA = np.array((1.0, 0.85, 0.1, 0.55), dtype=np.float32)  # contact, line, pin
ELLIPSE_RGBA = np.array((1.0, 0.85, 0.1, 0.35), dtype=np.float32)
TRUE_PIN_RGBA = np.array((0.2, 0.45, 0.85, 1.0), dtype=np.float32)  # the pusher's colour
CONTACT_HALO_RADIUS = 0.12  # m; larger than the pusher, so both show when they coincide
# A contact point may lie inside the box (an offset shorter than its half-size), hidden by
# it: a pin rises from each contact point (true and estimated) to this far above the box.
PIN_RISE = 0.3  # m
PIN_HEAD_RADIUS = 0.04  # m
ELLIPSE_HEIGHT = 0.008  # m above the floor (z = 0), above the goal marker
ELLIPSE_HALF_THICKNESS = 0.001  # m
LINE_WIDTH = 3.0  # pixels
IDENTITY = np.eye(3).ravel()
EXTRA_GEOMS = 64  # room in the mjvScene beyond the model's own geoms, sites and ghosts
PRIMITIVES = frozenset(
    int(t)
    for t in (
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
        mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        mujoco.mjtGeom.mjGEOM_CYLINDER,
        mujoco.mjtGeom.mjGEOM_BOX,
    )
)
REPLAY_ARRAYS = ("true_hyperstate", "belief_mean", "belief_cov")

# Off-screen OpenGL backends: MUJOCO_GL value -> the mujoco module with its GLContext.
BACKEND_MODULES = {
    "egl": "mujoco.egl",
    "osmesa": "mujoco.osmesa",
    "glfw": "mujoco.glfw",
    "glx": "mujoco.glfw",
    "cgl": "mujoco.cgl",
}
DEFAULT_BACKENDS = {"Linux": ("egl", "osmesa"), "Darwin": ("cgl", "glfw")}
SYSTEM_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}  # checked before a probe
GL_OFF = ("disable", "disabled", "off", "false", "0")
INSTALL_HINT = (
    "install EGL or OSMesa (Debian/Ubuntu: apt-get install libegl1 libosmesa6), "
    "or set MUJOCO_GL to a backend that works here"
)
PROBE_TIMEOUT_S = 60
# Creates a tiny context and a MuJoCo render context with one backend; prints why not.
_PROBE = """
import importlib, sys
try:
    if sys.argv[1] == "mujoco.glfw":
        import glfw
        glfw.ERROR_REPORTING = "raise"
    import mujoco
    gl = importlib.import_module(sys.argv[1]).GLContext(16, 16)
    gl.make_current()
    model = mujoco.MjModel.from_xml_string("<mujoco/>")
    mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100).free()
    gl.free()
except Exception as exc:
    print(f"{type(exc).__name__}: {exc}", flush=True)
    sys.exit(1)
"""


class RenderError(ConfigError):
    """Rendering or encoding cannot be done here (no OpenGL backend, ffmpeg failed)."""


@dataclass(frozen=True)
class RenderOptions:
    """How a video is made: frame size in pixels, frames per second (10: one frame per
    0.1 s control step, real time), the scene camera to film with, and the scene file
    ("" is the bundled scene; a path goes through ``scene.load_model``)."""

    width: int = 640
    height: int = 480
    fps: float = 10.0
    camera: str = "overview"
    scene: str = ""

    def __post_init__(self) -> None:
        """ConfigError (one line) on a bad size, rate or camera name."""
        for name in ("width", "height"):
            value = getattr(self, name)
            ok = isinstance(value, int) and not isinstance(value, bool)
            if not ok or not 16 <= value <= MAX_SIDE or value % 2:
                raise ConfigError(
                    f"video {name}: must be an even number of pixels from 16 to {MAX_SIDE} "
                    f"(h264 with yuv420p), got {value!r}"
                )
        fps = self.fps
        if isinstance(fps, bool) or not isinstance(fps, int | float) or not 0 < fps <= MAX_FPS:
            raise ConfigError(f"video fps: must be a number in (0, {MAX_FPS:g}], got {fps!r}")
        if not isinstance(self.camera, str) or not self.camera:
            raise ConfigError(f"video camera: must be a camera name, got {self.camera!r}")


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
        raise ConfigError(f"{file}: not a saved episode ({_one_line(exc)})") from None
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
        prepared = _prepare_model(self.options)
        self._frames = _FrameRenderer(prepared, self.options, gl_backend())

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
            _encode(self._frames, _Encoder(tmp, self.options), result)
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


def render_benchmark(frames: int = 60) -> dict[str, float]:
    """Frames per second of the video pipeline at 640x480 on the replay of a real MPC
    episode of ``frames`` frames, after the GL start-up: ``render_fps`` (rendering and
    encoding as ``render_episode`` runs them), ``render_only_fps``, ``encode_only_fps``
    (the same frames, drawn beforehand) and ``gl_startup_s`` (backend choice excluded)."""
    from dualctrl_sim.episode import run_episode
    from dualctrl_sim.policies import build_policy

    if frames < 2:
        raise ConfigError(f"render benchmark: frames must be at least 2, got {frames}")
    scenario = Scenario(steps=frames - 1)
    result = run_episode(scenario, build_policy("mpc", scenario))
    options = RenderOptions()
    prepared = _prepare_model(options)
    backend = gl_backend()
    t0 = time.perf_counter()
    renderer = _FrameRenderer(prepared, options, backend)
    out = {"gl_startup_s": time.perf_counter() - t0}
    rows = _rows(result)
    try:
        with tempfile.TemporaryDirectory() as folder:
            t0 = time.perf_counter()
            images = [renderer.draw(*row).copy() for row in rows]
            out["render_only_fps"] = frames / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            encoder = _Encoder(Path(folder) / "encode.mp4", options)
            for image in images:
                encoder.write(image)
            encoder.finish()
            out["encode_only_fps"] = frames / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            _encode(renderer, _Encoder(Path(folder) / "both.mp4", options), result)
            out["render_fps"] = frames / (time.perf_counter() - t0)
    finally:
        renderer.close()
    return out


# --- the OpenGL backend -------------------------------------------------------------------


@functools.cache
def gl_backend() -> str:
    """The off-screen OpenGL backend of this process, as a MUJOCO_GL name: the one MUJOCO_GL
    names, else the first of EGL and OSMesa that works (on Linux). RenderError if none does;
    a one-line notice on stderr when a fallback is used."""
    failures: list[tuple[str, str]] = []
    for name in _backend_candidates(os.environ.get("MUJOCO_GL", "")):
        reason = _probe_backend(name)
        if reason is None:
            if failures:
                why = "; ".join(f"{n} is unavailable ({r})" for n, r in failures)
                print(f"dualctrl: {why}; rendering videos with {name} instead", file=sys.stderr)
            return name
        failures.append((name, reason))
    tried = "; ".join(f"{n}: {r}" for n, r in failures)
    raise RenderError(
        f"no working OpenGL backend for off-screen rendering (tried {tried}); {INSTALL_HINT}"
    )


def _backend_candidates(requested: str) -> tuple[str, ...]:
    """The backends to try, in order: MUJOCO_GL's alone when it is set."""
    requested = requested.strip().lower()
    if not requested:
        return DEFAULT_BACKENDS.get(platform.system(), ("glfw",))
    if requested in GL_OFF:
        raise RenderError(f"MUJOCO_GL={requested} turns OpenGL off; unset it to render videos")
    if requested not in BACKEND_MODULES:
        raise RenderError(
            f"MUJOCO_GL={requested} is not an off-screen OpenGL backend "
            f"(use one of {', '.join(BACKEND_MODULES)}, or unset it)"
        )
    return (requested,)


def _probe_backend(name: str) -> str | None:
    """None if backend ``name`` makes a MuJoCo render context in a fresh interpreter, else
    why not (one line)."""
    library = SYSTEM_LIBRARIES.get(name)
    if library and ctypes.util.find_library(library) is None:
        return f"lib{library} is not installed"
    try:
        probe = subprocess.run(
            [sys.executable, "-c", _PROBE, BACKEND_MODULES[name]],
            capture_output=True,
            text=True,
            timeout=PROBE_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        return f"no context after {PROBE_TIMEOUT_S} s"
    if probe.returncode == 0:
        return None
    if probe.stdout.strip():
        return _one_line(probe.stdout)
    lines = probe.stderr.strip().splitlines()
    return f"the probe failed with exit status {probe.returncode}" + (
        f" ({_one_line(lines[-1])})" if lines else ""
    )


def _gl_context(backend: str, width: int, height: int):
    """A current OpenGL context of ``backend`` (free it with ``.free()``)."""
    try:
        context = importlib.import_module(BACKEND_MODULES[backend]).GLContext(width, height)
        context.make_current()
    except Exception as exc:
        raise RenderError(
            f"cannot create an OpenGL context with {backend}: {_one_line(exc)}"
        ) from None
    return context


# --- drawing -----------------------------------------------------------------------------


@dataclass(frozen=True)
class _PreparedScene:
    """A scene ready to film: the model, the camera's id and the geoms the ghost copies."""

    model: mujoco.MjModel
    camera: int
    ghosts: np.ndarray


def _prepare_model(options: RenderOptions) -> _PreparedScene:
    """The scene with an off-screen buffer of at least the frame size, and the id of the
    camera ``options`` names. The shadow map is capped at the power of two that covers the
    frame: a bigger one costs much (on software GL) and shows no more."""
    model = load_model(options.scene)
    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, options.camera)
    if camera < 0:
        names = [model.camera(i).name or f"#{i}" for i in range(model.ncam)]
        raise ConfigError(
            f"video camera: {scene_path(options.scene)} has no camera named "
            f"{options.camera!r} (its cameras: {', '.join(names) or 'none'})"
        )
    glob, quality = model.vis.global_, model.vis.quality
    glob.offwidth = max(glob.offwidth, options.width)
    glob.offheight = max(glob.offheight, options.height)
    cover = 1 << (max(options.width, options.height) - 1).bit_length()
    quality.shadowsize = min(quality.shadowsize, cover)
    return _PreparedScene(model, camera, _ghost_geoms(model))


def _ghost_geoms(model: mujoco.MjModel) -> np.ndarray:
    """The box body's visible primitive geoms but the pusher: the parts of the ghost."""
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BOX_BODY)
    pusher = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, PUSHER_GEOM)
    visible = mujoco.MjvOption().geomgroup
    ids = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == body
        and g != pusher
        and model.geom_type[g] in PRIMITIVES
        and 0 <= model.geom_group[g] < mujoco.mjNGROUP
        and visible[model.geom_group[g]]
    ]
    if not ids:
        raise ConfigError(
            f"video: the scene's body {BOX_BODY!r} has no visible primitive geom "
            "(box, sphere, capsule, ellipsoid, cylinder) to draw the estimate with"
        )
    return np.array(ids)


def _rows(replay: Replay):
    """(true hyperstate, belief mean, ellipse semi-axes, ellipse angle, label) of every
    frame, ready for ``_FrameRenderer.draw``."""
    n = len(replay.true_hyperstate)
    labels = [f"step {k}/{n - 1}" for k in range(n)]
    ellipses = ellipse_axes(np.asarray(replay.belief_cov))
    return zip(replay.true_hyperstate, replay.belief_mean, *ellipses, labels, strict=True)


def ellipse_axes(covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The drawn position ellipses (semi-axes N x 2, angles N) of a series of belief
    covariances; NaN where a covariance's position block is not finite."""
    finite = np.isfinite(covs[:, :2, :2]).all(axis=(1, 2))
    semi_axes = np.full((len(covs), 2), np.nan)
    angle = np.full(len(covs), np.nan)
    semi_axes[finite], angle[finite] = position_ellipse_axes(covs[finite], CONFIDENCE)
    return semi_axes, angle


def _encode(renderer: _FrameRenderer, encoder: _Encoder, replay: Replay) -> None:
    """Draw every frame of ``replay`` and feed it to ``encoder`` as it is drawn."""
    try:
        renderer.make_current()
        for row in _rows(replay):
            encoder.write(renderer.draw(*row))
    except BaseException:
        encoder.abort()
        raise
    encoder.finish()


@dataclass(frozen=True)
class _Estimate:
    """Where the belief mean puts the box's drawn geoms, its centre and its contact point."""

    geom_pos: np.ndarray  # ghost geoms x 3
    geom_mat: np.ndarray  # ghost geoms x 9
    centre: np.ndarray
    contact: np.ndarray


class _FrameRenderer:
    """Draws frames of a replay into one reused pixel buffer (bottom-up rows, as OpenGL
    reads them); owns the OpenGL and MuJoCo render contexts until ``close()``."""

    def __init__(self, prepared: _PreparedScene, options: RenderOptions, backend: str) -> None:
        model = self.model = prepared.model
        self.data = mujoco.MjData(model)
        joint = mujoco.mjtObj.mjOBJ_JOINT
        self.qpos = [model.jnt_qposadr[mujoco.mj_name2id(model, joint, j)] for j in BOX_JOINTS]
        self.body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, BOX_BODY)
        self.site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, CONTACT_SITE)
        self.pusher = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, PUSHER_GEOM)
        self.option = mujoco.MjvOption()
        self.ghosts = prepared.ghosts
        self.pin_height = self._box_top() + PIN_RISE
        self.scene = mujoco.MjvScene(
            model, maxgeom=2 * model.ngeom + model.nsite + model.ntendon + EXTRA_GEOMS
        )
        # Floor reflections (the bundled floor reflects 10%, barely visible) re-draw the
        # whole scene: about 40% of a frame on software GL.
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.camera.fixedcamid = prepared.camera
        self.viewport = mujoco.MjrRect(0, 0, options.width, options.height)
        self.pixels = np.empty((options.height, options.width, 3), dtype=np.uint8)
        glob = model.vis.global_
        self.gl = _gl_context(backend, glob.offwidth, glob.offheight)
        try:
            self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        except Exception as exc:
            self.gl.free()
            raise RenderError(f"cannot start rendering with {backend}: {_one_line(exc)}") from None

    def make_current(self) -> None:
        """Make this renderer's contexts current on this thread (another renderer's may
        be, since each makes its own current when it starts)."""
        self.gl.make_current()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)

    def close(self) -> None:
        """Free the render contexts (the MuJoCo one first, in its current GL context)."""
        self.make_current()
        self.context.free()
        self.gl.free()

    def draw(
        self,
        true: np.ndarray,
        mean: np.ndarray,
        semi_axes: np.ndarray,
        angle: float,
        label: str = "",
    ) -> np.ndarray:
        """The frame of one row: the scene at ``true``, the belief drawn over it (its
        parts that are not finite are left out), ``label`` in the top left corner. Valid
        until the next call."""
        estimate = self._estimate(mean) if np.all(np.isfinite(mean)) else None
        self._pose(true)
        mujoco.mj_forward(self.model, self.data)
        mujoco.mjv_updateScene(
            self.model,
            self.data,
            self.option,
            None,
            self.camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self.scene,
        )
        self._draw_pin(self.data.site_xpos[self.site], TRUE_PIN_RGBA)
        if estimate is not None:
            self._draw_estimate(estimate)
            if np.all(np.isfinite(semi_axes)) and math.isfinite(angle):
                self._draw_ellipse(mean[PX], mean[PY], semi_axes, angle)
        mujoco.mjr_render(self.viewport, self.scene, self.context)
        if label:
            mujoco.mjr_overlay(
                mujoco.mjtFont.mjFONT_NORMAL,
                mujoco.mjtGridPos.mjGRID_TOPLEFT,
                self.viewport,
                label,
                "",
                self.context,
            )
        mujoco.mjr_readPixels(self.pixels, None, self.viewport, self.context)
        return self.pixels

    def _box_top(self) -> float:
        """The height of the ghost's highest point (the box only moves in the plane)."""
        mujoco.mj_kinematics(self.model, self.data)
        half_height = GHOST_SCALE * self.model.geom_aabb[self.ghosts, 5]
        return float(np.max(self.data.geom_xpos[self.ghosts, 2] + half_height))

    def _pose(self, xi: np.ndarray) -> None:
        """Set the box's joints to the pose of hyperstate ``xi`` and move the contact site
        and the pusher to its offset (in the body frame; their heights are kept)."""
        self.data.qpos[self.qpos] = xi[[PX, PY, TH]]
        self.model.site_pos[self.site, :2] = xi[[RBX, RBY]]
        if self.pusher >= 0:
            self.model.geom_pos[self.pusher, :2] = xi[[RBX, RBY]]

    def _estimate(self, mean: np.ndarray) -> _Estimate:
        """The world poses the belief mean gives the ghost's geoms, centre and contact."""
        self._pose(mean)
        mujoco.mj_kinematics(self.model, self.data)
        d = self.data
        return _Estimate(
            geom_pos=d.geom_xpos[self.ghosts].copy(),
            geom_mat=d.geom_xmat[self.ghosts].copy(),
            centre=d.xpos[self.body].copy(),
            contact=d.site_xpos[self.site].copy(),
        )

    def _draw_estimate(self, est: _Estimate) -> None:
        """The ghost, the estimated contact point with its pin, and the centre-contact line."""
        for g, pos, mat in zip(self.ghosts, est.geom_pos, est.geom_mat, strict=True):
            size = GHOST_SCALE * self.model.geom_size[g]
            self._add_geom(self.model.geom_type[g], size, pos, mat, GHOST_RGBA)
        halo = np.full(3, CONTACT_HALO_RADIUS)
        self._add_geom(mujoco.mjtGeom.mjGEOM_SPHERE, halo, est.contact, IDENTITY, ESTIMATE_RGBA)
        self._draw_line(est.centre, est.contact, ESTIMATE_RGBA)
        self._draw_pin(est.contact, ESTIMATE_RGBA)

    def _draw_pin(self, point: np.ndarray, rgba: np.ndarray) -> None:
        """A vertical line from ``point`` to above the box, with a ball on top."""
        head = np.array([point[0], point[1], self.pin_height])
        self._draw_line(point, head, rgba)
        size = np.full(3, PIN_HEAD_RADIUS)
        self._add_geom(mujoco.mjtGeom.mjGEOM_SPHERE, size, head, IDENTITY, rgba)

    def _draw_line(self, start: np.ndarray, end: np.ndarray, rgba: np.ndarray) -> None:
        line = self._add_geom(mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), start, IDENTITY, rgba)
        mujoco.mjv_connector(line, mujoco.mjtGeom.mjGEOM_LINE, LINE_WIDTH, start, end)

    def _draw_ellipse(self, x: float, y: float, semi_axes: np.ndarray, angle: float) -> None:
        c, s = math.cos(angle), math.sin(angle)
        mat = np.array([c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0])
        size = np.array([*semi_axes, ELLIPSE_HALF_THICKNESS])
        pos = np.array([x, y, ELLIPSE_HEIGHT])
        self._add_geom(mujoco.mjtGeom.mjGEOM_ELLIPSOID, size, pos, mat, ELLIPSE_RGBA)

    def _add_geom(
        self, kind: int, size: np.ndarray, pos: np.ndarray, mat: np.ndarray, rgba: np.ndarray
    ) -> mujoco.MjvGeom:
        """Append a decoration geom to the scene (``mat``: 9 numbers, row-major)."""
        scene = self.scene
        if scene.ngeom >= scene.maxgeom:
            raise RenderError(f"video: the scene is full ({scene.maxgeom} geoms)")
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, int(kind), size, pos, mat, rgba)
        scene.ngeom += 1
        return geom


# --- encoding -----------------------------------------------------------------------------


class _Encoder:
    """An ffmpeg process that encodes raw bottom-up RGB frames from its stdin to an h264
    (yuv420p) mp4 at ``path``; its messages are kept for the error of a failed encode."""

    def __init__(self, path: Path, options: RenderOptions) -> None:
        rate = Fraction(options.fps).limit_denominator(1001)
        command = [
            imageio_ffmpeg.get_ffmpeg_exe(),
            *("-hide_banner", "-nostats", "-loglevel", "error", "-y"),
            *("-f", "rawvideo", "-pix_fmt", "rgb24"),
            *("-video_size", f"{options.width}x{options.height}", "-framerate", str(rate)),
            *("-i", "pipe:0", "-vf", "vflip", "-an"),
            # veryfast: half the CPU of the default preset, and no bigger on these scenes
            *("-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p"),
            *("-movflags", "+faststart"),
            *("-f", "mp4", str(path)),
        ]
        self.log = tempfile.TemporaryFile()  # noqa: SIM115 (closed by finish or abort)
        self.process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self.log
        )

    def write(self, frame: np.ndarray) -> None:
        """Send one C-contiguous height x width x 3 uint8 frame (no copy is made)."""
        try:
            self.process.stdin.write(frame)
        except BrokenPipeError:
            self.process.wait()
            raise RenderError(f"ffmpeg stopped while encoding: {self._message()}") from None

    def finish(self) -> None:
        """Wait for the encode to end; RenderError if ffmpeg failed."""
        with contextlib.suppress(BrokenPipeError):
            self.process.stdin.close()
        status = self.process.wait()
        message = self._message()
        if status != 0:
            raise RenderError(f"ffmpeg failed (exit status {status}): {message}")

    def abort(self) -> None:
        """Stop ffmpeg without waiting for a finished file."""
        self.process.kill()
        self.process.wait()
        with contextlib.suppress(BrokenPipeError):
            self.process.stdin.close()
        self.log.close()

    def _message(self) -> str:
        self.log.seek(0)
        text = self.log.read().decode(errors="replace").strip()
        self.log.close()
        return _one_line(text.splitlines()[-1]) if text else "no message"


def _one_line(text: object) -> str:
    return " ".join(str(text).split())
