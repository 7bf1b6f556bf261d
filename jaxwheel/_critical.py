r"""The nonlinear critical speed: the lowest speed at which the hunting cycle exists.

Below the linear (Hopf) speed the stationary state of a wheelset is stable, but a
large enough disturbance may still start the hunting motion: the cycle born at the
subcritical Hopf point folds back to lower speeds before it becomes the stable
hunting cycle. The speed of that fold of cycles is the nonlinear critical speed, the
one that matters for running safety (True, *Multiple attractors and critical
parameters and how to find them numerically: the right, the wrong and the gambling
way*, Vehicle System Dynamics 51, 2013). It is found here by continuing the hunting
cycle down in speed from a high speed (where simulation reaches it) until the branch
turns.

**Derivatives.** At a fold $(z^*, V^*)$ of $F(z, V; p) = P(z; V, p) - z = 0$, the
matrix $F_z$ is singular with left null vector $w$. Differentiating
$F(z^*(p), V^*(p); p) = 0$ and multiplying by $w^T$ eliminates $z^{*\prime}$:

$$\frac{\partial V^*}{\partial p} = -\frac{w^T F_p}{w^T F_V},$$

the implicit-function derivative of the fold's defining system
$\{F = 0,\ F_z v = 0\}$ in its speed component, which needs first derivatives of the
return map only (forward mode through the event-driven flow). It is attached to the
critical speed with `jax.custom_jvp`, so `jax.grad` and `jax.jvp` of
`critical_speed(p).speed` work (outside `jit`).
"""

import concurrent.futures

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jaxtyping import Array, ArrayLike, Complex, Float

from ._hopf import boundary_hopf
from ._params import check_params, field_names, WheelsetParams
from ._periodic import (
    _as_float_leaves,
    _evaluate,
    _lens_direction,
    continue_cycles,
    CycleBifurcation,
    CycleContinuation,
    periodic_orbit,
    PeriodicOrbit,
    Shooting,
    ShootingResult,
)
from ._repr import pretty_repr


_HOPF_SEARCH = (1.0, 1000.0)  # m/s, where B(V) = 0 is searched


def _speed(p):
    return p.speed


@pretty_repr
class CriticalSpeed(eqx.Module):
    r"""Result of [`jaxwheel.critical_speed`][].

    **Fields:**

    - `speed`: the nonlinear critical speed $V^*$ [m/s], the fold of the hunting cycle
        branch; differentiable in the parameters (module docstring).
    - `hopf_speed`: the nonsmooth Hopf speed $B(V) = 0$ of the boundary equilibria
        ([`jaxwheel.boundary_hopf`][]), differentiable too; NaN if not found.
    - `state`: the section state $(y, 0, \psi, \dot\psi)$ of the cycle at the fold;
        `period`: its period [s]; `map_multipliers`: its return-map multipliers (one
        is 1); `stick_time`: its total stick time per period [s]. These carry no
        derivatives.
    - `crossing_sliding_speed`, `crossing_sliding_state`: where the stick segments of
        the hunting cycle appeared on the way down (NaN if none did).
    - `approach_speed`, `approach_point`: a stable cycle of the branch just above the
        fold (section coordinates), a warm start for nearby parameters (`start=`).

    **Example:**

    ```python
    cs = jw.critical_speed(jw.WheelsetParams())
    cs.speed - cs.hopf_speed  # the cycle branch folds 0.066 m/s above V_H
    cs2 = jw.critical_speed(jw.WheelsetParams(conicity=0.16), start=cs)  # warm start
    ```
    """

    speed: Float[Array, ""]
    hopf_speed: Float[Array, ""]
    state: Float[Array, " 4"]
    period: Float[Array, ""]
    map_multipliers: Complex[Array, " 3"]
    stick_time: Float[Array, ""]
    crossing_sliding_speed: Float[Array, ""]
    crossing_sliding_state: Float[Array, " 4"]
    approach_speed: Float[Array, ""]
    approach_point: Float[Array, " 3"]


class _Fold:
    """The fold found by continuation, on the host."""

    def __init__(self, orbit: PeriodicOrbit, cs, approach):
        self.orbit = orbit
        self.speed = float(orbit.params.speed)
        self.cs = cs
        self.approach = approach


def _find_fold(params, start_speed, start, x0, transient, lower, algorithm):
    sh = algorithm.shooting
    orbit = None
    if start is not None:
        v0 = float(start.approach_speed)
        guess = np.asarray(start.approach_point)
        orbit = periodic_orbit(
            params.replace(speed=v0), guess, shooting=sh, throw=False
        )
        if orbit.result != ShootingResult.successful:
            orbit = None  # the parameters moved too far: start from scratch
    if orbit is None:
        v0 = float(start_speed)
        p0 = params.replace(speed=v0)
        orbit = periodic_orbit(p0, x0, transient=transient, shooting=sh)
    branch = continue_cycles(
        orbit,
        algorithm=algorithm,
        parameter_bounds=(lower, v0),
        direction=-1,
        max_points=1000,
        stop_at=(CycleBifurcation.FOLD,),
    )
    folds = [s for s in branch.special if s.kind == CycleBifurcation.FOLD]
    if not folds:
        raise RuntimeError(
            f"No fold of the cycle branch was found between {lower} and {v0} m/s "
            f"({branch.stop._enumeration[branch.stop]}). Start from a hunting cycle "
            "at another speed, or lower the bound."
        )
    fold = folds[0]
    cs = [
        s
        for s in branch.special
        if s.kind == CycleBifurcation.CROSSING_SLIDING and s.index <= fold.index
    ]
    # a stable point of the branch well above the fold, for warm starts
    speeds = np.asarray(branch.parameter[: fold.index + 1])
    target = fold.parameter + max(0.05, 0.5 * (speeds[0] - float(fold.parameter)))
    target = min(target, float(fold.parameter) + 0.5)
    i = int(np.argmin(np.abs(speeds - target)))
    approach = (float(speeds[i]), np.asarray(branch.points[i, 0]))
    return _Fold(fold.orbit, cs[-1] if cs else None, approach)


def _fold_gradient(fold: _Fold, sh: Shooting) -> dict[str, float]:
    r"""$\partial V^*/\partial p$ for every field (zero for the speed)."""
    orbit = fold.orbit
    params = orbit.params
    z = np.asarray(orbit.points[0])
    a = np.asarray(orbit.map_jacobian) - np.eye(3)
    u, _, _ = np.linalg.svd(a)
    w = u[:, -1]
    d_speed = _lens_direction(params, _speed)
    f_v = float(w @ _evaluate(z, params, d_speed, orbit.k, sh).d_mu)
    grads = {}
    for name in field_names():
        if name == "speed":
            grads[name] = 0.0
            continue
        direction = _lens_direction(params, lambda p, n=name: getattr(p, n))
        f_p = float(w @ _evaluate(z, params, direction, orbit.k, sh).d_mu)
        grads[name] = -f_p / f_v
    return grads


def _outputs(fold: _Fold, params):
    orbit = fold.orbit
    nan4 = np.full(4, np.nan)
    if fold.cs is None:
        cs_speed, cs_state = np.nan, nan4
    else:
        cs_speed = float(fold.cs.parameter)
        cs_state = np.asarray(fold.cs.orbit.states[0])
    return (
        jnp.asarray(fold.speed),
        jnp.asarray(orbit.states[0]),
        jnp.asarray(orbit.period),
        jnp.asarray(orbit.map_multipliers),
        jnp.asarray(orbit.stick_time),
        jnp.asarray(cs_speed),
        jnp.asarray(cs_state),
        jnp.asarray(fold.approach[0]),
        jnp.asarray(fold.approach[1]),
    )


def _eager(fn):
    # Under `jax.grad` the rule of a custom_jvp runs inside a partial-evaluation trace,
    # where even `jnp.asarray` of a constant is staged, so the host-driven
    # continuation (which reads its values back) cannot run there. JAX's trace state
    # is thread-local: a worker thread evaluates eagerly, on the concrete primals.
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        return pool.submit(fn).result()


def critical_speed(
    params: WheelsetParams = WheelsetParams(),
    *,
    start_speed: float = 50.0,
    x0: Float[ArrayLike, " 4"] = (0.01, 0.0, 0.0, 0.0),
    transient: float = 20.0,
    lower: float = 1.0,
    start: CriticalSpeed | None = None,
    continuation: CycleContinuation = CycleContinuation(),
    hopf: bool = True,
) -> CriticalSpeed:
    r"""The nonlinear critical speed: the fold of the hunting-cycle branch.

    The hunting cycle is reached by simulation at `start_speed` from `x0` after
    `transient` seconds, polished by shooting ([`jaxwheel.periodic_orbit`][]) and
    continued down in speed ([`jaxwheel.continue_cycles`][]) until its branch turns;
    the fold is located where the speed component of the branch tangent vanishes.
    With `start` (a previous result for nearby parameters) the continuation starts
    from its stable cycle just above the fold instead.

    Differentiable with respect to every parameter but the speed, by the implicit
    function theorem at the fold, $\partial V^*/\partial p = -w^TF_p/w^TF_V$ (module
    docstring): `jax.grad(lambda fs: critical_speed(p.replace(static_friction=fs))
    .speed)(1200.0)`. Not `jit`-able (the continuation is driven from Python); each
    derivative evaluation costs one integration of a period per parameter.

    **Arguments:**

    - `params`: the wheelset parameters (`params.speed` is ignored).
    - `start_speed`, `x0`, `transient`: where the hunting cycle is first found.
    - `lower`: the continuation gives up below this speed.
    - `start`: a [`jaxwheel.CriticalSpeed`][] to warm-start from (if its cycle is
        not found for these parameters, the cold start above is used).
    - `continuation`: the continuation method and its shooting options.
    - `hopf`: also locate the nonsmooth Hopf speed $B(V) = 0$.

    **Returns:** a [`jaxwheel.CriticalSpeed`][].

    **Example:**

    ```python
    cs = jw.critical_speed(jw.WheelsetParams())
    cs.speed, cs.hopf_speed  # 44.445 m/s, 44.3788 m/s
    ```
    """
    options = (start_speed, start, np.asarray(x0, dtype=float), transient, lower)
    sh = continuation.shooting

    def compute(p):
        try:
            p = jtu.tree_map(lambda leaf: jnp.asarray(np.asarray(leaf)), p)
        except (
            jax.errors.TracerArrayConversionError,
            jax.errors.ConcretizationTypeError,
        ):
            raise TypeError(
                "critical_speed cannot run under jax.jit or jax.vmap (the "
                "continuation is driven from Python); jax.grad and jax.jvp work."
            ) from None
        p = _as_float_leaves(check_params(p))
        fold = _find_fold(
            p,
            options[0],
            options[1],
            options[2],
            options[3],
            options[4],
            continuation,
        )
        return fold, _outputs(fold, p)

    def with_gradient(p):
        fold, out = compute(p)
        return out, _fold_gradient(fold, sh)

    @jax.custom_jvp
    def fold_outputs(p):
        return _eager(lambda: compute(p)[1])

    @fold_outputs.defjvp
    def fold_jvp(primals, tangents):
        (p,), (dp,) = primals, tangents
        out, grad = _eager(lambda: with_gradient(p))
        dv = sum(jnp.asarray(g) * getattr(dp, name) for name, g in grad.items())
        zeros = tuple(jnp.zeros_like(o) for o in out[1:])
        return out, (jnp.asarray(dv, dtype=out[0].dtype),) + zeros

    out = fold_outputs(params)
    if hopf:
        hopf_result = boundary_hopf(params, search=_HOPF_SEARCH, throw=False)
        hopf_speed = hopf_result.parameter
    else:
        hopf_speed = jnp.asarray(np.nan)
    return CriticalSpeed(
        speed=out[0],
        hopf_speed=hopf_speed,
        state=out[1],
        period=out[2],
        map_multipliers=out[3],
        stick_time=out[4],
        crossing_sliding_speed=out[5],
        crossing_sliding_state=out[6],
        approach_speed=out[7],
        approach_point=out[8],
    )
