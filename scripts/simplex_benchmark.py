"""Time the compiled simplex (SimplexL1MPC) against OSQP (L1MPC) on random push instances.

The instances are the push's linear model at random estimates: hyperstate ~ N(1, 0.5),
parameters clipped into the scenario's bounds (all >= 0.0625, friction <= 3), so some are
explosive (``1 - dt mu / m < -1``). Prints the median wall time of one ``solve`` call (and
the 90th and 99th percentiles), and of the bare kernel, the median pivots and iterations,
and how far OSQP's objective is from the simplex's (L1MPC warm-starts each solve from the
previous one, as in closed loop, which on unrelated instances helps little).

With ``--highs COUNT``, instead: the simplex against scipy's HiGHS on COUNT instances of
``dualctrl_sim.bench.mpc_instances`` (horizons 4 to 24, low mass and high friction or not,
Euler and zoh, both reward presets; the slow test in tests/test_l1_simplex.py checks the
same 2000): per horizon and kind, the instances, the simplex's reported failures and its
wrong answers (reported optimal, more than 1e-7 from HiGHS's optimum), the worst relative
difference of a certified answer from HiGHS's optimum, how many of HiGHS's plans cost more
than 1e-7 above its optimum when rolled out, and the median times of both.

    .venv/bin/python scripts/simplex_benchmark.py [--instances 2000] [--osqp-instances 200]
    .venv/bin/python scripts/simplex_benchmark.py --highs 2000
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import linprog

from dualctrl_sim.bench import MPC_HORIZONS, mpc_instances
from dualctrl_sim.problem import BoxPushProblem
from dualctrl_sim.scenario import Scenario
from planners.base import LinearL1Model
from planners.l1_simplex import SimplexL1MPC, new_workspace, solve_kernel
from planners.mpc import L1MPC, MPCSettings, rollout

# HiGHS's default feasibility tolerances (1e-7) leave its objective a few 1e-7 off the
# optimum on explosive instances; these make it a reference to about 1e-10.
TIGHT = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}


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


def compare_with_highs(count: int, seed: int) -> None:
    """Print the simplex against HiGHS per horizon and kind (see the module docstring);
    the simplex's solves are timed in a pass of their own, HiGHS's in another."""
    solvers = {h: SimplexL1MPC(MPCSettings(horizon=h)) for h in MPC_HORIZONS}
    lps = {h: L1MPC(MPCSettings(horizon=h)) for h in MPC_HORIZONS}
    cases = list(mpc_instances(count, seed))
    solutions = []
    simplex_s = np.empty(count)
    for i, (key, model) in enumerate(cases):
        start = time.perf_counter()
        solutions.append(solvers[key[0]].solve(model))
        simplex_s[i] = time.perf_counter() - start
    rows: dict = {}
    failed_classes: dict = {}
    highs_failures = 0
    for i, ((key, model), solution) in enumerate(zip(cases, solutions, strict=True)):
        lp = lps[key[0]].lp_matrices(model)
        start = time.perf_counter()
        result = linprog(lp.c, A_eq=lp.a_eq, b_eq=lp.b_eq, bounds=lp.bounds, method="highs",
                         options=TIGHT)  # fmt: skip
        row = rows.setdefault(key[:2], dict.fromkeys(("n", "fail", "wrong", "worst", "loose"), 0))
        row.setdefault("s", []).append(simplex_s[i])
        row.setdefault("h", []).append(time.perf_counter() - start)
        row["n"] += 1
        if result.status != 0:
            highs_failures += 1
            continue
        scale = max(1.0, abs(result.fun))
        if not solution.solved:
            row["fail"] += 1
            failed_classes[key] = failed_classes.get(key, 0) + 1
        else:
            difference = abs(solution.objective - result.fun) / scale
            row["worst"] = max(row["worst"], difference)
            row["wrong"] += difference > 1e-7
        stages = result.x.reshape(key[0], -1)
        m = model.b.shape[1]
        plan = np.clip(stages[:, :m] - stages[:, m : 2 * m], -model.u_max, model.u_max)
        row["loose"] += rollout(model, plan)[1] - result.fun > 1e-7 * scale
    print(f"{count} instances (seed {seed}); HiGHS failed on {highs_failures}")
    print(f"{'horizon':>7} {'low mass':>9} {'instances':>10} {'failures':>9} {'wrong':>6} "
          f"{'worst diff':>11} {'HiGHS plan off':>15} {'simplex us':>11} "
          f"{'HiGHS ms':>9}")  # fmt: skip
    for (horizon, low_mass), row in sorted(rows.items()):
        print(f"{horizon:>7} {'yes' if low_mass else 'no':>9} {row['n']:>10} {row['fail']:>9} "
              f"{row['wrong']:>6} {row['worst']:>11.1e} {row['loose']:>15} "
              f"{1e6 * np.median(row['s']):>11.1f} {1e3 * np.median(row['h']):>9.2f}")  # fmt: skip
    total = sum(row["fail"] for row in rows.values())
    print(f"failures: {total} of {count} ({100 * total / count:.2f}%)", end="")
    print("".join(f"; {n} in {k}" for k, n in sorted(failed_classes.items())))
    print("wrong: answers reported optimal more than 1e-7 from HiGHS's optimum; HiGHS plan "
          "off: HiGHS's plan, rolled out, costs more than 1e-7 above its optimum")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=2000)
    parser.add_argument("--osqp-instances", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--highs", type=int, metavar="COUNT", help="compare with HiGHS instead")
    args = parser.parse_args()
    if args.highs:
        SimplexL1MPC().solve(instances(1, args.seed)[0])  # compile or load the cache
        compare_with_highs(args.highs, args.seed)
        return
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
