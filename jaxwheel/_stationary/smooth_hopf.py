r"""The smooth Hopf point of any field, `smooth_hopf` (a simple pair $\pm i\omega$ at
an equilibrium, by one Newton solve of the Hopf system), and the friction-free
wheelset's Hopf point, `friction_free_hopf` (the classical linear critical speed
without the damper; `friction_free_params`)."""

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, ArrayLike, Complex, Float, PyTree

from .._continuation.continuation import lens_mask, set_by_mask
from .._continuation.lens import _speed, as_lens, Where
from .._continuation.special_points import _sorted_eigenvalues
from .._engine.solution import RESULTS
from .._misc.compile import analysis_jit
from .._misc.repr import pretty_repr
from .._wheelset.params import WheelsetParams
from .hopf import (
    _check_search,
    _critical_ratio,
    _DEFAULT_SOLVER,
    _locate,
    _NUM_SEARCH,
    _raise_if_failed,
    critical_eigenvalue,
    side_field,
)


@pretty_repr
class HopfPoint(eqx.Module):
    r"""A Hopf point of a smooth field.

    **Fields:** `parameter` (value of `where(params)`), `params` (with it set),
    `state` (the equilibrium), `eigenvalues` (of $f_x$ there, by decreasing real part),
    `frequency` ($\omega$), `result` (a [`jaxwheel.RESULTS`][]).

    **Example:**

    ```python
    point = jw.friction_free_hopf(jw.WheelsetParams(), search=(1.0, 1000.0))
    point.parameter, point.state  # 44.11195 m/s at x = 0
    ```
    """

    parameter: Float[Array, ""]
    params: PyTree
    state: Float[Array, " n"]
    eigenvalues: Complex[Array, " n"]
    frequency: Float[Array, ""]
    result: RESULTS


def _equilibrium(f, x0, params, solver, max_steps):
    sol = optx.root_find(
        lambda x, p: f(x, p),
        solver,
        x0,
        args=params,
        max_steps=max_steps,
        throw=False,
        adjoint=optx.ImplicitAdjoint(),
    )
    ok = sol.result == optx.RESULTS.successful
    return jnp.where(ok, sol.value, jnp.nan)


@analysis_jit
def _smooth_hopf(f, x0, params, guess, mask, search, num_search, solver, max_steps):
    def test(p):
        x = _equilibrium(f, x0, p, solver, max_steps)
        return _critical_ratio(jax.jacfwd(f)(x, p))

    value, result = _locate(
        test, params, mask, guess, search, num_search, solver, max_steps
    )
    p = set_by_mask(params, mask, jnp.where(jnp.isfinite(value), value, guess))
    x = _equilibrium(f, x0, p, solver, max_steps)
    eig = _sorted_eigenvalues(jax.jacfwd(f)(x, p))
    return HopfPoint(
        parameter=value,
        params=p,
        state=x,
        eigenvalues=eig,
        frequency=critical_eigenvalue(eig).imag,
        result=result,
    )


def smooth_hopf(
    f: Callable[[Float[Array, " n"], PyTree], Float[Array, " n"]],
    x0: ArrayLike,
    params: PyTree,
    where: Where,
    *,
    guess: ArrayLike | None = None,
    search: tuple[float, float] | None = None,
    num_search: int = _NUM_SEARCH,
    solver: optx.AbstractRootFinder = _DEFAULT_SOLVER,
    max_steps: int = 64,
    throw: bool = True,
) -> HopfPoint:
    r"""Hopf point of a smooth field `f(x, params)` in the parameter
    $\mu$ = `where(params)`, by the standard test function

    $$\tau(\mu) = \frac{\alpha(\mu)}{\omega(\mu)},\qquad
      \alpha + i\omega = \text{critical eigenvalue of } f_x(x^*(\mu), \mu),$$

    where $x^*(\mu)$ is the equilibrium continued from `x0` by Newton's method at each
    $\mu$ (implicit adjoint), and $\tau = 0$ is found by Newton's method on $\mu$.
    Differentiable in the other parameters by the implicit function theorem. For the
    wheelset's friction-free field see [`jaxwheel.friction_free_hopf`][].

    **Arguments:**

    - `f`: the field `f(x, params)`, smooth near the equilibrium.
    - `x0`: an equilibrium guess, reused as Newton's start at every $\mu$.
    - `params`: any pytree passed to `f` (other values held fixed).
    - `where`: lens of the located parameter $\mu$ in `params`, or its field name
        (a key for a dict).
    - `guess`, `search`, `num_search`, `solver`, `max_steps`, `throw`: as
        [`jaxwheel.boundary_hopf`][] (`solver` and `max_steps` also serve the
        equilibrium solve).

    **Returns:** a [`jaxwheel.HopfPoint`][].

    **Example:**

    ```python
    # the supercritical Hopf normal form, Hopf point at mu = 0
    def f(x, p):
        mu, r2 = p["mu"], x @ x
        return jnp.array([mu * x[0] - x[1] - x[0] * r2, x[0] + mu * x[1] - x[1] * r2])

    params = {"mu": jnp.array(-0.5)}
    point = jw.smooth_hopf(f, jnp.zeros(2), params, lambda p: p["mu"],
                           search=(-1.0, 1.0))
    point.parameter, point.frequency  # 0.0, 1.0
    ```
    """
    x0 = jnp.asarray(x0, dtype=float)
    where = as_lens(where, params)
    if guess is None:
        guess = where(params)
    guess = jnp.asarray(guess, dtype=float)
    hopf = _smooth_hopf(
        f,
        x0,
        params,
        guess,
        lens_mask(params, where),
        _check_search(search),
        num_search,
        solver,
        max_steps,
    )
    return _raise_if_failed(hopf) if throw else hopf


def friction_free_params(params: WheelsetParams) -> WheelsetParams:
    r"""`params` with both damper forces set to zero (the smooth wheelset of Knudsen,
    Feldberg & True 1992): $F_s = F_k = 0$, so $F_\mu \equiv 0$.

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** a [`jaxwheel.WheelsetParams`][] with `static_friction` and
    `kinetic_friction` zero, everything else unchanged.

    **Example:**

    ```python
    smooth = jw.friction_free_params(jw.WheelsetParams(speed=45.0))
    jw.f_plus(0.0, jnp.array([0.001, 0.0, 0.0, 0.0]), smooth)
    ```
    """
    zero = jnp.zeros_like(params.static_friction)
    return eqx.tree_at(
        lambda p: (p.static_friction, p.kinetic_friction), params, (zero, zero)
    )


def friction_free_hopf(
    params: WheelsetParams,
    where: Where = _speed,
    **kwargs,
) -> HopfPoint:
    r"""Hopf point of the friction-free wheelset ($F_s = F_k = 0$) at its equilibrium
    $x = 0$, by [`jaxwheel.smooth_hopf`][].

    At zero creepage the creep law has a cone ($F_R/\xi_R = C(1 - u/3 + \dots)$ with
    $u \propto |\xi|$), so the field is only $C^1$ at $x = 0$: its Jacobian there is
    the linear-creep Jacobian ($F_x = C\xi_x/\Phi$, $F_y = C\xi_y/\Psi$, the guarded
    law gives exactly that) and the Hopf speed is that of the linear model, 44.11195
    m/s at the defaults; $l_1$ is not defined there (second derivatives jump).

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][] (its damper forces are ignored).
    - `where`: lens (or field name) of the located parameter (default: the speed).
    - `**kwargs`: `guess`, `search`, `num_search`, `solver`, `max_steps`, `throw` of
        [`jaxwheel.smooth_hopf`][].

    **Returns:** a [`jaxwheel.HopfPoint`][] (`state` is $x = 0$, `params` have
    $F_s = F_k = 0$).

    **Example:**

    ```python
    point = jw.friction_free_hopf(jw.WheelsetParams(), search=(1.0, 1000.0))
    point.parameter  # 44.11195 m/s
    ```
    """
    x0 = jnp.zeros((4,), dtype=jnp.result_type(float))
    where = as_lens(where, params)
    args = (friction_free_params(params), jnp.asarray(1.0, dtype=x0.dtype))  # f_+
    point = smooth_hopf(side_field, x0, args, lambda a: where(a[0]), **kwargs)
    return dataclasses.replace(point, params=point.params[0])
