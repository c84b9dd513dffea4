"""The distribution: a non-editable install carries every module, the MJCF (package data of
``dualctrl_sim.assets``) and the licence, and runs a MuJoCo episode with a video from outside
the source tree, importing nothing from it."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dualctrl_sim", "planners")
# What a checkout has but its sources are not: git, environments, build outputs, caches, runs.
NOT_SOURCES = shutil.ignore_patterns(
    ".git", ".venv", "build", "*.egg-info", "__pycache__", ".*_cache", "runs"
)

# Runs a console script, then prints where every module of the project it loaded came from,
# and the bundled scene it used.
RUN_SCRIPT = """
import runpy, sys
sys.argv = sys.argv[1:]
try:
    runpy.run_path(sys.argv[0], run_name="__main__")
finally:
    for name, module in sorted(sys.modules.items()):
        if name.partition(".")[0] in {packages!r}:
            print("module", name, getattr(module, "__file__", None))
    print("scene", sys.modules["dualctrl_sim.scene"].bundled_scene())
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(the folder, the environment) of a non-editable install, ``pip install --target``, of
    a copy of the source tree: a copy, so that setuptools' build folder stays out of the
    checkout and a stale one there cannot slip into the wheel. The environment puts the
    install first on the path, ahead of the editable install of this checkout."""
    base = tmp_path_factory.mktemp("install")
    source, target = base / "source", base / "site"
    shutil.copytree(ROOT, source, ignore=NOT_SOURCES)
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
         "--no-deps", "--no-build-isolation", "--no-index", "--target", target, source],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert pip.returncode == 0, pip.stderr
    return target, os.environ | {"PYTHONPATH": str(target)}


def in_install(target, path):
    return Path(path).resolve().is_relative_to(target.resolve())


def test_install_carries_every_module_the_mjcf_and_the_licence(installed, tmp_path):
    target, env = installed
    sources = {
        path.relative_to(ROOT)
        for package in PACKAGES
        for path in (ROOT / package).rglob("*")
        if path.is_file() and "__pycache__" not in path.parts
    }
    sources |= {Path("dualctrl_sim", "assets", p.name) for p in (ROOT / "assets").glob("*.xml")}
    missing = sorted(str(p) for p in sources if not (target / p).is_file())
    assert not missing, f"not in the wheel (a package missing from pyproject.toml?): {missing}"
    (licence,) = target.glob("dualctrl-*.dist-info/licenses/LICENSE")
    assert licence.read_text() == (ROOT / "LICENSE").read_text()

    where = "import dualctrl_sim, planners, dualctrl_sim.scene as s; s.load_model()\n"
    where += "print(dualctrl_sim.__file__, planners.__file__, s.bundled_scene(), sep='\\n')"
    p = subprocess.run(
        [sys.executable, "-c", where], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert p.returncode == 0, p.stderr
    package, planners, scene = p.stdout.split()
    assert all(in_install(target, path) for path in (package, planners, scene)), p.stdout
    assert Path(scene).resolve() == (target / "dualctrl_sim" / "assets" / "scene.xml").resolve()


@pytest.mark.slow  # about 35 s: the installed copy compiles its numba kernels afresh
def test_installed_console_script_runs_a_mujoco_episode_with_a_video(installed, tmp_path):
    target, env = installed
    out = tmp_path / "run"
    script = RUN_SCRIPT.format(packages=PACKAGES)
    p = subprocess.run(
        [sys.executable, "-c", script, target / "bin" / "dualctrl", "run", "--truth", "mujoco",
         "--steps", "3", "--out", out, "--video", out / "episode.mp4", "--quiet"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    modules = [line.split()[1:] for line in lines if line.startswith("module ")]
    assert {"dualctrl_sim.truth.mujoco", "dualctrl_sim.render"} <= {name for name, _ in modules}
    outside = [name for name, path in modules if not in_install(target, path)]
    assert not outside, f"imported from outside the install: {outside}"
    assert in_install(target, lines[-1].removeprefix("scene "))
    assert (out / "summary.json").is_file()
    assert iio.imread(out / "episode.mp4", plugin="FFMPEG").shape == (4, 480, 640, 3)


@pytest.mark.slow  # a cold compile of the MCTS decision in the installed copy, about a minute
def test_an_install_caches_its_kernels_outside_its_own_folder(installed, tmp_path):
    """The compile cache of a non-editable install lives in the user's cache folder
    (``DUALCTRL_CACHE_DIR`` here), never in the install, so a read-only install directory
    caches too: a second process compiles nothing, the tree search included."""
    target, env = installed
    env = env | {"DUALCTRL_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("NUMBA_CACHE_DIR", None)
    child = (
        "import json; from dualctrl_sim.bench_compile import first_uses; "
        "print(json.dumps(first_uses(['mcts'])))"
    )
    uses = []
    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", child], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=900)  # fmt: skip
        assert p.returncode == 0, p.stderr
        uses.append(json.loads(p.stdout.splitlines()[-1])["mcts"])
    assert uses[0]["compiled"] > 0 and uses[1]["compiled"] == 0
    assert uses[1]["result"] == uses[0]["result"]
    written = [p for p in target.rglob("*") if p.suffix in (".nbi", ".nbc")]
    assert not written, f"the install was written to: {written[:3]}"
    assert list((tmp_path / "cache").glob("numba-*/specialised/*.py"))
