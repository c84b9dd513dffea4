"""Drawing the frames of a video: the scene prepared for filming, and a frame renderer.

A video is a kinematic replay: each frame poses the scene's box at a row of the true
hyperstate (joints from the pose, contact site and pusher moved to the true offset) and
draws the belief over it, so the estimate is seen to lag or track the truth: a translucent
ghost of the box at the belief mean's pose (2% larger, so the two never z-fight when they
coincide), the estimated contact point (a translucent yellow halo), a line from the
estimated centre to it, and the belief's 95% position ellipse flat on the floor. A contact
point can lie inside the box, so a pin rises from each one, true (blue) and estimated
(yellow), to above the box. Text is drawn over the picture with MuJoCo's own overlay
(``mjr_overlay``): the header of ``overlay.FrameText`` (planner, step, rewards) in the top
left corner and its parameter table (belief against truth) in the bottom left one, in a
font sized to the frame (``font_scale``). Floor reflections are off: barely visible in the
bundled scene, they cost 40% of a frame on software GL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from dualctrl_sim.geometry import position_ellipse_axes
from dualctrl_sim.model import PX, PY, RBX, RBY, TH
from dualctrl_sim.render.base import RenderError, RenderOptions, one_line
from dualctrl_sim.render.gl import gl_context
from dualctrl_sim.render.overlay import FrameText, Lines
from dualctrl_sim.scenario import ConfigError
from dualctrl_sim.scene import (
    BOX_BODY,
    BOX_JOINTS,
    CONTACT_SITE,
    PUSHER_GEOM,
    load_model,
    scene_path,
)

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
# The overlay's font grows with the frame: mjFONTSCALE_100 (18-pixel letters, 23-pixel
# lines) at 480 rows, where the header and the table cover under half the height (at 240
# rows they touch: 100 is the smallest, mjFONTSCALE_50 draws the same letters).
FONT_SCALES = (100, 150, 200, 250, 300)  # mjtFontScale's values
FONT_SCALE_ROWS = 480  # frame height of mjFONTSCALE_100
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


@dataclass(frozen=True)
class PreparedScene:
    """A scene ready to film: the model, the camera's id and the geoms the ghost copies."""

    model: mujoco.MjModel
    camera: int
    ghosts: np.ndarray


def prepare_scene(options: RenderOptions) -> PreparedScene:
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
    return PreparedScene(model, camera, _ghost_geoms(model))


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


def font_scale(height: int) -> int:
    """The font scale (an mjtFontScale value) of a frame ``height`` pixels high."""
    return min(FONT_SCALES, key=lambda scale: abs(scale - 100 * height / FONT_SCALE_ROWS))


def ellipse_axes(covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The drawn position ellipses (semi-axes N x 2, angles N) of a series of belief
    covariances; NaN where a covariance's position block is not finite."""
    finite = np.isfinite(covs[:, :2, :2]).all(axis=(1, 2))
    semi_axes = np.full((len(covs), 2), np.nan)
    angle = np.full(len(covs), np.nan)
    semi_axes[finite], angle[finite] = position_ellipse_axes(covs[finite], CONFIDENCE)
    return semi_axes, angle


@dataclass(frozen=True)
class _Estimate:
    """Where the belief mean puts the box's drawn geoms, its centre and its contact point."""

    geom_pos: np.ndarray  # ghost geoms x 3
    geom_mat: np.ndarray  # ghost geoms x 9
    centre: np.ndarray
    contact: np.ndarray


class FrameRenderer:
    """Draws frames of a replay into one reused pixel buffer (bottom-up rows, as OpenGL
    reads them); owns the OpenGL and MuJoCo render contexts until ``close()``."""

    def __init__(self, prepared: PreparedScene, options: RenderOptions, backend: str) -> None:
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
        self.gl = gl_context(backend, glob.offwidth, glob.offheight)
        try:
            self.context = mujoco.MjrContext(model, font_scale(options.height))
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        except Exception as exc:
            self.gl.free()
            raise RenderError(f"cannot start rendering with {backend}: {one_line(exc)}") from None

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
        text: FrameText | str = "",
    ) -> np.ndarray:
        """The frame of one row: the scene at ``true``, the belief drawn over it (its
        parts that are not finite are left out), then ``text``: a ``FrameText``, or one
        line for the top left corner. Valid until the next call."""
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
        if isinstance(text, str):
            text = FrameText(header=((text, ""),) if text else (), table=())
        self._write(mujoco.mjtGridPos.mjGRID_TOPLEFT, text.header)
        self._write(mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, text.table)
        mujoco.mjr_readPixels(self.pixels, None, self.viewport, self.context)
        return self.pixels

    def _write(self, corner: int, lines: Lines) -> None:
        """Draw ``lines`` in a corner of the frame: titles in a grey column and values in a
        white one beside it; with no values (a one-line label) mjr_overlay draws the
        titles alone, in white."""
        if lines:
            titles, values = ("\n".join(column) for column in zip(*lines, strict=True))
            font = mujoco.mjtFont.mjFONT_NORMAL
            mujoco.mjr_overlay(font, corner, self.viewport, titles, values, self.context)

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
