r"""The one-parameter target solve of `jaxwheel.tune`, $J(p) = J^\star$: a safeguarded
Newton iteration with $\mathrm{d}J/\mathrm{d}p$ from autodiff, kept inside a bracket
once a sign change is seen and falling back to bisection."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from . import optimize as opt
from .tune_problem import (
    _Progress,
    _value_and_derivative,
)
from .tune_types import (
    _warn_unconverged,
    TuneResult,
)


def _target_1d(problem, x0, xlo, xhi, target, tol, max_steps, progress):
    r"""Safeguarded Newton on $r(x) = J(x) - J^\star$ per start (host loop, one
    compiled value-and-derivative): the Newton step is taken when it stays inside the
    current bracket (or the bounds before a sign change is seen) and shrinks $|r|$ by
    half, else the bracket is bisected; a Newton step out of the bounds is clipped,
    and a bound where $r$ keeps its sign means the target is not attained there."""
    lo, hi = float(xlo[0]), float(xhi[0])
    runs = []
    bar = _Progress(max_steps * len(x0), progress, desc="tune (target)")
    for start in np.asarray(x0)[:, 0]:
        x = float(start)
        history = []
        bracket = [lo, hi] if math.isfinite(lo) and math.isfinite(hi) else None
        known = {}  # x -> r, to find a sign change
        status, reason = None, None
        nevals = 0
        ok_last = True
        for _ in range(max_steps + 1):
            value, deriv, ok = _value_and_derivative(problem, jnp.asarray([x]))
            value, deriv, ok_last = float(value), float(deriv), bool(ok)
            nevals += 1
            r = value - target
            history.append((x, value))
            bar.update(value=value, residual=r)
            if not (ok_last and math.isfinite(value)):
                status, reason = False, opt.REASONS[opt.NOT_DIFFERENTIABLE]
                break
            if abs(r) <= tol:
                status, reason = True, "converged"
                break
            known[x] = r
            lows = [k for k, v in known.items() if v < 0]
            highs = [k for k, v in known.items() if v > 0]
            if lows and highs:
                # the sign change nearest to x bounds the root
                a = max(lows, key=lambda k: -abs(k - x))
                b = min(highs, key=lambda k: abs(k - x))
                bracket = sorted((a, b))
            if len(history) > max_steps:
                status, reason = False, opt.REASONS[opt.STEP_LIMIT]
                break
            newton = x - r / deriv if deriv != 0 and math.isfinite(deriv) else None
            if bracket is not None and lows and highs:
                a, b = bracket
                if newton is None or not (a < newton < b):
                    newton = 0.5 * (a + b)
                elif len(history) >= 2 and abs(r) > 0.5 * abs(
                    known.get(history[-2][0], math.inf)
                ):
                    newton = 0.5 * (a + b)
                if b - a <= 1e-15 * max(abs(a), abs(b), 1.0):
                    status = False
                    reason = (
                        "no progress (the bracket shrank to a point where the "
                        "objective jumps across the target)"
                    )
                    break
            else:
                if newton is None:
                    status, reason = False, opt.REASONS[opt.NO_PROGRESS]
                    break
                clipped = min(max(newton, lo), hi)
                if clipped == x:  # at a bound, the target lies beyond it
                    status = False
                    reason = (
                        "target not attained within the bounds (the objective at "
                        f"the bound is {value:.10g})"
                    )
                    break
                newton = clipped
            x = newton
        runs.append((x, history, status, reason, nevals, ok_last))
    bar.close()
    finals = np.array([h[-1][1] for _, h, *_ in runs])
    converged = np.array([bool(s) for _, _, s, *_ in runs])
    err = np.where(np.isfinite(finals), np.abs(finals - target), np.inf)
    best = int(np.lexsort((err, ~converged))[0])
    steps = max(len(h) for _, h, *_ in runs)
    hv = np.full((len(runs), steps), np.nan)
    hp = np.full((len(runs), steps, 1), np.nan)
    for i, (_, h, *_) in enumerate(runs):
        hv[i, : len(h)] = [v for _, v in h]
        hp[i, : len(h), 0] = [problem.offset[0] + problem.scale[0] * x for x, _ in h]
    xs = np.array([x for x, *_ in runs])
    best_params = problem.params(jnp.asarray([xs[best]]))
    active = ()
    if xs[best] <= lo:
        active = ((problem.free[0], "lower"),)
    elif xs[best] >= hi:
        active = ((problem.free[0], "upper"),)
    result = TuneResult(
        params=best_params,
        value=jnp.asarray(finals[best]),
        initial_value=jnp.asarray(hv[0, 0]),
        free=problem.free,
        optimum=jnp.asarray([float(getattr(best_params, problem.free[0]))]),
        maximize=False,
        target=target,
        converged=jnp.asarray(converged),
        reason=tuple(r for *_, r, _, _ in runs),
        projected_gradient=jnp.full(len(runs), jnp.nan),
        residual=jnp.asarray(finals - target),
        active_bounds=active,
        constraint_names=(),
        constraint_values=jnp.zeros(0),
        constraint_active=jnp.zeros(0, bool),
        constraint_multipliers=jnp.zeros(0),
        history_values=jax.device_put(hv),
        history_points=jax.device_put(hp),
        history_gradient=jax.device_put(np.full_like(hv, np.nan)),
        start_values=jnp.asarray(finals),
        start_optima=jnp.asarray(
            np.asarray(problem.offset) + np.asarray(problem.scale) * xs[:, None]
        ),
        best_start=jnp.asarray(best),
        num_steps=jnp.asarray([len(h) - 1 for _, h, *_ in runs]),
        num_evaluations=jnp.asarray([n for *_, n, _ in runs]),
        differentiable=jnp.asarray(runs[best][5]),
        restored=jnp.zeros(len(runs), bool),
    )
    _warn_unconverged(result)
    return result
