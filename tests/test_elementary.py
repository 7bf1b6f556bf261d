"""Building blocks of the integrator loop: the vectorisable elementary functions
against numpy's libm (to a few ulp), their derivatives against the closed forms, and
the Horner-form dense output against diffrax's interpolants, and the Runge-Kutta
step (unrolled and rolled) against diffrax's own."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxwheel._engine.runge_kutta import (
    _dense_coefficients,
    _dense_weights,
    _derive_dense_weights,
    _horner,
    _KNOWN_DENSE_WEIGHTS,
    _rk_step,
)
from jaxwheel._misc.elementary import exp_nonpositive, inverse_root


EPS = np.finfo(np.float64).eps


def test_exp_nonpositive_against_libm():
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            -np.logspace(-300, np.log10(708.0), 200_001),
            -rng.uniform(0, 40, 200_000),
            [0.0, -0.0, -np.log(2) / 2, -np.log(2), -708.0],
        ]
    )
    ours = np.asarray(jax.jit(exp_nonpositive)(x))
    ref = np.exp(x)
    # 2 ulp: the Taylor remainder is < 1.1e-16 on |r| <= ln2/2, and the reduction
    # r = x - k ln2 is exact to ~1e-19 (Cody-Waite split)
    np.testing.assert_array_less(np.abs(ours - ref), 2 * EPS * ref)
    # below the normal range it is 0 (not a subnormal, not a wrapped exponent)
    np.testing.assert_array_equal(
        np.asarray(exp_nonpositive(np.array([-708.5, -745.0, -1e300, -np.inf]))), 0.0
    )


def test_exp_nonpositive_derivatives():
    x = -1.37
    d1 = jax.grad(exp_nonpositive)(x)
    d3 = jax.jacfwd(jax.jacrev(jax.grad(exp_nonpositive)))(x)
    np.testing.assert_allclose([d1, d3], np.exp(x), rtol=2 * EPS)
    # vmapped reverse mode below the cut-off: 0, not NaN
    g = jax.vmap(jax.grad(exp_nonpositive))(jnp.array([-800.0, -1.0]))
    np.testing.assert_allclose(np.asarray(g), [0.0, np.exp(-1.0)], rtol=2 * EPS)


@pytest.mark.parametrize("q", [1, 2, 5, 6, 8, 9])
def test_inverse_root_against_pow(q):
    x = np.logspace(-36, 36, 400_001)
    ours = np.asarray(jax.jit(inverse_root, static_argnums=1)(x, q))
    ref = x ** (-1.0 / q)
    # Newton from a < 10 % guess: 5 iterations reach rounding; a few ulp of slack
    # for the iteration's own rounding with y^q (q multiplies)
    np.testing.assert_allclose(ours, ref, rtol=16 * EPS, atol=0)
    # clipped, finite, outside the range
    out = np.asarray(inverse_root(np.array([1e-300, 1e300, 0.0, np.inf]), q))
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[:2], [1e36 ** (1 / q), 1e-36 ** (1 / q)], rtol=1e-14)


def test_stored_dense_weights_are_the_derived_ones():
    """The stored weights of the default method (which spare every process the
    derivation's compile) are what `_derive_dense_weights` gives from the installed
    diffrax: to 1e-14 of the largest weight (the derivation samples diffrax's
    interpolant in floating point; here it gives them bitwise)."""
    solver = diffrax.Dopri5()
    m = len(solver.tableau.a_lower) + 1
    cls = solver.interpolation_cls
    stored = np.array(_KNOWN_DENSE_WEIGHTS[(cls.__module__, cls.__qualname__, m)])
    derived = np.array(_derive_dense_weights(cls, m))
    np.testing.assert_allclose(
        stored, derived, rtol=0, atol=1e-14 * np.abs(derived).max()
    )
    assert (
        _dense_weights(cls, m)
        is _KNOWN_DENSE_WEIGHTS[(cls.__module__, cls.__qualname__, m)]
    )


@pytest.mark.parametrize(
    "solver, tol",
    [(diffrax.Dopri5(), 1e-13), (diffrax.Tsit5(), 1e-13), (diffrax.Dopri8(), 5e-12)],
)
def test_dense_output_weights_reproduce_diffrax_interpolant(solver, tol):
    """The loop's Horner-form dense output against diffrax's own interpolant at
    random points and inputs (the monomial weights are fitted to it; the tolerance
    is rounding in the monomial form: Dopri8's weights reach ~1e3)."""
    m = len(solver.tableau.a_lower) + 1
    weights = np.array(_dense_weights(solver.interpolation_cls, m))
    rng = np.random.default_rng(3)
    v = rng.normal(size=(2 + m, 200))
    s = rng.uniform(size=200)
    ref = jax.vmap(
        lambda v, s: solver.interpolation_cls(
            t0=0.0, t1=1.0, y0=v[0], y1=v[1], k=v[2:]
        ).evaluate(s),
        in_axes=(1, 0),
    )(jnp.asarray(v), jnp.asarray(s))
    ks = [(row,) for row in v[2:]]  # one component
    ours = [
        _horner(
            _dense_coefficients(
                weights, (v[0, i],), (v[1, i],), [(k[0][i],) for k in ks], 1.0
            )[0],
            s[i],
        )
        for i in range(200)
    ]
    np.testing.assert_allclose(
        ours, np.asarray(ref), rtol=0, atol=tol * np.abs(v).max()
    )
    # the end points are the step's own states: y(0) = y0 exactly, and y(1) = y1
    # when y1 is the step's result y0 + sum b_i k_i (some interpolants use y1, some
    # the stages)
    np.testing.assert_array_equal(weights[0], np.eye(2 + m)[0])
    b_sol = np.asarray(solver.tableau.b_sol)
    y1 = v[0] + b_sol @ v[2:]
    at_one = weights.sum(axis=0) @ np.concatenate([v[:1], y1[None], v[2:]])
    np.testing.assert_allclose(at_one, y1, rtol=0, atol=tol * np.abs(v).max())


def _forced_pendulum(t, x):
    # a nonlinear, non-autonomous test field of three components
    return (x[1], -jnp.sin(x[0]) - 0.3 * x[1] + jnp.cos(2.0 * t), x[0] * x[1] - x[2])


def _pendulum(x):
    return _forced_pendulum(0.0, x)


@pytest.mark.parametrize(
    "solver", [diffrax.Dopri5(), diffrax.Tsit5(), diffrax.Dopri8()]
)
@pytest.mark.parametrize("rolled", [False, True])
@pytest.mark.parametrize("timed", [False, True])
def test_rk_step_against_diffrax(solver, rolled, timed):
    """One step, unrolled and rolled, of an autonomous field `f(x)` and of a timed
    one `f(t, x)`, against diffrax's own `step` of the same tableau (an independent
    implementation). The step h = 0.3 makes the error estimate large (1e-9 for
    Dopri8, 1e-6 for Dopri5), so an estimate of zeros would fail. The new state and
    the error estimate agree to 2e-15 (a few ulps of sums of up to 13 stages of
    size 1 taken in another order), and the dense output at s = 0.37 agrees with
    diffrax's interpolant to 1e-13 (its fitted weights' rounding)."""
    x = (jnp.asarray(0.4), jnp.asarray(-0.2), jnp.asarray(1.1))
    t, dt = jnp.asarray(0.3), jnp.asarray(0.3)
    field = _forced_pendulum if timed else _pendulum
    ref_field = _forced_pendulum if timed else (lambda t, y: _pendulum(y))
    k0 = ref_field(t, x)
    y1, err, stages, f1 = _rk_step(
        solver.tableau, field, x, k0, dt, t if timed else None, rolled=rolled
    )
    term = diffrax.ODETerm(lambda t, y, args: jnp.stack(ref_field(t, y)))
    y0 = jnp.stack(x)
    state = solver.init(term, t, t + dt, y0, None)
    ref_y1, ref_err, dense, _, _ = solver.step(term, t, t + dt, y0, None, state, False)
    assert np.max(np.abs(ref_err)) > 1e-10
    np.testing.assert_allclose(np.stack(y1), ref_y1, rtol=0, atol=2e-15)
    np.testing.assert_allclose(np.stack(err), ref_err, rtol=0, atol=2e-15)
    np.testing.assert_allclose(
        np.stack(f1), np.stack(ref_field(t + dt, y1)), rtol=0, atol=2e-15
    )
    weights = _dense_weights(solver.interpolation_cls, len(solver.tableau.a_lower) + 1)
    coeffs = _dense_coefficients(weights, x, y1, stages, dt)
    interp = solver.interpolation_cls(t0=t, t1=t + dt, **dense)
    ours = [_horner(cs, 0.37) for cs in coeffs]
    np.testing.assert_allclose(ours, interp.evaluate(t + 0.37 * dt), rtol=0, atol=1e-13)
