"""The report opens a results store read-only and leaves nothing beside it (no ``-wal`` or
``-shm`` files), after a good report and after a failed one, for a store its writer closed
and for one left in WAL mode by an older writer."""

import shutil
import sqlite3

import pytest

from dualctrl_sim.experiments.report import write_report
from dualctrl_sim.experiments.spec import load_spec
from dualctrl_sim.experiments.store import ResultsStore
from dualctrl_sim.experiments.sweep import run_sweep
from dualctrl_sim.scenario import ConfigError

SPEC = '[sweep]\nname = "tiny"\nseed = 1\ntrials = 2\nplanners = ["mpc"]\n[scenario]\nsteps = 3\n'


def _beside(db):
    return sorted(p.name for p in db.parent.iterdir() if p.name.startswith(db.name))


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A store a sweep wrote and closed."""
    folder = tmp_path_factory.mktemp("written")
    spec = folder / "tiny.toml"
    spec.write_text(SPEC)
    db = folder / "results.sqlite"
    with ResultsStore(db) as opened:
        run_sweep(load_spec(spec), opened, workers=1, progress=False)
    return db


@pytest.fixture
def store(written, tmp_path):
    """A copy of that store, alone in a folder of its own."""
    db = tmp_path / "store" / "results.sqlite"
    db.parent.mkdir()
    shutil.copy(written, db)
    return db


def test_a_report_leaves_nothing_beside_the_store(store, tmp_path):
    content = store.read_bytes()
    assert _beside(store) == ["results.sqlite"]
    write_report(store, tmp_path / "report")
    assert _beside(store) == ["results.sqlite"] and store.read_bytes() == content


def test_a_store_left_in_wal_mode_is_read_without_leftovers(store, tmp_path):
    db = sqlite3.connect(store)
    assert db.execute("PRAGMA journal_mode=WAL").fetchone()[0] == "wal"
    db.close()
    content = store.read_bytes()
    write_report(store, tmp_path / "report")
    assert _beside(store) == ["results.sqlite"] and store.read_bytes() == content


def test_a_failed_report_leaves_nothing_beside_the_store(tmp_path):
    db = tmp_path / "empty.sqlite"
    ResultsStore(db).close()  # a store without episodes
    content = db.read_bytes()
    with pytest.raises(ConfigError, match="no episodes stored yet"):
        write_report(db, tmp_path / "report")
    assert _beside(db) == ["empty.sqlite"] and db.read_bytes() == content
