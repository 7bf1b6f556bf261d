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
the same way. Where the branch reaches a small amplitude without turning, there is no
fold (a supercritical Hopf point): the result says so with a code and NaN.

**Derivatives.** At the fold $\mu^*(p) = \mu(a^*(p); p)$ with
$\partial\mu/\partial a = 0$, so (envelope theorem)

$$\frac{\mathrm{d}\mu^*}{\mathrm{d}p} = \frac{\partial\mu}{\partial p}\Big|_a
  = -\left(\begin{bmatrix} F_\psi & F_{\dot\psi} & F_\mu\end{bmatrix}^{-1} F_p
  \right)_3,$$

which equals $-w^TF_p/w^TF_\mu$ with $w$ the left null vector of $F_z$. It is
attached with `jax.custom_jvp` (linear in the parameter tangent), so `jax.jit`,
`jax.vmap`, `jax.grad` and `jax.jacfwd` of `critical_speed(p).speed` all work.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jaxtyping import Array, ArrayLike, Complex, Float, Int

from .._continuation.lens import as_lens, lens_fields, Where
from .._engine.poincare import _run_section, section_state
from .._engine.system import AbstractFilippovSystem
from .._misc.autodiff import leaf_basis, tangent_vector, value_and_columns
from .._misc.repr import pretty_repr
from .._misc.traced import as_float_leaves, traced_numbers
from .._stationary.hopf import boundary_hopf
from .._wheelset.params import check_params, WheelsetParams
from .shooting import _Z, at, measure, newton, NewtonSolution, Shooting


_HOPF_SEARCH = (1.0, 1000.0)  # m/s, where B(V) = 0 is searched
_CORRECTOR_STEPS = 8  # Newton steps of a correction along the branch
_START_FACTOR = 1.125  # default start: 1.125 V_H (50 m/s at the default parameters)


class CriticalSpeedResult(eqx.Enumeration):
    """Outcome of [`jaxwheel.critical_speed`][] (the `result` field)."""

    successful = ""
    no_fold = (
        "The cycle branch reached `FoldSearch.min_amplitude` times its start amplitude "
        "without turning: no fold of cycles (a supercritical Hopf point, or a fold at "
        "a smaller amplitude)."
    )
    start_failed = (
        "No cycle was found at the start (the motion decays to the stuck state, or "
        "Newton did not converge): start at another speed or from another state."
    )
    continuation_failed = (
        "The continuation in amplitude failed: Newton did not converge even with the "
        "smallest step (the branch may end, e.g. in a grazing, or turn in amplitude)."
    )
    max_points = "The continuation reached `FoldSearch.max_points` points."
    hopf_failed = (
        "The Hopf speed was not found, and the default start speed is a multiple of it."
    )


@pretty_repr
class FoldSearch(eqx.Module):
    r"""How [`jaxwheel.critical_speed`][] finds the fold (module docstring).

    **Arguments:**

    - `ratio`: the first amplitude step, $a_{j+1} = a_j\cdot$`ratio` (in (0, 1)).
    - `min_ratio`, `max_ratio`: the step adapts in between (halved in $\log a$ after
        a failed correction, grown by 1.5 after one of at most 3 Newton steps).
    - `min_amplitude`: the search stops (no fold) below this fraction of the start
        amplitude.
    - `max_points`: continuation points at most.
    - `locate_rtol`: the fold's amplitude is located to this relative tolerance
        (the speed, quadratic in it there, to about its square).
    - `max_locate_steps`: iterations of each location (fold, crossing-sliding).
    - `shooting`: the integrator and Newton options ([`jaxwheel.Shooting`][]).
    """

    ratio: float = 0.7
    min_ratio: float = 0.999
    max_ratio: float = 0.5
    min_amplitude: float = 1e-3
    max_points: int = 400
    locate_rtol: float = 1e-9
    max_locate_steps: int = 60
    shooting: Shooting = Shooting()

    def __check_init__(self):
        if not (0 < self.max_ratio <= self.ratio <= self.min_ratio < 1):
            raise ValueError(
                "FoldSearch needs 0 < max_ratio <= ratio <= min_ratio < 1, got "
                f"{self.max_ratio}, {self.ratio}, {self.min_ratio}."
            )
        if not (0 < self.min_amplitude < 1):
            raise ValueError(
                "FoldSearch.min_amplitude must lie in (0, 1), got "
                f"{self.min_amplitude}."
            )
        if not (0 < self.locate_rtol < 1e-2):
            raise ValueError(
                f"FoldSearch.locate_rtol must lie in (0, 1e-2), got {self.locate_rtol}."
            )
        if int(self.max_points) < 2 or int(self.max_locate_steps) < 1:
            raise ValueError("FoldSearch needs max_points >= 2, max_locate_steps >= 1.")


@pretty_repr
class CriticalSpeed(eqx.Module):
    r"""Result of [`jaxwheel.critical_speed`][] (leading `*batch` axes under `vmap`).

    **Fields:**

    - `speed`: the nonlinear critical speed $V^*$ [m/s] (the value of the continued
        parameter at the fold); differentiable in the parameters (module docstring).
        NaN where `result` is not successful.
    - `hopf_speed`: the nonsmooth Hopf speed $B(V) = 0$ of the boundary equilibria
        ([`jaxwheel.boundary_hopf`][]), differentiable too; NaN if not found or not
        asked for.
    - `state`: the section state $(y, 0, \psi, \dot\psi)$ of the cycle at the fold;
        `amplitude`: its $y$ there [m]; `period`: its period [s];
        `map_multipliers`: its return-map multipliers (one is 1); `stick_time`: its
        total stick time per period [s]. These carry no derivatives.
    - `crossing_sliding_speed`, `crossing_sliding_state`: where the stick segments of
        the hunting cycle appeared on the way down (NaN if none did).
    - `approach_speed`, `approach_point`: a cycle of the branch just above the fold
        (section coordinates), a warm start for nearby parameters (`start=`).
    - `num_points`: continuation points; `evaluations`: integrations of a period.
    - `result`: a [`jaxwheel.CriticalSpeedResult`][].

    **Example:**

    ```python
    cs = jw.critical_speed(jw.WheelsetParams())
    cs.speed - cs.hopf_speed  # the cycle branch folds 0.066 m/s above V_H
    cs2 = jw.critical_speed(jw.WheelsetParams(conicity=0.16), start=cs)  # warm start
    ```
    """

    speed: Float[Array, "*batch"]
    hopf_speed: Float[Array, "*batch"]
    state: Float[Array, "*batch 4"]
    amplitude: Float[Array, "*batch"]
    period: Float[Array, "*batch"]
    map_multipliers: Complex[Array, "*batch 3"]
    stick_time: Float[Array, "*batch"]
    crossing_sliding_speed: Float[Array, "*batch"]
    crossing_sliding_state: Float[Array, "*batch 4"]
    approach_speed: Float[Array, "*batch"]
    approach_point: Float[Array, "*batch 3"]
    num_points: Int[Array, "*batch"]
    evaluations: Int[Array, "*batch"]
    result: CriticalSpeedResult


# phases of the search loop
_START, _CONTINUE, _FOLD, _CROSSING, _DONE = 0, 1, 2, 3, 4


def _i32(v):
    return jnp.asarray(v, jnp.int32)


class _Branch(eqx.Module):
    # A converged point of the branch: u = (a, psi, psidot, mu), its tangent
    # du/da, g = dmu/da and the signed arrival margin.
    u: Array
    tangent: Array
    g: Array
    margin: Array


class _Carry(eqx.Module):
    phase: Array
    last: _Branch  # the last accepted continuation point
    lo: _Branch  # bracket ends of a location (lo: the new side)
    hi: _Branch
    stuck: Array  # Illinois: the same end kept twice in a row (-1 lo, +1 hi, 0)
    log_step: Array  # continuation step in log a
    direction: Array  # +1: amplitude decreasing
    target: Array  # amplitude of the next correction
    predictor: Array
    start_amplitude: Array
    fold: NewtonSolution
    crossing: Array  # (mu, y, psi, psidot) of the crossing-sliding point, NaN if none
    crossing_done: Array
    approach: Array  # (a, psi, psidot, mu)
    points: Array
    locate_steps: Array
    evaluations: Array
    result: Array


def _tangent(sol: NewtonSolution):
    """du/da and dmu/da at a point of the branch (NaN where F_(psi, psidot, mu) is
    singular)."""
    jac = sol.eval.jacobian
    x = jnp.linalg.solve(jac[:, 1:], -jac[:, 0])
    t = jnp.concatenate([jnp.ones((1,), x.dtype), x])
    return t, x[2]


def _search(params, where, u_start, warm, k, alg: FoldSearch):
    """The search loop (module docstring): one Newton solve per iteration."""
    sh = alg.shooting
    dtype = u_start.dtype
    e_a = jnp.zeros((4,), dtype).at[0].set(1.0)
    e_mu = jnp.zeros((4,), dtype).at[3].set(1.0)
    nan4 = jnp.full((4,), jnp.nan, dtype)
    empty = _Branch(u=nan4, tangent=nan4, g=jnp.asarray(jnp.nan, dtype), margin=nan4[0])
    codes = CriticalSpeedResult
    sol_shape = jax.eval_shape(lambda: newton(u_start, e_mu, 0.0, params, where, k, sh))
    sol0 = jtu.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), sol_shape)
    h_min = -jnp.log(jnp.asarray(alg.min_ratio, dtype))
    h_max = -jnp.log(jnp.asarray(alg.max_ratio, dtype))
    h_first = -jnp.log(jnp.asarray(alg.ratio, dtype))

    def cond(c: _Carry):
        return c.phase != _DONE

    def step(b: _Branch, h, direction):
        # the next amplitude: a step h in log a, and at most a 5 % change of the
        # speed along the tangent (near a fast cycle the branch is steep in V(a))
        a = b.u[0]
        da = jnp.where(direction > 0, a * (1 - jnp.exp(-h)), a * (jnp.exp(h) - 1))
        scale = jnp.maximum(jnp.abs(b.u[3]), 1.0)  # a parameter near 0: absolute
        cap = 0.05 * scale / jnp.maximum(jnp.abs(b.g), 1e-300)
        cap = cap * jnp.minimum(1.0, h / h_first)  # a failed step shortens both
        return a - direction * jnp.minimum(da, cap)

    def predict(b: _Branch, a):
        return b.u + b.tangent * (a - b.u[0])

    def finish(c: _Carry, code) -> _Carry:
        return eqx.tree_at(
            lambda c: (c.phase, c.result), c, (_i32(_DONE), _i32(code._value))
        )

    def secant(a_lo, a_hi, f_lo, f_hi, ok=True):
        # the secant's zero, or the midpoint where it leaves the bracket
        a = a_hi - f_hi * (a_hi - a_lo) / (f_hi - f_lo)
        inside = ok & jnp.isfinite(a) & ((a - a_lo) * (a - a_hi) < 0)
        return jnp.where(inside, a, 0.5 * (a_lo + a_hi))

    def bracket_secant(lo: _Branch, hi: _Branch, value: Callable):
        return secant(lo.u[0], hi.u[0], value(lo), value(hi))

    def body(c: _Carry) -> _Carry:
        starting = c.phase == _START
        con = jnp.where(starting & ~warm, e_mu, e_a)
        d = jnp.where(starting & ~warm, u_start[3], c.target)
        u0 = jnp.where(starting, u_start, c.predictor)
        u0 = jnp.where(starting, u0, u0.at[0].set(c.target))
        # a correction along the branch that needs more than a few Newton steps
        # means too long a step: fail fast and shorten it
        limit = jnp.where(starting, sh.max_iterations, _CORRECTOR_STEPS)
        sol = newton(u0, con, d, params, where, k, sh, c.phase != _DONE, limit)
        ok = sol.result == 0
        t, g = _tangent(sol)
        ok = ok & jnp.isfinite(g)
        here = _Branch(u=sol.u, tangent=t, g=g, margin=sol.eval.margin)
        c = eqx.tree_at(lambda c: c.evaluations, c, c.evaluations + sol.evaluations)

        def on_start(c):
            direction = jnp.where(g > 0, 1.0, -1.0).astype(dtype)
            target = step(here, c.log_step, direction)
            c = eqx.tree_at(
                lambda c: (
                    c.phase,
                    c.last,
                    c.direction,
                    c.target,
                    c.predictor,
                    c.start_amplitude,
                    c.approach,
                    c.points,
                ),
                c,
                (
                    _i32(_CONTINUE),
                    here,
                    direction,
                    target,
                    predict(here, target),
                    here.u[0],
                    here.u,
                    c.points + 1,
                ),
            )
            return jax.lax.cond(
                ok, lambda c: c, lambda c: finish(c, codes.start_failed), c
            )

        def continued(c):
            # the fold: g changes sign; crossing-sliding: the margin does
            fold = jnp.sign(g) != jnp.sign(c.last.g)
            cross = (~c.crossing_done) & (c.last.margin > 0) & (here.margin <= 0)

            def bracket(c, phase):
                c = eqx.tree_at(
                    lambda c: (
                        c.phase,
                        c.lo,
                        c.hi,
                        c.stuck,
                        c.locate_steps,
                    ),
                    c,
                    (_i32(phase), here, c.last, _i32(0), _i32(0)),
                )
                value = _value_of(phase)
                a = bracket_secant(c.lo, c.hi, value)
                return eqx.tree_at(
                    lambda c: (c.target, c.predictor), c, (a, predict(c.hi, a))
                )

            def advance(c):
                grow = jnp.where(sol.steps <= 3, 1.5, 1.0)
                h = jnp.minimum(c.log_step * grow, h_max)
                target = step(here, h, c.direction)
                small = target < alg.min_amplitude * c.start_amplitude
                c = eqx.tree_at(
                    lambda c: (
                        c.last,
                        c.log_step,
                        c.target,
                        c.predictor,
                        c.points,
                        c.approach,
                    ),
                    c,
                    (here, h, target, predict(here, target), c.points + 1, here.u),
                )
                c = jax.lax.cond(
                    small, lambda c: finish(c, codes.no_fold), lambda c: c, c
                )
                return jax.lax.cond(
                    c.points >= alg.max_points,
                    lambda c: finish(c, codes.max_points),
                    lambda c: c,
                    c,
                )

            # both in one step: the crossing first (its location then tells on
            # which side of it the fold lies)
            return jax.lax.cond(
                cross,
                lambda c: bracket(c, _CROSSING),
                lambda c: jax.lax.cond(fold, lambda c: bracket(c, _FOLD), advance, c),
                c,
            )

        def shrink(c):
            h = 0.5 * c.log_step
            target = step(c.last, h, c.direction)
            c = eqx.tree_at(
                lambda c: (c.log_step, c.target, c.predictor),
                c,
                (h, target, predict(c.last, target)),
            )
            return jax.lax.cond(
                h < h_min,
                lambda c: finish(c, codes.continuation_failed),
                lambda c: c,
                c,
            )

        def on_continue(c):
            return jax.lax.cond(ok, continued, shrink, c)

        def on_locate(c):
            def val(b):
                return jnp.where(c.phase == _CROSSING, b.margin, b.g)

            value = val(here)
            same_as_hi = jnp.sign(value) == jnp.sign(val(c.hi))
            pick = lambda x, y, which: jax.tree.map(  # noqa: E731
                lambda a, b: jnp.where(which, a, b), x, y
            )
            lo = pick(c.lo, pick(here, c.lo, ok), same_as_hi)
            hi = pick(pick(here, c.hi, ok), c.hi, same_as_hi)
            # Illinois: halve the value kept at an end that stays twice in a row,
            # and keep it halved (cumulative: a value near round-off at the
            # moving end otherwise holds the secant there, 1e-16 per step)
            stuck = jnp.where(ok, jnp.where(same_as_hi, -1, 1), 0).astype(jnp.int32)
            halve = (stuck == c.stuck) & (stuck != 0)

            def halved(b: _Branch, on):
                f = jnp.where(on, 0.5, 1.0)
                return eqx.tree_at(
                    lambda b: (b.g, b.margin),
                    b,
                    (
                        jnp.where(c.phase == _FOLD, f * b.g, b.g),
                        jnp.where(c.phase == _CROSSING, f * b.margin, b.margin),
                    ),
                )

            lo = halved(lo, halve & (stuck == -1))
            hi = halved(hi, halve & (stuck == 1))
            a_lo, a_hi = lo.u[0], hi.u[0]
            a = secant(a_lo, a_hi, val(lo), val(hi), ok)
            near_lo = jnp.abs(a - a_lo) < jnp.abs(a - a_hi)
            pred = jnp.where(near_lo, predict(lo, a), predict(hi, a))
            width = jnp.abs(a_hi - a_lo)
            converged = width <= alg.locate_rtol * jnp.abs(here.u[0])
            steps = c.locate_steps + 1
            c = eqx.tree_at(
                lambda c: (c.lo, c.hi, c.stuck, c.target, c.predictor, c.locate_steps),
                c,
                (lo, hi, stuck, a, pred, steps),
            )
            at_fold = c.phase == _FOLD

            def found_fold(c):
                c = eqx.tree_at(lambda c: c.fold, c, sol)
                return finish(c, codes.successful)

            def found_crossing(c):
                point = jnp.concatenate([here.u[3:], here.u[:3]])
                c = eqx.tree_at(
                    lambda c: (c.crossing, c.crossing_done),
                    c,
                    (point, jnp.asarray(True)),
                )

                def resume(c):
                    # the fold is still ahead: continue from the crossing point
                    target = step(here, c.log_step, c.direction)
                    return eqx.tree_at(
                        lambda c: (c.phase, c.last, c.target, c.predictor),
                        c,
                        (_i32(_CONTINUE), here, target, predict(here, target)),
                    )

                def fold_between(c):
                    # the step crossed both: the fold lies between the point
                    # before it and the crossing point
                    c = eqx.tree_at(
                        lambda c: (c.phase, c.lo, c.hi, c.stuck, c.locate_steps),
                        c,
                        (_i32(_FOLD), here, c.last, _i32(0), _i32(0)),
                    )
                    a = bracket_secant(c.lo, c.hi, _value_of(_FOLD))
                    return eqx.tree_at(
                        lambda c: (c.target, c.predictor), c, (a, predict(c.hi, a))
                    )

                passed = jnp.sign(here.g) != jnp.sign(c.last.g)
                return jax.lax.cond(passed, fold_between, resume, c)

            done = ok & (converged | (value == 0))
            c = jax.lax.cond(
                done,
                lambda c: jax.lax.cond(at_fold, found_fold, found_crossing, c),
                lambda c: c,
                c,
            )
            return jax.lax.cond(
                (c.phase != _DONE) & (steps >= alg.max_locate_steps),
                lambda c: finish(c, codes.continuation_failed),
                lambda c: c,
                c,
            )

        return jax.lax.switch(
            jnp.clip(c.phase, 0, 3),
            [on_start, on_continue, on_locate, on_locate],
            c,
        )

    zero = jnp.asarray(0, jnp.int32)
    init = _Carry(
        phase=_i32(_START),
        last=empty,
        lo=empty,
        hi=empty,
        stuck=zero,
        log_step=-jnp.log(jnp.asarray(alg.ratio, dtype)),
        direction=jnp.asarray(1.0, dtype),
        target=u_start[0],
        predictor=u_start,
        start_amplitude=u_start[0],
        fold=sol0,
        crossing=nan4,
        crossing_done=jnp.asarray(False),
        approach=nan4,
        points=zero,
        locate_steps=zero,
        evaluations=zero,
        result=zero,
    )
    return jax.lax.while_loop(cond, body, init)


def _value_of(phase):
    if phase == _FOLD:
        return lambda b: b.g
    return lambda b: b.margin


def _float_outputs(c: _Carry):
    fold = c.fold
    ok = c.result == CriticalSpeedResult.successful._value
    nan = jnp.asarray(jnp.nan, fold.u.dtype)
    u = jnp.where(ok, fold.u, nan)
    ev = fold.eval
    multipliers = jnp.linalg.eigvals(ev.jacobian[:, :3] + jnp.eye(3, dtype=u.dtype))
    multipliers = multipliers[jnp.argsort(-jnp.abs(multipliers))]
    return dict(
        speed=u[3],
        state=section_state(u[:3]),
        amplitude=jnp.where(ok, ev.amplitude, nan),
        period=jnp.where(ok, ev.period, nan),
        multipliers=jnp.where(ok, multipliers, nan),
        stick_time=jnp.where(ok, ev.stick_time, nan),
        crossing_sliding_speed=c.crossing[0],
        crossing_sliding_state=section_state(c.crossing[1:]),
        approach_speed=c.approach[3],
        approach_point=c.approach[:3],
        num_points=c.points,
        evaluations=c.evaluations,
        result=c.result,
        fold_u=fold.u,
        fold_jacobian=fold.eval.jacobian,
    )


def _speed_tangent(out, params, dparams, where, k, sh: Shooting):
    r"""$\mathrm{d}\mu^*$ along `dparams` (module docstring), zero in the continued
    parameter itself."""
    u = out["fold_u"]
    p = at(params, where, u[3])
    if where is not None:
        dparams = eqx.tree_at(where, dparams, jnp.zeros_like(where(dparams)))

    def residual(q):
        return measure(u[:3], q, k, sh)[0][0]

    _, cols = value_and_columns(residual, p, leaf_basis(p))
    v = tangent_vector(dparams).astype(u.dtype)
    x = jnp.linalg.solve(out["fold_jacobian"][:, 1:], -(cols @ v))
    ok = out["result"] == CriticalSpeedResult.successful._value
    return jnp.where(ok, x[2], 0.0)


def _fold(params, where, u_start, warm, k, alg: FoldSearch):
    """The search with the implicit derivative of the speed (module docstring);
    `u_start` and `warm` are not differentiated."""

    @jax.custom_jvp
    def fold(p, u_start, warm):
        return _float_outputs(_search(p, where, u_start, warm, k, alg))

    @fold.defjvp
    def _jvp(primals, tangents):
        p, u_start, warm = primals
        dp = tangents[0]
        out = fold(p, u_start, warm)
        d_speed = _speed_tangent(out, p, dp, where, k, alg.shooting)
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

    return fold(params, u_start, jnp.asarray(warm))


@eqx.filter_jit
def _critical_speed(params, where, start_speed, guess, transient, start, alg, hopf):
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
        if guess.shape == (4,):
            _, lanes = _run_section(
                at(frozen, where, start_speed),
                guess,
                transient=transient,
                n_points=1,
                t_max=transient + 50.0,
                rtol=1e-8,
                atol=1e-8,
                solver=alg.shooting.solver,
                section=None,
                max_steps=alg.shooting.max_steps,
                max_events=alg.shooting.max_events,
                throw=False,
                t0=0.0,
                check=False,  # critical_speed checked them
            )
            guess = lanes.section_points[0, 0][_Z]
        u_start = jnp.concatenate([guess, jnp.asarray(start_speed)[None]])
    u_start = jax.lax.stop_gradient(u_start)
    # a start that never reached the section: Newton fails there, with a code
    u_start = jnp.where(jnp.all(jnp.isfinite(u_start)), u_start, 0.0)
    out = _fold(params, where, u_start, warm, 1, alg)
    result = out["result"]
    if start_speed is not None and wheelset and start is None:
        failed = ~jnp.isfinite(jnp.asarray(start_speed))
        result = jnp.where(failed, CriticalSpeedResult.hopf_failed._value, result)
    code = CriticalSpeedResult.where(
        result == CriticalSpeedResult.successful._value,
        CriticalSpeedResult.successful,
        CriticalSpeedResult.no_fold,
    )
    code = eqx.tree_at(lambda r: r._value, code, result)
    return CriticalSpeed(
        speed=out["speed"],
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
    guess: Float[ArrayLike, " 3"] | Float[ArrayLike, " 4"] = (0.01, 0.0, 0.0, 0.0),
    transient: float = 20.0,
    start: CriticalSpeed | None = None,
    search: FoldSearch = FoldSearch(),
    hopf: bool = True,
) -> CriticalSpeed:
    r"""The nonlinear critical speed: the fold of the hunting-cycle branch.

    The hunting cycle at `start_speed` is shot for from `guess` (section
    coordinates, or a state simulated for `transient` seconds, as in
    [`jaxwheel.periodic_orbit`][]), polished by Newton's method and
    continued down in amplitude until the branch turns; the fold is then located by
    its defining system (module docstring). With `start` (a result for nearby
    parameters) the search starts from its cycle just above the fold, at that
    amplitude, instead.

    Everything runs in JAX: `jax.jit`, `jax.vmap` over stacked parameters (a lane
    without a fold reports it in `result` and NaN, it does not raise), and
    `jax.grad`/`jax.jacfwd` of `speed` in every parameter but the continued one, by
    the implicit function theorem at the fold,
    $\partial V^*/\partial p = -w^TF_p/w^TF_V$.

    **Arguments:**

    - `params`: the wheelset parameters (`where(params)` is ignored), or any
        [`jaxwheel.AbstractFilippovSystem`][] (then give `start_speed`, the start
        value of its parameter `where`).
    - `where`: the continued parameter, a lens or a field name (the speed).
    - `start_speed`: where the cycle is first found (default: 1.125 times the Hopf
        speed, 50 m/s at the default parameters).
    - `guess`, `transient`: where shooting starts at `start_speed`: section
        coordinates $(y, \psi, \dot\psi)$ near the cycle, or a state of 4 from
        which the motion is simulated for `transient` seconds (default
        $(0.01, 0, 0, 0)$).
    - `start`: a [`jaxwheel.CriticalSpeed`][] to warm-start from.
    - `search`: the search's options and the shooting options
        ([`jaxwheel.FoldSearch`][]).
    - `hopf`: also locate the nonsmooth Hopf speed $B(V) = 0$.

    **Returns:** a [`jaxwheel.CriticalSpeed`][]; check `result`.

    **Example:**

    ```python
    cs = jw.critical_speed(jw.WheelsetParams())
    cs.speed, cs.hopf_speed  # 44.445 m/s, 44.3788 m/s
    stacked = jw.stack_params([jw.WheelsetParams(conicity=c) for c in (0.12, 0.2)])
    jax.vmap(lambda p: jw.critical_speed(p).speed)(stacked)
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
    where = as_lens(where, params)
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
    guess = jnp.asarray(guess, dtype=float)
    if guess.shape not in ((3,), (4,)):
        raise ValueError(
            "guess must be section coordinates (y, psi, psidot) or a state of 4, got "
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
    )
