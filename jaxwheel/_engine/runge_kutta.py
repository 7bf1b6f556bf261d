"""One explicit Runge-Kutta step with a diffrax tableau, its starting step and its
dense output as a polynomial in the step's normalised time."""

import functools
from fractions import Fraction

import jax
import jax.lax as lax
import jax.numpy as jnp
import numpy as np


def _rms(xs):
    return jnp.sqrt(sum(x * x for x in xs) / len(xs))


def _initial_dt(x0, f, order, rtol, atol):
    """Hairer & Wanner's starting step (Solving ODEs I, sec. II.4)."""
    f0 = f(x0)
    scale = tuple(atol + rtol * jnp.abs(c) for c in x0)
    d0 = _rms([c / s for c, s in zip(x0, scale)])
    d1 = _rms([c / s for c, s in zip(f0, scale)])
    h0 = jnp.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / d1)
    f1 = f(tuple(c + h0 * k for c, k in zip(x0, f0)))
    d2 = _rms([(a - b) / s for a, b, s in zip(f1, f0, scale)]) / h0
    dm = jnp.maximum(d1, d2)
    h1 = jnp.where(
        dm <= 1e-15,
        jnp.maximum(1e-6, h0 * 1e-3),
        (0.01 / jnp.where(dm > 0, dm, 1.0)) ** (1.0 / (order + 1)),
    )
    return lax.stop_gradient(jnp.minimum(100 * h0, h1))


def _rk_step(tableau, f, x, k0, dt, t=None, rolled=False):
    """One explicit Runge-Kutta step with a diffrax Butcher tableau. Returns y1, the
    error estimate, the stages for the tableau's dense interpolation (`stages`
    below: a list of per-component tuples, or an array `(stage, component)` if
    `rolled`), and f(y1) when the tableau is FSAL. `f(x)` is autonomous, or
    `f(t, x)` when the step's start time `t` is given.

    Unrolled, each stage is written out per component (zero coefficients
    skipped), so XLA fuses the whole step; `rolled`, the stages are a
    `lax.fori_loop` over the tableau's rows, so the program holds the field once
    instead of once per stage (`_rk_step_rolled`)."""
    if rolled:
        return _rk_step_rolled(tableau, f, x, k0, dt, t)
    if t is not None:
        field = f
        stage_times = [t + float(c) * dt for c in tableau.c] + [t + dt]
    ks = [k0]
    for i, row in enumerate(tableau.a_lower):
        xi = tuple(
            x[c] + dt * sum(float(a) * ks[j][c] for j, a in enumerate(row) if a != 0)
            for c in range(len(x))
        )
        ks.append(f(xi) if t is None else field(stage_times[i], xi))

    def combine(weights):
        return tuple(
            dt * sum(float(w) * ks[j][c] for j, w in enumerate(weights) if w != 0)
            for c in range(len(x))
        )

    increment = combine(tableau.b_sol)
    y1 = tuple(x[c] + increment[c] for c in range(len(x)))
    y_error = combine(tableau.b_error)
    f1 = ks[-1] if tableau.fsal else (f(y1) if t is None else field(t + dt, y1))
    return y1, y_error, ks, f1


def _rk_step_rolled(tableau, f, x, k0, dt, t):
    r"""`_rk_step` with its stages in a loop: stage $i$ is
    $k_i = f(x + h\,\sum_j a_{ij} k_j)$ with $a$ the tableau's strictly lower
    matrix and the stages stacked in one array (rows not yet computed are 0)."""
    num_stages = len(tableau.a_lower) + 1
    n = len(x)
    dtype = dt.dtype
    a = np.zeros((num_stages, num_stages))
    for i, row in enumerate(tableau.a_lower):
        a[i + 1, : len(row)] = np.asarray(row, dtype=float)
    a = jnp.asarray(a, dtype)
    c = jnp.asarray(np.concatenate([[0.0], np.asarray(tableau.c, dtype=float)]), dtype)
    x0 = jnp.stack(x)

    def stage(i, ks):
        xi = x0 + dt * (a[i] @ ks)
        xi = tuple(xi[j] for j in range(n))
        k = f(xi) if t is None else f(t + c[i] * dt, xi)
        return ks.at[i].set(jnp.stack(k))

    ks = jnp.zeros((num_stages, n), x0.dtype).at[0].set(jnp.stack(k0))
    ks = lax.fori_loop(1, num_stages, stage, ks)
    b_sol = jnp.asarray(np.asarray(tableau.b_sol, dtype=float), dtype)
    b_error = jnp.asarray(np.asarray(tableau.b_error, dtype=float), dtype)
    y1 = x0 + dt * (b_sol @ ks)
    y_error = dt * (b_error @ ks)
    y1 = tuple(y1[j] for j in range(n))
    if tableau.fsal:
        f1 = tuple(ks[-1, j] for j in range(n))
    else:
        f1 = f(y1) if t is None else f(t + dt, y1)
    return y1, tuple(y_error[j] for j in range(n)), ks, f1


# diffrax.Dopri5's (the default method's) weights as `_derive_dense_weights` gives
# them: deriving them compiles and runs diffrax's interpolant, 0.7 s of a process's
# first integration. tests/test_elementary.py checks they are still what the
# derivation gives.
# fmt: off
_KNOWN_DENSE_WEIGHTS = {
    ("diffrax._solver.dopri5", "_Dopri5Interpolation", 7): (
        (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0000000000000007, 0.0, 1.0362081563168128e-15,
         -5.551115123125783e-17, -2.220446049250313e-16, 0.0, 0.0),
        (5.0, -5.0, -2.3978508987196214, 0.0, 6.269314870694807, -0.4771936282551703,
         0.9429229339585289, -0.7196622094566978, 1.3824689317781436),
        (-14.0, 14.0, 1.795701797439242, 0.0, -12.538629741389617, 0.9543872565103405,
         -1.8858458679170578, 1.4393244189133956, -3.764937863556287),
        (8.0, -8.0, -0.3978508987196214, 0.0, 6.269314870694807, -0.47719362825517014,
         0.9429229339585291, -0.7196622094566978, 2.382468931778144),
    ),
}
# fmt: on


@functools.cache
def _dense_weights(interpolation_cls, num_stages: int) -> tuple:
    """`_derive_dense_weights`, from `_KNOWN_DENSE_WEIGHTS` where it has them."""
    key = (interpolation_cls.__module__, interpolation_cls.__qualname__, num_stages)
    known = _KNOWN_DENSE_WEIGHTS.get(key)
    if known is not None:
        return known
    return _derive_dense_weights(interpolation_cls, num_stages)


def _derive_dense_weights(interpolation_cls, num_stages: int) -> tuple:
    r"""The solver's dense output as a polynomial in the step's normalised time.

    A diffrax Runge-Kutta interpolant on $[0, 1]$ is linear in
    $v = (y_0, y_1, h k_1, \dots, h k_m)$ and polynomial in $s$:
    $y(s) = \sum_d s^d\, (W v)_d$. $W$ is read off the interpolant itself: sampled
    at $s = j/32$ for each unit vector $v$, the lowest degree whose interpolant
    through some of the samples (0 and 1 among them) reproduces all of them. The
    loop then evaluates the dense output by Horner's rule with constant weights
    (after the unrolled step: no stacked stage arrays, no matrix products, all
    fused with the step; after the rolled one, one product with the stages).

    **Returns:** $W$ as a tuple of rows (one per power of $s$) of Python floats.
    """
    n_in = 2 + num_stages
    nodes = np.arange(33) / 32
    with jax.ensure_compile_time_eval():

        def value(v):
            interp = interpolation_cls(t0=0.0, t1=1.0, y0=v[0], y1=v[1], k=v[2:])
            return jax.vmap(interp.evaluate)(jnp.asarray(nodes))

        samples = np.asarray(jax.jit(jax.vmap(value, out_axes=1))(jnp.eye(n_in)))
    scale = np.abs(samples).max()
    for degree in range(1, 16):
        # interpolate d + 1 of the samples (0 and 1 among them) in exact rational
        # arithmetic, so that y(0) = y0 holds exactly; accept the degree if the
        # polynomial reproduces all 33 samples
        index = np.unique(np.round(np.linspace(0, 32, degree + 1)).astype(int))
        weights = _solve_rational(nodes[index], samples[index])
        powers = nodes[:, None] ** np.arange(degree + 1)
        if np.abs(powers @ weights - samples).max() <= 1e-13 * scale:
            break
    else:
        raise NotImplementedError(
            f"{interpolation_cls.__name__} is not a polynomial of degree < 16 in time."
        )
    return tuple(tuple(float(w) for w in row) for row in weights)


def _solve_rational(nodes, values):
    """Coefficients (lowest power first) of the polynomials through `values` (one
    column each) at `nodes`, by Gaussian elimination in exact fractions."""
    nodes = [Fraction(float(t)) for t in nodes]
    n = len(nodes)
    rows = [
        [t**j for j in range(n)] + [Fraction(float(v)) for v in vals]
        for t, vals in zip(nodes, values)
    ]
    for i in range(n):
        pivot = next(r for r in range(i, n) if rows[r][i] != 0)
        rows[i], rows[pivot] = rows[pivot], rows[i]
        for r in range(n):
            if r != i and rows[r][i] != 0:
                factor = rows[r][i] / rows[i][i]
                rows[r] = [a - factor * b for a, b in zip(rows[r], rows[i])]
    return np.array([[float(a / rows[i][i]) for a in rows[i][n:]] for i in range(n)])


def _dense_coefficients(weights, y0, y1, stages, dt):
    """Coefficients (lowest power first) of each component of the dense output, from
    the stages as `_rk_step` returns them (a list, or an array if rolled)."""
    if not isinstance(stages, list):
        w = np.asarray(weights, dtype=float)
        dtype = stages.dtype
        coeffs = (
            jnp.asarray(w[:, :1], dtype) * jnp.stack(y0)
            + jnp.asarray(w[:, 1:2], dtype) * jnp.stack(y1)
            + dt * (jnp.asarray(w[:, 2:], dtype) @ stages)
        )
        return [[coeffs[d, c] for d in range(len(w))] for c in range(len(y0))]
    return [
        _component_coefficients(weights, y0, y1, stages, dt, c) for c in range(len(y0))
    ]


def _component_coefficients(weights, y0, y1, ks, dt, c):
    """Coefficients (lowest power first) of component `c` of the dense output."""
    coeffs = []
    for row in weights:
        stage = sum(w * ks[j][c] for j, w in enumerate(row[2:]) if w != 0)
        term = sum(w * v for w, v in ((row[0], y0[c]), (row[1], y1[c])) if w != 0)
        coeffs.append(term + dt * stage)
    return coeffs


def _horner(coeffs, s):
    value = coeffs[-1]
    for a in coeffs[-2::-1]:
        value = value * s + a
    return value
