"""The results store: one SQLite file (stdlib) holding the sweeps' specs, their conditions
and one row per finished episode, each committed as it arrives.

An episode's identity is (spec hash, planner, condition, trial) and is the table's primary
key, so a resumed or concurrent sweep can never store an episode twice. Per-step arrays are
kept as raw little-endian blobs (``rewards`` float64, ``param_abs_error`` float32 of shape
(steps + 1, 5), ``decision_ms`` float32): compact, and read back with one ``frombuffer``.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from collections.abc import Iterable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from dualctrl_sim.experiments.spec import SweepSpec
from dualctrl_sim.model import N_PARAM
from dualctrl_sim.scenario import ConfigError

SCHEMA_VERSION = 3

SCHEMA = """
CREATE TABLE IF NOT EXISTS specs (
    spec_hash TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    kind TEXT NOT NULL DEFAULT 'sweep', -- sweep | stress | tuning: how the report shows it
    description TEXT NOT NULL,
    paper_figure TEXT NOT NULL,
    time_domain TEXT NOT NULL,
    seed INTEGER NOT NULL,
    trials INTEGER NOT NULL,
    planners TEXT NOT NULL,            -- JSON list
    source TEXT NOT NULL,              -- the spec file's text
    registered_at TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS conditions (
    spec_hash TEXT NOT NULL REFERENCES specs(spec_hash),
    name TEXT NOT NULL,
    position INTEGER NOT NULL,
    overrides TEXT NOT NULL,           -- JSON: the fields the condition sets
    scenario TEXT NOT NULL,            -- JSON: the condition's whole scenario
    PRIMARY KEY (spec_hash, name)
);
CREATE TABLE IF NOT EXISTS variants (
    spec_hash TEXT NOT NULL REFERENCES specs(spec_hash),
    name TEXT NOT NULL,
    planner TEXT NOT NULL,             -- the planner the variant runs
    overrides TEXT NOT NULL,           -- JSON: the scenario fields it sets
    PRIMARY KEY (spec_hash, name)
);
CREATE TABLE IF NOT EXISTS episodes (
    spec_hash TEXT NOT NULL,
    planner TEXT NOT NULL,
    condition TEXT NOT NULL,
    trial INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    status TEXT NOT NULL,              -- ok | unstable (MuJoCo blew up) | runaway
    error TEXT NOT NULL,
    steps INTEGER NOT NULL,
    total_reward REAL,
    rewards BLOB,
    param_abs_error BLOB,
    param_abs_error_mean REAL,
    decision_ms BLOB,
    decision_ms_median REAL,
    decision_ms_mean REAL,
    decision_ms_p95 REAL,
    decision_ms_max REAL,
    ukf_diverged INTEGER,
    ukf_param_diverged INTEGER,
    out_of_bound_fraction REAL,
    success INTEGER,                   -- goal region reached and held to the end
    final_position_error REAL,
    planner_fallbacks INTEGER,
    ukf_repairs INTEGER,
    wall_s REAL NOT NULL,
    versions TEXT NOT NULL,            -- JSON: package versions of the run
    finished_at TEXT NOT NULL,
    PRIMARY KEY (spec_hash, planner, condition, trial)
);
"""

# What each older schema lacks, added in place when a store of it is opened for writing
# (read-only, the missing columns read as their defaults).
MIGRATIONS = {
    1: (
        "ALTER TABLE specs ADD COLUMN kind TEXT NOT NULL DEFAULT 'sweep'",
        "ALTER TABLE episodes ADD COLUMN success INTEGER",
    ),
    2: (
        "CREATE TABLE variants (spec_hash TEXT NOT NULL REFERENCES specs(spec_hash), "
        "name TEXT NOT NULL, planner TEXT NOT NULL, overrides TEXT NOT NULL, "
        "PRIMARY KEY (spec_hash, name))",
    ),
}
SPEC_DEFAULTS = {"kind": "sweep"}
EPISODE_DEFAULTS = {"success": None}

ARRAY_TYPES = {"rewards": "<f8", "param_abs_error": "<f4", "decision_ms": "<f4"}


def encode_array(name: str, values: np.ndarray) -> bytes:
    """A per-step array as the blob its column holds (a value beyond float32's range as
    infinity, which is what it is at that precision)."""
    with np.errstate(over="ignore"):
        return np.ascontiguousarray(values, dtype=ARRAY_TYPES[name]).tobytes()


def decode_array(name: str, blob: bytes | None) -> np.ndarray:
    """The array a blob column holds (``param_abs_error`` as rows of the 5 parameters)."""
    if blob is None:
        return np.empty(0)
    values = np.frombuffer(blob, dtype=ARRAY_TYPES[name])
    return values.reshape(-1, N_PARAM) if name == "param_abs_error" else values


def _read_only_uri(path: Path) -> str:
    """The URI that opens ``path`` read-only. A store a writer left in WAL mode (an older
    one, or one whose writer was killed) needs ``-wal`` and ``-shm`` files to be read, which
    a read-only connection would create and leave behind: where no ``-wal`` file exists no
    writer has it open, and it is opened as immutable instead, which needs neither."""
    uri = f"{path.absolute().as_uri()}?mode=ro"
    try:
        with path.open("rb") as fh:
            header = fh.read(20)
    except OSError:  # unreadable: SQLite's own open says so, as a usable-store error
        return uri
    wal_mode = len(header) == 20 and header[18] == 2  # the file format's read version
    if wal_mode and not Path(f"{path}-wal").exists():
        uri += "&immutable=1"
    return uri


class ResultsStore:
    """An open results store; creates the file and its tables on first use."""

    def __init__(self, path: str | Path, create: bool = True) -> None:
        """Open the store at ``path``; ``create=False`` opens an existing one read-only (a
        report never writes to it, and a file that is not a store is left as it was)."""
        self.path = Path(path)
        self._writable = create
        if not create and not self.path.is_file():
            raise ConfigError(f"results store not found: {self.path}")
        if create:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ConfigError(f"cannot create {self.path}: {exc.strerror}") from None
        try:
            if create:
                self._db = sqlite3.connect(self.path, timeout=60)
            else:
                self._db = sqlite3.connect(_read_only_uri(self.path), uri=True)
            self._check_schema(create)
            self._columns = {
                table: {row[1] for row in self._db.execute(f"PRAGMA table_info({table})")}
                for table in ("specs", "episodes", "variants")
            }
        except sqlite3.DatabaseError as exc:
            raise ConfigError(f"{self.path}: not a usable results store ({exc})") from None

    def _check_schema(self, create: bool) -> None:
        """Refuse another schema or another program's database; make the tables of a new
        store."""
        version = self._db.execute("PRAGMA user_version").fetchone()[0]
        if version not in (0, *MIGRATIONS, SCHEMA_VERSION):
            raise ConfigError(
                f"{self.path}: results store of schema {version}, this dualctrl reads "
                f"{SCHEMA_VERSION} and older"
            )
        if version in MIGRATIONS and create:
            with self._db:
                for old in range(version, SCHEMA_VERSION):
                    for statement in MIGRATIONS[old]:
                        self._db.execute(statement)
                self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
        if version == 0:
            tables = self._db.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()[0]
            if tables or not create:
                raise ConfigError(f"{self.path}: not a dualctrl results store")
            self._db.executescript(SCHEMA)
            self._db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            self._db.commit()
        if create:
            self._db.execute("PRAGMA journal_mode=WAL")  # readers never block the writer
            self._db.execute("PRAGMA synchronous=NORMAL")  # durable against a killed process

    def close(self) -> None:
        """Close the file (every episode is already committed). A writer leaves the store in
        rollback-journal mode, so that a reader opening it read-only later makes no ``-wal``
        and ``-shm`` files beside it (a reader cannot remove them)."""
        if self._writable:
            self._db.execute("PRAGMA busy_timeout=100")  # don't wait on another writer
            with contextlib.suppress(sqlite3.OperationalError):  # which still has it open
                self._db.execute("PRAGMA journal_mode=DELETE")
        self._db.close()

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writing ---------------------------------------------------------------------------

    def register(self, spec: SweepSpec) -> None:
        """Record a spec, its conditions and its variants (again: its latest planners and
        trial count). A variant whose planner or fields differ from those it was stored with
        is a ConfigError, and nothing is recorded: its stored episodes would not be its."""
        now = datetime.now(UTC).isoformat(timespec="seconds")
        stored = self.variants(spec.spec_hash)
        for v in spec.variants:
            if v.name in stored and stored[v.name] != (v.planner, v.overrides):
                raise ConfigError(
                    f"variant {v.name!r} of sweep {spec.name!r} was stored as "
                    f"{stored[v.name]}, now {(v.planner, v.overrides)}: rename it, or use "
                    "another store"
                )
        with self._db:
            self._db.execute(
                "INSERT INTO specs (spec_hash, name, kind, description, paper_figure, "
                "time_domain, seed, trials, planners, source, registered_at) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?) ON CONFLICT(spec_hash) DO UPDATE "
                "SET name=excluded.name, kind=excluded.kind, description=excluded.description, "
                "paper_figure=excluded.paper_figure, time_domain=excluded.time_domain, "
                "trials=excluded.trials, planners=excluded.planners, source=excluded.source",
                (
                    spec.spec_hash,
                    spec.name,
                    spec.kind,
                    spec.description,
                    spec.paper_figure,
                    spec.time_domain,
                    spec.seed,
                    spec.trials,
                    json.dumps(list(spec.planners)),
                    spec.source,
                    now,
                ),
            )
            self._db.executemany(
                "INSERT OR IGNORE INTO conditions VALUES (?,?,?,?,?)",
                [
                    (
                        spec.spec_hash,
                        c.name,
                        i,
                        json.dumps(c.overrides),
                        json.dumps(c.scenario.to_dict(), default=str),
                    )
                    for i, c in enumerate(spec.conditions)
                ],
            )
            self._db.executemany(
                "INSERT OR IGNORE INTO variants VALUES (?,?,?,?)",
                [
                    (spec.spec_hash, v.name, v.planner, json.dumps(v.overrides, sort_keys=True))
                    for v in spec.variants
                ],
            )

    def add_episode(self, row: dict[str, Any]) -> bool:
        """Store one finished episode and commit it; False if it was already stored."""
        columns = ", ".join(row)
        marks = ", ".join("?" * len(row))
        with self._db:
            cursor = self._db.execute(
                f"INSERT OR IGNORE INTO episodes ({columns}) VALUES ({marks})", tuple(row.values())
            )
        return cursor.rowcount == 1

    # -- reading ---------------------------------------------------------------------------

    def done(self, spec_hash: str) -> set[tuple[str, str, int]]:
        """(planner, condition, trial) of every stored episode of a spec."""
        rows = self._db.execute(
            "SELECT planner, condition, trial FROM episodes WHERE spec_hash = ?", (spec_hash,)
        )
        return {(p, c, t) for p, c, t in rows}

    def specs(self) -> list[dict[str, Any]]:
        """Every registered spec, in the order it was first registered, with its conditions
        (name, overrides, scenario) in the spec's order."""
        out = []
        for row in self._query("SELECT * FROM specs ORDER BY rowid"):
            row.update({k: v for k, v in SPEC_DEFAULTS.items() if k not in row})
            row["planners"] = json.loads(row["planners"])
            conditions = self._query(
                "SELECT name, overrides, scenario FROM conditions WHERE spec_hash = ? "
                "ORDER BY position",
                (row["spec_hash"],),
            )
            row["conditions"] = [
                {
                    "name": c["name"],
                    "overrides": json.loads(c["overrides"]),
                    "scenario": json.loads(c["scenario"]),
                }
                for c in conditions
            ]
            row["variants"] = self.variants(row["spec_hash"])
            out.append(row)
        return out

    def variants(self, spec_hash: str) -> dict[str, tuple[str, dict[str, Any]]]:
        """The stored variants of a spec: name -> (planner, scenario fields)."""
        if not self._columns["variants"]:  # a store older than variants, opened read-only
            return {}
        rows = self._query(
            "SELECT name, planner, overrides FROM variants WHERE spec_hash = ?", (spec_hash,)
        )
        return {r["name"]: (r["planner"], json.loads(r["overrides"])) for r in rows}

    def episodes(
        self, spec_hash: str | None = None, columns: Iterable[str] | None = None
    ) -> list[dict[str, Any]]:
        """Stored episodes as dicts (blob columns decoded to arrays), in a stable order; a
        column an older store lacks reads as its default."""
        have = self._columns["episodes"]
        if columns:
            wanted = list(columns)
            selected = ", ".join(c for c in wanted if c in have)
        else:
            wanted, selected = list(EPISODE_DEFAULTS), "*"
        missing = [c for c in wanted if c not in have]
        where, params = ("WHERE spec_hash = ?", (spec_hash,)) if spec_hash else ("", ())
        rows = self._query(
            f"SELECT {selected} FROM episodes {where} "
            "ORDER BY spec_hash, condition, planner, trial",
            params,
        )
        for row in rows:
            for name in missing:
                row[name] = EPISODE_DEFAULTS[name]
            for name in ARRAY_TYPES.keys() & row.keys():
                row[name] = decode_array(name, row[name])
        return rows

    def count(self) -> int:
        """The number of stored episodes."""
        return self._db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]

    def _query(self, sql: str, params: tuple = ()) -> list[dict[str, Any]]:
        cursor = self._db.execute(sql, params)
        names = [d[0] for d in cursor.description]
        return [dict(zip(names, values, strict=True)) for values in cursor]
