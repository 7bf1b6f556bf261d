r"""The Lyapunov spectrum of a flow by the QR (Benettin) method,
`flow_lyapunov_spectrum`: the tangent frame pushed by forward-mode derivatives of the
flow map and re-orthonormalised each interval, with the automatic choice of the
renormalisation interval (the method is described in `jaxwheel._analysis.lyapunov`)."""

import equinox as eqx
import jax
import jax.lax as lax
import jax.numpy as jnp
import numpy as np

from .._engine.simulate import as_results, maybe_throw
from .._misc.custom_types import ArrayLike, Float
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
    LyapunovSpectrum,
)


# The automatic renormalisation interval. Over one interval the tangent of exponent i
# shrinks by exp((lambda_i - lambda_1) dt) against the leading one, and it is computed
# to rounding (eps) relative to that one: log R_ii carries an error of about
# eps exp((lambda_1 - lambda_i) dt), which is O(1) at (lambda_1 - lambda_i) dt =
# log(1/eps) = 36. The interval is chosen so that the spread of the spectrum times dt
# is at most half of that (error ~1e-8 per interval); an exponent whose gap to
# lambda_1 times dt exceeds three quarters of it (error ~1e-4) is reported as not
# resolved.
_LOG_INV_EPS = float(-np.log(np.finfo(np.float64).eps))


_CHOOSE_GAP = 0.5 * _LOG_INV_EPS


_RESOLVED_GAP = 0.75 * _LOG_INV_EPS


# Candidate intervals: the paper's 0.5 halved down to 0.5/64 (a fixed ladder, so that
# a few compilations serve every call); the pilot that measures the spread runs one
# chunk of intervals at the finest one.
_MAX_INTERVAL = 0.5


_HALVINGS = 6


def _positive_qr(a):
    """QR of the trailing (n, k) matrices with a non-negative diagonal of R."""
    q, r = jnp.linalg.qr(a)
    d = jnp.diagonal(r, axis1=-2, axis2=-1)
    sign = jnp.where(d < 0, -1.0, 1.0)
    return q * sign[..., None, :], jnp.abs(d)


@eqx.filter_jit
def _qr_chunk(flow, x, q, ok, count, interval):
    tiny = jnp.finfo(x.dtype).tiny

    def push(x, v):
        return jax.jvp(lambda y: flow(y, interval), (x,), (v,))

    def body(i, carry):
        x, q, ok, logs = carry
        x1, w = jax.vmap(push, in_axes=(None, -1), out_axes=(None, -1))(x, q)
        q1, diag = _positive_qr(w)
        good = jnp.all(jnp.isfinite(x1), axis=-1) & jnp.all(jnp.isfinite(diag), axis=-1)
        x1 = _keep_finite(x1, x, good)
        q1 = jnp.where(good[..., None, None], q1, q)
        log_diag = jnp.where(good[..., None], jnp.log(jnp.maximum(diag, tiny)), jnp.nan)
        return x1, q1, ok & good, logs.at[i].set(log_diag)

    logs = jnp.full((_CHUNK,) + q.shape[:-2] + q.shape[-1:], jnp.nan, x.dtype)
    return lax.fori_loop(0, count, body, (x, q, ok, logs))


@eqx.filter_jit
def _finish_spectrum(chunks, x_end, ok, m, interval, batches, throw):
    exponents, stderr, running, times = _summarise(chunks, m, interval, batches)
    result = as_results(jnp.where(ok, 0, _NONFINITE))
    exponents = jnp.where(ok[..., None], exponents, jnp.nan)
    gap = (exponents[..., :1] - exponents) * interval
    out = LyapunovSpectrum(
        exponents=exponents,
        stderr=stderr,
        resolved=jnp.isfinite(exponents) & (gap < _RESOLVED_GAP),
        running=running,
        times=times,
        x_final=x_end,
        result=result,
        interval=interval,
        resolution=float(np.log(np.finfo(x_end.dtype).eps) / interval),
    )
    return maybe_throw(result, out, throw)


def _ladder():
    return [_MAX_INTERVAL / 2**j for j in range(_HALVINGS + 1)]


def _choose_interval(step_at, carry):
    """The longest interval of the ladder whose product with the spread of the
    spectrum is at most `_CHOOSE_GAP`, from a pilot of `_CHUNK` intervals at the
    finest one (module constants). Directions collapsed to the floor (a stick phase)
    are left out of the spread: no interval resolves them."""
    finest = _ladder()[-1]
    _, (logs,) = _chunked(step_at(finest), carry, _CHUNK)
    try:
        rates = np.asarray(logs)[:_CHUNK] / finest  # (_CHUNK, *batch, k)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        raise ValueError(
            "interval=None chooses the renormalisation interval from a pilot run, "
            "which needs concrete inputs (not under jit/vmap/grad): pass interval."
        ) from None
    floor = 0.5 * np.log(np.finfo(rates.dtype).tiny) / finest
    use = np.isfinite(rates) & (rates > floor)
    count = use.sum(axis=0)
    mean = np.where(use, rates, 0.0).sum(axis=0) / np.maximum(count, 1)
    valid = count > 0
    high = np.where(valid, mean, -np.inf).max(axis=-1)
    low = np.where(valid, mean, np.inf).min(axis=-1)
    spreads = (high - low)[np.any(valid, axis=-1)]
    spread = float(spreads.max()) if spreads.size else 0.0
    for dt in _ladder():
        if spread * dt <= _CHOOSE_GAP:
            return dt
    return finest


def flow_lyapunov_spectrum(
    flow: Flow,
    x0: Float[ArrayLike, "*batch n"],
    *,
    time: float,
    interval: float | None = None,
    transient: float = 0.0,
    num_exponents: int | None = None,
    batches: int = 10,
    throw: bool = True,
) -> LyapunovSpectrum:
    r"""Lyapunov spectrum of a flow map by the QR method.

    $$D\varphi(x_j, \Delta t)\,Q_j = Q_{j+1}R_{j+1},\qquad
      \lambda_i = \lim_{m\to\infty}\frac{1}{m\Delta t}\sum_{j\le m}\log|(R_j)_{ii}|$$

    (Benettin et al. 1980). The tangents $D\varphi\,q$ are `jax.jvp`s of `flow`, so
    `flow` must be differentiable in forward mode; the `k` tangents share one primal
    evaluation (`jax.vmap` over the tangent), and the intervals run in a compiled
    loop whose length is data: changing `time` or `transient` does not recompile.

    **Arguments:**

    - `flow`: $\varphi(x, \Delta t)$, mapping states of shape `(*batch, n)` to the
        states a time $\Delta t$ (a Python float) later, each `x[i]` independently
        (e.g. a diffrax solve with `adjoint=diffrax.ForwardMode()`). Pass an
        `eqx.Module` or a module-level function: a new closure per call recompiles.
    - `x0`: initial state(s), shape `(*batch, n)`.
    - `time`: averaging time after the transient (rounded to whole intervals).
    - `interval`: renormalisation interval $\Delta t$, or `None` (default) to choose
        it: a pilot of 64 intervals of $0.5/64$ from `x0` measures the spread
        $\lambda_1 - \lambda_k$ and the longest of $0.5, 0.25, \dots, 0.5/64$ with
        spread $\cdot\,\Delta t \le \log(1/\varepsilon)/2$ is used, so that every
        exponent is resolved (`resolved` of the result says where one is not, as
        with a given interval too long for the spectrum). Needs concrete inputs.
    - `transient`: time integrated first (rounded to whole intervals). The tangents
        are propagated and renormalised through it too, so that the frame is aligned
        with the Oseledets directions when the averaging starts (without that, a zero
        exponent converges only as $\log(\text{alignment})/t$).
    - `num_exponents`: $k$, how many of the largest exponents (default all, $n$).
    - `batches`: number of blocks for the standard errors.
    - `throw`: raise if an orbit failed; else its exponents are NaN.

    **Returns:** a [`jaxwheel.LyapunovSpectrum`][].

    **Example** (a linear flow with exponents 0.3 and -1):

    ```python
    def flow(x, dt):
        return x * jnp.exp(jnp.array([0.3, -1.0]) * dt)

    spec = jw.flow_lyapunov_spectrum(flow, jnp.ones(2), time=10.0, transient=20.0)
    # spec.exponents == [0.3, -1.0]; without the transient the frame starts
    # unaligned and they converge only as 1/time
    ```
    """
    _check_times(time, _ladder()[-1] if interval is None else interval)
    _check_transient(transient)
    _check_batches(batches)
    x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
    n = x0.shape[-1]
    k = n if num_exponents is None else int(num_exponents)
    if not 1 <= k <= n:
        raise ValueError(f"num_exponents must be in [1, {n}], got {num_exponents}.")
    batch = x0.shape[:-1]
    q0 = jnp.broadcast_to(_generic_frame(n, k, x0.dtype), batch + (n, k))
    carry = (x0, q0, jnp.ones(batch, bool))

    def step_at(dt):
        def step(carry, count):
            *carry, logs = _qr_chunk(flow, *carry, count, dt)
            return tuple(carry), logs

        return step

    if interval is None:
        interval = _choose_interval(step_at, carry)
    interval = float(interval)
    _check_times(time, interval)
    m = _intervals("time", time, interval)
    m0 = _intervals("transient", transient, interval)
    step = step_at(interval)
    carry, _ = _chunked(step, carry, m0)
    (x_end, _, ok), chunks = _chunked(step, carry, m)
    return _finish_spectrum(chunks, x_end, ok, m, interval, int(batches), throw)
