r"""Lyapunov exponents of a flow: the QR (Benettin) method and two nearby orbits (Wolf).

Both methods work on any flow map $\varphi(x, \Delta t)$, so that the same code runs the
nonsmooth wheelset (through the event-driven integrator) and smooth textbook systems
(through diffrax, in the tests).

**QR method** (Benettin, Galgani, Giorgilli & Strelcyn 1980; Shimada & Nagashima 1979).
Over renormalisation intervals of length $\Delta t$ the tangent vectors $Q_j$ (an
orthonormal $n\times k$ frame) are pushed by the Jacobian of the flow map and
re-orthonormalised,

$$D\varphi(x_j, \Delta t)\,Q_j = Q_{j+1} R_{j+1},\qquad
  \lambda_i \approx \frac{1}{m\Delta t}\sum_{j=1}^{m} \log |(R_j)_{ii}|.$$

The Jacobian-vector products are forward-mode derivatives (`jax.jvp`) of the whole
event-driven integration, so at every switch they carry the switch-time sensitivity:
the saltation matrix $S = I + (f^+ - f^-)\,n^\top / (n^\top f^-)$ of a crossing
(Aizerman & Gantmakher 1958; Leine & Nijmeijer 2004, ch. 7; Müller 1995) is part of
$D\varphi$ without being written down. The $k$ tangents are pushed together, as a
`jax.vmap` over the tangent of one `jax.jvp`: the primal integration (step sizes,
events) runs once and is shared.

**Two nearby orbits** (Wolf, Swift, Swinney & Vastano 1985). A second orbit at distance
$d_0$ is integrated beside the first; after each interval the separation $d_j$ is
measured and rescaled back to $d_0$ along its current direction,
$\lambda_1 \approx \frac{1}{m\Delta t}\sum_j \log(d_j/d_0)$. This is the paper's method
(0.5 s renormalisation); it needs no derivatives but is limited by integration noise:
both orbits carry errors of about the tolerance, which corrupt a separation that is
not much larger.
"""

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.lax as lax
import jax.numpy as jnp
import numpy as np

from .._engine.integrate import EventDrivenSolver
from .._engine.simulate import (
    as_results,
    broadcast_inputs,
    broadcast_lanes,
    maybe_throw,
    simulate,
)
from .._engine.solution import RESULTS
from .._engine.system import AbstractFilippovSystem, start_mode
from .._misc.custom_types import Array, ArrayLike, Bool, Float
from .._misc.repr import pretty_repr
from .._misc.traced import traced_float
from .._misc.user_warning import warn_user
from .._wheelset.params import WheelsetParams
from .._wheelset.system import WheelsetSystem


Flow = Callable[[Array, float], Array]

_NONFINITE = RESULTS.nonfinite_state._value
# Largest step for the wheelset's tangents: the creep modes contract at up to
# ~700 /s for V >= 35 m/s (lateral 2C/(m V Psi), yaw 2a^2 C/(I V Phi)), and Dopri5 is
# stable for |h lambda| < 3.3. Stability alone would allow 4 ms, but then at a stuck
# state (where nothing else limits the step) the discrete decay exp(h lambda) is
# Dopri5's polynomial R(h lambda), 5 % off at h lambda = -1.8 (measured: -423.5
# against -448.2 /s); at 2 ms, h lambda = -0.9, the error is 4e-4 (R - exp ~ z^6/3600)
# for ~35 % more steps on a cycle at 1e-7 (measured at 50 m/s).
_WHEELSET_MAX_STEP = 2e-3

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


@pretty_repr
class LyapunovSpectrum(eqx.Module):
    r"""Result of the QR method ([`jaxwheel.lyapunov_spectrum`][],
    [`jaxwheel.flow_lyapunov_spectrum`][]).

    **Fields** (`k` exponents, `m` renormalisation intervals, `*batch` the leading axes
    of the initial state):

    - `exponents`: $\lambda_1 \ge \dots \ge \lambda_k$ [1/time], shape `(*batch, k)`.
    - `stderr`: their standard errors by batch means: the intervals are split into
        `batches` consecutive blocks and $\mathrm{sd}(\text{block means})/\sqrt{B}$ is
        reported (blocks much longer than the correlation time make it honest).
    - `running`: the running estimates $\lambda_i(t_j)$ after each interval, shape
        `(*batch, m, k)`, in the order of `exponents` (for convergence plots).
    - `times`: $t_j = j\,\Delta t$ since the end of the transient, shape `(m,)`.
    - `resolved`: per exponent, whether the interval resolves it: over one interval
        the tangent of $\lambda_i$ shrinks by $e^{(\lambda_i - \lambda_1)\Delta t}$
        against the leading one and is computed to rounding relative to it, so
        $(\lambda_1 - \lambda_i)\Delta t$ must stay well below
        $\log(1/\varepsilon) \approx 36$ (here: below 27). An unresolved exponent's
        value is only a bound (it sits near $\lambda_1 + \log(\varepsilon)/\Delta t$);
        a direction collapsed by a stick phase (the sliding motion on $\Sigma$ has a
        singular flow map: $\lambda = -\infty$) is never resolved.
    - `x_final`: the state at the end.
    - `interval`: the renormalisation interval $\Delta t$ used (chosen by the
        function when it was given as `None`).
    - `resolution`: $\log(\varepsilon)/\Delta t$ with $\varepsilon$ the machine
        epsilon: exponents near or below $\lambda_1$ plus this are below rounding.
    - `result`: a [`jaxwheel.RESULTS`][] per orbit; where an interval failed
        (non-finite state, or a limit of the integrator) the exponents are NaN.

    **Example:**

    ```python
    spec = jw.lyapunov_spectrum(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0],
                                transient=50.0, time=50.0)
    spec.exponents, spec.stderr  # (4,) each, 1/s
    spec.resolved  # per exponent: False where only a bound (see above)
    lam1_t = spec.running[:, 0]  # lambda_1 against spec.times, for convergence
    ```
    """

    exponents: Float[Array, "*batch k"]
    stderr: Float[Array, "*batch k"]
    resolved: Bool[Array, "*batch k"]
    running: Float[Array, "*batch m k"]
    times: Float[Array, " m"]
    x_final: Float[Array, "*batch n"]
    result: RESULTS
    interval: float = eqx.field(static=True)
    resolution: float = eqx.field(static=True)


@pretty_repr
class LargestExponent(eqx.Module):
    r"""Result of the two-orbit method ([`jaxwheel.largest_lyapunov_exponent`][],
    [`jaxwheel.flow_largest_exponent`][]).

    **Fields:**

    - `exponent`: $\lambda_1$ [1/time], shape `(*batch,)`.
    - `stderr`: its standard error by batch means (see [`jaxwheel.LyapunovSpectrum`][]).
    - `running`: the running estimate after each interval, `(*batch, m)`.
    - `times`: `(m,)` as in `LyapunovSpectrum`.
    - `separation`: the renormalised separation $d_0$.
    - `noise`: the estimated integration noise $\eta$ of a state (the norm of the
        per-component tolerance $\mathrm{atol} + \mathrm{rtol}|x|$, averaged along the
        orbit; `NaN` when the flow gave none).
    - `noise_bound`: $\eta / (d_0\,\Delta t)$ [1/time], the error of the exponent that
        noise of that size in each measured separation would cause.
    - `noise_limited`: `True` where $d_0 <$ `noise_ratio` $\cdot\,\eta$: the separation
        is too close to the integration noise for the estimate to be trusted
        (tighten the tolerances or enlarge $d_0$). A Python warning is issued too.
    - `x_final`, `result`: as in `LyapunovSpectrum`.

    **Example:**

    ```python
    le = jw.largest_lyapunov_exponent(jw.WheelsetParams(speed=50.0),
                                      [0.01, 0, 0, 0], transient=50.0, time=50.0)
    le.exponent, le.stderr  # lambda_1 [1/s] and its standard error
    le.running, le.times  # the running estimate, for convergence plots
    le.noise_bound, le.noise_limited  # how far integration noise can move it
    ```
    """

    exponent: Float[Array, "*batch"]
    stderr: Float[Array, "*batch"]
    running: Float[Array, "*batch m"]
    times: Float[Array, " m"]
    noise: Float[Array, "*batch"]
    noise_bound: Float[Array, "*batch"]
    noise_limited: Bool[Array, "*batch"]
    x_final: Float[Array, "*batch n"]
    result: RESULTS
    separation: float = eqx.field(static=True)


def _check_times(time, interval):
    if not (np.isfinite(interval) and interval > 0):
        raise ValueError(f"interval must be finite and > 0, got {interval}.")
    if not (np.isfinite(time) and time >= interval):
        raise ValueError(f"time must be finite and >= interval, got {time}.")


def _check_transient(transient):
    if not (np.isfinite(transient) and transient >= 0):
        raise ValueError(f"transient must be finite and >= 0, got {transient}.")


def _batch_means(local, batches):
    """Standard error of the mean over axis -2 of `local` by `batches` block means."""
    m = local.shape[-2]
    b = min(batches, m)
    if b < 2:
        return jnp.full(local.shape[:-2] + local.shape[-1:], jnp.nan)
    size = m // b
    # the blocks end at the last interval: a leading remainder is the least converged
    blocks = local[..., m - b * size :, :]
    blocks = blocks.reshape(local.shape[:-2] + (b, size) + local.shape[-1:])
    means = jnp.mean(blocks, axis=-2)
    return jnp.std(means, axis=-2, ddof=1) / np.sqrt(b)


def _keep_finite(new, old, ok):
    return jnp.where(ok[..., None], new, old)


def _positive_qr(a):
    """QR of the trailing (n, k) matrices with a non-negative diagonal of R."""
    q, r = jnp.linalg.qr(a)
    d = jnp.diagonal(r, axis1=-2, axis2=-1)
    sign = jnp.where(d < 0, -1.0, 1.0)
    return q * sign[..., None, :], jnp.abs(d)


# Intervals per compiled call. The number actually run is data (`count`), so one
# compilation serves every averaging time and transient; the loop over chunks is
# Python, and under an outer `jit` it unrolls into a few calls of the same body.
_CHUNK = 64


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


def _chunked(step, carry, num_intervals):
    """Run `step(carry, count)` over `num_intervals` intervals in chunks of at most
    `_CHUNK`; returns the final carry and the list of (padded) chunk outputs."""
    outputs = []
    done = 0
    while done < num_intervals:
        count = min(_CHUNK, num_intervals - done)
        carry, out = step(carry, jnp.asarray(count))
        outputs.append(out)
        done += count
    return carry, outputs


def _generic_frame(n, k, dtype):
    """A fixed orthonormal frame in general position. The coordinate axes are not:
    started on a section, an axis can be exactly a Floquet direction, and the QR
    frame then needs ~log(1/eps)/gap of time to leave it by rounding alone."""
    a = jax.random.normal(jax.random.key(0), (n, k), dtype)
    return jnp.linalg.qr(a)[0]


def _summarise(chunks, m, interval, batches):
    """Running estimates, final values (sorted, descending) and standard errors from
    the per-interval logarithms, chunks of shape (_CHUNK, *batch, k)."""
    logs = jnp.moveaxis(jnp.concatenate(chunks, axis=0)[:m], 0, -2)
    times = interval * jnp.arange(1, m + 1, dtype=logs.dtype)
    running = jnp.cumsum(logs, axis=-2) / times[:, None]
    final = running[..., -1, :]
    order = jnp.argsort(-jnp.where(jnp.isnan(final), -jnp.inf, final), axis=-1)
    take = lambda a: jnp.take_along_axis(a, order[..., None, :], axis=-1)  # noqa: E731
    running = take(running)
    stderr = _batch_means(take(logs) / interval, batches)
    return running[..., -1, :], stderr, running, times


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


def _intervals(name, value, interval):
    """`value` as a whole number of intervals (rounded)."""
    count = value / interval
    if abs(count - round(count)) > 1e-9 * max(1.0, count):
        warn_user(
            f"{name} = {value:g} is not a multiple of interval = {interval:g}; "
            f"using {round(count) * interval:g}.",
            RuntimeWarning,
        )
    return int(round(count))


def _check_batches(batches):
    if int(batches) != batches or batches < 1:
        raise ValueError(f"batches must be a positive integer, got {batches}.")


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


@pretty_repr
class FilippovFlow(eqx.Module):
    r"""The flow map $\varphi(x, \Delta t)$ of a Filippov system through
    [`jaxwheel.simulate`][], in the form the generic Lyapunov functions take.

    States of shape `(*batch, 4)` run as lanes of one integration. A failed lane
    (a limit of the integrator) returns NaN.

    Stuck states ($x_2 = 0$, $|R| < F_s$) are handled as the Filippov flow has them:
    a perturbation of $x_2$ off $\Sigma$ is absorbed back into the stick phase at once,
    so the derivative with respect to $x_2$ there is zero (the stick field assumes
    $x_2 = 0$ and would otherwise carry a tangent it has no dynamics for).

    `max_step` bounds the integrator's steps. The step-size controller sees only the
    state, not its tangents: at an exact equilibrium (a stuck stationary state) the
    error estimate is zero, the steps grow past the explicit stability limit of the
    fast modes ($|h\lambda| \approx 3.3$ for Dopri5), and the tangents blow up while
    the state stays put. On a moving orbit the state's own error keeps the steps
    inside that limit.

    $$\varphi(x_0, \Delta t) = x(\Delta t),\qquad \dot x = f_{s(t)}(x),\quad
      x(0) = x_0$$

    **Fields:**

    - `system`: a [`jaxwheel.WheelsetParams`][] (leaves may be batched, broadcast
        against the states) or an [`jaxwheel.AbstractFilippovSystem`][].
    - `solver`: the [`jaxwheel.EventDrivenSolver`][] of each integration.
    - `rtol`, `atol`, `max_steps`, `max_events`: of each [`jaxwheel.simulate`][]
        call.
    - `max_step`: the largest step [s], or `None` (the solver's own `dtmax`); the
        smaller of the two applies.

    Called as `flow(x, dt)`: `x` of shape `(*batch, 4)`, `dt` a Python float (the
    time of flight, concrete); returns the states `dt` later, same shape.
    Differentiable in forward mode (`jax.jvp`, `jax.jacfwd`). Its `noise(x)` gives
    the integration noise [`jaxwheel.flow_largest_exponent`][] compares the
    separation with.

    **Example:**

    ```python
    flow = jw.FilippovFlow(jw.WheelsetParams(speed=50.0), max_step=2e-3)
    x0 = jnp.array([0.01, 0.0, 0.0, 0.0])
    x1 = flow(x0, 0.5)
    jac = jax.jacfwd(lambda x: flow(x, 0.5))(x0)  # saltation terms included
    spec = jw.flow_lyapunov_spectrum(flow, x0, time=5.0, num_exponents=2)
    ```
    """

    system: WheelsetParams | AbstractFilippovSystem
    solver: EventDrivenSolver = EventDrivenSolver()
    # traced: a new tolerance reuses the compiled flow
    rtol: float = eqx.field(default=1e-7, converter=traced_float)
    atol: float = eqx.field(default=1e-7, converter=traced_float)
    max_steps: int = eqx.field(static=True, default=1_000_000)
    max_events: int = eqx.field(static=True, default=4096)
    max_step: float | None = eqx.field(static=True, default=None)

    def __call__(self, x, dt):
        _, _, system, flat, _ = broadcast_inputs(self.system, lax.stop_gradient(x))
        parts = tuple(flat[:, i] for i in range(4))
        stuck = (start_mode(system, parts) == 0).reshape(x.shape[:-1])
        ydot = jnp.where(stuck, lax.stop_gradient(x[..., 1]), x[..., 1])
        x = x.at[..., 1].set(ydot)
        solver = self.solver
        if self.max_step is not None:
            cap = min(self.max_step, solver.dtmax or self.max_step)
            solver = dataclasses.replace(solver, dtmax=cap)
        traj = simulate(
            self.system,
            x,
            float(dt),
            rtol=self.rtol,
            atol=self.atol,
            solver=solver,
            max_steps=self.max_steps,
            max_events=self.max_events,
            throw=False,
        )
        ok = traj.result._value == 0
        return jnp.where(ok[..., None], traj.x_final, jnp.nan)

    def noise(self, x):
        r"""Norm of the per-component tolerance $\mathrm{atol} + \mathrm{rtol}|x|$.

        $$\eta(x) = \bigl|\mathrm{atol} + \mathrm{rtol}\,|x|\bigr|_2$$

        **Arguments:**

        - `x`: state(s), shape `(*batch, n)`.

        **Returns:** $\eta$, shape `*batch` (the Euclidean norm over the last axis).
        """
        return jnp.linalg.norm(self.atol + self.rtol * jnp.abs(x), axis=-1)


def lyapunov_spectrum(
    params: WheelsetParams | AbstractFilippovSystem,
    x0: Float[ArrayLike, "*batch 4"],
    *,
    time: float = 100.0,
    transient: float = 0.0,
    interval: float | None = None,
    num_exponents: int | None = None,
    rtol: float = 1e-7,
    atol: float = 1e-7,
    solver: EventDrivenSolver = EventDrivenSolver(),
    max_steps: int = 1_000_000,
    max_events: int = 4096,
    max_step: float | None = None,
    batches: int = 10,
    throw: bool = True,
) -> LyapunovSpectrum:
    r"""Lyapunov spectrum of the wheelset's (or any Filippov system's) nonsmooth flow.

    The QR method of [`jaxwheel.flow_lyapunov_spectrum`][] on the event-driven flow:
    the tangents are forward-mode derivatives of the integration, so each crossing of
    $\Sigma$ contributes its saltation matrix and each stick phase its collapse of the
    $x_2$ direction (see [`jaxwheel.FilippovFlow`][]).

    **Arguments:**

    - `params`: [`jaxwheel.WheelsetParams`][] (leaves may be batched: one lane each)
        or an [`jaxwheel.AbstractFilippovSystem`][].
    - `x0`: initial state `[y, ydot, psi, psidot]`, shape `(*batch, 4)`.
    - `time`: averaging time after the transient [s].
    - `transient`: time integrated first [s].
    - `interval`: renormalisation interval [s], or `None` (default): chosen from the
        spectrum's spread as in [`jaxwheel.flow_lyapunov_spectrum`][]. The wheelset's
        fast creep modes contract at a few hundred per second, so the whole spectrum
        takes about 0.06 s; the paper's 0.5 s resolves only the exponents above about
        -50 /s (`resolved` of the result says which).
    - `num_exponents`: how many of the largest exponents (default all four).
    - `rtol`, `atol`, `solver`, `max_steps`, `max_events`: of each interval's
        [`jaxwheel.simulate`][].
    - `max_step`: the largest integration step (see [`jaxwheel.FilippovFlow`][]);
        `None`: 2 ms for the wheelset (`WheelsetParams` or `WheelsetSystem`; below
        the stability limit of its creep modes, which a stuck state needs),
        unbounded for other systems.
    - `batches`, `throw`: as in [`jaxwheel.flow_lyapunov_spectrum`][].

    **Returns:** a [`jaxwheel.LyapunovSpectrum`][] (exponents in 1/s).

    **Example:**

    ```python
    spec = jw.lyapunov_spectrum(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0],
                                transient=50.0, time=50.0)
    ```
    """
    flow = _filippov_flow(params, solver, rtol, atol, max_steps, max_events, max_step)
    return flow_lyapunov_spectrum(
        flow,
        _broadcast_state(params, x0),
        time=time,
        interval=interval,
        transient=transient,
        num_exponents=num_exponents,
        batches=batches,
        throw=throw,
    )


def largest_lyapunov_exponent(
    params: WheelsetParams | AbstractFilippovSystem,
    x0: Float[ArrayLike, "*batch 4"],
    *,
    time: float = 100.0,
    transient: float = 0.0,
    interval: float = 0.5,
    separation: float = 1e-6,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    noise_ratio: float = 100.0,
    solver: EventDrivenSolver = EventDrivenSolver(),
    max_steps: int = 1_000_000,
    max_events: int = 4096,
    max_step: float | None = None,
    batches: int = 10,
    throw: bool = True,
) -> LargestExponent:
    r"""Largest Lyapunov exponent of the wheelset from two nearby orbits (Wolf's
    method, as in the paper, with 0.5 s renormalisation).

    See [`jaxwheel.flow_largest_exponent`][]. The noise estimate is the tolerance,
    $\eta = |\mathrm{atol} + \mathrm{rtol}|x||$; at the paper's 1e-7 it is within a
    factor 10 of a separation of 1e-6, hence the tighter default here (a warning and
    `noise_limited` say when the two come close).

    **Arguments:**

    - `params`: [`jaxwheel.WheelsetParams`][] (leaves may be batched: one lane each)
        or an [`jaxwheel.AbstractFilippovSystem`][].
    - `x0`: initial state `[y, ydot, psi, psidot]`, shape `(*batch, 4)`.
    - `time`: averaging time after the transient [s].
    - `transient`: time integrated first (the pair too) [s].
    - `interval`: renormalisation interval [s] (0.5 s as in the paper).
    - `separation`: $d_0$, the distance of the second orbit (Euclidean norm in SI
        state units).
    - `rtol`, `atol`: tolerances of each interval's [`jaxwheel.simulate`][] (tight
        by default: they set the noise $\eta$).
    - `noise_ratio`: flag (and warn) when $d_0 <$ `noise_ratio` $\cdot\,\eta$.
    - `solver`, `max_steps`, `max_events`: of each interval's integration.
    - `max_step`: the largest integration step, as in
        [`jaxwheel.lyapunov_spectrum`][] (`None`: 2 ms for the wheelset).
    - `batches`, `throw`: as in [`jaxwheel.flow_lyapunov_spectrum`][].

    **Returns:** a [`jaxwheel.LargestExponent`][] (1/s).

    **Example:**

    ```python
    p = jw.WheelsetParams(speed=50.0)
    le = jw.largest_lyapunov_exponent(p, [0.01, 0, 0, 0], transient=50.0, time=50.0)
    le.exponent  # about 0: the period-1 hunting cycle
    loose = jw.largest_lyapunov_exponent(p, [0.01, 0, 0, 0], time=10.0,
                                         rtol=1e-7, atol=1e-7)
    loose.noise_limited  # True, with a RuntimeWarning: d0 = 1e-6 is within 100 eta
    ```
    """
    flow = _filippov_flow(params, solver, rtol, atol, max_steps, max_events, max_step)
    return flow_largest_exponent(
        flow,
        _broadcast_state(params, x0),
        time=time,
        interval=interval,
        transient=transient,
        separation=separation,
        noise_ratio=noise_ratio,
        batches=batches,
        throw=throw,
    )


def _filippov_flow(params, solver, rtol, atol, max_steps, max_events, max_step):
    if max_step is None and isinstance(params, (WheelsetParams, WheelsetSystem)):
        max_step = _WHEELSET_MAX_STEP
    if max_step is not None and not max_step > 0:
        raise ValueError(f"max_step must be > 0, got {max_step}.")
    return FilippovFlow(
        params,
        solver,
        float(rtol),
        float(atol),
        int(max_steps),
        int(max_events),
        None if max_step is None else float(max_step),
    )


def _broadcast_state(params, x0):
    """The initial states broadcast against batched parameters, shape `(*batch, 4)`."""
    x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
    if isinstance(params, AbstractFilippovSystem):
        return x0
    batch, _, _, flat_x0 = broadcast_lanes(params, x0)
    return flat_x0.reshape(batch + x0.shape[-1:])
