"""`classify_attractor`: the classification of the attractor an initial state (and
its mirror) settles on, from their simulated section points and optionally the
largest Lyapunov exponent, refined by shooting where the points leave it undecided
(the rules are in `jaxwheel._analysis.classify`)."""

import jax
import jax.numpy as jnp
import numpy as np

from .._engine.poincare import poincare
from .._engine.solution import RESULTS
from .._engine.solver import EventDrivenSolver
from .._engine.system import AbstractFilippovSystem
from .._misc.custom_types import ArrayLike, Float
from .._wheelset.params import field_names, WheelsetParams
from .classification import AttractorKind, Classification
from .classify import classify_points, wheelset_thresholds
from .classify_shooting import apply_shooting, refine_undecided


def classify_attractor(
    params: WheelsetParams | AbstractFilippovSystem,
    x0: Float[ArrayLike, "*batch 4"],
    *,
    transient: float = 100.0,
    n_points: int = 100,
    exponent_time: float = 100.0,
    interval: float = 0.5,
    rtol: float = 1e-7,
    atol: float = 1e-7,
    amplitude_tol: float = 1e-6,
    zero_tol: float = 0.01,
    confidence: float = 3.0,
    solver: EventDrivenSolver = EventDrivenSolver(),
    refine: bool = True,
    max_steps: int = 10_000_000,
    max_events: int = 10_000_000,
) -> Classification:
    r"""Classify the attractor the wheelset reaches from `x0`.

    Runs the orbits from `x0` and from its mirror $-x_0$ together (two lanes of one
    [`jaxwheel.poincare`][] call), classifies their section points with
    [`jaxwheel.classify_points`][] (cluster tolerance $10^4$ times `rtol`, relative;
    stationary below a $y$ amplitude of `amplitude_tol` metres), and only where the
    points are not periodic or stationary computes $\lambda_1$ by the QR method
    ([`jaxwheel.lyapunov_spectrum`][], over `exponent_time` seconds from the end of
    the section run, renormalised every `interval`) to tell chaos from a torus.

    With `refine`, an undecided run whose points already form $k = 2^j$ separate,
    converging clusters (a period-$k$ orbit approached slowly, as near a period
    doubling) is decided by shooting: Newton's method on $P^k(z) = z$
    ([`jaxwheel.periodic_orbit`][]) from its latest point; if the orbit found has
    one point near each cluster and is stable, the run is period-$k$ with that
    orbit's multipliers (`refined`, `multipliers`); if not, it stays undecided
    (not periodic), for the exponent to decide.

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][] (leaves may be batched, broadcast
        against `x0`) or an [`jaxwheel.AbstractFilippovSystem`][].
    - `x0`: initial state(s) `[y, ydot, psi, psidot]`, shape `(*batch, 4)`; each is
        run with its mirror $-x_0$.
    - `transient`: time integrated before the section points are recorded [s].
    - `n_points`: section points collected per orbit (after the transient).
    - `exponent_time`: averaging time of the Lyapunov exponents [s].
    - `interval`: renormalisation interval of the QR method [s].
    - `rtol`, `atol`: tolerances of every integration; the cluster tolerance follows
        `rtol`.
    - `amplitude_tol`: stationary below this $y$ amplitude [m] of the section points.
    - `zero_tol`, `confidence`: chaotic when $\lambda_1 >$ `zero_tol` +
        `confidence` $\sigma$ (as in [`jaxwheel.classify_points`][]).
    - `solver`: the [`jaxwheel.EventDrivenSolver`][] of every integration.
    - `refine`: decide clustered undecided runs by shooting (above); needs
        [`jaxwheel.WheelsetParams`][] or an unbatched system.
    - `max_steps`, `max_events`: limits of the section run (as in
        [`jaxwheel.poincare`][]).

    **Returns:** a [`jaxwheel.Classification`][] with the batch shape of `x0` and the
    parameters broadcast.

    **Example:**

    ```python
    c = jw.classify_attractor(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0])
    print(c.describe())   # symmetric period-1
    ```
    """
    from .lyapunov import lyapunov_spectrum

    x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
    pair = jnp.stack([x0, -x0], axis=-2)
    if isinstance(params, WheelsetParams):
        # a trailing axis, to broadcast against the (x0, -x0) pair
        lanes = jax.tree_util.tree_map(
            lambda leaf: jnp.asarray(leaf)[..., None], params
        )
    else:
        lanes = params
    sec = poincare(
        lanes,
        pair,
        transient=transient,
        n_points=n_points,
        rtol=rtol,
        atol=atol,
        solver=solver,
        max_steps=max_steps,
        max_events=max_events,
        throw=False,
    )
    options = wheelset_thresholds(rtol, atol, amplitude_tol, zero_tol, confidence)
    # fewer points than asked by t_max is a stationary orbit, not a failure
    code = jnp.asarray(sec.result._value)
    failed = (code != 0) & (code != RESULTS.max_time_reached._value)
    points = sec.points[..., 0, :, :]
    mirror = jnp.where(failed[..., 1, None, None], jnp.nan, sec.points[..., 1, :, :])
    options["failed"] = failed[..., 0]
    first = classify_points(points, mirror_points=mirror, **options)
    shot = None
    batch = first.kind.shape
    if refine and (isinstance(params, WheelsetParams) or not batch):
        if isinstance(params, WheelsetParams):
            leaves = {
                n: np.broadcast_to(np.asarray(getattr(params, n)), batch)
                for n in field_names()
            }
            params_of = lambda i: WheelsetParams(  # noqa: E731
                **{n: float(a[i]) for n, a in leaves.items()}
            )
        else:
            params_of = lambda i: params  # noqa: E731
        first, shot = refine_undecided(first, points, params_of, rtol=rtol)
    undecided = (first.kind == AttractorKind.QUASIPERIODIC) | (
        first.kind == AttractorKind.UNDECIDED
    )
    if not bool(jnp.any(undecided)):
        return first
    spec = lyapunov_spectrum(
        params,
        sec.x_final[..., 0, :],
        time=exponent_time,
        interval=interval,
        num_exponents=1,
        rtol=rtol,
        atol=atol,
        solver=solver,
        throw=False,
    )
    second = classify_points(
        points,
        mirror_points=mirror,
        largest_exponent=spec.exponents[..., 0],
        exponent_stderr=spec.stderr[..., 0],
        **options,
    )
    return second if shot is None else apply_shooting(second, shot)
