"""The off-screen OpenGL backend and its contexts.

The backend is chosen once per process (``gl_backend``): MUJOCO_GL alone when it is set,
else EGL, else OSMesa with a one-line notice on stderr. Each candidate is first tried in a
short subprocess, because PyOpenGL fixes its platform at its first import (a failed EGL
attempt here would rule out OSMesa for good) and a broken driver may crash rather than raise.
"""

from __future__ import annotations

import ctypes.util
import functools
import importlib
import os
import platform
import subprocess
import sys
from typing import Protocol

from dualctrl_sim.render.base import RenderError, one_line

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


class GLContext(Protocol):
    """What is used of a backend's OpenGL context (``mujoco.egl.GLContext`` and its kin)."""

    def make_current(self) -> None: ...

    def free(self) -> None: ...


@functools.cache
def gl_backend() -> str:
    """The off-screen OpenGL backend of this process, as a MUJOCO_GL name: the one MUJOCO_GL
    names, else the first of EGL and OSMesa that works (on Linux). RenderError if none does;
    a one-line notice on stderr when a fallback is used."""
    failures: list[tuple[str, str]] = []
    for name in backend_candidates(os.environ.get("MUJOCO_GL", "")):
        reason = probe_backend(name)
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


def backend_candidates(requested: str) -> tuple[str, ...]:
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


def probe_backend(name: str) -> str | None:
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
        return one_line(probe.stdout)
    lines = probe.stderr.strip().splitlines()
    return f"the probe failed with exit status {probe.returncode}" + (
        f" ({one_line(lines[-1])})" if lines else ""
    )


def gl_context(backend: str, width: int, height: int) -> GLContext:
    """A current OpenGL context of ``backend`` (free it with ``.free()``)."""
    try:
        context = importlib.import_module(BACKEND_MODULES[backend]).GLContext(width, height)
        context.make_current()
    except Exception as exc:
        raise RenderError(
            f"cannot create an OpenGL context with {backend}: {one_line(exc)}"
        ) from None
    return context
