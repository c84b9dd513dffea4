"""Certainty-equivalent linear MPC with an L1 cost, solved as a linear program by OSQP.

At each decision the problem's linear model at the belief mean is planned on over a horizon
of ``H`` inputs ``u_0..u_{H-1}`` and predicted states ``x_1..x_H``::

    minimise    sum_{k=1..H} w_x.|x_k| + sum_{k=0..H-1} w_u.|u_k|     (no terminal cost)
    subject to  x_{k+1} = A x_k + B u_k,  x_0 given,  |u_k| <= u_max.

The absolute values are removed by splitting every variable into its positive and negative
parts, ``x_k = p_k - q_k`` and ``u_k = u+_k - u-_k``, all parts non-negative. As the weights
are non-negative, an optimum never needs both parts of one entry positive, so the cost
``w.(p + q)`` is ``w.|x|`` there. Against epigraph slacks (``t >= +-x``, ``s >= +-u``) this
has as many variables but no inequality rows: the LP is the ``H n`` dynamics equalities and
simple bounds on the variables, which OSQP takes as identity rows. For the planar push
(n = 6, m = 3, H = 12) that is 216 variables, 72 + 216 = 288 rows, 678 nonzeros.

OSQP sees every variable multiplied by its cost weight (a zero weight leaves it alone), so
its cost vector is all ones. This diagonal change of variables leaves the LP as it is, but
ADMM measures primal and dual residuals against one scale; on the push it about halves the
iterations and the solves that run out of them. The problem is set up once; later solves
write the new ``A`` and ``B`` entries into the constraint matrix in place, update the
right-hand side for the new ``x_0``, and warm-start from the previous solution shifted by
one step (the usual receding-horizon guess).
"""

from __future__ import annotations

import ctypes
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Protocol

import numpy as np
import osqp
import scipy.sparse as sp

from planners.base import GaussianBelief, LinearisableProblem, LinearL1Model

_ACCEPTED = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)


@dataclass(frozen=True)
class MPCSettings:
    """Horizon and OSQP settings of :class:`L1MPC`.

    ADMM converges slowly on LPs, and these MPC LPs are degenerate (many states and inputs
    exactly zero or saturated at the optimum), so the defaults trade iterations for
    accuracy. On random push instances and closed-loop push episodes they give the LP
    optimum to a few ``1e-4`` relative (worst seen about ``1e-3``); OSQP's own defaults
    (``1e-3``/``1e-3``) leave about ``1e-3``, and ``1e-4``/``1e-4`` often stalls ADMM until
    ``max_iter``. ``eps_rel`` matters most, as it bounds the duality gap relative to the
    objective; ``eps_abs`` applies to the weight-scaled problem, whose cost entries are one.
    Polishing (one solve on the guessed active set) makes the optimum exact when it
    succeeds, which on these degenerate LPs is the minority of solves, at a small cost next
    to the iterations. ``max_iter`` is generous because running out of iterations means
    falling back to the zero input.
    """

    horizon: int = 12
    eps_abs: float = 1e-3
    eps_rel: float = 3e-4
    max_iter: int = 20_000
    polish: bool = True

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {self.horizon}")
        for name in ("eps_abs", "eps_rel"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if self.max_iter < 1:
            raise ValueError(f"max_iter must be at least 1, got {self.max_iter}")


@dataclass(frozen=True)
class MPCSolution:
    """One MPC solve.

    ``inputs`` (H x m) is the plan clipped to the input bounds, ``u0`` its first row,
    ``states`` (H x n) the predicted ``x_1..x_H`` and ``objective`` the LP optimum, the L1
    cost of the plan (both as OSQP returns them, so to its tolerance). When OSQP fails
    (``solved`` false) the plan is the zero input, ``states`` its rollout through the model
    and ``objective`` that rollout's cost (NaN for a model with non-finite entries).
    ``solve_time_s`` is the wall time of the whole call, updates included.
    """

    u0: np.ndarray
    inputs: np.ndarray
    states: np.ndarray
    objective: float
    status: str
    solved: bool
    solve_time_s: float
    iterations: int


@dataclass(frozen=True)
class LinearProgram:
    """The MPC LP in ``scipy.optimize.linprog`` form: minimise ``c.z`` subject to
    ``a_eq z = b_eq`` and ``bounds[:, 0] <= z <= bounds[:, 1]``."""

    c: np.ndarray
    a_eq: sp.csr_matrix
    b_eq: np.ndarray
    bounds: np.ndarray


def _theta(model: LinearL1Model) -> np.ndarray:
    """The entries of ``A`` and ``B`` as one vector, ``[A.ravel(), B.ravel()]``."""
    return np.concatenate((model.a.ravel(), model.b.ravel()))


def _cost(model: LinearL1Model, horizon: int) -> np.ndarray:
    """The LP cost vector: ``[w_u, w_u, w_x, w_x]`` for each stage."""
    stage = (model.input_weights, model.input_weights, model.state_weights, model.state_weights)
    return np.tile(np.concatenate(stage), horizon)


class _Layout:
    """Where everything lives in the LP, computed once per sparsity pattern.

    Variables are ordered by stage, stage ``k`` being ``[u+_k, u-_k, p_{k+1}, q_{k+1}]``
    (``2m + 2n`` entries), and so are the rows, stage ``k`` being the ``n`` dynamics rows of
    ``x_{k+1}`` followed by one bound row per variable of the stage; shifting a solution by
    one step is then a slice. The entries of ``[A, B]`` set in ``pattern`` are structurally
    present in the constraint matrix: ``value_pos`` are their places in its CSC data, to be
    filled with ``value_sign * theta[value_src]`` divided by the scale of column
    ``value_col``.
    """

    def __init__(self, n: int, m: int, horizon: int, pattern: np.ndarray) -> None:
        self.n, self.m, self.horizon, self.pattern = n, m, horizon, pattern
        ns = 2 * m + 2 * n
        nr = n + ns
        self.stage_vars, self.stage_rows = ns, nr
        self.num_vars, self.num_rows = horizon * ns, horizon * nr

        stage = np.arange(horizon)
        col0, row0 = stage * ns, stage * nr
        dyn, var = np.arange(n), np.arange(ns)
        dyn_rows = (row0[:, None] + dyn).ravel()
        # Constant entries: one per bound row, and +p - q of x_{k+1} in its dynamics rows.
        p_cols = (col0[:, None] + 2 * m + dyn).ravel()
        rows = [(row0[:, None] + n + var).ravel(), np.repeat(dyn_rows, 2)]
        cols = [(col0[:, None] + var).ravel(), np.stack((p_cols, p_cols + n), axis=1).ravel()]
        signs = [np.ones(horizon * ns), np.tile([1.0, -1.0], horizon * n)]
        srcs = [np.full(horizon * ns + 2 * horizon * n, -1)]
        # -A (p_k - q_k) in the dynamics rows of x_{k+1} for k >= 1 (x_0 is data).
        ai, aj = np.nonzero(pattern[:, :n])
        c = (col0[:-1, None] + 2 * m + aj).ravel()
        rows.append(np.repeat((row0[1:, None] + ai).ravel(), 2))
        cols.append(np.stack((c, c + n), axis=1).ravel())
        signs.append(np.tile([-1.0, 1.0], ai.size * (horizon - 1)))
        srcs.append(np.repeat(np.tile(ai * n + aj, horizon - 1), 2))
        # -B (u+_k - u-_k) in the dynamics rows of x_{k+1}.
        bi, bj = np.nonzero(pattern[:, n:])
        c = (col0[:, None] + bj).ravel()
        rows.append(np.repeat((row0[:, None] + bi).ravel(), 2))
        cols.append(np.stack((c, c + m), axis=1).ravel())
        signs.append(np.tile([-1.0, 1.0], bi.size * horizon))
        srcs.append(np.repeat(np.tile(n * n + bi * m + bj, horizon), 2))

        row, col = np.concatenate(rows), np.concatenate(cols)
        order = np.lexsort((row, col))  # CSC order: by column, then by row
        self.indices = row[order]
        self.indptr = np.concatenate(([0], np.cumsum(np.bincount(col, minlength=self.num_vars))))
        self.signs = np.concatenate(signs)[order]
        self.entry_col = col[order]
        self.dyn_entry = self.indices % nr < n
        src = np.concatenate(srcs)[order]
        self.value_pos = np.flatnonzero(src >= 0)
        self.value_src = src[self.value_pos]
        self.value_sign = self.signs[self.value_pos]
        self.value_col = self.entry_col[self.value_pos]

        self.dyn0_rows = dyn  # the rows of x_1, whose right-hand side is A x_0
        self.dyn_rows = dyn_rows
        self.bound_rows = (row0[:, None] + n + var).ravel()
        self.input_rows = (row0[:, None] + n + np.arange(2 * m)).ravel()

    def values(self, theta: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """The model-dependent matrix entries, in the order of ``value_pos``."""
        return self.value_sign * theta[self.value_src] / scale[self.value_col]

    def matrix(self, theta: np.ndarray, scale: np.ndarray) -> sp.csc_matrix:
        """The constraint matrix in variables multiplied by ``scale``: dynamics entries are
        divided by their column's scale, bound rows stay identity rows."""
        data = self.signs.copy()
        data[self.value_pos] = self.value_sign * theta[self.value_src]
        data[self.dyn_entry] /= scale[self.entry_col[self.dyn_entry]]
        shape = (self.num_rows, self.num_vars)
        return sp.csc_matrix((data, self.indices, self.indptr), shape=shape)

    def bounds(self, model: LinearL1Model, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row bounds ``l <= C z <= u`` for the model, in variables multiplied by ``scale``."""
        lower = np.zeros(self.num_rows)
        lower[self.dyn0_rows] = model.a @ model.x0
        upper = np.full(self.num_rows, np.inf)
        upper[self.dyn_rows] = lower[self.dyn_rows]
        upper[self.input_rows] = np.tile(np.concatenate((model.u_max, model.u_max)), self.horizon)
        upper[self.bound_rows] *= scale
        return lower, upper

    def inputs(self, z: np.ndarray) -> np.ndarray:
        """The planned inputs ``u+ - u-`` (H x m) of a solution ``z``."""
        stages = z.reshape(self.horizon, self.stage_vars)
        return stages[:, : self.m] - stages[:, self.m : 2 * self.m]

    def states(self, z: np.ndarray) -> np.ndarray:
        """The predicted states ``p - q`` (H x n) of a solution ``z``."""
        stages = z.reshape(self.horizon, self.stage_vars)
        return stages[:, 2 * self.m : 2 * self.m + self.n] - stages[:, 2 * self.m + self.n :]


def _interrupt_record(solver: osqp.OSQP) -> Callable[[], int]:
    """OSQP's record of a SIGINT since its last solve began (``osqp_is_interrupted``, which
    its algebra's extension module exports): set by its handler whenever the signal came,
    where the status tells only of one that came while OSQP still looked. A function
    returning 0 where the module does not export it."""
    try:
        record = ctypes.CDLL(solver.ext.__file__).osqp_is_interrupted
    except (AttributeError, OSError):
        return lambda: 0
    record.restype = ctypes.c_int
    record.argtypes = []
    return record


def _shifted(v: np.ndarray, stage_size: int) -> np.ndarray:
    """``v`` moved one stage earlier, its last stage repeated: the receding-horizon guess."""
    return np.concatenate((v[stage_size:], v[-stage_size:]))


def _finite(model: LinearL1Model) -> bool:
    """Whether the model can be handed to OSQP: all finite, bar infinite input bounds."""
    arrays = (model.a, model.b, model.x0, model.state_weights, model.input_weights)
    return all(np.all(np.isfinite(v)) for v in arrays) and not np.any(np.isnan(model.u_max))


def rollout(model: LinearL1Model, inputs: np.ndarray) -> tuple[np.ndarray, float]:
    """States ``x_1..x_H`` of the model under ``inputs`` (H x m) and their L1 cost."""
    states = np.empty((inputs.shape[0], model.x0.size))
    x = model.x0
    for k, u in enumerate(inputs):
        x = model.a @ x + model.b @ u
        states[k] = x
    cost = np.abs(states) @ model.state_weights + np.abs(inputs) @ model.input_weights
    return states, float(cost.sum())


def zero_input_solution(
    model: LinearL1Model, horizon: int, status: str, iterations: int, start: float
) -> MPCSolution:
    """The answer to a failed solve: the zero input, its rollout and that rollout's cost
    (NaN for a model with non-finite entries); ``start`` is the solve's start time."""
    inputs = np.zeros((horizon, model.b.shape[1]))
    with np.errstate(all="ignore"):  # a non-finite model rolls out to NaN, as documented
        states, cost = rollout(model, inputs)
    return MPCSolution(
        u0=inputs[0].copy(),
        inputs=inputs,
        states=states,
        objective=cost,
        status=status,
        solved=False,
        solve_time_s=time.perf_counter() - start,
        iterations=iterations,
    )


class L1MPC:
    """The L1 MPC LP of a sequence of linear models, solved by one reused OSQP problem.

    The constraint matrix has the sparsity pattern of the first model: an entry of ``A`` or
    ``B`` that is zero there is left out. Should a later model be nonzero at such an entry,
    the problem is set up again with the union of both patterns (counted in ``rebuilds``);
    a model of other dimensions than the first is an error. A warm-started solve that OSQP
    reports as neither solved nor solved inaccurate is retried once from zero (a guess from
    a rather different model can stall ADMM). Failures are answered with the zero input and
    counted in ``fallbacks``: a solve that still fails, and a model with a non-finite entry,
    which is never handed to OSQP.
    """

    def __init__(self, settings: MPCSettings | None = None) -> None:
        self.settings = settings or MPCSettings()
        self.fallbacks = 0
        self.rebuilds = 0
        self._layout: _Layout | None = None
        self._solver: osqp.OSQP | None = None
        self._theta = np.empty(0)
        self._scale = np.empty(0)
        self._warm: tuple[np.ndarray, np.ndarray] | None = None
        self._rho0 = 0.0
        self._interrupted: Callable[[], int] = lambda: 0

    def reset(self) -> None:
        """Drop the warm start: the next solve starts OSQP from zero and its initial rho."""
        self._warm = None

    def lp_matrices(self, model: LinearL1Model) -> LinearProgram:
        """The LP that :meth:`solve` hands OSQP for ``model``, in the original (unscaled)
        variables ``[u+_k, u-_k, p_{k+1}, q_{k+1}]`` stage by stage and ``linprog`` form."""
        model.validate()
        n, m = model.b.shape
        layout = _Layout(n, m, self.settings.horizon, np.hstack((model.a, model.b)) != 0)
        ones = np.ones(layout.num_vars)
        matrix = layout.matrix(_theta(model), ones).tocsr()
        lower, upper = layout.bounds(model, ones)
        rows = layout.bound_rows
        return LinearProgram(
            c=_cost(model, self.settings.horizon),
            a_eq=matrix[layout.dyn_rows],
            b_eq=lower[layout.dyn_rows],
            bounds=np.column_stack((lower[rows], upper[rows])),
        )

    def solve(self, model: LinearL1Model) -> MPCSolution:
        """Plan on ``model``: update the OSQP problem in place, warm-start it and solve."""
        start = time.perf_counter()
        model.validate()
        if not _finite(model):
            return self._fallback(model, "non-finite model", 0, start)
        solver, layout = self._prepare(model)
        lower, upper = layout.bounds(model, self._scale)
        solver.update(l=lower, u=upper)
        warm, self._warm = self._warm, None
        result = self._run(solver, layout, warm)
        iterations = result.info.iter
        if result.info.status_val not in _ACCEPTED and warm is not None:
            result = self._run(solver, layout, None)  # a bad guess can stall ADMM: retry cold
            iterations += result.info.iter
        info = result.info
        if info.status_val not in _ACCEPTED:
            return self._fallback(model, info.status, iterations, start)
        self._warm = (
            _shifted(result.x, layout.stage_vars),
            _shifted(result.y, layout.stage_rows),
        )
        z = result.x / self._scale
        inputs = np.clip(layout.inputs(z), -model.u_max, model.u_max)
        return MPCSolution(
            u0=inputs[0].copy(),
            inputs=inputs,
            states=layout.states(z),
            objective=float(info.obj_val),
            status=info.status,
            solved=True,
            solve_time_s=time.perf_counter() - start,
            iterations=int(iterations),
        )

    def _run(
        self, solver: osqp.OSQP, layout: _Layout, warm: tuple[np.ndarray, np.ndarray] | None
    ) -> SimpleNamespace:
        """One OSQP solve from the warm start ``(x, y)``; when it is None, from zero and with
        the initial step size ``rho`` (adaptive rho carries it over from the last solve).

        OSQP installs a SIGINT handler of its own while it solves (even where SIGINT is
        ignored), so Ctrl-C there only ends the solve, as ``interrupted``, or, in its last
        steps and its polishing, after OSQP last looked, nothing at all; and Python never
        sees it. The interrupt is raised here, from the status or from OSQP's own record of
        it, so that it stops the program as anywhere else and an interrupted solve never
        passes for a result (a failed one would be answered with the zero input)."""
        if warm is None:
            solver.update_settings(rho=self._rho0)
            warm = (np.zeros(layout.num_vars), np.zeros(layout.num_rows))
        solver.warm_start(x=warm[0], y=warm[1])
        result = solver.solve(raise_error=False)
        if result.info.status_val == osqp.SolverStatus.OSQP_SIGINT or self._interrupted():
            raise KeyboardInterrupt
        return result

    def _prepare(self, model: LinearL1Model) -> tuple[osqp.OSQP, _Layout]:
        """The OSQP problem holding ``model``'s matrix and cost: set up, or updated in place
        (only the ``A`` and ``B`` entries when the weights are unchanged)."""
        n, m = model.b.shape
        layout = self._layout
        if layout is not None and (layout.n, layout.m) != (n, m):
            raise ValueError(
                f"model dimensions {(n, m)} differ from the first model's {(layout.n, layout.m)}"
            )
        theta = _theta(model)
        cost = _cost(model, self.settings.horizon)
        scale = np.where(cost > 0, cost, 1.0)
        pattern = np.hstack((model.a, model.b)) != 0
        if layout is None or np.any(pattern & ~layout.pattern):
            if layout is not None:
                pattern |= layout.pattern
                self.rebuilds += 1
            layout = _Layout(n, m, self.settings.horizon, pattern)
            self._setup(layout, model, theta, cost / scale, scale)
        elif not np.array_equal(scale, self._scale):
            self._solver.update(Ax=layout.matrix(theta, scale).data, q=cost / scale)
        elif not np.array_equal(theta, self._theta):
            self._solver.update(Ax=layout.values(theta, scale), Ax_idx=layout.value_pos)
        self._layout, self._theta, self._scale = layout, theta, scale
        return self._solver, layout

    def _setup(
        self,
        layout: _Layout,
        model: LinearL1Model,
        theta: np.ndarray,
        cost: np.ndarray,
        scale: np.ndarray,
    ) -> None:
        """Set OSQP up (P = 0) for ``model`` in the layout's pattern and the scaled variables."""
        lower, upper = layout.bounds(model, scale)
        s = self.settings
        self._solver = osqp.OSQP()
        self._solver.setup(
            sp.csc_matrix((layout.num_vars, layout.num_vars)),
            cost,
            layout.matrix(theta, scale),
            lower,
            upper,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
            polishing=s.polish,
            warm_starting=True,
            verbose=False,
        )
        self._rho0 = self._solver.settings.rho
        self._interrupted = _interrupt_record(self._solver)

    def _fallback(
        self, model: LinearL1Model, status: str, iterations: int, start: float
    ) -> MPCSolution:
        """The documented answer to a failed solve: the zero input."""
        self.fallbacks += 1
        return zero_input_solution(model, self.settings.horizon, status, iterations, start)


class LPSolver(Protocol):
    """What :class:`MPCPlanner` needs of a solver of the MPC LP: :class:`L1MPC` (OSQP) and
    ``planners.l1_simplex.SimplexL1MPC`` (exact) are two, each constructed from
    :class:`MPCSettings`."""

    fallbacks: int

    def solve(self, model: LinearL1Model) -> MPCSolution:
        """The plan on ``model``, or the zero-input fallback."""
        ...

    def reset(self) -> None:
        """Forget what is carried between solves (a warm start)."""
        ...


class MPCPlanner:
    """Certainty-equivalent MPC: plan on the problem's linear model at the belief mean and
    apply the first input. It ignores the belief's covariance, so it never probes to learn.
    ``solver`` is the class of the LP solver, constructed with ``settings``."""

    def __init__(
        self,
        problem: LinearisableProblem,
        settings: MPCSettings | None = None,
        solver: Callable[[MPCSettings | None], LPSolver] = L1MPC,
    ) -> None:
        self.problem = problem
        self.mpc = solver(settings)

    def act(
        self, belief: GaussianBelief, rng: np.random.Generator
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """The first planned input at the belief mean (``rng`` is unused: MPC is deterministic)."""
        solution = self.mpc.solve(self.problem.linear_model(belief.mean))
        info = {
            "solve_time_ms": 1e3 * solution.solve_time_s,
            "status": solution.status,
            "fallback": not solution.solved,
            "objective": solution.objective,
            "iterations": solution.iterations,
        }
        return solution.u0, info

    def reset(self) -> None:
        """Drop what the solver carries between decisions (OSQP's warm start)."""
        self.mpc.reset()
