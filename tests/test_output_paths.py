"""Every option that writes is checked before any work: an output that cannot be written,
or an empty path, is one line on stderr and exit code 2, with nothing computed or written.

The unwritable place is under ``/proc``, which refuses new files even to root (whose
permission bits say yes to everything): the check must probe, not read the bits. The
commands run in-process (``main``), as they fail before any kernel is needed."""

import os
import time
from pathlib import Path

import pytest

from dualctrl_sim.cli import main
from dualctrl_sim.experiments.spec import load_spec
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.tasks import run_task
from dualctrl_sim.paths import PROBE_PREFIX, check_output_file, unwritable_ancestor
from dualctrl_sim.scenario import ConfigError

CONFIGS = Path(__file__).parents[1] / "configs"
UNWRITABLE = "/proc/dualctrl-no-such/out"
SMOKE = CONFIGS / "smoke.toml"
STRESS = CONFIGS / "stress_quick.toml"
TUNE = CONFIGS / "tune_quick.toml"
ESTIMATORS = CONFIGS / "estimators_quick.toml"


def _dualctrl(*args, capsys) -> tuple[int, str]:
    """Run ``dualctrl ARGS`` in-process: its exit code and its stderr."""
    capsys.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


def _store(tmp_path: Path) -> Path:
    """A results store with one short episode in it, made in-process."""
    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(
        '[sweep]\nname = "tiny"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\n[scenario]\nsteps = 3\n'
    )
    spec = load_spec(spec_path)
    db = tmp_path / "tiny.sqlite"
    with ResultsStore(db) as store:
        store.register(spec)
        for task in spec.tasks():
            store.add_episode(run_task(task))
    return db


def _commands(tmp_path: Path, bad: str) -> dict[str, list]:
    """Every writing command and option, with ``bad`` (plus the suffix the option needs,
    unless ``bad`` is empty) as that output, and every other argument good."""
    ok = tmp_path / "ok"

    def out(suffix: str = "") -> str:
        return bad + suffix if bad else ""

    return {
        "run --out": ["run", "--steps", "2", "--out", out()],
        "run --rrd": ["run", "--steps", "2", "--out", ok / "a", "--rrd", out(".rrd")],
        "run --video": ["run", "--steps", "2", "--out", ok / "b", "--video", out(".mp4")],
        "render --out": ["render", tmp_path / "episode", "--out", out(".mp4")],
        "model-error --json": ["model-error", "--samples", "1", "--json", out()],
        "bench --json": ["bench", "--quick", "--json", out()],
        "sweep --db": ["sweep", SMOKE, "--db", out()],
        "stress --db": ["stress", STRESS, "--db", out()],
        "tune --db": ["tune", TUNE, "--db", out(), "--out", ok / "tuned.toml"],
        "tune --out": ["tune", TUNE, "--db", ok / "t.sqlite", "--out", out(".toml")],
        "estimators --out": ["estimators", ESTIMATORS, "--out", out()],
        "report --out": ["report", "--db", tmp_path / "tiny.sqlite", "--out", out()],
        "report --db": ["report", "--db", out(), "--out", ok / "report"],
    }


@pytest.fixture(scope="module")
def prepared(tmp_path_factory) -> Path:
    """A folder with a saved episode (for render) and a store (for report)."""
    tmp_path = tmp_path_factory.mktemp("outputs")
    assert main(["run", "--steps", "2", "--out", str(tmp_path / "episode"), "--quiet"]) == 0
    _store(tmp_path)
    return tmp_path


WRITING = [c for c in _commands(Path("."), UNWRITABLE) if c != "report --db"]


@pytest.mark.parametrize("command", WRITING)
def test_an_unwritable_output_fails_before_any_work(prepared, command, capsys):
    args = _commands(prepared, UNWRITABLE)[command]
    before = sorted(p.name for p in prepared.rglob("*"))
    start = time.perf_counter()
    code, err = _dualctrl(*args, capsys=capsys)
    elapsed = time.perf_counter() - start
    assert code == 2, (command, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "cannot write to /proc/dualctrl-no-such" in lines[0], err
    assert "partial" not in lines[0]  # no internal staging path in the message
    assert sorted(p.name for p in prepared.rglob("*")) == before  # nothing written
    assert elapsed < 30, f"{command} worked {elapsed:.0f} s before failing"


@pytest.mark.parametrize("command", list(_commands(Path("."), "")))
def test_an_empty_output_path_is_refused(prepared, command, capsys, monkeypatch):
    monkeypatch.chdir(prepared)
    code, err = _dualctrl(*_commands(prepared, "")[command], capsys=capsys)
    assert code == 2, (command, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "expected a path, got an empty string" in lines[0], err
    assert not (prepared / "summary.json").exists() and not (prepared / "arrays.npz").exists()


def test_the_probe_leaves_nothing_and_tells_a_file_from_a_folder(tmp_path):
    assert unwritable_ancestor(tmp_path / "new" / "deeper") is None
    assert not any(p.name.startswith(PROBE_PREFIX) for p in tmp_path.iterdir())
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert unwritable_ancestor(blocker / "below") == blocker
    assert unwritable_ancestor(Path(UNWRITABLE)) == Path("/proc")
    with pytest.raises(ConfigError, match="is a folder"):
        check_output_file(tmp_path, "--json")
    with pytest.raises(ConfigError, match=r"expected a path ending in \.mp4"):
        check_output_file(tmp_path / "x.avi", "--video", ".mp4")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_a_read_only_folder_is_refused(tmp_path):
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        assert unwritable_ancestor(folder / "x") == folder
    finally:
        folder.chmod(0o700)
