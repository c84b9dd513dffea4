"""Benchmarks of the hot paths (`dualctrl bench`): UKF fast path vs filterpy, the other
estimators' steps (iterated UKF, EKF, particle filter), the MPC solve
(OSQP and the compiled simplex), f/h evaluations, whole MCTS and QMDP decisions at the
paper's settings, a MuJoCo control step, video rendering, and what compiling costs
(``bench_compile``). Medians of many repetitions, after a warm-up, on one core; each figure
with a target is judged against it (``TARGETS``)."""

from __future__ import annotations

import itertools
import tempfile
import time
import tracemalloc
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from dualctrl_sim.bench_compile import compile_benchmarks
from dualctrl_sim.model import (
    REWARD_PRESETS,
    f_compiled,
    f_reference,
    h_compiled,
    h_reference,
)
from dualctrl_sim.scenario import ConfigError, Scenario, build_scenario
from planners.base import GaussianBelief, LinearL1Model
from planners.mpc import LPSolver

# What each figure should be (the issues' and the guides' targets): (relation, bound).
TARGETS: dict[str, tuple[str, float]] = {
    "mcts_decision_ms": ("<=", 50.0),
    "qmdp_decision_ms": ("<=", 20.0),
    "mcts_mpcleaf_decision_ms": ("<=", 100.0),
    "rollout_decision_ms": ("<=", 50.0),
    "dual_mpc_decision_ms": ("<=", 50.0),
    "mcts_search_peak_mb": ("<=", 50.0),
    "mcts_warm_first_decision_s": ("<=", 1.0),
    "cold_compile_s": ("<=", 60.0),
    "mujoco_step_ms": ("<=", 1.0),
    "render_fps": (">=", 15.0),
    "mpc_solve_us": ("<=", 50.0),
    "ukf_fast_us": ("<=", 5.0),
    "ukf_speedup": (">=", 50.0),
    "iukf_us": ("<=", 30.0),
    "ekf_us": ("<=", 5.0),
    "pf_us": ("<=", 1000.0),
}


def verdict(key: str, value: float) -> tuple[str, str]:
    """The target of figure ``key`` in words (``<= 5``) and whether ``value`` meets it
    (``met`` or ``missed``); two empty strings for a figure without a target."""
    if key not in TARGETS:
        return "", ""
    relation, bound = TARGETS[key]
    met = value <= bound if relation == "<=" else value >= bound
    return f"{relation} {bound:g}", "met" if met else "missed"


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


# Classes of MPC instances, (horizon, low mass and high friction, discretisation, reward
# preset), for checking the MPC solvers against a reference (tests/test_l1_simplex.py and
# scripts/simplex_benchmark.py --highs).
MPC_HORIZONS = (4, 12, 20, 24)
# The discretisations of the physics; the authors' code's step is left out: with its
# position coefficient dt - (dt mu)^2 / m, the low-mass class's LPs are beyond HiGHS's own
# numerics at long horizons (status 4), so there is no reference to check against.
MPC_DISCRETISATIONS = ("euler", "zoh")
MPC_CLASSES = tuple(
    itertools.product(MPC_HORIZONS, (False, True), MPC_DISCRETISATIONS, sorted(REWARD_PRESETS))
)


def mpc_instances(
    count: int, seed: int, classes: Sequence[tuple] = MPC_CLASSES
) -> Iterator[tuple[tuple, LinearL1Model]]:
    """``count`` linear models of the push, cycling over ``classes``: the estimate
    ~ N(1, 0.5) (parameters truncated to the scenario's bounds, as the problem does), and
    in a low-mass class the mass within 12% of its lower bound and the friction in
    [1.6, 3], where the Euler step multiplies the velocity by ``1 - dt mu / m < -1`` (an
    explosive model; under zoh, ``e^(-dt mu / m)`` is close to 0). Yields ``(class,
    model)``."""
    from dualctrl_sim.problem import BoxPushProblem

    problems = {
        (d, p): BoxPushProblem(build_scenario({"discretisation": d, "reward_preset": p}))
        for d in MPC_DISCRETISATIONS
        for p in REWARD_PRESETS
    }
    lower = Scenario().param_lower[0]  # the mass's
    rng = np.random.default_rng(seed)
    for i in range(count):
        key = classes[i % len(classes)]
        _, low_mass, discretisation, preset = key
        estimate = rng.normal(1.0, np.sqrt(0.5), 11)
        if low_mass:
            estimate[6], estimate[7] = rng.uniform(lower, 1.12 * lower), rng.uniform(1.6, 3.0)
        yield key, problems[discretisation, preset].linear_model(estimate)


def _ukf_case(scenario: Scenario, rng: np.random.Generator):
    """A realistic filter input: a mid-episode belief, an input and the observation."""
    mean = np.concatenate([[1.0, 1.0, 0.5, 0.3, -0.2, 0.1], [1.1, 0.9, 1.2, 0.8, 1.05]])
    g = rng.normal(size=(11, 11)) * 0.05
    cov = g @ g.T + 0.01 * np.eye(11)
    u = np.array([2.0, -1.0, 0.5])
    z = h_reference(f_reference(mean + 0.01, u, scenario.dt), u)[list(scenario.channels)]
    return GaussianBelief(mean, cov), u, z


def run_benchmarks(
    scenario: Scenario | None = None,
    quick: bool = False,
    say: Callable[[str], object] = lambda message: None,
) -> dict[str, float]:
    """Run every benchmark; a flat dict of medians (``_us``: microseconds, ``_ms``:
    milliseconds), ratios, iteration and node counts and the MCTS search's peak memory
    (``_mb``), named by what they measure. The MPC solves models at 64 perturbed estimates
    in turn with each solver (``mpc_simplex_*``, ``mpc_osqp_*``; OSQP warm-started from
    the previous one's solution); ``mpc_solve_us`` is the scenario's ``mpc_solver``'s.
    ``say`` is told what is being measured as each part starts (a progress line)."""
    from dualctrl_sim.problem import BoxPushProblem
    from planners.l1_simplex import SimplexL1MPC
    from planners.mpc import L1MPC, MPCSettings

    scenario = scenario or Scenario()
    rng = np.random.default_rng(0)
    reps = 300 if quick else 3000
    belief, u, z = _ukf_case(scenario, rng)
    say("the UKF step, compiled and filterpy's")
    fast = scenario.make_ukf(backend="fast")
    reference = scenario.make_ukf(backend="filterpy")
    # Interleave rounds so drifting machine load hits both sides alike.
    fast_t, ref_t = [], []
    for _ in range(5):
        fast_t.append(median_us(lambda: fast.step(belief, u, z), reps))
        ref_t.append(median_us(lambda: reference.step(belief, u, z), max(reps // 10, 30)))
    ukf_fast, ukf_ref = float(np.median(fast_t)), float(np.median(ref_t))
    say("the other estimators' steps: iterated UKF, EKF, particle filter")
    estimators = estimator_benchmarks(scenario, belief, u, z, reps)

    problem = BoxPushProblem(scenario)
    estimates = [belief.mean + rng.normal(0, 0.05, 11) for _ in range(64)]
    models = [problem.linear_model(e) for e in estimates]
    mpc: dict[str, float] = {}
    say("the MPC solve, the exact simplex and OSQP")
    for name, solver in (("simplex", SimplexL1MPC), ("osqp", L1MPC)):
        mpc |= _mpc_benchmark(name, solver(MPCSettings(horizon=scenario.mpc_horizon)), models,
                              reps if name == "simplex" else reps // 3)  # fmt: skip
    mpc["mpc_solve_us"] = mpc[f"mpc_{scenario.mpc_solver}_us"]

    xi = belief.mean
    say("f and h, compiled and plain Python")
    model = {
        "f_compiled_us": median_us(lambda: f_compiled(xi, u, scenario.dt), reps),
        "h_compiled_us": median_us(lambda: h_compiled(xi, u), reps),
        "f_reference_us": median_us(lambda: f_reference(xi, u, scenario.dt), reps),
        "h_reference_us": median_us(lambda: h_reference(xi, u), reps),
    }
    say("decisions of mcts, qmdp, mcts with the MPC leaf, rollout and dual-mpc (each loads "
        "its search from the cache, or compiles it first, 10-30 s)")  # fmt: skip
    trees = tree_benchmarks(scenario, quick)
    say("a MuJoCo control step and video rendering")
    world = world_benchmarks(scenario, quick)
    cold = "" if quick else ", and a cold compile of every planner and estimator (1-3 min)"
    say(f"the first MCTS decision of a new process (the cache warm){cold}")
    compiling = compile_benchmarks(cold=not quick)
    return (
        trees
        | compiling
        | world
        | mpc
        | model
        | estimators
        | {
            "ukf_fast_us": ukf_fast,
            "ukf_filterpy_us": ukf_ref,
            "ukf_speedup": ukf_ref / ukf_fast,
        }
    )


def estimator_benchmarks(
    scenario: Scenario, belief: GaussianBelief, u: np.ndarray, z: np.ndarray, reps: int
) -> dict[str, float]:
    """Median wall time of one step of the iterated UKF (``iukf_us``, at the scenario's
    iterations), the EKF (``ekf_us``) and the particle filter (``pf_us``, at the scenario's
    particles, its cloud carried from one step to the next, its random draws included), on
    the UKF benchmark's belief, input and observation."""
    from dualctrl_sim.estimators.factory import make_estimator

    out = {}
    for kind in ("iukf", "ekf"):
        estimator = make_estimator(scenario, kind=kind)
        out[f"{kind}_us"] = median_us(lambda e=estimator: e.step(belief, u, z), reps)
    pf = make_estimator(scenario, kind="pf")
    pf.start(belief, np.random.default_rng(0))
    state = {"belief": belief}

    def pf_step() -> None:
        state["belief"] = pf.step(state["belief"], u, z).belief

    out["pf_us"] = median_us(pf_step, max(reps // 10, 30))
    out["pf_particles"] = float(scenario.pf_particles)
    return out


def _mpc_benchmark(
    name: str, solver: LPSolver, models: list[LinearL1Model], reps: int
) -> dict[str, float]:
    """Median wall time of one ``solver.solve`` over ``models`` in turn (OSQP warm-started
    from the previous one's solution), its median iterations and its fallbacks."""
    counter = iter(range(10**9))
    iterations: list[int] = []

    def step() -> None:
        iterations.append(solver.solve(models[next(counter) % len(models)]).iterations)

    return {
        f"mpc_{name}_us": median_us(step, reps),
        f"mpc_{name}_iterations_median": float(np.median(iterations)),
        f"mpc_{name}_fallbacks": float(solver.fallbacks),
    }


def tree_benchmarks(scenario: Scenario, quick: bool = False) -> dict[str, float]:
    """Median wall time of one decision of MCTS and QMDP at the scenario's tree settings
    (the paper's by default), of MCTS with the MPC leaf value (``mcts_mpcleaf``, at the same
    iterations), of the rollout planner and of the dual MPC at their settings, over the
    beliefs of the first steps of an MPC episode (each planner compiled before the clock
    starts), and the peak
    memory one MCTS search allocates (its tree and temporaries, by ``tracemalloc``)."""
    from dualctrl_sim.episode import episode_streams, run_episode
    from dualctrl_sim.policies import build_policy

    steps = 3 if quick else 10
    history = run_episode(scenario.replace(steps=steps), build_policy("mpc", scenario))
    pairs = zip(history.belief_mean, history.belief_cov, strict=True)
    beliefs = [GaussianBelief(m, c) for m, c in pairs]
    out: dict[str, float] = {}
    variants = {  # key -> (planner, scenario)
        "mcts": ("mcts", scenario),
        "qmdp": ("qmdp", scenario),
        "mcts_mpcleaf": ("mcts", scenario.replace(tree_leaf_value="mpc")),
        "rollout": ("rollout", scenario),
        "dual_mpc": ("dual-mpc", scenario),
    }
    for kind, (name, setting) in variants.items():
        planner = build_policy(name, setting).planner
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
    inputs = rng.uniform(-world.u_bound, world.u_bound, (50, 3))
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
