"""Benchmarks of the hot paths (`dualctrl bench`): UKF fast path vs filterpy, the MPC solve
(OSQP and the compiled simplex), f/h evaluations, whole MCTS and QMDP decisions at the
paper's settings, a MuJoCo control step and video rendering. Medians of many repetitions,
after a warm-up, on one core."""

from __future__ import annotations

import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dualctrl_sim.model import f_compiled, f_reference, h_compiled, h_reference
from dualctrl_sim.scenario import ConfigError, Scenario
from planners.base import GaussianBelief


def median_us(fn: Callable[[], object], repeats: int, warmup: int = 20) -> float:
    """Median wall time of ``fn()`` in microseconds."""
    for _ in range(warmup):
        fn()
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def _ukf_case(scenario: Scenario, rng: np.random.Generator):
    """A realistic filter input: a mid-episode belief, an input and the observation."""
    mean = np.concatenate([[1.0, 1.0, 0.5, 0.3, -0.2, 0.1], [1.1, 0.9, 1.2, 0.8, 1.05]])
    g = rng.normal(size=(11, 11)) * 0.05
    cov = g @ g.T + 0.01 * np.eye(11)
    u = np.array([2.0, -1.0, 0.5])
    z = h_reference(f_reference(mean + 0.01, u, scenario.dt), u)
    return GaussianBelief(mean, cov), u, z


def run_benchmarks(scenario: Scenario | None = None, quick: bool = False) -> dict[str, float]:
    """Run every benchmark; a flat dict of medians (``_us``: microseconds, ``_ms``:
    milliseconds), ratios, iteration and node counts and the MCTS search's peak memory
    (``_mb``), named by what they measure. The MPC solves models at 64 perturbed estimates
    in turn, OSQP warm-started from the previous one's solution."""
    from dualctrl_sim.problem import BoxPushProblem
    from planners.l1_simplex import SimplexL1MPC
    from planners.mpc import L1MPC, MPCSettings

    scenario = scenario or Scenario()
    rng = np.random.default_rng(0)
    reps = 300 if quick else 3000
    belief, u, z = _ukf_case(scenario, rng)
    fast = scenario.make_ukf(backend="fast")
    reference = scenario.make_ukf(backend="filterpy")
    # Interleave rounds so drifting machine load hits both sides alike.
    fast_t, ref_t = [], []
    for _ in range(5):
        fast_t.append(median_us(lambda: fast.step(belief, u, z), reps))
        ref_t.append(median_us(lambda: reference.step(belief, u, z), max(reps // 10, 30)))
    ukf_fast, ukf_ref = float(np.median(fast_t)), float(np.median(ref_t))

    problem = BoxPushProblem(scenario)
    mpc = L1MPC(MPCSettings(horizon=scenario.mpc_horizon))
    estimates = [belief.mean + rng.normal(0, 0.05, 11) for _ in range(64)]
    models = [problem.linear_model(e) for e in estimates]
    counter = iter(range(10**9))
    iterations: list[int] = []

    def mpc_step() -> None:
        iterations.append(mpc.solve(models[next(counter) % len(models)]).iterations)

    mpc_us = median_us(mpc_step, reps // 3)

    simplex = SimplexL1MPC(MPCSettings(horizon=scenario.mpc_horizon))
    simplex_us = median_us(lambda: simplex.solve(models[next(counter) % len(models)]), reps)

    xi = belief.mean
    return (
        tree_benchmarks(scenario, quick)
        | world_benchmarks(scenario, quick)
        | {
            "mpc_simplex_us": simplex_us,
            "ukf_fast_us": ukf_fast,
            "ukf_filterpy_us": ukf_ref,
            "ukf_speedup": ukf_ref / ukf_fast,
            "mpc_solve_us": mpc_us,
            "mpc_iterations_median": float(np.median(iterations)),
            "f_compiled_us": median_us(lambda: f_compiled(xi, u, scenario.dt), reps),
            "h_compiled_us": median_us(lambda: h_compiled(xi, u), reps),
            "f_reference_us": median_us(lambda: f_reference(xi, u, scenario.dt), reps),
            "h_reference_us": median_us(lambda: h_reference(xi, u), reps),
        }
    )


def tree_benchmarks(scenario: Scenario, quick: bool = False) -> dict[str, float]:
    """Median wall time of one MCTS and one QMDP decision at the scenario's tree settings
    (the paper's by default), over the beliefs of the first steps of an MPC episode (the
    search is compiled before the clock starts), and the peak memory one MCTS search
    allocates (its tree and temporaries, by ``tracemalloc``)."""
    from dualctrl_sim.episode import episode_streams, run_episode
    from dualctrl_sim.policies import build_policy

    steps = 3 if quick else 10
    history = run_episode(scenario.replace(steps=steps), build_policy("mpc", scenario))
    pairs = zip(history.belief_mean, history.belief_cov, strict=True)
    beliefs = [GaussianBelief(m, c) for m, c in pairs]
    out: dict[str, float] = {}
    for kind in ("mcts", "qmdp"):
        planner = build_policy(kind, scenario).planner
        rng = episode_streams(scenario.seed, 0)["planner"]
        planner.act(beliefs[0], rng)  # compiles the search
        times = []
        for belief in beliefs[:steps] * (1 if quick else 2):
            t0 = time.perf_counter()
            planner.act(belief, rng)
            times.append(time.perf_counter() - t0)
        out[f"{kind}_decision_ms"] = float(np.median(times) * 1e3)
        if kind == "mcts":
            tracemalloc.start()
            _, info = planner.act(beliefs[0], rng)
            out["mcts_search_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
            out["mcts_belief_nodes"] = float(info["tree"].belief_nodes)
            out["mcts_action_nodes"] = float(info["tree"].action_nodes)
    return out


def world_benchmarks(scenario: Scenario, quick: bool = False) -> dict[str, float]:
    """Median wall time of one MuJoCo control step (substeps, parameter drift, sensors) over
    an episode's worth of random inputs at the scenario's settings, restarted every 50
    steps; and the frames per second of rendering and encoding a 640x480 video."""
    from dualctrl_sim.truth import make_truth

    world = scenario.replace(truth="mujoco")
    truth = make_truth(world)
    rng = np.random.default_rng(0)
    inputs = rng.uniform(-world.u_max, world.u_max, (50, 3))
    start = world.draw_initial_hyperstate(rng)
    times = []
    for _ in range(2 if quick else 20):
        truth.reset(np.random.default_rng(1), start)
        for u in inputs:
            t0 = time.perf_counter()
            truth.step(u)
            times.append(time.perf_counter() - t0)
    rendering = render_benchmark(frames=20 if quick else 60)
    return {"mujoco_step_ms": float(np.median(times) * 1e3), "render_fps": rendering["render_fps"]}


def render_benchmark(frames: int = 60) -> dict[str, float]:
    """Frames per second of the video pipeline at 640x480 on the replay of a real MPC
    episode of ``frames`` frames, after the GL start-up: ``render_fps`` (rendering and
    encoding as ``render_episode`` runs them), ``render_only_fps``, ``encode_only_fps``
    (the same frames, drawn beforehand) and ``gl_startup_s`` (backend choice excluded)."""
    from dualctrl_sim.episode import run_episode
    from dualctrl_sim.policies import build_policy
    from dualctrl_sim.render.base import RenderOptions
    from dualctrl_sim.render.draw import FrameRenderer, prepare_scene
    from dualctrl_sim.render.encode import Encoder
    from dualctrl_sim.render.gl import gl_backend
    from dualctrl_sim.render.video import film, frame_rows

    if frames < 2:
        raise ConfigError(f"render benchmark: frames must be at least 2, got {frames}")
    scenario = Scenario(steps=frames - 1)
    result = run_episode(scenario, build_policy("mpc", scenario))
    options = RenderOptions()
    prepared = prepare_scene(options)
    backend = gl_backend()
    t0 = time.perf_counter()
    renderer = FrameRenderer(prepared, options, backend)
    out = {"gl_startup_s": time.perf_counter() - t0}
    rows = frame_rows(result)
    try:
        with tempfile.TemporaryDirectory() as folder:
            t0 = time.perf_counter()
            images = [renderer.draw(*row).copy() for row in rows]
            out["render_only_fps"] = frames / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            encoder = Encoder(Path(folder) / "encode.mp4", options)
            for image in images:
                encoder.write(image)
            encoder.finish()
            out["encode_only_fps"] = frames / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            film(renderer, Encoder(Path(folder) / "both.mp4", options), result)
            out["render_fps"] = frames / (time.perf_counter() - t0)
    finally:
        renderer.close()
    return out
