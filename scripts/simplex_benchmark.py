"""Time the compiled simplex (SimplexL1MPC) against OSQP (L1MPC) on random push instances.

The instances are the push's linear model at random estimates: hyperstate ~ N(1, 0.5),
parameters clipped into the scenario's bounds (all >= 0.0625, friction <= 3), so some are
explosive (``1 - dt mu / m < -1``). Prints the median wall time of one ``solve`` call (and
the 90th and 99th percentiles), and of the bare kernel, the median pivots and iterations,
and how far OSQP's objective is from the simplex's (L1MPC warm-starts each solve from the
previous one, as in closed loop, which on unrelated instances helps little).

    .venv/bin/python scripts/simplex_benchmark.py [--instances 2000] [--osqp-instances 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import Scenario
from planners.base import LinearL1Model
from planners.l1_simplex import SimplexL1MPC, new_workspace, solve_kernel
from planners.mpc import L1MPC


def instances(count: int, seed: int) -> list[LinearL1Model]:
    """``count`` random push models (see the module docstring)."""
    scenario = Scenario()
    problem = BoxPushProblem(scenario)
    rng = np.random.default_rng(seed)
    lower, upper = scenario.param_lower, scenario.param_upper
    models = []
    for _ in range(count):
        estimate = rng.normal(1.0, np.sqrt(0.5), 11)
        estimate[6:] = np.clip(estimate[6:], lower, upper)
        models.append(problem.linear_model(estimate))
    return models


def time_solves(solver, models: list[LinearL1Model]) -> tuple[np.ndarray, list]:
    """Wall time of each ``solver.solve`` call (seconds) and the solutions."""
    times, solutions = np.empty(len(models)), []
    for i, model in enumerate(models):
        start = time.perf_counter()
        solutions.append(solver.solve(model))
        times[i] = time.perf_counter() - start
    return times, solutions


def time_kernel(solver: SimplexL1MPC, models: list[LinearL1Model]) -> np.ndarray:
    """Wall time of the bare kernel call on each model (a fresh workspace each)."""
    times = np.empty(len(models))
    for i, model in enumerate(models):
        n, m = model.b.shape
        work = new_workspace(n, m, solver.settings.horizon)
        args = (model.a, model.b, model.x0, model.state_weights, model.input_weights)
        start = time.perf_counter()
        solve_kernel(*args, model.u_max, *work)
        times[i] = time.perf_counter() - start
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=2000)
    parser.add_argument("--osqp-instances", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    models = instances(args.instances, args.seed)
    explosive = sum(model.a[3, 3] < -1.0 or model.a[4, 4] < -1.0 for model in models)

    simplex = SimplexL1MPC()
    time_solves(simplex, instances(50, args.seed + 1))  # warm-up: compile or load the cache
    pivots = []
    for model in models:  # pivots and iterations (an untimed pass)
        simplex.solve(model)
        pivots.append(simplex.last_info["pivots"])
    s_times, s_solutions = time_solves(simplex, models)
    k_times = time_kernel(simplex, models)

    osqp = L1MPC()
    few = models[: args.osqp_instances]
    time_solves(osqp, instances(5, args.seed + 1))  # warm-up
    o_times, o_solutions = time_solves(osqp, few)
    errors = [
        abs(o.objective - s.objective) / max(abs(s.objective), 1e-12)
        for o, s in zip(o_solutions, s_solutions, strict=False)
        if o.solved and s.solved
    ]

    print(
        f"{args.instances} random push instances (seed {args.seed}, {explosive} explosive), "
        f"horizon {simplex.settings.horizon}; OSQP on the first {len(few)}"
    )
    header = f"{'solver':<24}{'median us':>11}{'p90 us':>10}{'p99 us':>10}{'med. iters':>12}"
    print(header + f"{'fallbacks':>11}")
    s_iters = np.median([s.iterations for s in s_solutions])
    o_iters = np.median([o.iterations for o in o_solutions])
    rows = [
        ("SimplexL1MPC.solve", s_times, s_iters, simplex.fallbacks),
        ("  kernel alone", k_times, s_iters, 0),
        ("L1MPC (OSQP).solve", o_times, o_iters, osqp.fallbacks),
    ]
    for name, times, iters, fallbacks in rows:
        us = 1e6 * times
        print(
            f"{name:<24}{np.median(us):>11.1f}{np.percentile(us, 90):>10.1f}"
            f"{np.percentile(us, 99):>10.1f}"
            f"{iters:>12.0f}{fallbacks:>11}"
        )
    print(
        f"simplex: median pivots {np.median(pivots):.0f} (max {max(pivots):.0f}), iterations "
        "= pivots + bound flips; OSQP iterations are ADMM iterations"
    )
    print(
        f"OSQP objective vs the simplex optimum: median relative excess "
        f"{np.median(errors):.1e}, worst {max(errors):.1e}"
    )
    print(f"speed-up of the median solve: {np.median(o_times) / np.median(s_times):.0f}x")


if __name__ == "__main__":
    main()
