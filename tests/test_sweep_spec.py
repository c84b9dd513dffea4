"""Sweep specs (validation, conditions, seeds) and the results store, without running
episodes."""

import sqlite3

import numpy as np
import pytest
from cli_helpers import dualctrl

from dualctrl_sim.experiments.spec import changed_fields, episode_seed, load_spec
from dualctrl_sim.experiments.store import ResultsStore, decode_array, encode_array
from dualctrl_sim.scenario import ConfigError

SPEC = """
[sweep]
name = "unit"
seed = 3
trials = 4
planners = {planners}

[scenario]
steps = 5

[grid]
process_noise = [0.01, 0.02]
param_lower_bound = [0.05, 0.1]

[[conditions]]
name = "mujoco"
truth = "mujoco"
mujoco_coulomb_friction = 0.2
"""


def write_spec(tmp_path, text, name="spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_grid_and_explicit_conditions(tmp_path):
    spec = load_spec(write_spec(tmp_path, SPEC.format(planners='["mpc", "qmdp"]')))
    names = [c.name for c in spec.conditions]
    assert names == [
        "process_noise=0.01,param_lower_bound=0.05",
        "process_noise=0.01,param_lower_bound=0.1",
        "process_noise=0.02,param_lower_bound=0.05",
        "process_noise=0.02,param_lower_bound=0.1",
        "mujoco",
    ]
    last = spec.conditions[-1].scenario
    assert last.truth == "mujoco" and last.mujoco_coulomb_friction == 0.2 and last.steps == 5
    assert spec.conditions[3].scenario.process_noise == 0.02
    assert spec.conditions[3].scenario.param_lower_bound == 0.1
    tasks = spec.tasks()
    assert len(tasks) == 5 * 4 * 2
    assert len({t.key for t in tasks}) == len(tasks)


def test_seeds_depend_on_sweep_seed_condition_and_trial_only(tmp_path):
    spec = load_spec(write_spec(tmp_path, SPEC.format(planners='["mpc", "qmdp"]')))
    # more planners and trials, conditions in another order: same hash, same seeds
    reordered = SPEC.format(planners='["qmdp", "mpc", "mpc-oracle"]').replace(
        "trials = 4", "trials = 6"
    )
    reordered = reordered.replace("[0.01, 0.02]", "[0.02, 0.01]")
    other = load_spec(write_spec(tmp_path, reordered, "other.toml"))
    seeds = {(t.condition, t.trial): t.seed for t in spec.tasks()}
    for task in other.tasks():
        if task.trial < 4:
            assert task.seed == seeds[(task.condition, task.trial)]
        assert task.scenario.seed == task.seed
    by_planner = {}
    for task in spec.tasks():  # every planner of a (condition, trial) faces the same world
        by_planner.setdefault((task.condition, task.trial), set()).add(task.seed)
    assert all(len(s) == 1 for s in by_planner.values())
    assert len(set(seeds.values())) == len(seeds)
    assert episode_seed(3, "a", 0) != episode_seed(4, "a", 0)
    assert 0 <= episode_seed(3, "a", 0) < 2**63


def test_spec_hash_follows_what_decides_the_results(tmp_path):
    base = load_spec(write_spec(tmp_path, SPEC.format(planners='["mpc"]')))
    more = load_spec(write_spec(tmp_path, SPEC.format(planners='["mpc", "qmdp"]'), "b.toml"))
    assert base.spec_hash == more.spec_hash
    # a field set to its default is no change
    same = SPEC.format(planners='["mpc"]').replace("steps = 5", "steps = 5\ndt = 0.1")
    assert load_spec(write_spec(tmp_path, same, "d.toml")).spec_hash == base.spec_hash
    for change in (("seed = 3", "seed = 4"), ("steps = 5", "steps = 6"), ("0.2", "0.3")):
        changed = SPEC.format(planners='["mpc"]').replace(*change)
        assert load_spec(write_spec(tmp_path, changed, "c.toml")).spec_hash != base.spec_hash
    # The MPC baselines' solver decides their results. The simplex became the default after
    # stores of OSQP's were written: those keep their hash, and the default's is new.
    osqp = SPEC.format(planners='["mpc"]').replace("steps = 5", 'steps = 5\nmpc_solver = "osqp"')
    osqp_spec = load_spec(write_spec(tmp_path, osqp, "o.toml"))
    assert osqp_spec.spec_hash != base.spec_hash
    assert changed_fields(osqp_spec.conditions[0].scenario).get("mpc_solver") is None
    assert changed_fields(base.conditions[0].scenario)["mpc_solver"] == "simplex"


def test_config_file_in_the_scenario_table(tmp_path):
    write_spec(tmp_path, "steps = 7\nprocess_noise = 0.02\n", "base.toml")
    text = SPEC.format(planners='["mpc"]').replace("steps = 5", 'config = "base.toml"')
    spec = load_spec(write_spec(tmp_path, text))
    assert all(c.scenario.steps == 7 for c in spec.conditions)
    assert spec.conditions[-1].scenario.process_noise == 0.02  # not in the grid


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[sweep\n", "invalid TOML"),
        ('[swep]\nname = "x"\n', "unknown table or key 'swep'"),
        ('[sweep]\nseed = 1\ntrials = 1\nplanners = ["mpc"]\n', "[sweep] name"),
        ('[sweep]\nname = "x"\ntrials = 1\nplanners = ["mpc"]\n', "[sweep] seed: missing"),
        ('[sweep]\nname = "x"\nseed = 1\ntrials = 0\nplanners = ["mpc"]\n', "trials: expected"),
        ('[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["nope"]\n', "unknown planner"),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["user_planner:Missing"]\n',
            "module 'user_planner' has no class 'Missing'",
        ),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["no_such_module:P"]\n',
            "cannot import 'no_such_module'",
        ),
        ('[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = []\n', "planners: expected"),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc", "mpc"]\n',
            "listed twice",
        ),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\nrepeat = 2\n',
            "unknown key 'repeat'",
        ),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\n'
            "[grid]\nprocess_noize = [0.1]\n",
            "unknown setting 'process_noize'",
        ),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\n'
            "[grid]\nprocess_noise = [0.01, -1.0]\n",
            "condition 'process_noise=-1.0': process_noise: must be in [0, 100]",
        ),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\n'
            "[grid]\nprocess_noise = 0.01\n",
            "expected a non-empty list",
        ),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\n'
            '[[conditions]]\nname = "a"\n[[conditions]]\nname = "a"\n',
            "condition 'a' is defined twice",
        ),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\n[scenario]\nseed = 4\n',
            "[scenario] seed",
        ),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\ntime_domain = "b"\n',
            "no condition named 'b'",
        ),
        (
            '[sweep]\nname = "x"\nseed = 1\ntrials = 1\nplanners = ["mpc"]\n'
            '[scenario]\nconfig = "missing.toml"\n',
            "config file not found",
        ),
    ],
)
def test_bad_spec_is_one_line_exit_2_and_no_store(tmp_path, text, message):
    spec = write_spec(tmp_path, text)
    db = tmp_path / "results.sqlite"
    p = dualctrl("sweep", spec, "--db", db, "--workers", "1")
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and str(spec) in lines[0], p.stderr
    assert not db.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["/no/such/spec.toml", "--db", "{db}"], "sweep spec not found"),
        (["{spec}", "--db", "{notdb}/r.sqlite"], "notes.txt is not a writable folder"),
        (["{spec}", "--db", "{db}", "--workers", "0"], "--workers must be at least 1"),
        (["{spec}", "--db", "{db}", "--address", "ray://x:1"], "add --backend ray"),
        (["{spec}", "--db", "{notdb}"], "not a usable results store"),
    ],
)
def test_bad_sweep_options(tmp_path, args, message):
    spec = write_spec(tmp_path, SPEC.format(planners='["mpc"]'))
    notdb = tmp_path / "notes.txt"
    notdb.write_text("not a database, and it must survive\n" * 100)
    db = tmp_path / "results.sqlite"
    filled = [a.format(spec=spec, db=db, notdb=notdb) for a in args]
    p = dualctrl("sweep", *filled)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], p.stderr
    assert not db.exists()
    assert notdb.read_text() == "not a database, and it must survive\n" * 100


def _row(**changes):
    row = {
        "spec_hash": "h",
        "planner": "mpc",
        "condition": "c",
        "trial": 0,
        "seed": 1,
        "status": "ok",
        "error": "",
        "steps": 3,
        "total_reward": -1.5,
        "rewards": encode_array("rewards", np.array([-0.5, -0.5, -0.5])),
        "param_abs_error": encode_array("param_abs_error", np.arange(20.0).reshape(4, 5)),
        "wall_s": 0.1,
        "versions": "{}",
        "finished_at": "now",
    }
    return row | changes


def test_a_new_store_gets_its_folder(tmp_path):
    with ResultsStore(tmp_path / "new" / "folder" / "r.sqlite") as store:
        assert store.count() == 0


def test_store_keeps_one_row_per_episode(tmp_path):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        assert store.add_episode(_row())
        assert not store.add_episode(_row(total_reward=-9.0))  # the same episode again
        assert store.add_episode(_row(trial=1))
        assert store.count() == 2
        assert store.done("h") == {("mpc", "c", 0), ("mpc", "c", 1)}
    with ResultsStore(tmp_path / "r.sqlite", create=False) as store:
        first = store.episodes("h")[0]
    assert first["total_reward"] == -1.5
    np.testing.assert_array_equal(first["rewards"], [-0.5, -0.5, -0.5])
    assert first["param_abs_error"].shape == (4, 5) and first["param_abs_error"][3, 4] == 19
    assert decode_array("rewards", None).size == 0


def test_store_refuses_other_files(tmp_path):
    with pytest.raises(ConfigError, match="results store not found"):
        ResultsStore(tmp_path / "missing.sqlite", create=False)
    other = tmp_path / "other.sqlite"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(ConfigError, match="not a dualctrl results store"):
        ResultsStore(other, create=False)
    newer = tmp_path / "newer.sqlite"
    ResultsStore(newer).close()
    connection = sqlite3.connect(newer)
    connection.execute("PRAGMA user_version=99")
    connection.close()
    with pytest.raises(ConfigError, match="schema 99"):
        ResultsStore(newer)


def test_shared_worlds_make_trial_k_one_world_in_every_condition(tmp_path):
    plain = load_spec(write_spec(tmp_path, SPEC.format(planners='["mpc"]')))
    text = SPEC.format(planners='["mpc"]').replace("trials = 4", "trials = 4\nshared_worlds = true")
    shared = load_spec(write_spec(tmp_path, text, "shared.toml"))
    assert shared.shared_worlds and shared.spec_hash != plain.spec_hash
    seeds = {}
    for task in shared.tasks():
        seeds.setdefault(task.trial, set()).add(task.seed)
    assert all(len(s) == 1 for s in seeds.values()) and len(seeds) == 4
    assert len({t.seed for t in plain.tasks()}) > 4  # without: each condition its own
    bad = text.replace("shared_worlds = true", 'shared_worlds = "yes"')
    with pytest.raises(ConfigError, match="shared_worlds: expected true or false"):
        load_spec(write_spec(tmp_path, bad, "bad.toml"))


def test_a_schema_1_store_reads_with_defaults_and_is_migrated_when_written(tmp_path):
    path = tmp_path / "old.sqlite"
    with ResultsStore(path) as store:
        store.register(load_spec(write_spec(tmp_path, SPEC.format(planners='["mpc"]'))))
        store.add_episode(_row())
    connection = sqlite3.connect(path)  # what a store written before schema 2 looks like
    connection.execute("ALTER TABLE specs DROP COLUMN kind")
    connection.execute("ALTER TABLE episodes DROP COLUMN success")
    connection.execute("DROP TABLE variants")
    connection.execute("PRAGMA user_version=1")
    connection.commit()
    connection.close()
    with ResultsStore(path, create=False) as store:
        assert store.specs()[0]["kind"] == "sweep"
        assert store.episodes("h")[0]["success"] is None
        assert store.episodes("h", columns=["trial", "success"]) == [{"trial": 0, "success": None}]
    with ResultsStore(path) as store:
        assert store.add_episode(_row(trial=1, success=1))
        assert [e["success"] for e in store.episodes("h")] == [None, 1]
        assert store.variants("h") == {}
    version = sqlite3.connect(path).execute("PRAGMA user_version").fetchone()[0]
    assert version == 3


VARIANT = """
[variants.mpc-short]
planner = "mpc"
mpc_horizon = 6
"""


def test_a_variant_runs_its_planner_with_its_fields_on_the_same_worlds(tmp_path):
    plain = load_spec(write_spec(tmp_path, SPEC.format(planners='["mpc"]')))
    text = SPEC.format(planners='["mpc", "mpc-short"]') + VARIANT
    spec = load_spec(write_spec(tmp_path, text, "variant.toml"))
    assert spec.spec_hash == plain.spec_hash  # a variant changes planners, not worlds
    tasks = {(t.planner, t.condition, t.trial): t for t in spec.tasks()}
    for (planner, condition, trial), task in tasks.items():
        other = tasks["mpc" if planner == "mpc-short" else "mpc-short", condition, trial]
        assert task.seed == other.seed and task.policy == "mpc"
        assert task.scenario.mpc_horizon == (6 if planner == "mpc-short" else 12)
        assert task.scenario.replace(mpc_horizon=12) == other.scenario.replace(mpc_horizon=12)


@pytest.mark.parametrize(
    ("variants", "planners", "message"),
    [
        (VARIANT, '["mpc"]', "[variants.mpc-short] is not among [sweep] planners"),
        ('[variants.mpc]\nplanner = "mpc"\n', '["mpc"]', "a variant needs a name of its own"),
        ("[variants.v]\nmpc_horizon = 6\n", '["v"]', "[variants.v] planner: expected"),
        ('[variants.v]\nplanner = "nope"\n', '["v"]', "unknown planner 'nope'"),
        ('[variants.v]\nplanner = "mpc"\nhorizon = 6\n', '["v"]', "unknown setting 'horizon'"),
        ('[variants.v]\nplanner = "mpc"\nmpc_horizon = 0\n', '["v"]', "mpc_horizon: must be"),
        ('[variants.v]\nplanner = "mpc"\nseed = 2\n', '["v"]', "[variants.v] seed"),
    ],
)
def test_bad_variants_are_one_clear_error(tmp_path, variants, planners, message):
    with pytest.raises(ConfigError) as caught:
        load_spec(write_spec(tmp_path, SPEC.format(planners=planners) + variants))
    assert message in str(caught.value)


def test_the_store_refuses_a_variant_whose_fields_changed(tmp_path):
    text = SPEC.format(planners='["mpc", "mpc-short"]')
    spec = load_spec(write_spec(tmp_path, text + VARIANT))
    changed = load_spec(write_spec(tmp_path, text + VARIANT.replace("= 6", "= 7"), "b.toml"))
    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.register(spec)
        store.register(spec)  # the same variant again: fine
        with pytest.raises(ConfigError, match="variant 'mpc-short' of sweep 'unit' was stored"):
            store.register(changed)
        assert store.variants(spec.spec_hash) == {"mpc-short": ("mpc", {"mpc_horizon": 6})}
        assert store.specs()[0]["variants"] == {"mpc-short": ("mpc", {"mpc_horizon": 6})}
