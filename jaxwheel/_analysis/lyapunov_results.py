"""The results of the Lyapunov estimates, `LyapunovSpectrum` and `LargestExponent`,
and what the QR method (`jaxwheel._analysis.lyapunov_qr`) and the two-orbit method
(`jaxwheel._analysis.lyapunov_two_orbit`) share: the flow-map type, the argument
checks, the chunked integration of the renormalisation intervals, the generic tangent
frame and the summary over a batch (the methods are described in
`jaxwheel._analysis.lyapunov`)."""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._engine.solution import RESULTS
from .._misc.custom_types import Array, Bool, Float
from .._misc.repr import pretty_repr
from .._misc.user_warning import warn_user


Flow = Callable[[Array, float], Array]


_NONFINITE = RESULTS.nonfinite_state._value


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


# Intervals per compiled call. The number actually run is data (`count`), so one
# compilation serves every averaging time and transient; the loop over chunks is
# Python, and under an outer `jit` it unrolls into a few calls of the same body.
_CHUNK = 64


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
