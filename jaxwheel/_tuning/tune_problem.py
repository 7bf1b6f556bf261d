r"""The problem `jaxwheel.tune` solves, in scaled variables $p_i = o_i + s_i x_i$: the
objective and its derivative at the scaled point, the batched optimiser steps, the
scaling from bounds or typical values, the constraint rows, and the progress bar."""

import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from .._continuation.lens import lens_fields
from .._misc.compile import analysis_jit
from .._misc.custom_types import Array, Float
from .._wheelset.params import WheelsetParams
from . import optimize as opt
from .objectives import AbstractObjective
from .tune_types import evaluate_constraint


class _Problem(eqx.Module):
    """The scaled problem `x -> (f, c, ok)` of `optimize` (module docstring of
    `jaxwheel._tuning.tune`)."""

    objective: AbstractObjective
    # the constraints' functions only: their bounds are the arrays below, so that a
    # new bound (the next target of a Pareto front) does not recompile the step
    functions: tuple
    base: WheelsetParams
    offset: Float[Array, " nfree"]
    scale: Float[Array, " nfree"]
    fscale: Float[Array, ""]
    target: Float[Array, ""]  # used when has_target
    row_of: tuple[int, ...] = eqx.field(static=True)  # constraint of each row
    row_bound: Float[Array, " m"]
    row_sign: Float[Array, " m"]  # +1: g >= bound; -1: g <= bound
    row_scale: Float[Array, " m"]
    free: tuple[str, ...] = eqx.field(static=True)
    sign: float = eqx.field(static=True)
    has_target: bool = eqx.field(static=True)

    def params(self, x):
        values = self.offset + self.scale * x
        return self.base.replace(**{n: values[i] for i, n in enumerate(self.free)})

    def raw(self, x):
        """The objective, the constraint functions and the flag at scaled `x`."""
        p = self.params(x)
        value, ok = self.objective.evaluate(p)
        gs = []
        for function in self.functions:
            g, okc = evaluate_constraint(function, p)
            gs.append(g)
            ok = ok & okc
        g = jnp.stack(gs) if gs else jnp.zeros(0)
        return value, g, ok

    def __call__(self, x):
        value, g, ok = self.raw(x)
        if self.has_target:
            r = (value - self.target) / self.fscale
            f = 0.5 * r * r
        else:
            f = self.sign * value / self.fscale
        rows = (
            g[jnp.asarray(self.row_of, int)] if self.row_of else jnp.zeros(0, f.dtype)
        )
        c = self.row_sign * (rows - self.row_bound) / self.row_scale
        return f, c, ok, (value, g)


@analysis_jit
def _init_batch(problem, x0, lower, upper, equality, options):
    return jax.vmap(
        lambda x: opt.minimize_init(problem, x, lower, upper, equality, options)
    )(x0)


@analysis_jit
def _step_batch(problem, state, lower, upper, equality, options):
    return jax.vmap(
        lambda s: opt.minimize_step(problem, s, lower, upper, equality, options)
    )(state)


@analysis_jit
def _value_and_derivative(problem, x):
    # J, dJ/dx and the flag of a one-parameter target solve (scaled x)
    def fn(xx):
        value, _, ok = problem.raw(xx)
        return value, ok

    (value, ok), (deriv, _) = jax.jvp(fn, (x,), (jnp.ones_like(x),))
    return value, deriv, ok


class _Progress:
    """A progress bar that estimates from the measured time of a step: the first
    step (which compiles) is timed apart, and the time left is an upper bound (steps
    left at the mean step time; a run stops earlier when it converges)."""

    def __init__(self, total, enabled, desc="tune"):
        self.total = total
        self.bar = tqdm(
            total=total,
            disable=not enabled,
            desc=desc,
            leave=False,
            bar_format="{desc}: {n_fmt}/{total_fmt} steps {postfix}",
        )
        self.first = None
        self.rest = []
        self.last = time.perf_counter()

    def update(self, **info):
        now = time.perf_counter()
        dt, self.last = now - self.last, now
        if self.first is None:
            self.first = dt
        else:
            self.rest.append(dt)
        self.bar.update(1)
        text = ", ".join(f"{k}={v:.6g}" for k, v in info.items())
        text += f", first step {self.first:.2g} s"
        estimate = self.estimate()
        if estimate is not None:
            per, left = estimate
            text += f", {per:.2g} s/step, at most {left:.2g} s left"
        self.bar.set_postfix_str(text, refresh=True)

    def estimate(self):
        """`(seconds per step, at most seconds left)` from the steps after the first,
        or None before there are any."""
        if not self.rest:
            return None
        per = float(np.mean(self.rest))
        return per, per * (self.total - 1 - len(self.rest))

    def close(self):
        self.bar.close()


def _check_where(params, where):
    if not isinstance(where, str) and not callable(where) and not len(where):
        raise ValueError("where must name at least one parameter.")
    free = lens_fields(params, where)
    if not free:
        raise ValueError("where must name at least one parameter.")
    if len(set(free)) != len(free):
        raise ValueError(f"where names a parameter twice: {free}.")
    return free


def _scaling(free, lo, hi, p0, typical):
    offset = np.where(np.isfinite(lo) & np.isfinite(hi), lo, 0.0)
    scale = np.where(np.isfinite(lo) & np.isfinite(hi), hi - lo, np.abs(p0))
    for i, n in enumerate(free):
        if n in typical:
            t = float(typical[n])
            if not (math.isfinite(t) and t > 0):
                raise ValueError(f"typical: {n!r} must be a positive number, got {t}.")
            if not (math.isfinite(lo[i]) and math.isfinite(hi[i])):
                scale[i] = t
    return offset, np.where(scale > 0, scale, 1.0)


def _rows(constraints, g0):
    """One row per bound of each constraint: (constraint index, bound, sign, scale,
    equality)."""
    rows = []
    for j, con in enumerate(constraints):

        def size(b, j=j, con=con):
            if con.scale is not None:
                return float(con.scale)
            if b != 0:
                return abs(b)
            g = abs(float(g0[j]))
            return g if math.isfinite(g) and g > 0 else 1.0

        lo, hi = con.lower, con.upper
        if lo is not None and hi is not None and float(lo) == float(hi):
            rows.append((j, float(lo), 1.0, size(float(lo)), True))
            continue
        if lo is not None:
            rows.append((j, float(lo), 1.0, size(float(lo)), False))
        if hi is not None:
            rows.append((j, float(hi), -1.0, size(float(hi)), False))
    return rows
