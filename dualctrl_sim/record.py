"""Rerun recordings of episodes, written headlessly to ``.rrd`` files.

Everything is logged after the episode from its ``EpisodeResult``, whole series at a time
(``send_columns``), so recording costs nothing while the robot runs and little afterwards.
Timelines: ``step`` (sequence) and ``sim_time`` (duration). The entity paths are listed in
``ENTITIES`` (and in the README); a default blueprint is saved with the recording.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dualctrl_sim.geometry import contact_points, position_ellipses
from dualctrl_sim.geometry import quaternions_z as _quaternions_z
from dualctrl_sim.model import N_STATE, PARAM_NAMES, PX, PY, TH
from dualctrl_sim.recording_options import RecordingOptions
from dualctrl_sim.results import EpisodeResult, publish
from planners.base import TreeArrays, TreeStatistics

# Display-only box size (the paper's model has none; the MuJoCo scene will define its own).
BOX_HALF_SIZE = (0.25, 0.15, 0.05)
TRUE_COLOUR = (40, 120, 220)
ESTIMATE_COLOUR = (230, 120, 30)
BOUND_COLOUR = (150, 150, 150)
INPUT_NAMES = ("Fx", "Fy", "T")

ENTITIES: dict[str, str] = {
    "world/goal": "the goal pose: the origin, facing +x",
    "world/box/true": "the box at its true pose",
    "world/box/estimate": "the box at the belief mean's pose (translucent)",
    "world/contact/true": "the pusher, at the true contact point",
    "world/contact/estimate": "the contact point of the belief mean",
    "world/force": "the applied force [Fx, Fy] at the true contact point (0.1 m per N)",
    "world/trajectory/true": "the true centre-of-mass path so far",
    "world/trajectory/estimate": "the estimated centre-of-mass path so far",
    "world/belief/position": "the belief's position covariance as an ellipse (see confidence)",
    "params/<p>/true": "the true value of parameter <p> (m, mu_v, J, rbx, rby)",
    "params/<p>/estimate": "its estimate (belief mean)",
    "params/<p>/upper, params/<p>/lower": "the estimate +- 2 standard deviations",
    "params/<p>/abs_error": "the absolute error of the estimate",
    "control/<u>": "the applied input (Fx, Fy, T)",
    "control/bound_max, control/bound_min": "the input bounds +-u_max",
    "reward/step, reward/cumulative": "the reward of each step and its running sum",
    "timing/decision_ms": "the planner's wall time per decision",
    "ukf/cov_trace": "trace of the belief covariance",
    "ukf/divergence": "the paper's divergence statistic (sigmas; > 5 is divergence)",
    "ukf/param_divergence": "the same statistic on the parameters alone",
    "ukf/divergence_threshold": "the criterion's threshold, 5",
    "ukf/repairs": "covariance repairs in the step",
    "tree/iterations, tree/belief_nodes, tree/action_nodes, tree/max_depth": "search size",
    "tree/root_n, tree/root_q": "visit count and value of each root action (bar charts)",
    "tree/chosen": "index of the chosen root action",
    "tree/graph": "the whole tree (selected steps): nodes labelled with N and Q",
}


def write_recording(
    result: EpisodeResult, path: str | Path, options: RecordingOptions | None = None
) -> Path:
    """Write the episode as a Rerun recording at ``path`` (atomically) and return it."""
    options = options or RecordingOptions()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        rec = rr.RecordingStream(
            "dualctrl",
            recording_id=f"{result.planner}-seed{result.scenario.seed}-ep{result.episode}",
        )
        rec.save(tmp)
        trees = _tree_statistics(result)
        # Rerun stores float32: a value beyond its range (a runaway's last steps) is inf.
        with np.errstate(over="ignore"):
            _log_world(rec, result, options)
            _log_series(rec, result)
            if trees:
                _log_tree(rec, result, trees, options)
        path_xy = result.true_hyperstate[:, [PX, PY]]
        rec.send_blueprint(default_blueprint(has_tree=bool(trees), path_xy=path_xy))
        rec.disconnect()
        publish(Path(tmp), path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def default_blueprint(has_tree: bool, path_xy: np.ndarray | None = None) -> rrb.Blueprint:
    """World on the left, parameters, then control and reward, then the search tree. The 3-D
    camera looks down on the true path ``path_xy`` (N x 2) from the south, when given."""
    no_legend = rrb.PlotLegend(visible=False)  # colours: blue true, orange estimate, red error
    params = rrb.Vertical(
        *(
            rrb.TimeSeriesView(origin=f"params/{p}", name=p, plot_legend=no_legend)
            for p in PARAM_NAMES
        ),
        name="parameters",
    )
    control = rrb.Vertical(
        rrb.TimeSeriesView(origin="control", name="inputs"),
        rrb.TimeSeriesView(origin="reward", name="reward"),
        rrb.TimeSeriesView(
            origin="ukf",
            name="UKF health",
            contents=["ukf/divergence", "ukf/param_divergence", "ukf/divergence_threshold"],
        ),
        rrb.TimeSeriesView(origin="timing", name="decision time"),
        name="control and reward",
    )
    columns = [
        rrb.Spatial3DView(origin="world", name="world", eye_controls=_eye(path_xy)),
        params,
        control,
    ]
    if has_tree:
        columns.append(
            rrb.Vertical(
                rrb.BarChartView(origin="tree/root_n", name="root N"),
                rrb.BarChartView(origin="tree/root_q", name="root Q"),
                rrb.GraphView(origin="tree/graph", name="tree"),
                rrb.TimeSeriesView(
                    origin="tree",
                    name="search size",
                    contents=[
                        "tree/iterations",
                        "tree/belief_nodes",
                        "tree/action_nodes",
                        "tree/max_depth",
                    ],
                ),
                name="search tree",
            )
        )
    layout = rrb.Horizontal(*columns, column_shares=[3, 2, 2, 2][: len(columns)])
    return rrb.Blueprint(
        layout,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # Open on the whole episode: the time cursor follows the latest step.
        rrb.TimePanel(state="collapsed", timeline="step", play_state="following"),
    )


def _eye(path_xy: np.ndarray | None) -> rrb.EyeControls3D | None:
    """A camera above and south of the path's bounding box, far enough to see all of it."""
    if path_xy is None or not np.all(np.isfinite(path_xy)):
        return None
    low, high = path_xy.min(axis=0), path_xy.max(axis=0)
    centre = np.append(0.5 * (low + high), 0.0)
    extent = max(float(np.max(high - low)), 1.5)
    return rrb.EyeControls3D(
        position=centre + extent * np.array([0.0, -1.1, 1.3]),
        look_target=centre,
        eye_up=[0.0, 0.0, 1.0],
    )


# ---------------------------------------------------------------------------------------


def _indexes(steps: int, dt: float) -> list[rr.TimeColumn]:
    k = np.arange(steps)
    return [rr.TimeColumn("step", sequence=k), rr.TimeColumn("sim_time", duration=k * dt)]


def _scalars(rec: rr.RecordingStream, entity: str, values: np.ndarray, dt: float) -> None:
    values = np.asarray(values, dtype=float)
    rec.send_columns(
        entity, indexes=_indexes(values.size, dt), columns=rr.Scalars.columns(scalars=values)
    )


def _style(
    rec: rr.RecordingStream, entity: str, colour: Iterable[int], name: str, width: float = 2.0
) -> None:
    rgba = np.array([[*colour, 255]], dtype=np.uint8)  # uint8 arrays skip a slow conversion
    rec.log(entity, rr.SeriesLines(colors=rgba, names=[name], widths=[width]), static=True)


def _log_world(rec: rr.RecordingStream, result: EpisodeResult, options: RecordingOptions) -> None:
    dt = result.scenario.dt
    true, est = result.true_hyperstate, result.belief_mean
    n = len(true)
    idx = _indexes(n, dt)
    ones = np.ones(n, dtype=int)
    z = np.zeros((n, 1))
    centres = {
        "true": np.hstack([true[:, [PX, PY]], z]),
        "estimate": np.hstack([est[:, [PX, PY]], z]),
    }
    contacts = {
        "true": np.hstack([contact_points(true), z]),
        "estimate": np.hstack([contact_points(est), z]),
    }
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log(
        "world/goal",
        rr.Arrows3D(
            origins=[[0, 0, 0]], vectors=[[0.5, 0, 0]], colors=[(40, 180, 60)], labels=["goal"]
        ),
        static=True,
    )
    for name, states, colour in (("true", true, TRUE_COLOUR), ("estimate", est, ESTIMATE_COLOUR)):
        alpha = 255 if name == "true" else 110
        rec.log(
            f"world/box/{name}",
            rr.Boxes3D(half_sizes=[BOX_HALF_SIZE], colors=[(*colour, alpha)], fill_mode="solid"),
            static=True,
        )
        rec.send_columns(
            f"world/box/{name}",
            indexes=idx,
            columns=rr.Transform3D.columns(
                translation=centres[name],
                quaternion=_quaternions_z(states[:, TH]),
            ),
        )
        rec.send_columns(
            f"world/contact/{name}",
            indexes=idx,
            columns=rr.Points3D.columns(
                positions=contacts[name],
                colors=np.tile((*colour, 255), (n, 1)),
                radii=np.full(n, 0.04),
            ).partition(ones),
        )
        paths = [centres[name][: k + 1] for k in range(n)]  # the path so far, one strip per step
        rec.send_columns(
            f"world/trajectory/{name}",
            indexes=idx,
            columns=rr.LineStrips3D.columns(
                strips=paths, colors=np.tile((*colour, 255), (n, 1))
            ).partition(ones),
        )
    force = np.hstack([0.1 * result.action[:, :2], z[:-1]])
    rec.send_columns(
        "world/force",
        indexes=_indexes(n - 1, dt),
        columns=rr.Arrows3D.columns(origins=contacts["true"][:-1], vectors=force).partition(
            ones[:-1]
        ),
    )
    half, quat = position_ellipses(result.belief_cov, options.confidence)
    rec.send_columns(
        "world/belief/position",
        indexes=idx,
        columns=rr.Ellipsoids3D.columns(
            centers=centres["estimate"],
            half_sizes=half,
            quaternions=quat,
            colors=np.tile((*ESTIMATE_COLOUR, 90), (n, 1)),
        ).partition(ones),
    )


def _log_series(rec: rr.RecordingStream, result: EpisodeResult) -> None:
    dt = result.scenario.dt
    true, est, covs = result.true_hyperstate, result.belief_mean, result.belief_cov
    for i, p in enumerate(PARAM_NAMES):
        j = N_STATE + i
        sd = np.sqrt(np.maximum(covs[:, j, j], 0.0))
        _style(rec, f"params/{p}/true", TRUE_COLOUR, "true")
        _style(rec, f"params/{p}/estimate", ESTIMATE_COLOUR, "estimate")
        _style(rec, f"params/{p}/upper", ESTIMATE_COLOUR, "+2 sd", 0.5)
        _style(rec, f"params/{p}/lower", ESTIMATE_COLOUR, "-2 sd", 0.5)
        _style(rec, f"params/{p}/abs_error", (200, 40, 40), "|error|", 1.0)
        _scalars(rec, f"params/{p}/true", true[:, j], dt)
        _scalars(rec, f"params/{p}/estimate", est[:, j], dt)
        _scalars(rec, f"params/{p}/upper", est[:, j] + 2 * sd, dt)
        _scalars(rec, f"params/{p}/lower", est[:, j] - 2 * sd, dt)
        _scalars(rec, f"params/{p}/abs_error", np.abs(true[:, j] - est[:, j]), dt)
    u_max = float(np.max(result.scenario.u_bound))  # the widest input's (per input below)
    steps = len(result.action)
    for i, u in enumerate(INPUT_NAMES):
        _style(rec, f"control/{u}", (TRUE_COLOUR, ESTIMATE_COLOUR, (40, 180, 60))[i], u)
        _scalars(rec, f"control/{u}", result.action[:, i], dt)
    _style(rec, "control/bound_max", BOUND_COLOUR, "+u_max", 1.0)
    _style(rec, "control/bound_min", BOUND_COLOUR, "-u_max", 1.0)
    _scalars(rec, "control/bound_max", np.full(steps, u_max), dt)
    _scalars(rec, "control/bound_min", np.full(steps, -u_max), dt)
    _scalars(rec, "reward/step", result.reward, dt)
    _scalars(rec, "reward/cumulative", np.cumsum(result.reward), dt)
    _scalars(rec, "timing/decision_ms", result.decision_time_s * 1e3, dt)
    _scalars(rec, "ukf/cov_trace", np.trace(covs, axis1=1, axis2=2), dt)
    _scalars(rec, "ukf/divergence", result.divergence_stat, dt)
    _scalars(rec, "ukf/param_divergence", result.param_divergence_stat, dt)
    _style(rec, "ukf/divergence_threshold", BOUND_COLOUR, "5 sigma", 1.0)
    _scalars(rec, "ukf/divergence_threshold", np.full(len(covs), 5.0), dt)
    _scalars(rec, "ukf/repairs", result.ukf_repairs, dt)


def _tree_statistics(result: EpisodeResult) -> list[TreeStatistics | None]:
    """Each step's tree statistics, or [] when the planner reported none."""
    trees = [info.get("tree") for info in result.planner_info]
    return trees if any(isinstance(t, TreeStatistics) for t in trees) else []


def _log_tree(
    rec: rr.RecordingStream,
    result: EpisodeResult,
    trees: list[TreeStatistics | None],
    options: RecordingOptions,
) -> None:
    dt = result.scenario.dt
    fields = ("iterations", "belief_nodes", "action_nodes", "max_depth", "chosen")
    columns = {
        f: np.array([getattr(t, f) if t else np.nan for t in trees], dtype=float) for f in fields
    }
    for name, values in columns.items():
        _scalars(rec, f"tree/{name}", values, dt)
    for k, tree in enumerate(trees):
        if tree is None:
            continue
        rec.set_time("step", sequence=k)
        rec.set_time("sim_time", duration=k * dt)
        rec.log("tree/root_n", rr.BarChart(np.asarray(tree.root_n, dtype=float)))
        rec.log("tree/root_q", rr.BarChart(np.asarray(tree.root_q, dtype=float)))
        if k in options.tree_steps and tree.tree is not None:
            _log_tree_graph(rec, tree.tree, options.tree_graph_max_nodes)


def tree_nodes_to_draw(tree: TreeArrays, max_nodes: int) -> np.ndarray:
    """Indices of at most ``max_nodes`` nodes: the most visited, closed under ancestors (so
    the drawn graph stays a tree rooted at node 0), in ascending order."""
    order = np.lexsort((np.arange(len(tree.n)), -np.asarray(tree.n)))
    keep = np.zeros(len(tree.n), dtype=bool)
    count = 0
    for i in order:
        chain = []
        j = int(i)
        while j >= 0 and not keep[j]:
            chain.append(j)
            j = int(tree.parent[j])
        if count + len(chain) > max_nodes:
            continue
        keep[chain] = True
        count += len(chain)
        if count >= max_nodes:
            break
    return np.flatnonzero(keep)


def _log_tree_graph(rec: rr.RecordingStream, tree: TreeArrays, max_nodes: int) -> None:
    nodes = tree_nodes_to_draw(tree, max_nodes)
    ids = [str(i) for i in nodes]
    labels = [
        f"a N={int(tree.n[i])} Q={tree.q[i]:.1f}" if tree.is_action[i] else f"b N={int(tree.n[i])}"
        for i in nodes
    ]
    colours = [ESTIMATE_COLOUR if tree.is_action[i] else TRUE_COLOUR for i in nodes]
    edges = [(str(int(tree.parent[i])), str(i)) for i in nodes if tree.parent[i] >= 0]
    rec.log(
        "tree/graph",
        rr.GraphNodes(node_ids=ids, labels=labels, colors=colours),
        rr.GraphEdges(edges=edges, graph_type="directed"),
    )
