r"""The search for the fold of the cycle branch behind `jaxwheel.critical_speed`, in
JAX: one `lax.while_loop` that starts on the branch above the Hopf speed, continues
it by pseudo-arclength steps (each corrected by the damped Newton of
`jaxwheel._periodic.shooting`), locates the crossing-sliding point on the way and stops
at the first fold, or, with a hunting amplitude, at the cycle of that amplitude with
the lowest fold met above it (the method is in the notes of
`jaxwheel._periodic.critical`)."""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from jaxtyping import Array

from .._engine.solution import RESULTS
from .critical_result import FoldSearch
from .shooting import hold_rows, newton, NewtonSolution


_CORRECTOR_STEPS = 8  # Newton steps of a correction along the branch


# phases of the search loop
_START, _CONTINUE, _FOLD, _CROSSING, _DONE = 0, 1, 2, 3, 4


def _i32(v):
    return jnp.asarray(v, jnp.int32)


class _Branch(eqx.Module):
    # A converged point of the branch: u = (a, z_2.., mu) (the wheelset's
    # (a, psi, psidot, mu)), its tangent du/da, g = dmu/da and the signed arrival
    # margin.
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
    target: Array  # amplitude (or parameter, by_speed) of the next correction
    by_speed: Array  # the next correction holds the parameter, not the amplitude
    to_floor: Array  # the next correction is at the hunting amplitude
    predictor: Array
    start_amplitude: Array
    fold: NewtonSolution  # the fold, or the lowest point of the branch so far
    best_speed: Array  # its parameter (inf before one is recorded)
    at_floor: Array  # the result is the cycle at the hunting amplitude
    best_approach: Array  # the approach point of the recorded fold (NaN if none)
    crossing: Array  # (mu, z) of the crossing-sliding point, NaN if none
    crossing_done: Array
    approach: Array  # (a, z_2.., mu)
    points: Array
    locate_steps: Array
    evaluations: Array
    result: Array


def _tangent(sol: NewtonSolution, hold=()):
    """du/da and dmu/da at a point of the branch (NaN where F_(psi, psidot, mu) is
    singular); the held coordinates do not move along it."""
    jac = sol.eval.jacobian
    x = jnp.linalg.solve(*hold_rows(jac[:, 1:], -jac[:, 0], hold, shift=1))
    t = jnp.concatenate([jnp.ones((1,), x.dtype), x])
    return t, x[-1]


def _value_of(phase):
    if phase == _FOLD:
        return lambda b: b.g
    return lambda b: b.margin


def _search(
    params, where, u_start, warm, k, alg: FoldSearch, hold=(), floor_mode=False
):
    """The search loop (module docstring of `jaxwheel._periodic.critical`): one Newton
    solve per iteration; the section coordinates `hold` stay at their start
    values. `floor_mode` (static: `alg.hunting_amplitude > 0`) builds the loop that
    goes on through the folds down to the hunting amplitude; without it the loop is
    the first fold's alone (a smaller kernel: 4-5 s less to compile)."""
    sh = alg.shooting
    dtype = u_start.dtype
    size = u_start.shape[0]  # the section coordinates and the parameter
    e_a = jnp.zeros((size,), dtype).at[0].set(1.0)
    e_mu = jnp.zeros((size,), dtype).at[-1].set(1.0)
    nan_u = jnp.full((size,), jnp.nan, dtype)
    empty = _Branch(
        u=nan_u, tangent=nan_u, g=jnp.asarray(jnp.nan, dtype), margin=nan_u[0]
    )
    codes = RESULTS
    sol_shape = jax.eval_shape(
        lambda: newton(u_start, e_mu, 0.0, params, where, k, sh, hold=hold)
    )
    sol0 = jtu.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), sol_shape)
    h_min = -jnp.log(jnp.asarray(alg.min_ratio, dtype))
    h_max = -jnp.log(jnp.asarray(alg.max_ratio, dtype))
    h_first = -jnp.log(jnp.asarray(alg.ratio, dtype))
    floor = jnp.asarray(alg.hunting_amplitude, dtype)

    def cond(c: _Carry):
        return c.phase != _DONE

    def step(b: _Branch, h, direction):
        # the next amplitude: a step h in log a, and at most a 5 % change of the
        # speed along the tangent (near a fast cycle the branch is steep in V(a))
        a = b.u[0]
        da = jnp.where(direction > 0, a * (1 - jnp.exp(-h)), a * (jnp.exp(h) - 1))
        scale = jnp.maximum(jnp.abs(b.u[-1]), 1.0)  # a parameter near 0: absolute
        cap = 0.05 * scale / jnp.maximum(jnp.abs(b.g), 1e-300)
        cap = cap * jnp.minimum(1.0, h / h_first)  # a failed step shortens both
        return a - direction * jnp.minimum(da, cap)

    def predict(b: _Branch, a):
        return b.u + b.tangent * (a - b.u[0])

    def plan(b: _Branch, h, direction):
        # the next correction: at the next amplitude, or, where the branch is
        # steep (|dmu/da| a > steep |mu|: near an extremum of the amplitude, a
        # regular point where the amplitude cannot parametrise the branch), at a
        # lower parameter, by the step the amplitude's would have been capped to
        scale = jnp.maximum(jnp.abs(b.u[-1]), 1.0)
        steep = jnp.abs(b.g) * jnp.abs(b.u[0]) > alg.steep * scale
        a = step(b, h, direction)
        to_floor = jnp.asarray(False)
        if floor_mode:
            # a step down past the hunting amplitude ends on it
            to_floor = (~steep) & (direction > 0) & (a < floor) & (b.u[0] >= floor)
            a = jnp.where(to_floor, floor, a)
        mu = b.u[-1] - 0.05 * scale * jnp.minimum(1.0, h / h_first)
        by_mu = b.u + b.tangent * ((mu - b.u[-1]) / b.g)
        return (
            steep,
            jnp.where(steep, mu, a),
            jnp.where(steep, by_mu, predict(b, a)),
            to_floor,
        )

    def planned(c: _Carry, b: _Branch, h, direction) -> _Carry:
        return eqx.tree_at(
            lambda c: (c.by_speed, c.target, c.predictor, c.to_floor),
            c,
            plan(b, h, direction),
        )

    def finish(c: _Carry, code) -> _Carry:
        return eqx.tree_at(
            lambda c: (c.phase, c.result), c, (_i32(_DONE), _i32(code._value))
        )

    def finish_end(c: _Carry, code) -> _Carry:
        # the branch ends (small amplitude, the floor): a success where a fold or
        # the floor's cycle was recorded on the way
        c = finish(c, code)
        found = jnp.isfinite(c.best_speed)
        ok = jnp.where(found, RESULTS.successful._value, code._value)
        return eqx.tree_at(lambda c: c.result, c, _i32(ok))

    def record(c: _Carry, sol, approach, floor_point) -> _Carry:
        # a point below the floor never counts (1e-9: the floor's own cycle, held
        # at the floor to rounding)
        lower = sol.u[-1] < c.best_speed
        if floor_mode:
            lower = lower & (sol.u[0] >= floor * (1 - 1e-9))
        new = eqx.tree_at(
            lambda c: (c.fold, c.best_speed, c.at_floor, c.best_approach),
            c,
            (sol, sol.u[-1], jnp.asarray(floor_point), approach),
        )
        return jax.tree.map(lambda x, y: jnp.where(lower, x, y), new, c)

    def secant(a_lo, a_hi, f_lo, f_hi, ok=True):
        # the secant's zero, or the midpoint where it leaves the bracket
        a = a_hi - f_hi * (a_hi - a_lo) / (f_hi - f_lo)
        inside = ok & jnp.isfinite(a) & ((a - a_lo) * (a - a_hi) < 0)
        return jnp.where(inside, a, 0.5 * (a_lo + a_hi))

    def bracket_secant(lo: _Branch, hi: _Branch, value: Callable):
        return secant(lo.u[0], hi.u[0], value(lo), value(hi))

    def body(c: _Carry) -> _Carry:
        starting = c.phase == _START
        by_mu = (starting & ~warm) | (~starting & c.by_speed)
        con = jnp.where(by_mu, e_mu, e_a)
        d = jnp.where(starting & ~warm, u_start[-1], c.target)
        u0 = jnp.where(starting, u_start, c.predictor)
        u0 = jnp.where(
            starting,
            u0,
            jnp.where(c.by_speed, u0.at[-1].set(c.target), u0.at[0].set(c.target)),
        )
        # a correction along the branch that needs more than a few Newton steps
        # means too long a step: fail fast and shorten it
        limit = jnp.where(starting, sh.max_iterations, _CORRECTOR_STEPS)
        sol = newton(u0, con, d, params, where, k, sh, c.phase != _DONE, limit, hold)
        ok = sol.result == 0
        t, g = _tangent(sol, hold)
        ok = ok & jnp.isfinite(g)
        here = _Branch(u=sol.u, tangent=t, g=g, margin=sol.eval.margin)
        c = eqx.tree_at(lambda c: c.evaluations, c, c.evaluations + sol.evaluations)

        def on_start(c):
            direction = jnp.where(g > 0, 1.0, -1.0).astype(dtype)
            c = planned(c, here, c.log_step, direction)
            c = eqx.tree_at(
                lambda c: (
                    c.phase,
                    c.last,
                    c.direction,
                    c.start_amplitude,
                    c.approach,
                    c.points,
                ),
                c,
                (
                    _i32(_CONTINUE),
                    here,
                    direction,
                    here.u[0],
                    here.u,
                    c.points + 1,
                ),
            )
            c = jax.lax.cond(
                ok, lambda c: c, lambda c: finish(c, codes.start_failed), c
            )
            if not floor_mode:
                return c
            return jax.lax.cond(
                ok & (here.u[0] < floor),
                lambda c: finish(c, codes.below_hunting_amplitude),
                lambda c: c,
                c,
            )

        def continued(c):
            # the fold: g changes sign at a fixed amplitude; at a fixed parameter
            # it changes sign through infinity (an extremum of the amplitude) and
            # the amplitude turns back; crossing-sliding: the margin changes sign
            turned = jnp.sign(g) != jnp.sign(c.last.g)
            fold = turned & ~c.by_speed
            c = eqx.tree_at(
                lambda c: c.direction,
                c,
                jnp.where(c.by_speed & turned, -c.direction, c.direction),
            )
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
                    lambda c: (c.target, c.by_speed, c.to_floor, c.predictor),
                    c,
                    (a, jnp.asarray(False), jnp.asarray(False), predict(c.hi, a)),
                )

            def advance(c):
                grow = jnp.where(sol.steps <= 3, 1.5, 1.0)
                h = jnp.minimum(c.log_step * grow, h_max)
                c = planned(c, here, h, c.direction)
                small = jnp.where(c.by_speed, here.u[0], c.target) < (
                    alg.min_amplitude * c.start_amplitude
                )
                c = eqx.tree_at(
                    lambda c: (c.last, c.log_step, c.points, c.approach),
                    c,
                    (here, h, c.points + 1, here.u),
                )
                if not floor_mode:  # with one, the floor ends the search
                    c = jax.lax.cond(
                        small, lambda c: finish(c, codes.no_fold), lambda c: c, c
                    )
                return jax.lax.cond(
                    c.points >= alg.max_points,
                    lambda c: finish(c, codes.max_points_reached),
                    lambda c: c,
                    c,
                )

            def at_floor(c):
                # the branch reached the hunting amplitude: its lowest point is
                # this cycle or the lowest fold above it
                c = record(c, sol, c.last.u, True)
                return finish_end(c, codes.no_fold)

            def dipped(c):
                # a step in the parameter took the amplitude below the floor: back
                # to the floor, predicted on the chord, going down (the step's own
                # turn of direction, if any, is discarded with it)
                t = (floor - c.last.u[0]) / (here.u[0] - c.last.u[0])
                return eqx.tree_at(
                    lambda c: (
                        c.target,
                        c.by_speed,
                        c.to_floor,
                        c.predictor,
                        c.direction,
                    ),
                    c,
                    (
                        floor,
                        jnp.asarray(False),
                        jnp.asarray(True),
                        c.last.u + t * (here.u - c.last.u),
                        jnp.asarray(1.0, dtype),
                    ),
                )

            def other(c):
                # (a step in the parameter whose amplitude dips below the floor
                # and rises above it again within the step is not seen: its ends
                # are both above)
                below = c.by_speed & (here.u[0] < floor) & (c.last.u[0] >= floor)
                return jax.lax.cond(
                    c.to_floor,
                    at_floor,
                    lambda c: jax.lax.cond(below, dipped, advance, c),
                    c,
                )

            # both in one step: the crossing first (its location then tells on
            # which side of it the fold lies)
            rest = other if floor_mode else advance
            return jax.lax.cond(
                cross,
                lambda c: bracket(c, _CROSSING),
                lambda c: jax.lax.cond(fold, lambda c: bracket(c, _FOLD), rest, c),
                c,
            )

        def shrink(c):
            h = 0.5 * c.log_step
            c = planned(c, c.last, h, c.direction)
            c = eqx.tree_at(lambda c: c.log_step, c, h)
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
            # a correction that fails inside the bracket (near a grazing cycle,
            # where the map has a kink and Newton does not settle): the next try
            # is halfway from it to the farther end, whose correction converged,
            # not the same midpoint again
            far = jnp.where(
                jnp.abs(c.target - a_lo) > jnp.abs(c.target - a_hi), a_lo, a_hi
            )
            a = jnp.where(
                ok, secant(a_lo, a_hi, val(lo), val(hi)), 0.5 * (c.target + far)
            )
            near_lo = jnp.abs(a - a_lo) < jnp.abs(a - a_hi)
            pred = jnp.where(near_lo, predict(lo, a), predict(hi, a))
            width = jnp.abs(a_hi - a_lo)
            converged = width <= alg.locate_rtol * jnp.abs(here.u[0])
            # the crossing-sliding point is the grazing cycle itself: where the
            # corrections beside it fail, a bracket of sqrt(locate_rtol) locates
            # it (its end of smaller margin); a fold needs the converged point
            grazing = (
                (~ok)
                & (c.phase == _CROSSING)
                & (width <= jnp.sqrt(alg.locate_rtol) * jnp.abs(a_lo))
            )
            nearer = pick(lo, hi, jnp.abs(lo.margin) <= jnp.abs(hi.margin))
            steps = c.locate_steps + 1
            c = eqx.tree_at(
                lambda c: (c.lo, c.hi, c.stuck, c.target, c.predictor, c.locate_steps),
                c,
                (lo, hi, stuck, a, pred, steps),
            )
            at_fold = c.phase == _FOLD

            def found_fold(c):
                if not floor_mode:
                    c = eqx.tree_at(lambda c: c.fold, c, sol)
                    return finish(c, codes.successful)
                c = record(c, sol, c.approach, False)

                def go_on(c):
                    # down to the hunting amplitude: continue from the bracket's
                    # end past the fold (the fold itself has g ~ 0, either sign);
                    # it is also the approach point of a fold found next
                    c = planned(c, c.lo, c.log_step, c.direction)
                    return eqx.tree_at(
                        lambda c: (c.phase, c.last, c.approach),
                        c,
                        (_i32(_CONTINUE), c.lo, c.lo.u),
                    )

                return jax.lax.cond(
                    c.direction > 0,
                    go_on,
                    lambda c: finish(c, codes.successful),
                    c,
                )

            def found_crossing(c):
                at = pick(nearer, here, grazing)
                point = jnp.concatenate([at.u[-1:], at.u[:-1]])
                c = eqx.tree_at(
                    lambda c: (c.crossing, c.crossing_done),
                    c,
                    (point, jnp.asarray(True)),
                )

                def resume(c):
                    # the fold is still ahead: continue from the crossing point
                    c = planned(c, at, c.log_step, c.direction)
                    return eqx.tree_at(
                        lambda c: (c.phase, c.last), c, (_i32(_CONTINUE), at)
                    )

                def fold_between(c):
                    # the step crossed both: the fold lies between the point
                    # before it and the crossing point
                    c = eqx.tree_at(
                        lambda c: (c.phase, c.lo, c.hi, c.stuck, c.locate_steps),
                        c,
                        (_i32(_FOLD), at, c.last, _i32(0), _i32(0)),
                    )
                    a = bracket_secant(c.lo, c.hi, _value_of(_FOLD))
                    return eqx.tree_at(
                        lambda c: (c.target, c.by_speed, c.to_floor, c.predictor),
                        c,
                        (a, jnp.asarray(False), jnp.asarray(False), predict(c.hi, a)),
                    )

                passed = jnp.sign(at.g) != jnp.sign(c.last.g)
                return jax.lax.cond(passed, fold_between, resume, c)

            done = (ok & (converged | (value == 0))) | grazing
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
        by_speed=jnp.asarray(False),
        to_floor=jnp.asarray(False),
        predictor=u_start,
        start_amplitude=u_start[0],
        fold=sol0,
        best_speed=jnp.asarray(jnp.inf, dtype),
        at_floor=jnp.asarray(False),
        best_approach=nan_u,
        crossing=nan_u,
        crossing_done=jnp.asarray(False),
        approach=nan_u,
        points=zero,
        locate_steps=zero,
        evaluations=zero,
        result=zero,
    )
    return jax.lax.while_loop(cond, body, init)
