"""The MJCF scene of the box push: where the bundled one lives, and loading a scene with one
clear error when its path or content is bad."""

from __future__ import annotations

import atexit
import contextlib
import functools
from importlib import resources
from pathlib import Path

import mujoco

from dualctrl_sim.scenario import ConfigError

# The top-level assets/ folder, as pyproject.toml ships it (package data of a subpackage).
ASSETS_PACKAGE = "dualctrl_sim.assets"
BUNDLED_SCENE_FILE = "scene.xml"

# Holds what ``as_file`` gives for the assets folder until the process ends: the folder
# itself wherever the package can run (numba's cache needs its sources on disk), else (an
# archive, Python 3.12+) an extracted copy, kept because a spec reads its meshes when compiled.
_EXTRACTED = contextlib.ExitStack()
atexit.register(_EXTRACTED.close)

# Names the code relies on (assets/box_push.xml documents each).
BOX_BODY = "box"
BOX_JOINTS = ("box_x", "box_y", "box_yaw")
CONTACT_SITE = "contact"
PUSHER_GEOM = "pusher"
WORLD_SITE = "world_frame"
ACTUATORS = ("force_x", "force_y", "torque")
SENSORS = (
    "contact_pos",
    "contact_vel",
    "contact_acc",
    "angle",
    "angular_velocity",
    "angular_acc",
    "com_pos",
    "com_vel",
    "com_acc",
)


@functools.cache
def bundled_scene() -> Path:
    """The bundled scene file, found through ``importlib.resources``: the installed copy's
    own, or the source tree's ``assets/scene.xml`` in an editable install. The whole folder
    is made a path, not the scene file alone, because MJCF includes and meshes resolve
    relative to the scene file. ConfigError when the subpackage cannot be found."""
    try:
        folder = resources.files(ASSETS_PACKAGE)
    except ModuleNotFoundError:
        raise ConfigError(
            f"the bundled scene is not installed (no package {ASSETS_PACKAGE}: install "
            "dualctrl, from a source checkout with `pip install -e .`, or set mujoco_scene)"
        ) from None
    return _EXTRACTED.enter_context(resources.as_file(folder)) / BUNDLED_SCENE_FILE


def scene_path(setting: str) -> Path:
    """The scene file a ``mujoco_scene`` setting names ("" is the bundled scene)."""
    path = Path(setting) if setting else bundled_scene()
    if not path.is_file():
        if not setting:
            raise ConfigError(
                f"the bundled scene {path} is missing (reinstall dualctrl, or set mujoco_scene)"
            )
        raise ConfigError(f"mujoco_scene: no such file: {path}")
    return path


def load_spec(setting: str) -> mujoco.MjSpec:
    """The parsed scene as an editable ``MjSpec``; ConfigError on unreadable MJCF."""
    path = scene_path(setting)
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:
        raise ConfigError(f"mujoco_scene {path}: invalid MJCF: {_one_line(exc)}") from None
    return spec


def compile_spec(spec: mujoco.MjSpec, origin: str) -> mujoco.MjModel:
    """Compile ``spec`` and check it has every element the box push needs."""
    try:
        model = spec.compile()
    except ValueError as exc:
        raise ConfigError(f"{origin}: invalid MJCF: {_one_line(exc)}") from None
    required = [
        (mujoco.mjtObj.mjOBJ_BODY, (BOX_BODY,)),
        (mujoco.mjtObj.mjOBJ_JOINT, BOX_JOINTS),
        (mujoco.mjtObj.mjOBJ_SITE, (CONTACT_SITE, WORLD_SITE)),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, ACTUATORS),
        (mujoco.mjtObj.mjOBJ_SENSOR, SENSORS),
    ]
    for kind, names in required:
        for name in names:
            if mujoco.mj_name2id(model, kind, name) < 0:
                label = kind.name.removeprefix("mjOBJ_").lower()
                raise ConfigError(f"{origin}: the scene has no {label} named {name!r}")
    return model


def load_model(setting: str = "") -> mujoco.MjModel:
    """The compiled scene a ``mujoco_scene`` setting names."""
    return compile_spec(load_spec(setting), str(scene_path(setting)))


def check_scene(setting: str) -> None:
    """Load the scene a ``mujoco_scene`` setting names, if it names one, whatever the truth
    (a video draws in it too): a broken scene is one ConfigError before any work."""
    if setting:
        load_model(setting)


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())
