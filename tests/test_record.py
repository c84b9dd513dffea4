"""Rerun recordings, read back with Rerun's own reader and checked by `rerun rrd verify`."""

import os
import shutil
import subprocess
from collections import defaultdict

import numpy as np
import pytest
from rerun.chunk import RrdReader
from scipy.stats import chi2

from dualctrl_sim.episode import run_episode
from dualctrl_sim.policies import PolicySetup, build_policy
from dualctrl_sim.record import (
    contact_points,
    position_ellipses,
    tree_nodes_to_draw,
    write_recording,
)
from dualctrl_sim.recording_options import RecordingOptions, parse_tree_steps
from dualctrl_sim.scenario import Scenario
from planners.base import TreeArrays, TreeStatistics

STEPS = 12


def read_back(path):
    """entity path -> list of (column name -> values) dicts, one per chunk."""
    chunks = defaultdict(list)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n not in ("log_time", "rerun.controls.RowId")]
        chunks[chunk.entity_path].append({name: batch.column(name).to_pylist() for name in names})
    return chunks


def column(chunks, entity, name):
    """All values of one column of an entity, across its chunks, in step order."""
    rows = []
    for chunk in chunks[entity]:
        if name in chunk:
            steps = chunk.get("step", [None] * len(chunk[name]))
            rows += list(zip(steps, chunk[name], strict=True))
    return [v for _, v in sorted(rows, key=lambda r: -1 if r[0] is None else r[0])]


@pytest.fixture(scope="module")
def mpc_recording(tmp_path_factory):
    s = Scenario(steps=STEPS)
    result = run_episode(s, build_policy("mpc", s))
    path = write_recording(result, tmp_path_factory.mktemp("rec") / "episode.rrd")
    return result, path, read_back(path)


def test_entities_exist_with_one_row_per_step(mpc_recording):
    _, _, chunks = mpc_recording
    state_rows, action_rows = STEPS + 1, STEPS
    expected = {
        "/world/box/true": ("Transform3D:translation", state_rows),
        "/world/box/estimate": ("Transform3D:quaternion", state_rows),
        "/world/contact/true": ("Points3D:positions", state_rows),
        "/world/belief/position": ("Ellipsoids3D:half_sizes", state_rows),
        "/world/trajectory/true": ("LineStrips3D:strips", state_rows),
        "/world/force": ("Arrows3D:vectors", action_rows),
        "/params/J/estimate": ("Scalars:scalars", state_rows),
        "/params/rby/upper": ("Scalars:scalars", state_rows),
        "/control/T": ("Scalars:scalars", action_rows),
        "/reward/cumulative": ("Scalars:scalars", action_rows),
        "/timing/decision_ms": ("Scalars:scalars", action_rows),
        "/ukf/divergence": ("Scalars:scalars", state_rows),
        "/ukf/repairs": ("Scalars:scalars", action_rows),
    }
    for entity, (name, rows) in expected.items():
        assert len(column(chunks, entity, name)) == rows, entity
    assert column(chunks, "/world/goal", "Arrows3D:vectors") == [[[0.5, 0.0, 0.0]]]
    assert not any(path.startswith("/tree") for path in chunks)  # MPC has no tree


def test_logged_values_are_the_episodes(mpc_recording):
    result, _, chunks = mpc_recording
    mass = [v[0] for v in column(chunks, "/params/m/true", "Scalars:scalars")]
    np.testing.assert_array_equal(mass, result.true_hyperstate[:, 6])
    est_j = [v[0] for v in column(chunks, "/params/J/estimate", "Scalars:scalars")]
    np.testing.assert_array_equal(est_j, result.belief_mean[:, 8])
    upper = np.array([v[0] for v in column(chunks, "/params/m/upper", "Scalars:scalars")])
    np.testing.assert_allclose(
        upper, result.belief_mean[:, 6] + 2 * np.sqrt(result.belief_cov[:, 6, 6])
    )
    fx = [v[0] for v in column(chunks, "/control/Fx", "Scalars:scalars")]
    np.testing.assert_array_equal(fx, result.action[:, 0])
    cum = [v[0] for v in column(chunks, "/reward/cumulative", "Scalars:scalars")]
    np.testing.assert_allclose(cum, np.cumsum(result.reward))
    xy = np.array([v[0][:2] for v in column(chunks, "/world/box/true", "Transform3D:translation")])
    np.testing.assert_allclose(xy, result.true_hyperstate[:, :2], rtol=1e-6)  # stored as f32
    contact = np.array(
        [v[0][:2] for v in column(chunks, "/world/contact/estimate", "Points3D:positions")]
    )
    np.testing.assert_allclose(contact, contact_points(result.belief_mean), rtol=1e-5, atol=1e-6)


def test_recording_has_a_blueprint_and_verifies(mpc_recording):
    _, path, _ = mpc_recording
    assert len(RrdReader(path).blueprints()) == 1
    rerun = shutil.which("rerun", path=os.path.dirname(os.sys.executable))
    p = subprocess.run(
        [rerun, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0, p.stderr
    assert "verified without error" in p.stdout + p.stderr


def test_position_ellipse_geometry():
    rot = np.array([[np.cos(0.4), -np.sin(0.4)], [np.sin(0.4), np.cos(0.4)]])
    cov = np.zeros((1, 11, 11))
    cov[0, :2, :2] = rot @ np.diag([0.04, 0.01]) @ rot.T
    half, quat = position_ellipses(cov, 0.95)
    k = np.sqrt(chi2.ppf(0.95, 2))
    np.testing.assert_allclose(sorted(half[0, :2]), [k * 0.1, k * 0.2])
    # The rotation takes the first half-size axis to the eigenvector of its eigenvalue.
    angle = 2 * np.arctan2(quat[0, 2], quat[0, 3])
    axis = np.array([np.cos(angle), np.sin(angle)])
    first = half[0, 0] ** 2 / k**2
    np.testing.assert_allclose(cov[0, :2, :2] @ axis, first * axis, atol=1e-12)


def test_tree_steps_parsing():
    assert parse_tree_steps("0,10,20", 50) == {0, 10, 20}
    assert parse_tree_steps("every:20", 50) == {0, 20, 40}
    assert parse_tree_steps("none", 50) == frozenset()
    for bad in ("every:0", "x", "60"):
        with pytest.raises(ValueError, match="--tree-steps"):
            parse_tree_steps(bad, 50)


def random_tree(rng, nodes):
    """A random alternating belief/action tree with consistent visit counts."""
    parent = np.full(nodes, -1)
    depth = np.zeros(nodes, dtype=int)
    for i in range(1, nodes):
        parent[i] = rng.integers(0, i)
        depth[i] = depth[parent[i]] + 1
    is_action = depth % 2 == 1
    n = rng.integers(1, 100, nodes)
    return TreeArrays(
        parent=parent,
        depth=depth,
        is_action=is_action,
        n=n,
        q=np.where(is_action, rng.normal(size=nodes), np.nan),
        action=np.where(is_action[:, None], rng.uniform(-5, 5, (nodes, 3)), np.nan),
        belief_mean=np.where(is_action[:, None], np.nan, rng.normal(size=(nodes, 11))),
    )


def test_tree_graph_cap_keeps_a_rooted_tree():
    rng = np.random.default_rng(0)
    tree = random_tree(rng, 400)
    kept = tree_nodes_to_draw(tree, 50)
    assert 0 in kept and len(kept) <= 50
    kept_set = set(kept.tolist())
    assert all(tree.parent[i] in kept_set for i in kept if i != 0)
    assert len(tree_nodes_to_draw(tree, 1000)) == 400


class FakeTreePlanner:
    """Reports made-up tree statistics (and the whole tree when asked), pushing nothing."""

    def __init__(self, tree_nodes=50):
        self.tree_nodes = tree_nodes
        self.export_tree = False
        self.rng = np.random.default_rng(1)
        self.asked = []

    def act(self, belief, rng):
        self.asked.append(self.export_tree)
        k = 4
        stats = TreeStatistics(
            iterations=100, belief_nodes=30, action_nodes=20, max_depth=5, search_time_s=0.01,
            root_actions=self.rng.uniform(-5, 5, (k, 3)), root_n=np.array([40, 30, 20, 9]),
            root_q=self.rng.normal(size=k), chosen=0,
            tree=random_tree(self.rng, self.tree_nodes) if self.export_tree else None,
        )  # fmt: skip
        return np.zeros(3), {"tree": stats}

    def reset(self):
        self.asked.clear()


def test_tree_statistics_and_graphs_are_recorded_at_the_chosen_steps(tmp_path):
    s = Scenario(steps=6)
    planner = FakeTreePlanner()
    steps = parse_tree_steps("0,3", s.steps)
    result = run_episode(s, PolicySetup("fake", planner), tree_steps=steps)
    assert planner.asked == [True, False, False, True, False, False]
    path = write_recording(
        result, tmp_path / "t.rrd", RecordingOptions(tree_steps=steps, tree_graph_max_nodes=20)
    )
    chunks = read_back(path)
    assert len(column(chunks, "/tree/iterations", "Scalars:scalars")) == 6
    assert len(column(chunks, "/tree/root_n", "BarChart:values")) == 6
    assert column(chunks, "/tree/root_n", "BarChart:values")[0][0]["buffer"] == [
        40.0,
        30.0,
        20.0,
        9.0,
    ]
    graphs = column(chunks, "/tree/graph", "GraphNodes:node_ids")
    assert len(graphs) == 2 and all(0 < len(g) <= 20 for g in graphs)
    assert len(RrdReader(path).blueprints()) == 1


def test_recording_is_written_atomically(tmp_path, monkeypatch):
    s = Scenario(steps=3)
    result = run_episode(s, build_policy("mpc", s))
    import dualctrl_sim.record as record

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(record, "_log_series", boom)
    with pytest.raises(RuntimeError):
        write_recording(result, tmp_path / "x.rrd")
    assert list(tmp_path.iterdir()) == []


def documented_paths():
    """Every entity path the ENTITIES table names, with <p> and <u> expanded."""
    from dualctrl_sim.model import PARAM_NAMES
    from dualctrl_sim.record import ENTITIES, INPUT_NAMES

    paths = set()
    for key in ENTITIES:
        for part in key.split(","):
            part = part.strip()
            for p in PARAM_NAMES:
                for u in INPUT_NAMES:
                    paths.add("/" + part.replace("<p>", p).replace("<u>", u))
    return paths


def test_every_logged_entity_is_documented(mpc_recording, tmp_path):
    _, _, chunks = mpc_recording
    s = Scenario(steps=4)
    result = run_episode(s, PolicySetup("fake", FakeTreePlanner()), tree_steps={0})
    tree_chunks = read_back(
        write_recording(result, tmp_path / "t.rrd", RecordingOptions(tree_steps={0}))
    )
    logged = (set(chunks) | set(tree_chunks)) - {"/__properties", "/world"}
    assert logged <= documented_paths(), sorted(logged - documented_paths())


def test_a_50_step_recording_with_search_size_trees_stays_small(tmp_path):
    """Trees the size of a 3000-iteration search (6000 nodes), drawn with the default
    settings (every 10th step, capped at 300 nodes): far below the 20 MB target."""
    s = Scenario(steps=50)
    steps = parse_tree_steps("every:10", s.steps)
    planner = FakeTreePlanner(tree_nodes=6000)
    result = run_episode(s, PolicySetup("fake", planner), tree_steps=steps)
    path = write_recording(result, tmp_path / "big.rrd", RecordingOptions(tree_steps=steps))
    assert path.stat().st_size < 20e6
    assert len(column(read_back(path), "/tree/graph", "GraphNodes:node_ids")) == 5
