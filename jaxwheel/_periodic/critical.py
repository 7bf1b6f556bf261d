r"""The nonlinear critical speed: the lowest speed at which the hunting cycle exists.

Below the linear (Hopf) speed the stationary state of a wheelset is stable, but a
large enough disturbance may still start the hunting motion: the cycle born at the
subcritical Hopf point folds back to lower speeds before it becomes the stable
hunting cycle. The speed of that fold of cycles is the nonlinear critical speed, the
one that matters for running safety (True, *Multiple attractors and critical
parameters and how to find them numerically: the right, the wrong and the gambling
way*, Vehicle System Dynamics 51, 2013).

**The defining system.** Along the branch of cycles $F(z, \mu) = P(z; \mu) - z = 0$
($z = (y, \psi, \dot\psi)$ on the section, $\mu$ the speed), parametrised by the
cycle's amplitude $a = y$ at the section, $\mu(a)$ is smooth through the fold, where
the branch turns:

$$F(a, \psi, \dot\psi, \mu) = 0, \qquad g(a) = \frac{\mathrm{d}\mu}{\mathrm{d}a}
  = 0,\qquad
  \begin{bmatrix} F_\psi & F_{\dot\psi} & F_\mu\end{bmatrix}
  \begin{bmatrix} \psi' \\ \dot\psi' \\ \mu'\end{bmatrix} = -F_a .$$

$g = 0$ is the fold condition: it says that $F_z = D_zP - I$ is singular with its
null vector $(1, \psi', \dot\psi')$ (a bordered form of the null-vector system,
bordered by $e_y$), and it needs first derivatives of the map only. The system is
solved in JAX by the damped Newton of `jaxwheel._periodic.shooting` at fixed $a$ inside
a safeguarded secant (Illinois) iteration on $g(a)$, started from a robust predictor:
the hunting cycle found by simulation at a speed above the Hopf speed and continued
in $a$ (geometric steps, each corrected by the same Newton, predicted along the
tangent) until $g$ changes sign. The crossing-sliding point on the way (the signed
arrival margin $\min(sR - F_s)/F_s$ through zero: stick segments appear) is located
the same way; there the cycle grazes the stick bound and the map has a kink, so a
correction may not settle inside a bracket already narrow, which is then taken as the
point (to $\sqrt{\texttt{locate\_rtol}}$ in $a$), and the search goes on past it.
Where the branch reaches a small amplitude without turning, there is no fold (a
supercritical Hopf point): the result says so with a code and NaN (unless a hunting
amplitude is set, below).

**A hunting amplitude.** The first fold met is the lowest speed of the branch only
where the branch turns once. A branch may fold twice (an S), or go on below its first
fold as small stick-slip cycles (a vehicle's damper at high friction: stable cycles
of about a millimetre far below the fold of the large ones). With
`FoldSearch.hunting_amplitude` $a_h > 0$ the search goes on through every fold down
to the cycle of amplitude $a_h$, and

$$V^*(a_h) = \min\{\mu : (a, \mu) \text{ on the branch},\ a \ge a_h\},$$

the lowest of the folds met above $a_h$ (the local minima of $\mu(a)$) and of the
cycle at $a = a_h$ itself. The search goes down in $a$ in the sense in which $\mu$
falls at the start, so the start is never the minimum. Cycles smaller than $a_h$ do
not count: which amplitude is harmless is the user's judgement (a fraction of the
flange clearance, a ride limit), not the model's.

**Derivatives.** At the fold $\mu^*(p) = \mu(a^*(p); p)$ with
$\partial\mu/\partial a = 0$, so (envelope theorem)

$$\frac{\mathrm{d}\mu^*}{\mathrm{d}p} = \frac{\partial\mu}{\partial p}\Big|_a
  = -\left(\begin{bmatrix} F_\psi & F_{\dot\psi} & F_\mu\end{bmatrix}^{-1} F_p
  \right)_3,$$

which equals $-w^TF_p/w^TF_\mu$ with $w$ the left null vector of $F_z$. At the
cycle of the hunting amplitude $a = a_h$ is fixed, so the same expression is the
derivative exactly (no envelope argument needed); at a minimum over several folds
it is the derivative of the lowest one (away from ties). It is
attached with `jax.custom_jvp` (linear in the parameter tangent), so `jax.jit`,
`jax.vmap`, `jax.grad` and `jax.jacfwd` of `critical_speed(p).speed` all work.

**Other systems.** For any [`jaxwheel.AbstractFilippovSystem`][] of $n$ states
(a [`jaxwheel.systems.Vehicle`][]) $z$ is its $n - 1$ section coordinates, $a$ the
first of them and $\mu$ the value of its lens `where` (the Vehicle's speed:
`lambda s: s.params.speed`); the system is the same. Two things the wheelset never
meets are handled: idle coordinates (a held body's $y_c$, which the map leaves
unchanged: a row of zeros of $F_z$) are held at their start values (`hold`), and
where the branch is steep in $a$ (the section value of $y$ turns before the fold:
the Vehicle's does at 67 m/s) the continuation steps in $\mu$ instead
(`FoldSearch.steep`).
"""

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import ArrayLike, Float

from .._continuation.lens import lens_fields, study_lens, Where
from .._engine.poincare import _run_section
from .._engine.sections import SystemSection
from .._engine.simulate import as_results
from .._engine.solution import RESULTS
from .._engine.system import AbstractFilippovSystem, state_size
from .._misc.autodiff import leaf_basis, tangent_vector, value_and_columns
from .._misc.compile import analysis_jit
from .._misc.traced import as_float_leaves, traced_numbers
from .._stationary.hopf import boundary_hopf
from .._wheelset.params import check_params, WheelsetParams
from .critical_result import (
    CriticalSpeed,
    FoldSearch,
)
from .fold_search import (
    _Carry,
    _search,
)
from .shooting import (
    at,
    hold_rows,
    measure,
    Shooting,
    to_section_coordinates,
    to_section_state,
)


_HOPF_SEARCH = (1.0, 1000.0)  # m/s, where B(V) = 0 is searched
_START_FACTOR = 1.125  # default start: 1.125 V_H (50 m/s at the default parameters)


def _float_outputs(c: _Carry, params):
    fold = c.fold
    ok = c.result == RESULTS.successful._value
    nan = jnp.asarray(jnp.nan, fold.u.dtype)
    u = jnp.where(ok, fold.u, nan)
    ev = fold.eval
    # the recorded fold's (or floor cycle's) approach point, else the last point
    recorded = ok & jnp.isfinite(c.best_approach[0])
    approach = jnp.where(recorded, c.best_approach, c.approach)
    m = u.shape[0] - 1  # section coordinates
    multipliers = jnp.linalg.eigvals(ev.jacobian[:, :m] + jnp.eye(m, dtype=u.dtype))
    multipliers = multipliers[jnp.argsort(-jnp.abs(multipliers))]
    return dict(
        speed=u[-1],
        state=to_section_state(params, u[:-1]),
        amplitude=jnp.where(ok, ev.amplitude, nan),
        period=jnp.where(ok, ev.period, nan),
        multipliers=jnp.where(ok, multipliers, nan),
        stick_time=jnp.where(ok, ev.stick_time, nan),
        crossing_sliding_speed=c.crossing[0],
        crossing_sliding_state=to_section_state(params, c.crossing[1:]),
        approach_speed=approach[-1],
        approach_point=approach[:-1],
        at_hunting_amplitude=c.at_floor & ok,
        num_points=c.points,
        evaluations=c.evaluations,
        result=c.result,
        fold_u=fold.u,
        fold_jacobian=fold.eval.jacobian,
    )


def _speed_tangent(out, params, dparams, where, k, sh: Shooting, hold=()):
    r"""$\mathrm{d}\mu^*$ along `dparams` (module docstring), zero in the continued
    parameter itself."""
    u = out["fold_u"]
    p = at(params, where, u[-1])
    if where is not None:
        dparams = eqx.tree_at(where, dparams, jnp.zeros_like(where(dparams)))

    def residual(q):
        return measure(u[:-1], q, k, sh)[0][0]

    ok = out["result"] == RESULTS.successful._value
    _, cols = value_and_columns(residual, p, leaf_basis(p))
    v = tangent_vector(dparams).astype(u.dtype)
    matrix, rhs = hold_rows(
        out["fold_jacobian"][:, 1:], -(jnp.where(ok, cols, 0.0) @ v), hold, shift=1
    )
    # a failed search's matrix may be singular or NaN: its lane solves I x = 0, so
    # that reverse mode's zero cotangent there meets no 0/0 (a min over searches,
    # `NonlinearCriticalSpeed.cold_starts`, has losing lanes that fail)
    matrix = jnp.where(ok, matrix, jnp.eye(matrix.shape[-1], dtype=matrix.dtype))
    x = jnp.linalg.solve(matrix, rhs)
    return jnp.where(ok, x[-1], 0.0)


def _fold(params, where, u_start, warm, k, alg: FoldSearch, hold=(), floor_mode=False):
    """The search with the implicit derivative of the speed (module docstring);
    `u_start` and `warm` are not differentiated."""

    # the options' arrays (traced tolerances) enter as an argument, not closed over:
    # a custom_jvp rule must not capture the tracers of an enclosing jit
    options, static = eqx.partition(alg, eqx.is_array)

    @jax.custom_jvp
    def fold(p, u_start, warm, options):
        alg = eqx.combine(options, static)
        c = _search(p, where, u_start, warm, k, alg, hold, floor_mode)
        return _float_outputs(c, p)

    @fold.defjvp
    def _jvp(primals, tangents):
        p, u_start, warm, options = primals
        dp = tangents[0]
        out = fold(p, u_start, warm, options)
        alg = eqx.combine(options, static)
        d_speed = _speed_tangent(out, p, dp, where, k, alg.shooting, hold)
        zeros = {
            key: (
                jnp.zeros_like(v)
                if jnp.issubdtype(v.dtype, jnp.inexact)
                else np.zeros(v.shape, jax.dtypes.float0)
            )
            for key, v in out.items()
        }
        zeros["speed"] = d_speed.astype(out["speed"].dtype)
        return out, zeros

    return fold(params, u_start, jnp.asarray(warm), options)


@analysis_jit
def _critical_speed(
    params, where, start_speed, guess, transient, start, alg, hopf, hold=(), floor=False
):
    wheelset = isinstance(params, WheelsetParams)
    nan = jnp.asarray(jnp.nan)
    hopf_speed = nan
    if wheelset:
        hopf_speed = boundary_hopf(
            params, where, search=_HOPF_SEARCH, throw=False
        ).parameter
    if start_speed is None:
        start_speed = _START_FACTOR * jax.lax.stop_gradient(hopf_speed)
    frozen = jax.lax.stop_gradient(params)
    if start is not None:
        u_start = jnp.concatenate([start.approach_point, start.approach_speed[None]])
        warm = True
    else:
        warm = False
        if guess.shape == (state_size(params),):
            _, lanes = _run_section(
                at(frozen, where, start_speed),
                guess,
                transient=transient,
                n_points=1,
                t_max=transient + 50.0,
                rtol=1e-8,
                atol=1e-8,
                solver=alg.shooting.solver,
                section=SystemSection(),
                max_steps=alg.shooting.max_steps,
                max_events=alg.shooting.max_steps,  # a limit only (no record)
                throw=False,
                t0=0.0,
                check=False,  # critical_speed checked them
            )
            guess = to_section_coordinates(params, lanes.section_points[0, 0])
        u_start = jnp.concatenate([guess, jnp.asarray(start_speed)[None]])
    u_start = jax.lax.stop_gradient(u_start)
    # a start that never reached the section: Newton fails there, with a code
    u_start = jnp.where(jnp.all(jnp.isfinite(u_start)), u_start, 0.0)
    out = _fold(params, where, u_start, warm, 1, alg, hold, floor)
    result = out["result"]
    if start_speed is not None and wheelset and start is None:
        failed = ~jnp.isfinite(jnp.asarray(start_speed))
        result = jnp.where(failed, RESULTS.hopf_failed._value, result)
    code = as_results(result)
    return CriticalSpeed(
        speed=out["speed"],
        at_hunting_amplitude=out["at_hunting_amplitude"],
        hopf_speed=jnp.where(hopf, hopf_speed, nan),
        state=out["state"],
        amplitude=out["amplitude"],
        period=out["period"],
        map_multipliers=out["multipliers"],
        stick_time=out["stick_time"],
        crossing_sliding_speed=out["crossing_sliding_speed"],
        crossing_sliding_state=out["crossing_sliding_state"],
        approach_speed=out["approach_speed"],
        approach_point=out["approach_point"],
        num_points=out["num_points"],
        evaluations=out["evaluations"],
        result=code,
    )


def critical_speed(
    params: WheelsetParams | AbstractFilippovSystem = WheelsetParams(),
    *,
    where: Where = "speed",
    start_speed: float | None = None,
    guess: Float[ArrayLike, " m"] | Float[ArrayLike, " n"] | None = None,
    transient: float = 20.0,
    start: CriticalSpeed | None = None,
    search: FoldSearch = FoldSearch(),
    hopf: bool = True,
    hold: Sequence[int] = (),
) -> CriticalSpeed:
    r"""The nonlinear critical speed: the fold of the hunting-cycle branch.

    The hunting cycle at `start_speed` is shot for from `guess` (section
    coordinates, or a state simulated for `transient` seconds, as in
    [`jaxwheel.periodic_orbit`][]), polished by Newton's method and
    continued down in amplitude until the branch turns; the fold is then located by
    its defining system (module docstring). With `start` (a result for nearby
    parameters) the search starts from its cycle just above its result, at that
    amplitude, instead.

    Everything runs in JAX: `jax.jit`, `jax.vmap` over stacked parameters (a lane
    without a fold reports it in `result` and NaN, it does not raise), and
    `jax.grad`/`jax.jacfwd` of `speed` in every parameter but the continued one, by
    the implicit function theorem at the fold,
    $\partial V^*/\partial p = -w^TF_p/w^TF_V$.

    **Arguments:**

    - `params`: the wheelset parameters (`where(params)` is ignored), or any
        [`jaxwheel.AbstractFilippovSystem`][] of $n$ states on its own section
        (e.g. a [`jaxwheel.systems.Vehicle`][]; then give `start_speed`, the start
        value of its parameter `where`). The fold is searched in the first
        section coordinate (the wheelset's $y$), the amplitude is the largest
        $x_1$ at the section.
    - `where`: the continued parameter, a lens or a field name (the speed). On a
        system that holds the wheelset's parameters as `params` (the `Vehicle`)
        the name `"speed"` is `lambda s: s.params.speed`.
    - `start_speed`: where the cycle is first found (default for the wheelset:
        1.125 times the Hopf speed, 50 m/s at the default parameters).
    - `guess`, `transient`: where shooting starts at `start_speed`: the $n - 1$
        section coordinates (the wheelset's $(y, \psi, \dot\psi)$) near the
        cycle, or a state of $n$ from which the motion is simulated for
        `transient` seconds (default: $x_1 = 0.01$, the other states 0).
    - `start`: a [`jaxwheel.CriticalSpeed`][] to warm-start from.
    - `search`: the search's options and the shooting options
        ([`jaxwheel.FoldSearch`][]).
    - `hopf`: also locate the nonsmooth Hopf speed $B(V) = 0$.
    - `hold`: indices of section coordinates held at their start values: idle
        states, which the map leaves unchanged whatever the start (each an exact
        multiplier 1, so that the fold's defining system is singular without it),
        e.g. `(3, 4)`, the body's $(y_c, \dot y_c)$ of a `Vehicle` with
        `body_fixed=True`. Not the first coordinate (the amplitude).

    The fold met first is returned unless `search.hunting_amplitude` is set: then
    $V^*$ is the lowest parameter of the branch's cycles of at least that amplitude
    (module docstring; `CriticalSpeed.at_hunting_amplitude` tells whether it is a
    fold or the cycle of that amplitude).

    **Returns:** a [`jaxwheel.CriticalSpeed`][]; check `result`.

    **Example:**

    ```python
    cs = jw.critical_speed(jw.WheelsetParams())
    cs.speed, cs.hopf_speed  # 44.445 m/s, 44.3788 m/s
    stacked = jw.stack_params([jw.WheelsetParams(conicity=c) for c in (0.12, 0.2)])
    jax.vmap(lambda p: jw.critical_speed(p).speed)(stacked)
    car = jw.systems.Vehicle(jw.WheelsetParams())  # the wheelset under a car body
    jw.critical_speed(car, start_speed=75.0, hopf=False).speed  # 64.936 m/s
    ```
    """
    if isinstance(params, WheelsetParams):
        params = check_params(as_float_leaves(params))
    elif isinstance(params, AbstractFilippovSystem):
        params = as_float_leaves(params)
        if start_speed is None and start is None:
            raise ValueError(
                "critical_speed of a general system needs start_speed (the start "
                "value of its parameter `where`)."
            )

    else:
        raise TypeError(
            "params must be a WheelsetParams or an AbstractFilippovSystem, got "
            f"{type(params).__name__}."
        )
    where = study_lens(where, params)
    on_speed = isinstance(params, WheelsetParams) and (
        lens_fields(params, where) == ("speed",)
    )
    if not on_speed and start_speed is None and start is None:
        raise ValueError(
            "critical_speed in a parameter other than the speed needs start_speed."
        )
    if not np.isfinite(transient) or transient < 0:
        raise ValueError(f"transient must be finite and >= 0, got {transient}.")
    if start_speed is not None:
        start_speed = jnp.asarray(start_speed, dtype=float)
    n = state_size(params)
    hold = tuple(sorted({int(i) for i in hold}))
    if any(not 1 <= i < n - 1 for i in hold):
        raise ValueError(
            f"hold must index section coordinates 1 to {n - 2} (0 is the amplitude), "
            f"got {hold}."
        )
    if guess is None:
        guess = 0.01 * np.eye(n)[0]
    guess = jnp.asarray(guess, dtype=float)
    if guess.shape not in ((n - 1,), (n,)):
        raise ValueError(
            f"guess must be {n - 1} section coordinates or a state of {n}, got "
            f"shape {guess.shape}."
        )
    return _critical_speed(
        params,
        where,
        start_speed,
        guess,
        jnp.asarray(transient, dtype=float),
        start,
        traced_numbers(search),
        jnp.asarray(bool(hopf)),
        hold,
        # the loop that goes on past the folds is its own (larger) kernel
        bool(float(search.hunting_amplitude) > 0),
    )
