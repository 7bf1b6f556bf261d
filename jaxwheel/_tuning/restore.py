r"""Feasibility restoration: the end of a constrained solve that stopped infeasible,
moved onto its constraints.

An augmented-Lagrangian solve that stops at its step limit (or makes no progress)
may end where the constraints are violated: the penalty had not yet outweighed the
objective. Reported as it is, such a point reads as an optimum that meets its
bounds, and it does not. From it, Gauss-Newton steps on the violated constraints
alone, the least change of the (scaled) parameters that meets them to first order,

$$\min_{\Delta x} \lVert \Delta x\rVert_2 \quad\text{s.t.}\quad
  c_V(x) + J_V(x)\,\Delta x = \delta,$$

($V$: the violated inequalities, aimed at a margin $\delta$ inside, and the
equalities, aimed at 0), solved by least squares over the coordinates not held on a
bound of the box (a coordinate the step would push through its bound is fixed
there and the rest solved again), with the step halved where the violation does not
fall. Each iteration is one evaluation of the objective and constraints with their
derivatives (the solve's own compiled evaluation). The restored point is feasible,
not optimal: its objective is what the constraints cost from where the solve
stopped.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def violation(c, equality) -> np.ndarray:
    r"""$\max_j$ of $-c_j$ (an inequality $c_j \ge 0$) and $|c_j|$ (an equality),
    per start; 0 where every constraint holds."""
    c = np.asarray(c)
    v = np.where(equality, np.abs(c), np.maximum(-c, 0.0))
    return np.max(v, axis=-1, initial=0.0)


def _correction(x, c, jc, lower, upper, equality, margin):
    """The Gauss-Newton step of the module docstring for one start."""
    n = x.shape[0]
    rows = equality | (c < margin)
    if not rows.any():
        return np.zeros(n)
    J = jc[rows]
    r = np.where(equality, -c, margin - c)[rows]
    dx = np.zeros(n)
    free = np.ones(n, bool)
    for _ in range(n + 1):
        rhs = r - J[:, ~free] @ dx[~free]
        dx[free] = np.linalg.lstsq(J[:, free], rhs, rcond=None)[0]
        xn = x + dx
        out = free & ((xn < lower) | (xn > upper))
        if not out.any():
            break
        dx[out] = np.clip(xn, lower, upper)[out] - x[out]
        free &= ~out
        if not free.any():
            break
    return np.clip(x + dx, lower, upper) - x


_MERGED = ("x", "f", "gf", "c", "jc", "ok", "evaluated", "aux")
MAX_RESTORE_EVALUATIONS = 16


def restore(
    evaluate: Callable,
    state,
    lower,
    upper,
    equality,
    tol: float,
    max_evaluations: int = MAX_RESTORE_EVALUATIONS,
):
    """Restore every start of the batch `state` (an `optimize.State` with a
    leading start axis) whose constraints are violated by more than `tol` (scaled
    units).

    **Arguments:**

    - `evaluate`: `x (starts, n) -> state`, the batch evaluated at `x` (its `x`, `f`,
        `gf`, `c`, `jc`, `ok`, `aux` are read; `evaluated` False where the
        evaluation failed).
    - `state`: the solve's final batch state; `lower`, `upper`: the box (numpy);
        `equality`: a bool per constraint row.
    - `tol`: the violation taken as feasible; the steps aim `tol / 2` inside.
    - `max_evaluations`: the evaluations allowed (each serves every start).

    **Returns:** `(state, restored, evaluations)`: the state with the restored
    starts' point and values (the other fields, the multipliers and step counts,
    as they were; a start whose restoration failed as it was), a bool per start (it
    was infeasible and now is not), and the evaluations each start used.
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    equality = np.asarray(equality, bool)
    original = state
    nstart = np.asarray(state.x).shape[0]
    evaluations = np.zeros(nstart, int)
    v = violation(state.c, equality)
    todo = np.isfinite(v) & (v > tol)
    was_infeasible = todo.copy()
    fraction = np.ones(nstart)
    for _ in range(max_evaluations):
        x, c, jc = (np.asarray(a) for a in (state.x, state.c, state.jc))
        # the constraints' derivatives are what the step needs (the objective may
        # be non-differentiable there: `ok` is False, the Jacobian still finite)
        usable = todo & np.all(np.isfinite(jc), axis=(1, 2))
        if not usable.any():
            break
        xn = x.copy()
        for i in np.flatnonzero(usable):
            dx = _correction(x[i], c[i], jc[i], lower, upper, equality, 0.5 * tol)
            xn[i] = np.clip(x[i] + fraction[i] * dx, lower, upper)
        trial = evaluate(jnp.asarray(xn))
        evaluations[usable] += 1
        vn = violation(trial.c, equality)
        # `evaluated` is False where the evaluation failed (the solve behind a
        # constraint found nothing there): the step returns the unevaluated start
        better = usable & np.asarray(trial.evaluated) & np.isfinite(vn) & (vn < v)
        fraction = np.where(usable & ~better, 0.5 * fraction, 1.0)
        state = _merge(state, trial, better)
        v = np.where(better, vn, v)
        todo = todo & (v > tol) & (fraction > 1.0 / 64)
    restored = was_infeasible & (v <= tol)
    # where restoration failed, the start is reported where its solve stopped
    state = _merge(original, state, restored | ~was_infeasible)
    return state, restored, evaluations


def _merge(state, other, take):
    """`state` with the point and values of `other` for the starts where `take`."""
    keep = jnp.asarray(take)

    def pick(old, new):
        mask = jnp.reshape(keep, keep.shape + (1,) * (jnp.ndim(old) - 1))
        return jnp.where(mask, new, old)

    merged = tuple(
        jax.tree.map(pick, getattr(state, n), getattr(other, n)) for n in _MERGED
    )
    return eqx.tree_at(lambda s: tuple(getattr(s, n) for n in _MERGED), state, merged)
