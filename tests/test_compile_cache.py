"""Where numba caches the kernels (dualctrl_sim.compile_cache), and that every planner and
estimator computes from the cache what it computes freshly compiled."""

import os
import subprocess
import sys
import time

import pytest

from dualctrl_sim.bench_compile import PLANNERS, child_first_uses, warm
from dualctrl_sim.compile_cache import KEEP, _prune, source_hash

WHERE = "import dualctrl_sim; from numba.core import config; print(config.CACHE_DIR)"


def _cache_dir(env: dict) -> str:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"} | env
    done = subprocess.run([sys.executable, "-c", WHERE], capture_output=True, text=True,
                          env=env, check=True)  # fmt: skip
    return done.stdout.strip()


def test_the_cache_is_a_folder_of_this_source(tmp_path):
    assert _cache_dir({"DUALCTRL_CACHE_DIR": str(tmp_path)}) == str(
        tmp_path / f"numba-{source_hash()}"
    )
    assert (tmp_path / f"numba-{source_hash()}").is_dir()


def test_an_unwritable_cache_root_falls_back_to_the_temporary_directory():
    where = _cache_dir({"DUALCTRL_CACHE_DIR": "/proc/dualctrl-cache"})
    assert where.endswith(f"dualctrl-cache/numba-{source_hash()}")
    assert not where.startswith("/proc")


def test_a_numba_cache_dir_of_ones_own_is_used_as_it_is(tmp_path):
    assert _cache_dir({"NUMBA_CACHE_DIR": str(tmp_path)}) == str(tmp_path)


def test_only_the_newest_folders_are_kept(tmp_path):
    folders = [tmp_path / f"numba-{i}" for i in range(KEEP + 2)]
    for i, folder in enumerate(folders):
        folder.mkdir()
        os.utime(folder, (time.time() - 100 + i, time.time() - 100 + i))
    _prune(tmp_path, folders[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [folders[0].name] + [f.name for f in folders[-KEEP:]]
    )


@pytest.mark.slow
def test_every_planner_and_estimator_computes_alike_from_the_cache(tmp_path):
    env = {"NUMBA_CACHE_DIR": str(tmp_path)}
    warm(2, env=env)  # compiled in two phases of two processes
    names = (*PLANNERS, "ukf", "iukf", "ekf", "pf", "belief-mdp")
    warm_uses = child_first_uses(names, env)
    fresh = child_first_uses(names, {"NUMBA_CACHE_DIR": str(tmp_path / "fresh")})
    assert fresh["mpc"]["compiled"] > 0 and fresh["mcts"]["compiled"] > 0
    for name in names:
        assert warm_uses[name]["compiled"] == 0, name
        assert warm_uses[name]["result"] == fresh[name]["result"], name
