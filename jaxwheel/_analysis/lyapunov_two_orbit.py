r"""The largest Lyapunov exponent of a flow from two nearby orbits (Wolf's method, the
paper's), `flow_largest_exponent`: the separation measured and rescaled after each
interval (the method is described in `jaxwheel._analysis.lyapunov`)."""

import equinox as eqx
import jax
import jax.lax as lax
import jax.numpy as jnp
import numpy as np

from .._engine.simulate import as_results, maybe_throw
from .._misc.custom_types import ArrayLike, Float
from .._misc.user_warning import warn_user
from .lyapunov_results import (
    _check_batches,
    _check_times,
    _check_transient,
    _CHUNK,
    _chunked,
    _generic_frame,
    _intervals,
    _keep_finite,
    _NONFINITE,
    _summarise,
    Flow,
    LargestExponent,
)


@eqx.filter_jit
def _two_orbit_chunk(flow, x, u, ok, count, interval, separation):
    noise_of = getattr(flow, "noise", None)

    def body(i, carry):
        x, u, ok, logs, eta = carry
        out = flow(jnp.stack([x, x + separation * u]), interval)
        x1, y1 = out[0], out[1]
        delta = y1 - x1
        d = jnp.linalg.norm(delta, axis=-1)
        good = jnp.isfinite(d) & (d > 0) & jnp.all(jnp.isfinite(x1), axis=-1)
        safe_d = jnp.where(good, d, 1.0)
        u1 = jnp.where(good[..., None], delta / safe_d[..., None], u)
        x1 = _keep_finite(x1, x, good)
        log_growth = jnp.where(good, jnp.log(safe_d / separation), jnp.nan)
        e = jnp.full(d.shape, jnp.nan) if noise_of is None else noise_of(x1)
        return x1, u1, ok & good, logs.at[i].set(log_growth), eta.at[i].set(e)

    logs = jnp.full((_CHUNK,) + x.shape[:-1], jnp.nan, x.dtype)
    x, u, ok, logs, eta = lax.fori_loop(0, count, body, (x, u, ok, logs, logs))
    return x, u, ok, jnp.stack([logs, eta], axis=-1)


@eqx.filter_jit
def _finish_two_orbit(
    chunks, x_end, ok, m, interval, separation, noise, noise_ratio, batches, throw
):
    logs = [c[..., :1] for c in chunks]
    exponent, stderr, running, times = _summarise(logs, m, interval, batches)
    if noise is None:
        eta = jnp.mean(jnp.concatenate([c[..., 1] for c in chunks])[:m], axis=0)
    else:
        eta = jnp.full(ok.shape, noise, dtype=x_end.dtype)
    result = as_results(jnp.where(ok, 0, _NONFINITE))
    out = LargestExponent(
        exponent=jnp.where(ok, exponent[..., 0], jnp.nan),
        stderr=stderr[..., 0],
        running=running[..., 0],
        times=times,
        noise=eta,
        noise_bound=eta / (separation * interval),
        noise_limited=eta * noise_ratio > separation,
        x_final=x_end,
        result=result,
        separation=separation,
    )
    return maybe_throw(result, out, throw)


def flow_largest_exponent(
    flow: Flow,
    x0: Float[ArrayLike, "*batch n"],
    *,
    time: float,
    interval: float = 0.5,
    transient: float = 0.0,
    separation: float = 1e-6,
    noise: float | None = None,
    noise_ratio: float = 100.0,
    batches: int = 10,
    throw: bool = True,
) -> LargestExponent:
    r"""Largest Lyapunov exponent from two nearby orbits, renormalised every interval.

    $$\lambda_1 \approx \frac{1}{m\Delta t}\sum_{j=1}^{m}\log\frac{d_j}{d_0},\qquad
      d_j = |\varphi(y_{j-1}, \Delta t) - \varphi(x_{j-1}, \Delta t)|,\quad
      y_j = x_j + d_0\,\frac{\varphi(y_{j-1}) - \varphi(x_{j-1})}{d_j}$$

    (Wolf et al. 1985, the paper's method). No derivatives are needed; the price is
    that the separation must stay far above the integration noise and far below the
    attractor's size.

    **Arguments:**

    - `flow`: as in [`jaxwheel.flow_lyapunov_spectrum`][]; it is called on the pair of
        orbits stacked on a new leading axis, so it must map `(2, *batch, n)` lane-wise
        (wrap a single-state flow in `jax.vmap(flow, in_axes=(0, None))`). If it has a
        `noise(x)` method (the wheelset's flow does), that estimates the noise.
    - `x0`, `time`, `interval`, `batches`, `throw`: as there.
    - `transient`: time integrated first (the pair too, so that the separation is
        aligned with the most expanding direction when the averaging starts).
    - `separation`: $d_0$ (Euclidean norm in the state's units).
    - `noise`: the integration noise $\eta$ of a state, if `flow` has no `noise`.
    - `noise_ratio`: flag (and warn) when $d_0 <$ `noise_ratio` $\cdot\,\eta$.

    **Returns:** a [`jaxwheel.LargestExponent`][].

    **Example** (a linear flow with exponents 0.3 and -1; it maps any leading axes,
    the pair's included):

    ```python
    def flow(x, dt):
        return x * jnp.exp(jnp.array([0.3, -1.0]) * dt)

    le = jw.flow_largest_exponent(flow, jnp.ones(2), time=10.0, transient=10.0)
    # le.exponent: 0.3 (to 1e-8); le.noise is NaN (no noise method, no `noise`)
    ```
    """
    _check_times(time, interval)
    _check_transient(transient)
    _check_batches(batches)
    m = _intervals("time", time, interval)
    m0 = _intervals("transient", transient, interval)
    if not (np.isfinite(separation) and separation > 0):
        raise ValueError(f"separation must be finite and > 0, got {separation}.")
    x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
    u0 = jnp.broadcast_to(_generic_frame(x0.shape[-1], 1, x0.dtype)[:, 0], x0.shape)
    interval, separation = float(interval), float(separation)

    def step(carry, count):
        *carry, out = _two_orbit_chunk(flow, *carry, count, interval, separation)
        return tuple(carry), out

    carry = (x0, u0, jnp.ones(x0.shape[:-1], bool))
    carry, _ = _chunked(step, carry, m0)
    (x_end, _, ok), chunks = _chunked(step, carry, m)
    out = _finish_two_orbit(
        chunks,
        x_end,
        ok,
        m,
        interval,
        separation,
        None if noise is None else float(noise),
        float(noise_ratio),
        int(batches),
        throw,
    )
    try:
        flagged = bool(np.any(np.asarray(out.noise_limited)))
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        flagged = False
    if flagged:
        warn_user(
            f"the separation {separation:g} of the two orbits is within a factor "
            f"{noise_ratio:g} of the integration noise (about "
            f"{float(np.nanmax(np.asarray(out.noise))):.2g}): the exponent may be "
            "noise. Tighten the tolerances or enlarge the separation.",
            RuntimeWarning,
        )
    return out
