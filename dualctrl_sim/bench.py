"""Micro-benchmarks of the hot paths (`dualctrl bench`): UKF fast path vs filterpy, the warm
MPC solve, and f/h evaluations. Medians of many repetitions, after a warm-up, on one core."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from dualctrl_sim.model import f_compiled, f_reference, h_compiled, h_reference
from dualctrl_sim.scenario import Scenario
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
    """Run every micro-benchmark; a flat dict of medians (microseconds), ratios and the
    median OSQP iteration count. The MPC solves models at 64 perturbed estimates in turn,
    each warm-started from the previous one's solution."""
    from dualctrl_sim.problem import BoxPushProblem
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

    xi = belief.mean
    return {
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
