"""Exact L1 MPC: the LP of :mod:`planners.mpc` solved by a compiled bounded-variable simplex.

The LP is the one :class:`planners.mpc.L1MPC` hands OSQP::

    minimise    sum_{k=1..H} w_x.|x_k| + sum_{k=0..H-1} w_u.|u_k|
    subject to  x_{k+1} = A x_k + B u_k,  x_0 given,  |u_k| <= u_max,

but condensed: the states are eliminated, ``x = G u + h`` with ``h_k = A^k x_0`` and ``G``
the block lower-triangular matrix of the powers ``A^i B``. Left are the ``N = H m`` inputs,
each in ``[-u_max, u_max]`` (``u_max`` may be infinite), and one equality row per predicted
state entry (``M = H n`` rows), ``x_i - (G u)_i = h_i``, with the states as free variables.
Every input and state entry is split into non-negative parts (``u = u+ - u-``,
``x = p - q``) costed ``w (u+ + u-)`` and ``w (p + q)``; as the weights are non-negative
this is the L1 cost at every optimum. OSQP takes about 5 ms for the push (n = 6, m = 3,
H = 12) and is accurate to its tolerance; this solver takes tens of microseconds and returns
a vertex, for planners that solve the LP hundreds of times per decision.

The two parts of a split have opposite columns, so no basis holds both, and the simplex
keeps each pair as one signed variable ``v = u+ - u-`` with the cost ``w |v|``: a basic pair
carries its side (which part is basic, ``+-1``), a non-basic pair sits at ``0`` or, for an
input, at ``+-u_max`` (one part at its upper bound). With the columns of the positive
parts, the tableau is the compact (Tucker) one, ``B^-1 A_N`` over the ``N`` non-basic pairs
only, ``M x N`` (72 x 36 for the push), and a pivot exchanges a row and a column label.
Rows and columns are scaled by powers of two (see ``_setup``): on an explosive model
(``|1 - dt mu / m| > 1``) the late rows of ``G`` are orders of magnitude larger than the
early ones, and the tolerances are relative.

Why no phase 1: at ``u = 0`` (every input pair non-basic at zero) the states are ``h``;
with every state pair basic on the side of the sign of ``h_i`` the basis is the identity in
these columns (``diag(+-1)`` in the split ones), feasible, and the tableau is ``-G``.

Pricing is Dantzig's rule over both parts of each non-basic pair (a part at ``u_max`` may
also decrease), with devex reference weights (Forrest and Goldfarb): a column scores its
squared reduced cost over its weight, which starts at one and is updated from the pivot row
at each pivot (``w_c = max(w_c, (a_rc / a_rq)^2 w_q)``), an approximation of steepest edge
that cuts the pivots by about a tenth. The ratio test is the long-step test of L1 fitting
(Barrodale and Roberts): when a basic part reaches zero the pair may go on through its kink
into its other part (the side flips and the multipliers change by a row of the tableau,
``O(N)`` work, no pivot) as long as the objective still decreases; the step ends at the
kink where the slope turns non-negative (among kinks tied with it, at the largest tableau
entry: a stable pivot), at the bound of a basic input, or at the entering part's own bound
(a bound flip, no pivot). Entries below ``1e-9`` of the column's largest are never pivoted
on; values that drift a little past zero count as zero. A candidate whose step no bound
ends has a reduced cost of roundoff (the objective is bounded below) and is priced out
until the next move.

Anti-cycling: degenerate steps (length zero) are common, as L1 optima hold many states at
exactly zero. After 30 of them in a row pricing switches to Bland's rule (the improving
pair of lowest index) with the textbook ratio test (stop at the first event, ties to the
lowest index, pivots below ``1e-6`` of the column's largest refused) until a step makes
progress; an iteration cap ends a solve that still does not finish.

Exactness check: the plan is read off the final basis, refined once (the states of the
non-basic state pairs are zero at the vertex; what roundoff leaves of them is removed
through the tableau), clipped to the input box and rolled out through ``A`` and ``B``, so
``states`` and ``objective`` are that plan's, as :func:`planners.mpc.rollout` computes them.
Its cost is compared with the dual bound of the final simplex multipliers (clipped into
the dual box, ``G^T pi`` recomputed from the powers ``A^i B``): a solve counts as optimal
only when the duality gap is within ``1e-9`` of the objective (plus an allowance for
roundoff and the reduced-cost tolerances), so a numerically unlucky solve is a reported
failure, never a silently suboptimal plan. Failures are answered as
:class:`~planners.mpc.L1MPC` answers them, with the zero input.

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
UNBOUNDED = 2
NOT_CERTIFIED = 3
STATUS_TEXT = {
    OPTIMAL: "optimal",
    ITERATION_LIMIT: "iteration limit reached",
    UNBOUNDED: "unbounded ray (numerical failure)",
    NOT_CERTIFIED: "duality gap too large (numerical failure)",
}

# Tolerances of the kernel.
_PIVOT_REL = 1e-9  # tableau entries below this times the column's largest are not pivots
_PIVOT_BLAND = 1e-6  # ... under Bland's rule, which cannot choose the largest
_PIVOT_ABS = 1e-13  # ... nor below this
_DUAL_REL = 1e-11  # reduced costs within this times the size of their terms count as zero
_ROUND_REL = 1e-12  # roundoff allowance, relative to the size of the terms of a sum
_TIE_REL = 1e-12  # kinks this close (relative step length) are tied
_GAP_REL = 1e-9  # the duality gap certifying optimality, relative to max(1, objective)
_DEGENERATE_RUN = 30  # degenerate steps in a row before switching to Bland's rule

# Slots of the kernel's info vector.
_INFO_OBJECTIVE, _INFO_PIVOTS, _INFO_FLIPS, _INFO_CROSSINGS, _INFO_DUAL, _INFO_BLAND = range(6)
_INFO_SIZE = 6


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
    ``states`` as :func:`planners.mpc.rollout` does, and return its L1 cost and the
    weighted size of the rollout's terms (for its roundoff)."""
    horizon, m = inputs.shape
    n = states.shape[1]
    total = 0.0
    for k in range(horizon):
        for q in range(m):
            ub = umax[q]
            u = min(max(cscale[k * m + q] * plan[k * m + q], -ub), ub)
            inputs[k, q] = u
            total += wu[q] * abs(u)
    size = 0.0
    for k in range(horizon):
        for i in range(n):
            acc = 0.0
            row_size = 0.0
            for j in range(n):
                term = a[i, j] * (x0[j] if k == 0 else states[k - 1, j])
                acc += term
                row_size += abs(term)
            for q in range(m):
                term = b[i, q] * inputs[k, q]
                acc += term
                row_size += abs(term)
            states[k, i] = acc
            total += wx[i] * abs(acc)
            size += wx[i] * row_size
    return total, size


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
    bound, Bland steps]`` into ``info``; returns a status code (``OPTIMAL`` when the duality gap
    certifies the plan).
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
    pi = fwork[5 * nr : 6 * nr]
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
    ccost, ctol = cols[0], cols[2]  # cost and tolerance of each column's pair
    end = base + 3 * npairs + 2 * nr + 3 * nu
    weight = fwork[end : end + nu]  # devex reference weight of each column
    weight[:] = 1.0
    flipped = fwork[end + nu : end + (n + 1) * nu].reshape(n, nu)  # see _setup
    row_pair = iwork[:nr]
    cross_r = iwork[nr : 2 * nr]
    crossed = iwork[2 * nr : 3 * nr]
    col_pair = iwork[3 * nr : 3 * nr + nu]
    nbv = iwork[3 * nr + nu : 3 * nr + 2 * nu]  # -1, 0, +1: a column's pair at -u_max, 0, u_max

    _setup(a, b, x0, wx, wu, umax, tab, val, side, rho, tol, h, rscale, cscale, powers,
           cost, upper, row_pair, col_pair, nbv, flipped)  # fmt: skip

    # Reduced-cost tolerances, relative to the size of the terms of c_j - pi^T a_j; a
    # column's is infinite while its pair is fixed (u_max = 0) or priced out.
    for c in range(nu):
        tol[c] = _DUAL_REL * (cost[c] + tol[c])
        ccost[c] = cost[c]
        cols[1, c] = upper[c]
        ctol[c] = tol[c] if upper[c] != 0.0 else np.inf
    start_cost = 0.0
    for r in range(nr):
        tol[nu + r] = _DUAL_REL * cost[nu + r]
        rcost[r] = cost[nu + r]
        rupper[r] = np.inf
        start_cost += cost[nu + r] * abs(val[r])

    pivots = 0
    flips = 0
    crossings = 0
    degenerate = 0
    bland_steps = 0
    rejected = 0
    bland = False
    status = OPTIMAL
    # The objective is non-negative: the zero input is optimal when it costs nothing.
    while start_cost > 0.0:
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
        for r in range(nr):
            g = side[r] * col[r]
            if g > ptol:  # the basic part decreases: a kink at zero
                part = max(side[r] * val[r], 0.0)
                cross_t[ncross] = part / g
                cross_g[ncross] = g
                cross_r[ncross] = r
                ncross += 1
                ub = rupper[r]
                if ub < np.inf and not bland:  # through the kink, then the other bound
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
                    qstop, ncrossed = _tied_stop(qmin, tmin, slope, remaining, cross_t,
                                                 cross_g, cross_r, rcost, crossed,
                                                 ncrossed)  # fmt: skip
                    step, stop_row, at_kink = cross_t[qstop], cross_r[qstop], True
                    break
                slope += inc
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
    if status != OPTIMAL:
        return status

    # The plan (in the scaled variables) and the multipliers pi of the state rows: a basic
    # state pair's is its signed cost, a non-basic one's is rho of its column.
    plan = prow
    for r in range(nr):
        j = row_pair[r]
        if j < nu:
            plan[j] = val[r]
        else:
            pi[j - nu] = side[r] * cost[j]
    for c in range(nu):
        j = col_pair[c]
        if j < nu:
            plan[j] = nbv[c] * upper[j] if nbv[c] != 0 else 0.0
        else:
            pi[j - nu] = rho[c]
    for r in range(nr):
        pi[r] *= rscale[r]  # unscaled: pi = R pi~
    total, rollout_size = _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states)
    # One step of iterative refinement: the states of the non-basic state pairs are zero
    # at the vertex, and what the rollout makes of them is roundoff in the basic inputs.
    # Setting them back to zero moves those inputs by their tableau columns.
    saved = cross_t
    saved[:nu] = plan
    flat_states = states.reshape(nr)
    moved = False
    for c in range(nu):
        j = col_pair[c]
        if j >= nu:
            eps = rscale[j - nu] * flat_states[j - nu]
            if eps != 0.0:
                moved = True
                for r in range(nr):
                    if row_pair[r] < nu:
                        plan[row_pair[r]] += tab[r, c] * eps
    if moved:
        refined, refined_size = _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states)
        if refined <= total:
            total, rollout_size = refined, refined_size
        else:
            plan[:] = saved[:nu]
            total, rollout_size = _rollout(a, b, x0, wx, wu, umax, plan, cscale, inputs, states)
    info[_INFO_OBJECTIVE] = total
    if start_cost == 0.0:  # the zero input, optimal as it costs nothing
        info[_INFO_DUAL] = 0.0
        return OPTIMAL
    dual, allowance = _dual_bound(h, pi, powers, wx, tol, cscale, wu, umax, cross_g)
    allowance += _ROUND_REL * rollout_size
    if not total - dual <= _GAP_REL * max(1.0, abs(total)) + allowance:
        # Roundoff in the multipliers can cost the bound more than the plan (on explosive
        # models, h is large): one step of iterative refinement, and a second look.
        _refine_duals(pi, powers, tab, row_pair, col_pair, side, rscale, cscale, wu, cross_g)
        dual, allowance = _dual_bound(h, pi, powers, wx, tol, cscale, wu, umax, cross_g)
        allowance += _ROUND_REL * rollout_size
    info[_INFO_DUAL] = dual
    if not total - dual <= _GAP_REL * max(1.0, abs(total)) + allowance:
        return NOT_CERTIFIED
    return OPTIMAL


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
def _refine_duals(pi, powers, tab, row_pair, col_pair, side, rscale, cscale, wu, res):
    """One step of iterative refinement of the multipliers ``pi`` (unscaled) of the final
    basis: the residuals of ``B^T pi~ = c_B`` on the basic inputs (recomputed from the
    powers), mapped back through ``B^-T``, whose rows for the non-basic state pairs are
    their tableau columns (a basic state pair's multiplier is exact)."""
    horizon, n, m = powers.shape
    nu = horizon * m
    nr = horizon * n
    for rr in range(nr):
        pair = row_pair[rr]
        res[rr] = 0.0
        if pair < nu:
            j, q = divmod(pair, m)
            g = 0.0
            for k in range(j, horizon):
                for i in range(n):
                    g += powers[k - j, i, q] * pi[k * n + i]
            res[rr] = cscale[pair] * (side[rr] * wu[q] + g)
    for c in range(nu):
        pair = col_pair[c]
        if pair >= nu:
            d = 0.0
            for rr in range(nr):
                if row_pair[rr] < nu:
                    d += tab[rr, c] * res[rr]
            pi[pair - nu] += rscale[pair - nu] * d


@njit(cache=True)
def _dual_bound(h, pi, powers, wx, tol, cscale, wu, umax, clipped):
    """The dual bound of the multipliers ``pi`` clipped into ``|pi| <= w_x`` (into
    ``clipped``),
    ``h.pi + sum_j u_max_j min(0, w_u,j - |(G^T pi)_j|)``, and the allowance for its
    roundoff and for the reduced-cost tolerances ``tol`` the simplex stopped at (scaled by
    ``cscale``, so ``tol / cscale`` in these units). An excess
    ``|(G^T pi)_j| > w_u,j`` within the tolerance of input ``j`` counts as zero where
    ``u_max_j`` is infinite (else the bound is minus infinity)."""
    horizon, n, m = powers.shape
    dual = 0.0
    size = 0.0
    allowance = 0.0
    for k in range(horizon):
        for i in range(n):
            r = k * n + i
            p = min(max(pi[r], -wx[i]), wx[i])
            clipped[r] = p
            dual += h[r] * p
            size += abs(h[r] * p)
    for j in range(horizon):
        for q in range(m):
            g = 0.0
            gsize = 0.0
            for k in range(j, horizon):
                for i in range(n):
                    term = powers[k - j, i, q] * clipped[k * n + i]
                    g += term
                    gsize += abs(term)
            excess = abs(g) - wu[q]
            slack = 2.0 * tol[j * m + q] / cscale[j * m + q] + _ROUND_REL * gsize
            ub = umax[q]
            if ub < np.inf:
                allowance += ub * slack
                if excess > 0.0:
                    dual -= ub * excess
            elif excess > slack:
                dual = -np.inf
    return dual, allowance + _ROUND_REL * size


def work_sizes(n: int, m: int, horizon: int) -> tuple[tuple[int, int], int, int]:
    """Shapes of the kernel's work arrays: the tableau, the float and the int vector."""
    nr, nu = horizon * n, horizon * m
    return (nr, nu), 10 * nr + (7 + n) * nu + 3 * (nr + nu), 3 * nr + 2 * nu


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
    crossings, dual bound and steps under Bland's rule. Work arrays are allocated for the
    first model's dimensions and reused (so an instance is not for concurrent use); a
    model of other dimensions gets new ones.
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
            model.validate()  # raises with the shapes in the message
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
