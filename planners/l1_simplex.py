"""Exact L1 MPC: the LP of :mod:`planners.mpc` solved by a compiled bounded-variable simplex.

The LP is condensed (the predicted states eliminated, ``x = G u + h``) and solved on a
dense tableau of signed pairs from the zero input, with long-step ratio tests, devex
pricing and Bland's rule against cycling. Every answer carries a duality-gap certificate
computed from costates, the multipliers of the dynamics, which stay of the size of the
objective where the condensed LP's own multipliers lose their digits (explosive models
over long horizons); a solve the certificate does not pass is re-priced from those
costates and resumed, and reported as a failure if it still does not pass.
docs/simplex.md describes the algorithm, its tolerances and the certificate.

:func:`solve_kernel` is itself compiled and can be called from other compiled code, with
work arrays of the shapes :func:`work_sizes` gives (and :func:`model_check` first).
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np
from numba import njit

from planners.base import LinearL1Model
from planners.mpc import MPCSettings, MPCSolution, zero_input_solution

# Kernel status codes, and what MPCSolution.status says for them.
OPTIMAL = 0
ITERATION_LIMIT = 1
NOT_CERTIFIED = 2
STATUS_TEXT = {
    OPTIMAL: "optimal",
    ITERATION_LIMIT: "iteration limit reached",
    NOT_CERTIFIED: "duality gap too large (numerical failure)",
}

# Tolerances of the kernel (docs/simplex.md says why each is what it is).
_PIVOT_REL = 1e-9  # tableau entries below this times the column's largest are not pivots
_PIVOT_BLAND = 1e-6  # ... under Bland's rule, which cannot choose the largest
_PIVOT_ABS = 1e-13  # ... nor below this
_DUAL_REL = 1e-11  # reduced costs within this times the size of their terms count as zero
_TIE_REL = 1e-12  # kinks this close (relative step length) are tied
_DEGENERATE_RUN = 30  # degenerate steps in a row before switching to Bland's rule
# The certificate: the plan's cost minus a lower bound on the optimum (its roundoff
# already taken off) within this times max(1, cost).
_GAP_REL = 1e-9
_PRIMAL_SWEEPS = 3  # iterative refinement of the plan: at most this many passes of each kind
_DUAL_SWEEPS = 3  # ... of the costates, in double-double arithmetic
_REFRESHES = 3  # restarts pricing from the costates before a solve counts as not certified

# Slots of the kernel's info vector.
(_INFO_OBJECTIVE, _INFO_PIVOTS, _INFO_FLIPS, _INFO_CROSSINGS, _INFO_DUAL, _INFO_BLAND,
 _INFO_REFRESHES) = range(7)  # fmt: skip
_INFO_SIZE = 7


@njit(cache=True)
def model_check(
    a: np.ndarray,
    b: np.ndarray,
    x0: np.ndarray,
    state_weights: np.ndarray,
    input_weights: np.ndarray,
    u_max: np.ndarray,
) -> int:
    """0 for a model the kernel can take, 1 for one with a negative weight or bound (which
    ``LinearL1Model.validate`` rejects), 2 for one with a non-finite entry (bar infinite
    bounds)."""
    for w in (state_weights, input_weights, u_max):
        for v in w:
            if v < 0.0:
                return 1
    for mat in (a, b):
        for i in range(mat.shape[0]):
            for j in range(mat.shape[1]):
                if not math.isfinite(mat[i, j]):
                    return 2
    for w in (x0, state_weights, input_weights):
        for v in w:
            if not math.isfinite(v):
                return 2
    for v in u_max:
        if math.isnan(v):
            return 2
    return 0


@njit(cache=True)
def _power_of_two(x):
    """The power of two nearest to ``1 / x`` (1 for ``x = 0``): a scale factor that is
    exact in floating point."""
    if x == 0.0:
        return 1.0
    mantissa, exponent = math.frexp(x)
    return math.ldexp(1.0, -exponent + (1 if mantissa < 0.7071 else 0))


@njit(cache=True)
def _setup(a, b, x0, wx, wu, umax, tab, val, side, rho, mag, h, rscale, cscale, powers,
           cost, upper, row_pair, col_pair, nbv, flipped):  # fmt: skip
    """Write the scaled condensed LP and its starting basis (``u = 0``) into the work arrays.

    Pairs ``0..N-1`` are the inputs (``u_k`` entry ``q`` is pair ``k m + q``), pairs
    ``N..N+M-1`` the states (``x_{k+1}`` entry ``i`` is pair ``N + k n + i``); ``mag``
    gets ``sum_r c_r |tab[r, c]|`` per column (the size of its multiplier sum). The LP is
    solved in the variables ``R x`` and ``u / C`` with powers of two ``R`` (rows) and ``C``
    (columns) that bring the largest entry of each row and then of each column of ``R G C``
    to about one: on an explosive model the late rows of ``G`` are many orders larger than
    the early ones, and the tolerances below are relative. ``flipped`` (``n x N``) gets
    the powers in reverse order, ``flipped[i, (H - 1 - l) m + q] = (A^l B)[i, q]``, so that
    row ``k n + i`` of ``G`` is the slice of ``flipped[i]`` from ``(H - 1 - k) m`` on.
    """
    n, m = b.shape
    horizon = powers.shape[0]
    nu = horizon * m
    powers[0, :, :] = b  # powers[i] = A^i B
    for k in range(1, horizon):
        for i in range(n):
            for q in range(m):
                acc = 0.0
                for j in range(n):
                    acc += a[i, j] * powers[k - 1, j, q]
                powers[k, i, q] = acc
    for k in range(horizon):  # h_k = A^k x0
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += a[i, j] * (x0[j] if k == 0 else h[(k - 1) * n + j])
            h[k * n + i] = acc
    for lag in range(horizon):
        for i in range(n):
            for q in range(m):
                flipped[i, (horizon - 1 - lag) * m + q] = powers[lag, i, q]
    # x_{k+1} = sum_{j<=k} A^{k-j} B u_j + h_k: row k n + i of G holds powers[k - j, i, :],
    # so the largest entry of a row is the largest of the first k + 1 powers in that row.
    for i in range(n):
        big = 0.0
        for k in range(horizon):
            for q in range(m):
                big = max(big, abs(powers[k, i, q]))
            rscale[k * n + i] = _power_of_two(big)
    colmax = rho
    colmax[:] = 0.0
    for k in range(horizon):
        width = (k + 1) * m
        for i in range(n):
            rs = rscale[k * n + i]
            src = flipped[i, (horizon - 1 - k) * m :]
            for c in range(width):
                colmax[c] = max(colmax[c], rs * abs(src[c]))
    for c in range(nu):
        cs = _power_of_two(colmax[c])
        cscale[c] = cs
        q = c % m
        cost[c] = wu[q] * cs
        upper[c] = umax[q] / cs
        col_pair[c] = c
        nbv[c] = 0
        rho[c] = 0.0
        mag[c] = 0.0
    for k in range(horizon):
        width = (k + 1) * m
        for i in range(n):
            r = k * n + i
            rs = rscale[r]
            cr = wx[i] / rs
            cost[nu + r] = cr
            upper[nu + r] = np.inf
            row_pair[r] = nu + r
            val[r] = rs * h[r]
            s = 1.0 if h[r] >= 0.0 else -1.0
            side[r] = s
            sc = s * cr
            src = flipped[i, (horizon - 1 - k) * m :]
            row = tab[r]
            for c in range(width):  # the tableau of the identity basis is -R G C
                v = -rs * src[c] * cscale[c]
                row[c] = v
                rho[c] += sc * v
                mag[c] += cr * abs(v)
            row[width:] = 0.0


@njit(cache=True)
def _cross(r, tab, rho, rcost, side):
    """Row ``r``'s basic pair goes through its kink: its other part is basic, and the
    multipliers (``rho = pi^T A_N``) change by twice its cost times the row."""
    f = 2.0 * rcost[r] * side[r]
    row = tab[r]
    for c in range(row.size):
        rho[c] -= f * row[c]
    side[r] = -side[r]


@njit(cache=True)
def _pivot(lr, ec, new_side, tab, prow, rho, pairs, rows, cols, row_pair, col_pair,
           side):  # fmt: skip
    """Exchange row ``lr``'s basic pair with column ``ec``'s non-basic one (which becomes
    basic on ``new_side``) and update the multipliers; ``prow`` is scratch for the pivot
    row (a separate array lets the row updates vectorise). ``pairs`` holds the cost, upper
    bound and reduced-cost tolerance of each pair; ``rows`` (cost, bound) and ``cols``
    (cost, bound, tolerance) copies of them for the rows' and columns' pairs, which follow
    the exchange."""
    cost = pairs[0]
    nrows, ncols = tab.shape
    e = col_pair[ec]
    leave = row_pair[lr]
    f = new_side * cost[e] - rho[ec]  # the entering part's reduced cost, signed
    inv = 1.0 / tab[lr, ec]
    for c in range(ncols):
        prow[c] = tab[lr, c] * inv
    prow[ec] = inv
    for c in range(ncols):
        tab[lr, c] = prow[c]
    for r in range(nrows):
        if r == lr:
            continue
        alpha = tab[r, ec]
        if alpha != 0.0:
            for c in range(ncols):
                tab[r, c] -= alpha * prow[c]
            tab[r, ec] = -alpha * inv
    rho[ec] = side[lr] * cost[leave]
    for c in range(ncols):
        rho[c] += f * prow[c]
    row_pair[lr] = e
    col_pair[ec] = leave
    side[lr] = new_side
    rows[0, lr] = cost[e]
    rows[1, lr] = pairs[1, e]
    cols[0, ec] = cost[leave]
    cols[1, ec] = pairs[1, leave]
    cols[2, ec] = pairs[2, leave] if pairs[1, leave] != 0.0 else np.inf


@njit(cache=True)
def _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states):
    """Unscale the plan (``u = C u~``) clipped to the box into ``inputs``, roll it out into
    ``states`` as :func:`planners.mpc.rollout` does, and return its L1 cost."""
    horizon, m = inputs.shape
    n = states.shape[1]
    total = 0.0
    for k in range(horizon):
        for q in range(m):
            ub = umax[q]
            u = min(max(cscale[k * m + q] * plan[k * m + q], -ub), ub)
            inputs[k, q] = u
            total += wu[q] * abs(u)
    for k in range(horizon):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += a[i, j] * (x0[j] if k == 0 else states[k - 1, j])
            for q in range(m):
                acc += b[i, q] * inputs[k, q]
            states[k, i] = acc
            total += wx[i] * abs(acc)
    return total


@njit(cache=True)
def _iterate(tab, val, side, rho, prow, col, cross_t, cross_g, cross_r, crossed, pairs, rows,
             cols, weight, row_pair, col_pair, nbv, max_iter, info, costates,
             prices):  # fmt: skip
    """Simplex iterations from the current basis until no pair prices as improving
    (``OPTIMAL``: the caller then certifies the basis) or the iteration cap
    (``ITERATION_LIMIT``). The counters in ``info`` go on from their values, so a solve can
    be resumed. With ``costates``, every iteration prices from the costates (``prices``,
    see :func:`_price_from_costates`), updated for the current basis, instead of from the
    multipliers ``rho`` that the pivots update."""
    nr, nu = tab.shape
    upper, tol = pairs[1], pairs[2]
    rcost, rupper = rows[0], rows[1]
    ccost, ctol = cols[0], cols[2]
    # A column's reduced-cost tolerance is infinite while its pair is fixed (u_max = 0) or
    # priced out (below); every call starts with none priced out.
    for c in range(nu):
        j = col_pair[c]
        ctol[c] = tol[j] if upper[j] != 0.0 else np.inf
    pivots = int(info[_INFO_PIVOTS])
    flips = int(info[_INFO_FLIPS])
    crossings = int(info[_INFO_CROSSINGS])
    bland_steps = int(info[_INFO_BLAND])
    degenerate = 0
    rejected = 0
    bland = False
    status = OPTIMAL
    while True:
        if costates:
            _price_from_costates(tab, side, row_pair, col_pair, rho, ctol, prices)
        # Pricing: the non-basic part whose reduced cost improves most (Dantzig), or the
        # improving pair of lowest index (Bland). delta: the change of the pair's value.
        # At zero either part may increase (the one whose reduced cost is negative, so the
        # score is |rho| - c); a part at its bound may decrease (c - v rho).
        ec = -1
        best = 0.0
        if not bland:
            best_w = 0.0
            for c in range(nu):
                r_ = rho[c]
                v = nbv[c]
                score = abs(r_) - ccost[c] if v == 0 else ccost[c] - v * r_
                if score > ctol[c]:
                    sw = score * score / weight[c]
                    if sw > best_w:
                        ec, best, best_w = c, score, sw
        else:
            for c in range(nu):
                r_ = rho[c]
                v = nbv[c]
                score = abs(r_) - ccost[c] if v == 0 else ccost[c] - v * r_
                if score > ctol[c] and (ec < 0 or col_pair[c] < col_pair[ec]):
                    ec, best = c, score
        if ec < 0:
            break
        v = nbv[ec]
        delta = (1.0 if rho[ec] > 0.0 else -1.0) if v == 0 else -float(v)
        if pivots + flips >= max_iter:
            status = ITERATION_LIMIT
            break
        e = col_pair[ec]

        # Ratio test along val(t) = val - t delta tab[:, ec]; a basic part is side * val.
        colmax = 0.0
        for r in range(nr):
            x = delta * tab[r, ec]
            col[r] = x
            colmax = max(colmax, abs(x))
        ptol = max((_PIVOT_BLAND if bland else _PIVOT_REL) * colmax, _PIVOT_ABS)
        t_hard = upper[e]  # the entering part's own range: 0 -> u_max or u_max -> 0
        hard_row = -1
        ncross = 0
        # Every kink counts, as a row goes past it however small its entry: under the row
        # scaling the late rows of an explosive model have small entries and small values
        # that stand for large states. Only an entry above ptol can end the step (a pivot).
        kink_tol = ptol if bland else 0.0
        for r in range(nr):
            g = side[r] * col[r]
            if g > kink_tol:  # the basic part decreases: a kink at zero
                part = max(side[r] * val[r], 0.0)
                if bland or part < t_hard * g:  # (a kink past a bound never counts)
                    cross_t[ncross] = part / g
                    cross_g[ncross] = g
                    cross_r[ncross] = r
                    ncross += 1
                ub = rupper[r]
                if ub < np.inf and not bland and g > ptol:  # through it, then the other bound
                    th = (part + ub) / g
                    if th < t_hard:
                        t_hard, hard_row = th, r
            elif g < -ptol:  # the basic part increases: its upper bound
                ub = rupper[r]
                if ub < np.inf:
                    th = max(ub - side[r] * val[r], 0.0) / -g
                    if th < t_hard or (
                        bland
                        and th == t_hard
                        and (hard_row < 0 or row_pair[r] < row_pair[hard_row])
                    ):
                        t_hard, hard_row = th, r

        stop_row = hard_row
        step = t_hard
        ncrossed = 0
        at_kink = False  # the step ends at stop_row's kink (else at a bound)
        if bland:
            # Textbook ratio test: the first event, ties to the lowest pair index.
            for q in range(ncross):
                tq = cross_t[q]
                r = cross_r[q]
                if tq < step or (tq == step and (stop_row < 0 or row_pair[r] < row_pair[stop_row])):
                    step, stop_row, at_kink = tq, r, True
        else:
            # Long step: pass the kinks in order while the slope stays negative.
            slope = -best
            remaining = ncross
            stable_at = -1  # where in crossed the last passed kink that can end a step is
            stable_t = 0.0
            largest_at = -1  # ... and the passed kink of the largest entry
            largest_t = largest_g = 0.0
            while remaining > 0:
                qmin = 0
                tmin = cross_t[0]
                for q in range(1, remaining):
                    if cross_t[q] < tmin:
                        tmin, qmin = cross_t[q], q
                if tmin >= t_hard:
                    break
                inc = 2.0 * rcost[cross_r[qmin]] * cross_g[qmin]
                if slope + inc >= 0.0:
                    # The slope turns here. Among the kinks tied with this one, stop at the
                    # largest entry that can end the step (a stable pivot); pass the others
                    # while the slope stays negative.
                    qstop, tied = _tied_stop(qmin, tmin, slope, remaining, cross_t, cross_g,
                                             cross_r, rcost, crossed, ncrossed)  # fmt: skip
                    # Too small an entry to pivot on: stop instead at the last passed kink
                    # that is not, or failing one, at the largest entry up to here.
                    if cross_g[qstop] > ptol or (
                        stable_at < 0 and cross_g[qstop] >= max(largest_g, _PIVOT_ABS)
                    ):
                        ncrossed = tied
                        step, stop_row, at_kink = cross_t[qstop], cross_r[qstop], True
                    elif stable_at >= 0:
                        ncrossed = stable_at
                        step, stop_row, at_kink = stable_t, crossed[stable_at], True
                    elif largest_g >= _PIVOT_ABS:
                        ncrossed = largest_at
                        step, stop_row, at_kink = largest_t, crossed[largest_at], True
                    else:
                        step = np.inf  # nothing to pivot on before the slope turns
                    break
                slope += inc
                if cross_g[qmin] > ptol:
                    stable_at, stable_t = ncrossed, tmin
                if cross_g[qmin] > largest_g:
                    largest_at, largest_t, largest_g = ncrossed, tmin, cross_g[qmin]
                crossed[ncrossed] = cross_r[qmin]
                ncrossed += 1
                remaining -= 1  # the last candidate takes the passed one's slot
                cross_t[qmin] = cross_t[remaining]
                cross_g[qmin] = cross_g[remaining]
                cross_r[qmin] = cross_r[remaining]
        if step == np.inf:
            # No bound ends the step: the reduced cost can only be roundoff (the objective
            # is bounded below). Price this column out until the next move.
            ctol[ec] = np.inf
            rejected += 1
            continue
        if rejected > 0:
            for c in range(nu):
                j = col_pair[c]
                ctol[c] = tol[j] if upper[j] != 0.0 else np.inf
            rejected = 0

        if bland:
            bland_steps += 1
        if step > 0.0:
            degenerate = 0
            bland = False
        else:
            degenerate += 1
            if degenerate >= _DEGENERATE_RUN:
                bland = True

        sd = step * delta
        for r in range(nr):
            val[r] -= step * col[r]
        for q in range(ncrossed):
            _cross(crossed[q], tab, rho, rcost, side)
        crossings += ncrossed

        if stop_row < 0:  # bound flip of the entering part
            nbv[ec] = int(delta) if v == 0 else 0
            flips += 1
            continue
        new_val = v * upper[e] + sd if v != 0 else sd
        new_side = delta if v == 0 else float(v)
        # The leaving pair ends at its kink (zero) or at an input bound: its own part's, or,
        # past the kink, the other part's (the row is then on the other side).
        if at_kink:
            nbv[ec] = 0
        else:
            if side[stop_row] * val[stop_row] < 0.0:
                _cross(stop_row, tab, rho, rcost, side)
                crossings += 1
            nbv[ec] = int(side[stop_row])
        _pivot(stop_row, ec, new_side, tab, prow, rho, pairs, rows, cols, row_pair, col_pair, side)
        # Devex reference weights: prow is the pivot row over the pivot entry (its entry
        # ec is one over the pivot).
        wq = weight[ec]
        for c in range(nu):
            wc = prow[c] * prow[c] * wq
            if wc > weight[c]:
                weight[c] = wc
        weight[ec] = max(wq * prow[ec] * prow[ec], 1.0)
        val[stop_row] = new_val
        pivots += 1

    info[_INFO_PIVOTS] = pivots
    info[_INFO_FLIPS] = flips
    info[_INFO_CROSSINGS] = crossings
    info[_INFO_BLAND] = bland_steps
    return status


@njit(cache=True)
def _tied_stop(qmin, tmin, slope, remaining, cross_t, cross_g, cross_r, rcost, crossed,
               ncrossed):  # fmt: skip
    """Where a long step ends among the kinks tied with ``qmin`` (the first at which the
    slope, ``slope`` before it, turns non-negative): the candidate slot of the stopping row,
    and the new length of ``crossed``, to which the tied kinks passed on the way are
    appended."""
    tie = tmin + _TIE_REL * max(tmin, 1e-300)
    qbest = qmin
    for q in range(remaining):
        if cross_t[q] <= tie and cross_g[q] > cross_g[qbest]:
            qbest = q
    need = -slope  # the slope increment that ends the step
    if 2.0 * rcost[cross_r[qbest]] * cross_g[qbest] < need:
        alt = -1
        for q in range(remaining):
            if q == qbest or cross_t[q] > tie:
                continue
            inc = 2.0 * rcost[cross_r[q]] * cross_g[q]
            if inc < need:  # passing it keeps the slope negative
                crossed[ncrossed] = cross_r[q]
                ncrossed += 1
                need -= inc
                if 2.0 * rcost[cross_r[qbest]] * cross_g[qbest] >= need:
                    break
            elif alt < 0 or cross_g[q] > cross_g[alt]:
                alt = q
        else:
            if alt >= 0:
                qbest = alt
    return qbest, ncrossed


@njit(cache=True)
def _read_plan(val, row_pair, col_pair, nbv, upper, plan):
    """The basis's plan in the scaled inputs: a basic input's value, a non-basic one's
    bound or zero."""
    nu = plan.size
    for r in range(val.size):
        if row_pair[r] < nu:
            plan[row_pair[r]] = val[r]
    for c in range(nu):
        j = col_pair[c]
        if j < nu:
            plan[j] = nbv[c] * upper[j] if nbv[c] != 0 else 0.0


@njit(cache=True)
def _refine_plan(a, b, x0, wx, wu, umax, tab, row_pair, col_pair, rscale, cscale, plan, best,
                 inputs, states):  # fmt: skip
    """Iterative refinement of the plan; returns its cost, its clipped inputs and rollout in
    ``inputs`` and ``states``. The states of the non-basic state pairs are zero at the
    vertex; what the rollout makes of them is roundoff in the basic inputs, and setting them
    back to zero moves those inputs by their tableau columns. Corrections go on while they
    lower the cost (at most ``_PRIMAL_SWEEPS``)."""
    nr, nu = tab.shape
    flat = states.reshape(nr)
    total = _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states)
    best[:] = plan
    current = True  # inputs and states hold the best plan's rollout
    for _ in range(_PRIMAL_SWEEPS):
        moved = False
        for c in range(nu):
            j = col_pair[c]
            if j >= nu:
                eps = rscale[j - nu] * flat[j - nu]
                if eps != 0.0:
                    moved = True
                    for r in range(nr):
                        if row_pair[r] < nu:
                            plan[row_pair[r]] += tab[r, c] * eps
        if not moved:
            break
        refined = _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states)
        if refined >= total:
            current = False
            break
        total = refined
        best[:] = plan
    plan[:] = best
    if not current:
        total = _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states)
    return total


@njit(cache=True)
def _refine_forward(a, b, x0, wx, wu, umax, tab, row_pair, col_pair, rscale, cscale, plan,
                    best, inputs, states, total):  # fmt: skip
    """Refinement of the plan of cost ``total`` (its rollout in ``inputs`` and ``states``)
    one step at a time: the non-basic states of step ``k`` are set back to zero, and the
    plan rolled out again, before those of step ``k + 1`` are looked at. A correction of
    the whole rollout at once corrects roundoff that has grown over the later steps (on an
    explosive model by orders of magnitude) and leaves new roundoff to grow the same way;
    step by step, each step's is removed before it can grow. Keeps the better plan and
    returns its cost."""
    nr, nu = tab.shape
    n = states.shape[1]
    horizon = inputs.shape[0]
    flat = states.reshape(nr)
    best[:] = plan
    cost = total
    for k in range(horizon):
        moved = False
        for c in range(nu):
            j = col_pair[c]
            if j >= nu and (j - nu) // n == k:
                eps = rscale[j - nu] * flat[j - nu]
                if eps != 0.0:
                    moved = True
                    for r in range(nr):
                        if row_pair[r] < nu:
                            plan[row_pair[r]] += tab[r, c] * eps
        if moved:
            cost = _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states)
    if cost < total:
        return cost
    plan[:] = best
    return _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states)


@njit(cache=True)
def _backward(a, v):
    """``v`` (the ``H n`` multipliers of the state rows) into costates, in place:
    ``lam_k = v_k + A^T lam_{k+1}`` from ``lam_{H-1} = v_{H-1}`` back."""
    n = a.shape[0]
    horizon = v.size // n
    for k in range(horizon - 2, -1, -1):
        for i in range(n):
            acc = v[k * n + i]
            for j in range(n):
                acc += a[j, i] * v[(k + 1) * n + j]
            v[k * n + i] = acc


@njit(cache=True)
def _basis_costates(a, wx, side, rho, row_pair, col_pair, rscale, lam):
    """The costates of the basis's multipliers as the tableau holds them: a basic state
    pair's is its signed weight, a non-basic one's ``R rho`` of its column."""
    n = a.shape[0]
    nu = rho.size
    for r in range(side.size):
        j = row_pair[r]
        if j >= nu:
            lam[j - nu] = side[r] * wx[(j - nu) % n]
    for c in range(nu):
        j = col_pair[c]
        if j >= nu:
            lam[j - nu] = rscale[j - nu] * rho[c]
    _backward(a, lam)


@njit(cache=True)
def _two_sum(x, y):
    """``x + y`` as an unevaluated sum ``s + e`` of two doubles (Knuth)."""
    s = x + y
    t = s - x
    return s, (x - (s - t)) + (y - t)


@njit(cache=True)
def _two_prod(x, y):
    """``x y`` as an unevaluated sum ``p + e`` of two doubles (Dekker, without FMA)."""
    p = x * y
    c = 134217729.0 * x  # 2^27 + 1 splits a double into two halves of 26 bits
    xh = c - (c - x)
    c = 134217729.0 * y
    yh = c - (c - y)
    xl, yl = x - xh, y - yh
    return p, ((xh * yh - p) + xh * yl + xl * yh) + xl * yl


@njit(cache=True)
def _dd_add_prod(hi, lo, xh, xl, y):
    """``(hi, lo) + (xh, xl) y`` in double-double arithmetic."""
    p, e = _two_prod(xh, y)
    e += xl * y
    s, t = _two_sum(hi, p)
    t += lo + e
    s2 = s + t
    return s2, t - (s2 - s)


@njit(cache=True)
def _costate_residuals(a, b, wx, wu, lam, lam_lo, precise, row_pair, side, rscale, cscale, p,
                       g, res):  # fmt: skip
    """From the costates ``lam`` (plus ``lam_lo`` where ``precise``): the multipliers of the
    state rows ``p_k = lam_k - A^T lam_{k+1}``, the input prices ``g_k = B^T lam_k`` (the
    condensed LP's ``G^T p``, here of the size of the objective), and the residuals of the
    basis's dual equations in the tableau's scaled units: a basic state pair's multiplier
    is its signed weight, a basic input's price cancels its signed weight. ``precise``
    computes in double-double arithmetic (``p`` and ``g`` rounded to doubles after)."""
    n, m = b.shape
    horizon = lam.size // n
    nu = g.size
    for k in range(horizon):
        for i in range(n):
            s = k * n + i
            hi, lo = lam[s], lam_lo[s] if precise else 0.0
            if k + 1 < horizon:
                for j in range(n):
                    t = (k + 1) * n + j
                    if precise:
                        hi, lo = _dd_add_prod(hi, lo, lam[t], lam_lo[t], -a[j, i])
                    else:
                        hi -= a[j, i] * lam[t]
            p[s] = hi + lo
        for q in range(m):
            hi, lo = 0.0, 0.0
            for i in range(n):
                s = k * n + i
                if precise:
                    hi, lo = _dd_add_prod(hi, lo, lam[s], lam_lo[s], b[i, q])
                else:
                    hi += b[i, q] * lam[s]
            g[k * m + q] = hi + lo
    for r in range(side.size):
        j = row_pair[r]
        if j >= nu:
            s = j - nu
            res[r] = (side[r] * wx[s % n] - p[s]) / rscale[s]
        else:
            res[r] = cscale[j] * (side[r] * wu[j % m] + g[j])


@njit(cache=True)
def _correct_costates(a, tab, row_pair, col_pair, rscale, res, dv, lam, lam_lo, precise):
    """One step of iterative refinement of the costates: the residuals mapped through
    ``B^-T`` (a non-basic state pair's row of it is its tableau column, a basic one's a unit
    row) into multipliers, and those into costates, added in double-double where
    ``precise``."""
    nr, nu = tab.shape
    for c in range(nu):
        j = col_pair[c]
        if j >= nu:
            d = 0.0
            for r in range(nr):
                d += tab[r, c] * res[r]
            dv[j - nu] = rscale[j - nu] * d
    for r in range(nr):
        j = row_pair[r]
        if j >= nu:
            dv[j - nu] = rscale[j - nu] * res[r]
    _backward(a, dv)
    for s in range(nr):
        if precise:
            hi, e = _two_sum(lam[s], dv[s])
            e += lam_lo[s]
            lam[s] = hi + e
            lam_lo[s] = e - (lam[s] - hi)
        else:
            lam[s] += dv[s]


@njit(cache=True)
def _column_size(mat, j):
    """The sum of the magnitudes of column ``j`` of ``mat``."""
    total = 0.0
    for i in range(mat.shape[0]):
        total += abs(mat[i, j])
    return total


@njit(cache=True)
def _costate_bound(a, b, x0, wx, wu, umax, lam, lam_lo, precise, p, g, budget):
    """A lower bound on the LP optimum from the costates (``lam``, plus ``lam_lo`` where
    ``precise``), roundoff included.

    With ``lam`` the multipliers of the dynamics, the Lagrangian's minimum over the inputs
    and states is ``lam_0 . (A x0)``, less ``u_max max(0, |g| - w_u)`` per bounded input,
    less ``budget * max(0, r - 1)`` with ``r`` the largest ``|p| / w_x`` over the states
    and ``|g| / w_u`` over the unbounded inputs (their total cost is at most ``budget``, an
    upper bound on the optimum, at any plan as good as the optimum). Each ``p`` and ``g``
    enters with its roundoff added (``gamma`` times the size of its terms; where
    ``precise``, the unit roundoff of its value, as the double-double sums are exact far
    below it), so these terms are bounds; the roundoff of ``A x0`` and of the final sum is
    subtracted. A variable of zero weight and no bound is free, and its multiplier must be
    zero: one that is not zero within the roundoff of the costates' scale (``gamma`` times
    the largest costate times its column of ``B``, or of ``[I; A]``) makes the bound minus
    infinity; within it, it counts as zero (the bound is then that of a problem perturbed
    at that level).
    """
    n, m = b.shape
    horizon = lam.size // n
    unit = 1.12e-16  # the unit roundoff 2^-53, rounded up
    gamma = (n + 2) * unit  # bounds the roundoff of a sum of n + 1 products, relative
    tiny = 1e-30  # bounds the roundoff of a double-double sum, relative to its terms
    dual = 0.0
    size = 0.0  # the magnitudes of the terms summed
    slack = 0.0  # the roundoff of lam_0 . (A x0) from that of A x0
    for i in range(n):
        acc = 0.0
        asize = 0.0
        for j in range(n):
            term = a[i, j] * x0[j]
            acc += term
            asize += abs(term)
        lam0 = lam[i] + lam_lo[i] if precise else lam[i]
        dual += lam0 * acc
        size += abs(lam0 * acc)
        slack += gamma * abs(lam0) * asize
    scale = 0.0  # the largest costate
    for s in range(lam.size):
        scale = max(scale, abs(lam[s]))
    ratio = 0.0
    for k in range(horizon):
        for q in range(m):
            gj = abs(g[k * m + q])
            gsize = 0.0
            for i in range(n):
                gsize += abs(b[i, q] * lam[k * n + i])
            err = unit * gj + tiny * gsize if precise else gamma * gsize
            ub = umax[q]
            if ub < np.inf:
                if gj + err > wu[q]:
                    dual -= ub * (gj + err - wu[q])
                    size += ub * (gj + err - wu[q])
            elif wu[q] > 0.0:
                ratio = max(ratio, (gj + err) / wu[q])
            elif gj > gamma * scale * _column_size(b, q):
                return -np.inf
        for i in range(n):
            s = k * n + i
            psize = abs(lam[s])
            if k + 1 < horizon:
                for j in range(n):
                    psize += abs(a[j, i] * lam[(k + 1) * n + j])
            err = unit * abs(p[s]) + tiny * psize if precise else gamma * psize
            if wx[i] > 0.0:
                ratio = max(ratio, (abs(p[s]) + err) / wx[i])
            elif abs(p[s]) > gamma * scale * (1.0 + _column_size(a, i)):
                return -np.inf
    if ratio > 1.0:
        dual -= budget * (ratio - 1.0)
        size += budget * (ratio - 1.0)
    return dual - slack - (n + horizon * m + 3) * unit * size


@njit(cache=True)
def _price_from_costates(tab, side, row_pair, col_pair, rho, ctol, prices):
    """The multipliers ``rho`` of every column and the reduced-cost tolerances of those not
    fixed or priced out, from the costates of ``prices = (A, B, w_x, w_u, R, C, lam, p, g,
    res, dv)`` after one correction for the current basis (they are left updated). A
    tolerance is ``_DUAL_REL`` times the size of the terms of the column's price from the
    costates, which stays of the size of the objective where the condensed LP's sums
    (``rho``'s own tolerances) are many orders larger."""
    a, b, wx, wu, rscale, cscale, lam, p, g, res, dv = prices
    n, m = b.shape
    nu = rho.size
    _costate_residuals(a, b, wx, wu, lam, lam, False, row_pair, side, rscale, cscale, p, g,
                       res)  # fmt: skip
    _correct_costates(a, tab, row_pair, col_pair, rscale, res, dv, lam, lam, False)
    _costate_residuals(a, b, wx, wu, lam, lam, False, row_pair, side, rscale, cscale, p, g,
                       res)  # fmt: skip
    horizon = lam.size // n
    for c in range(nu):
        j = col_pair[c]
        if j < nu:
            k, q = divmod(j, m)
            rho[c] = -cscale[j] * g[j]
            size = wu[q]
            for i in range(n):
                size += abs(b[i, q] * lam[k * n + i])
            size *= cscale[j]
        else:
            s = j - nu
            k, i = divmod(s, n)
            rho[c] = p[s] / rscale[s]
            size = wx[i] + abs(lam[s])
            if k + 1 < horizon:
                for t in range(n):
                    size += abs(a[t, i] * lam[(k + 1) * n + t])
            size /= rscale[s]
        if ctol[c] < np.inf:
            ctol[c] = _DUAL_REL * size


@njit(cache=True)
def _certify(a, b, x0, wx, wu, umax, tab, side, rho, row_pair, col_pair, rscale, cscale, total,
             lam, lam_lo, p, g, res, dv, from_basis):  # fmt: skip
    """The best lower bound on the optimum (zero, or that of the basis's costates and their
    refinements), stopping once it certifies the plan of cost ``total``: the costates
    (those the tableau's multipliers give, where ``from_basis``, else those in ``lam``) and
    one correction in doubles, then up to ``_DUAL_SWEEPS`` corrections in double-double
    arithmetic (where large costates leave too few digits to their multipliers). ``lam``,
    ``lam_lo``, ``p`` and ``g`` are left at the last costates."""
    tol = _GAP_REL * max(1.0, total)
    if from_basis:
        _basis_costates(a, wx, side, rho, row_pair, col_pair, rscale, lam)
    lam_lo[:] = 0.0
    best = 0.0  # the objective is a sum of non-negative terms
    for precise in (False, True):
        for sweep in range(_DUAL_SWEEPS + 1 if precise else 2):
            if sweep > 0:
                _correct_costates(a, tab, row_pair, col_pair, rscale, res, dv, lam, lam_lo,
                                  precise)  # fmt: skip
            _costate_residuals(a, b, wx, wu, lam, lam_lo, precise, row_pair, side, rscale,
                               cscale, p, g, res)  # fmt: skip
            bound = _costate_bound(a, b, x0, wx, wu, umax, lam, lam_lo, precise, p, g,
                                   2.0 * total)  # fmt: skip
            best = max(best, bound)
            if total - best <= tol:
                return best
    return best


@njit(cache=True)
def _refresh(inputs, states, lam, lam_lo, p, g, a, b, wx, wu, tab, val, side, rho, row_pair,
             col_pair, rscale, cscale, res, dv):  # fmt: skip
    """Restart the simplex at its basis from the refined plan and the costates: the basic
    values from the plan and its rollout (a pair's side follows its value's sign), and the
    costates refined for those sides (the iterations price from them)."""
    nr, nu = tab.shape
    flat_in = inputs.reshape(nu)
    flat_states = states.reshape(nr)
    for r in range(nr):
        j = row_pair[r]
        v = flat_in[j] / cscale[j] if j < nu else rscale[j - nu] * flat_states[j - nu]
        val[r] = v
        if v != 0.0:
            side[r] = 1.0 if v > 0.0 else -1.0
    for sweep in range(_DUAL_SWEEPS + 1):
        if sweep > 0:
            _correct_costates(a, tab, row_pair, col_pair, rscale, res, dv, lam, lam_lo, True)
        _costate_residuals(a, b, wx, wu, lam, lam_lo, True, row_pair, side, rscale, cscale,
                           p, g, res)  # fmt: skip
    for s in range(nr):  # the costates in doubles, for the iterations that go on from them
        lam[s] += lam_lo[s]


@njit(cache=True)
def solve_kernel(
    a: np.ndarray,
    b: np.ndarray,
    x0: np.ndarray,
    wx: np.ndarray,
    wu: np.ndarray,
    umax: np.ndarray,
    tab: np.ndarray,
    fwork: np.ndarray,
    iwork: np.ndarray,
    powers: np.ndarray,
    max_iter: int,
    inputs: np.ndarray,
    states: np.ndarray,
    info: np.ndarray,
) -> int:
    """Solve the condensed L1 MPC LP of ``(A, B, x0)`` over ``H = inputs.shape[0]`` steps.

    ``tab`` (``M x N``), ``fwork``, ``iwork`` and ``powers`` (``H x n x m``) are work arrays
    (see :func:`work_sizes`). Writes the clipped plan into ``inputs`` (H x m), its rollout
    into ``states`` (H x n) and ``[objective, pivots, bound flips, kink crossings, dual
    bound, Bland steps, refreshes]`` into ``info``; returns a status code (``OPTIMAL`` when
    the duality gap certifies the plan).
    """
    horizon = inputs.shape[0]
    n, m = b.shape
    nu = horizon * m
    nr = horizon * n
    npairs = nu + nr
    # Float work: per row, per column and per pair.
    val = fwork[:nr]  # signed value of each row's basic pair
    side = fwork[nr : 2 * nr]  # +1 / -1: which part of the row's pair is basic
    h = fwork[2 * nr : 3 * nr]
    cross_t = fwork[3 * nr : 4 * nr]
    cross_g = fwork[4 * nr : 5 * nr]
    lam = fwork[5 * nr : 6 * nr]  # costates
    rho = fwork[6 * nr : 6 * nr + nu]  # pi^T (column of the positive part) per column
    prow = fwork[6 * nr + nu : 6 * nr + 2 * nu]
    rscale = fwork[6 * nr + 2 * nu : 7 * nr + 2 * nu]
    cscale = fwork[7 * nr + 2 * nu : 7 * nr + 3 * nu]
    col = fwork[7 * nr + 3 * nu : 8 * nr + 3 * nu]  # the entering column
    base = 8 * nr + 3 * nu
    pairs = fwork[base : base + 3 * npairs].reshape(3, npairs)
    cost, upper, tol = pairs[0], pairs[1], pairs[2]
    rows = fwork[base + 3 * npairs : base + 3 * npairs + 2 * nr].reshape(2, nr)
    rcost, rupper = rows[0], rows[1]  # cost and bound of each row's pair
    cols = fwork[base + 3 * npairs + 2 * nr : base + 3 * npairs + 2 * nr + 3 * nu].reshape(3, nu)
    end = base + 3 * npairs + 2 * nr + 3 * nu
    weight = fwork[end : end + nu]  # devex reference weight of each column
    weight[:] = 1.0
    flipped = fwork[end + nu : end + (n + 1) * nu].reshape(n, nu)  # see _setup
    end += (n + 1) * nu
    p = fwork[end : end + nr]  # the state rows' multipliers of the costates
    res = fwork[end + nr : end + 2 * nr]  # residuals of the dual equations
    dv = fwork[end + 2 * nr : end + 3 * nr]  # a correction of the costates
    g = fwork[end + 3 * nr : end + 3 * nr + nu]  # the input prices of the costates
    plan = fwork[end + 3 * nr + nu : end + 3 * nr + 2 * nu]  # the plan, scaled
    best = fwork[end + 3 * nr + 2 * nu : end + 3 * nr + 3 * nu]
    lam_lo = fwork[end + 3 * nr + 3 * nu : end + 4 * nr + 3 * nu]  # costates: low parts
    row_pair = iwork[:nr]
    cross_r = iwork[nr : 2 * nr]
    crossed = iwork[2 * nr : 3 * nr]
    col_pair = iwork[3 * nr : 3 * nr + nu]
    nbv = iwork[3 * nr + nu : 3 * nr + 2 * nu]  # -1, 0, +1: a column's pair at -u_max, 0, u_max

    _setup(a, b, x0, wx, wu, umax, tab, val, side, rho, tol, h, rscale, cscale, powers,
           cost, upper, row_pair, col_pair, nbv, flipped)  # fmt: skip

    # Reduced-cost tolerances, relative to the size of the terms of c_j - pi^T a_j.
    for c in range(nu):
        tol[c] = _DUAL_REL * (cost[c] + tol[c])
        cols[0, c] = cost[c]
        cols[1, c] = upper[c]
    start_cost = 0.0
    for r in range(nr):
        tol[nu + r] = _DUAL_REL * cost[nu + r]
        rcost[r] = cost[nu + r]
        rupper[r] = np.inf
        start_cost += cost[nu + r] * abs(val[r])
    info[:] = 0.0
    if start_cost == 0.0:  # the zero input costs nothing (the objective is non-negative)
        plan[:] = 0.0
        info[_INFO_OBJECTIVE] = _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states)
        return OPTIMAL

    # Iterate; certify the basis from its refined plan and costates; while that fails,
    # restart from the refined plan and go on pricing from the costates (the condensed
    # LP's multipliers, rho, and their tolerances can lose all their digits on explosive
    # models; the tableau keeps them).
    prices = (a, b, wx, wu, rscale, cscale, lam, p, g, res, dv)
    while True:
        costates = info[_INFO_REFRESHES] > 0
        moves = info[_INFO_PIVOTS] + info[_INFO_FLIPS] + info[_INFO_CROSSINGS]
        status = _iterate(tab, val, side, rho, prow, col, cross_t, cross_g, cross_r, crossed,
                          pairs, rows, cols, weight, row_pair, col_pair, nbv, max_iter, info,
                          costates, prices)  # fmt: skip
        if status != OPTIMAL:
            return status
        if costates and info[_INFO_PIVOTS] + info[_INFO_FLIPS] + info[_INFO_CROSSINGS] == moves:
            return NOT_CERTIFIED  # the costates found nothing to improve
        _read_plan(val, row_pair, col_pair, nbv, upper, plan)
        total = _refine_plan(a, b, x0, wx, wu, umax, tab, row_pair, col_pair, rscale, cscale,
                             plan, best, inputs, states)  # fmt: skip
        info[_INFO_OBJECTIVE] = total
        dual = _certify(a, b, x0, wx, wu, umax, tab, side, rho, row_pair, col_pair, rscale,
                        cscale, total, lam, lam_lo, p, g, res, dv, not costates)  # fmt: skip
        info[_INFO_DUAL] = dual
        for _ in range(_PRIMAL_SWEEPS):
            if total - dual <= _GAP_REL * max(1.0, total):
                break
            refined = _refine_forward(a, b, x0, wx, wu, umax, tab, row_pair, col_pair, rscale,
                                      cscale, plan, best, inputs, states, total)  # fmt: skip
            if refined >= total:
                break
            total = refined
        info[_INFO_OBJECTIVE] = total
        if total - dual <= _GAP_REL * max(1.0, total):
            return OPTIMAL
        if info[_INFO_REFRESHES] == _REFRESHES:
            return NOT_CERTIFIED
        info[_INFO_REFRESHES] += 1
        _refresh(inputs, states, lam, lam_lo, p, g, a, b, wx, wu, tab, val, side, rho,
                 row_pair, col_pair, rscale, cscale, res, dv)  # fmt: skip


def work_sizes(n: int, m: int, horizon: int) -> tuple[tuple[int, int], int, int]:
    """Shapes of the kernel's work arrays: the tableau, the float and the int vector."""
    nr, nu = horizon * n, horizon * m
    return (nr, nu), 14 * nr + (10 + n) * nu + 3 * (nr + nu), 3 * nr + 2 * nu


class Workspace(NamedTuple):
    """Everything :func:`solve_kernel` needs besides the model, for models of ``n`` states
    and ``m`` inputs over a horizon: the work arrays, the iteration cap, the output arrays
    (plan, states, info) it writes. Pass ``*workspace`` after the model's six arrays."""

    tab: np.ndarray
    fwork: np.ndarray
    iwork: np.ndarray
    powers: np.ndarray
    max_iter: int
    inputs: np.ndarray
    states: np.ndarray
    info: np.ndarray


def new_workspace(n: int, m: int, horizon: int) -> Workspace:
    """A workspace for the kernel (one per concurrent user: it is overwritten by each solve)."""
    tab_shape, floats, ints = work_sizes(n, m, horizon)
    return Workspace(
        np.zeros(tab_shape), np.zeros(floats), np.zeros(ints, dtype=np.int64),
        np.zeros((horizon, n, m)), 50 * horizon * (n + m), np.zeros((horizon, m)),
        np.zeros((horizon, n)), np.zeros(_INFO_SIZE),
    )  # fmt: skip


class SimplexL1MPC:
    """The L1 MPC LP solved exactly by the compiled simplex of this module.

    A drop-in for :class:`~planners.mpc.L1MPC` (same ``solve``, ``reset``, ``fallbacks``
    and ``rebuilds``): every solve starts from the zero input, so there is no warm start to
    reset and nothing to rebuild (``rebuilds`` stays 0). ``fallbacks`` counts the solves
    answered with the zero input: a model with a non-finite entry (never handed to the
    kernel) and a kernel failure (iteration limit, or a duality gap that does not certify
    the plan). ``last_info`` holds the last kernel call's pivots, bound flips, kink
    crossings, certified dual bound, steps under Bland's rule and re-pricings from the
    costates. Work arrays are allocated for the first model's dimensions and reused (so an
    instance is not for concurrent use); a model of other dimensions gets new ones.
    """

    def __init__(self, settings: MPCSettings | None = None) -> None:
        self.settings = settings or MPCSettings()
        self.fallbacks = 0
        self.rebuilds = 0
        self._work: Workspace | None = None
        self.last_info: dict[str, float] = {}

    def reset(self) -> None:
        """Nothing is carried between solves; kept for the interface of ``L1MPC``."""

    def solve(self, model: LinearL1Model) -> MPCSolution:
        """Plan on ``model``: the exact LP optimum and its plan, or the zero-input fallback."""
        start = time.perf_counter()
        a, b = model.a, model.b
        n, m = b.shape
        if (
            a.shape != (n, n)
            or model.x0.shape != (n,)
            or model.state_weights.shape != (n,)
            or model.input_weights.shape != (m,)
            or model.u_max.shape != (m,)
        ):
            model.validate()  # raises ValueError naming the array of the wrong shape
        arrays = [
            np.ascontiguousarray(v, dtype=np.float64)
            for v in (a, b, model.x0, model.state_weights, model.input_weights, model.u_max)
        ]
        check = model_check(*arrays)
        if check == 1:
            model.validate()  # raises ValueError naming the negative entry
        if check == 2:
            return self._fallback(model, "non-finite model", 0, start)
        work = self._work
        if work is None or work.powers.shape[1:] != (n, m):
            work = self._work = new_workspace(n, m, self.settings.horizon)
        status = solve_kernel(*arrays, *work)
        info = work.info
        iterations = int(info[_INFO_PIVOTS] + info[_INFO_FLIPS])
        self.last_info = {
            "pivots": info[_INFO_PIVOTS],
            "bound_flips": info[_INFO_FLIPS],
            "kink_crossings": info[_INFO_CROSSINGS],
            "dual_bound": info[_INFO_DUAL],
            "bland_steps": info[_INFO_BLAND],
            "refreshes": info[_INFO_REFRESHES],
        }
        if status != OPTIMAL:
            return self._fallback(model, STATUS_TEXT[status], iterations, start)
        return MPCSolution(
            u0=work.inputs[0].copy(),
            inputs=work.inputs.copy(),
            states=work.states.copy(),
            objective=float(info[_INFO_OBJECTIVE]),
            status="optimal",
            solved=True,
            solve_time_s=time.perf_counter() - start,
            iterations=iterations,
        )

    def _fallback(
        self, model: LinearL1Model, status: str, iterations: int, start: float
    ) -> MPCSolution:
        """The answer to a failed solve, as ``L1MPC`` gives it: the zero input."""
        self.fallbacks += 1
        return zero_input_solution(model, self.settings.horizon, status, iterations, start)
