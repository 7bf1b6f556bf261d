"""Batched Hopf studies along a second parameter: `hopf_sweep` (the nonsmooth Hopf
speed and its first Lyapunov coefficient at each value, under `jax.vmap`; the
conicity by default), and `sign_changes` (where a swept quantity, such as the Lyapunov
coefficient, changes sign)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Complex, Float

from .._continuation.continuation import lens_mask, set_by_mask
from .._continuation.lens import _speed, Where
from .._engine.solution import RESULTS
from .._misc.compile import analysis_jit
from .._misc.repr import pretty_repr
from .._wheelset.params import check_params, WheelsetParams
from .hopf import (
    _boundary_hopf_impl,
    _check_search,
    _conicity,
    _DEFAULT_SOLVER,
    _NUM_SEARCH,
    side_field,
)
from .lyapunov_coefficient import first_lyapunov_coefficient


@pretty_repr
class HopfSweep(eqx.Module):
    r"""Nonsmooth Hopf point and its $l_1$ along a second parameter.

    **Fields** (leading axis: the sweep): `value` (the swept parameter), `speed`
    ($V_H$), `frequency` ($\omega_+$), `l1` (of $f_+$ at $x_+$, normalisation of
    [`jaxwheel.boundary_lyapunov_coefficient`][]), `eigenvalues` (of $f_+$'s Jacobian
    at $V_H$), all NaN where no Hopf point was found, and `result` (a
    [`jaxwheel.RESULTS`][] per value).

    **Example:**

    ```python
    sweep = jw.hopf_sweep(jw.WheelsetParams(), jnp.linspace(0.02, 0.5, 25))
    jw.sign_changes(sweep.value, sweep.l1)  # where l1 changes sign (if anywhere)
    ```
    """

    value: Float[Array, " k"]
    speed: Float[Array, " k"]
    frequency: Float[Array, " k"]
    l1: Float[Array, " k"]
    eigenvalues: Complex[Array, "k 4"]
    result: RESULTS


@analysis_jit
def _hopf_sweep(params, values, mask, search, num_search, solver, max_steps):
    speed_mask = lens_mask(params, _speed)

    def one(value):
        p = set_by_mask(params, mask, value)
        hopf = _boundary_hopf_impl(
            p, p.speed, speed_mask, search, num_search, solver, max_steps
        )
        lc = first_lyapunov_coefficient(side_field, hopf.x_plus, (hopf.params, 1.0))
        found = hopf.result == RESULTS.successful
        return (
            hopf.parameter,
            jnp.where(found, hopf.frequency, jnp.nan),
            jnp.where(found, lc.l1, jnp.nan),
            jnp.where(found, hopf.eigenvalues_plus, jnp.nan),
            hopf.result,
        )

    speed, frequency, l1, eig, result = jax.vmap(one)(values)
    return HopfSweep(
        value=values,
        speed=speed,
        frequency=frequency,
        l1=l1,
        eigenvalues=eig,
        result=result,
    )


def hopf_sweep(
    params: WheelsetParams,
    values: ArrayLike,
    where: Where = _conicity,
    *,
    search: tuple[float, float] | None = (1.0, 1000.0),
    num_search: int = _NUM_SEARCH,
    solver: optx.AbstractRootFinder = _DEFAULT_SOLVER,
    max_steps: int = 64,
) -> HopfSweep:
    r"""$V_H$ ($B = 0$ in the speed) and $l_1$ for each value of the parameter
    `where` (conicity by default), batched with `jax.vmap` and compiled once per
    (options, number of values): new values or another lens do not recompile.

    Each lane searches `search` (m/s) for the sign change of $B$ and polishes it with
    Newton; failed lanes are NaN with their `result` set (no exception).

    For each value $c_k$: $V_H(c_k)$ solves $B(V, c_k) = 0$ (see
    [`jaxwheel.boundary_hopf_function`][]) and $l_1(c_k)$ is that of $f_+$ at $x_+$
    there. In the conicity $\lambda$ (the default) this is Fig. 23/24 of Zhang, True
    & Dai (2018): $V_H$ falls roughly as $\lambda^{-1/2}$ (123.72 m/s at 0.02,
    24.262 m/s at 0.5).

    **Arguments:**

    - `params`: a scalar [`jaxwheel.WheelsetParams`][] (the other values).
    - `values`: 1-D array of values of the swept parameter.
    - `where`: lens (or field name) of the swept parameter (default: the conicity).
    - `search`: the speed interval searched for $B = 0$ [m/s].
    - `num_search`, `solver`, `max_steps`: as [`jaxwheel.boundary_hopf`][].

    **Returns:** a [`jaxwheel.HopfSweep`][].

    **Example:**

    ```python
    import jaxwheel.plot
    sweep = jw.hopf_sweep(jw.WheelsetParams(), jnp.linspace(0.02, 0.5, 49))
    fig = jaxwheel.plot.plot_hopf_sweep(sweep)  # V_H and l1 against the conicity
    fs = jnp.linspace(400.0, 2000.0, 9)
    sweep = jw.hopf_sweep(jw.WheelsetParams(), fs, lambda p: p.static_friction)
    sweep.speed, sweep.l1
    ```
    """
    values = jnp.asarray(values, dtype=float)
    if values.ndim != 1:
        raise ValueError("values must be a 1-D array.")
    mask = lens_mask(params, where)
    # checked at the entry, as boundary_hopf's parameters: no host callback in the
    # kernel (JAX does not cache a kernel holding one)
    return _hopf_sweep(
        check_params(params),
        values,
        mask,
        _check_search(search),
        num_search,
        solver,
        max_steps,
    )


def sign_changes(values: ArrayLike, signal: ArrayLike) -> np.ndarray:
    r"""Where `signal` changes sign along `values` (concrete arrays; linear
    interpolation between neighbours, NaN entries skipped).

    $$v^* = v_i - s_i\frac{v_{i+1} - v_i}{s_{i+1} - s_i}\quad\text{for each } i
      \text{ with } s_i s_{i+1} < 0$$

    **Arguments:**

    - `values`: 1-D array, the abscissae $v_i$.
    - `signal`: 1-D array of the same length, $s_i$.

    **Returns:** a numpy array of the interpolated zeros, in order.

    **Example:**

    ```python
    jw.sign_changes([0.0, 1.0, 2.0, 3.0], [1.0, -1.0, -2.0, 2.0])  # [0.5, 2.5]
    ```
    """
    values = np.asarray(values, dtype=float)
    signal = np.asarray(signal, dtype=float)
    keep = np.isfinite(signal)
    values, signal = values[keep], signal[keep]
    i = np.nonzero(signal[:-1] * signal[1:] < 0)[0]
    return values[i] - signal[i] * (values[i + 1] - values[i]) / (
        signal[i + 1] - signal[i]
    )
