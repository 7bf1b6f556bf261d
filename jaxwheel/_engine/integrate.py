r"""The event-driven integrator of the Filippov system: one loop for everything.

`simulate`, `poincare`, the return map, Floquet multipliers and Lyapunov exponents all
run this loop. It is a single `lax.while_loop` of adaptive Runge-Kutta steps (a diffrax
solver's `step` and its dense interpolation) over a batch of lanes, each lane carrying
its mode (+1, -1, or 0 = stick) as data:

1. Step the field of the current mode, $\dot x = f_{\text{mode}}(x)$, with an
   ode45-style step-size controller.
2. On an accepted step, sample the mode's event function on the step's dense output,
   $g_\pm = \pm\dot y$ (arrival on $\Sigma$) or $g_0 = F_s - |R(x)|$ (end of a stick
   phase), at `EventLocation.samples` points: the first sub-interval where $g$ goes from
   positive to non-positive holds the event, so two crossings in one step are told
   apart unless both fall in one sub-interval.
3. Locate the event by a safeguarded Newton iteration on the dense output in local
   time, then apply one more Newton step *with* derivatives,
   $\theta^* = \theta_0 - g(\theta_0)/g'(\theta_0)$ with $\theta_0$ held constant,
   so forward-mode autodiff gives the implicit-function derivative
   $\partial\theta^* = -\partial g/g'$ of the switch time: the saltation terms of the
   flow's Jacobian come out of it.
4. Restart at the event state in the new mode chosen by the Filippov rules
   (`filippov_rule`): arriving from side $s$, stick if $|R| < F_s$, else cross into
   $-s$ ($sR > F_s$) or return into $s$ ($sR < -F_s$); leave a stick phase into
   $\operatorname{sign}(-R)$. Steps are bounded by $2/\rho$, $\rho$ the system's
   fast rate (`AbstractFilippovSystem.fast_rate`), so that tangents carried by
   `jax.jvp` stay stable where the state's error vanishes (at rest).

Finished lanes are masked, and the loop stops when every lane is done, so buffers are
written in place and never copied per iteration.
"""

import dataclasses
from typing import Any, NamedTuple

import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.lax as lax
import jax.numpy as jnp

from .._misc.compile import analysis_jit, unbatched
from .._misc.traced import traced_float, traced_int, traced_numbers
from .batching import batched_call
from .friction_system import AbstractDryFrictionSystem
from .runge_kutta import (
    _dense_coefficients,
    _dense_weights,
    _horner,
    _initial_dt,
    _rk_step,
    _rms,
)
from .sections import AbstractSection, SystemSection
from .solution import RESULTS
from .solver import EventDrivenSolver
from .system import AbstractFilippovSystem, CHOOSE_MODE, Mode, start_mode


class _Options(eqx.Module):
    """Run options of the loop. The tolerances and the step limit are arrays, traced
    under `jit` (a new value reuses the compiled loop); the other fields fix buffer
    shapes and code paths, so they are static."""

    rtol: Any = eqx.field(converter=traced_float)
    atol: Any = eqx.field(converter=traced_float)
    max_steps: Any = eqx.field(converter=traced_int)
    max_events: int = eqx.field(static=True)
    num_saves: int = eqx.field(static=True)
    record_events: bool = eqx.field(static=True)
    num_sections: int = eqx.field(static=True)
    saves_per_step: int = eqx.field(static=True, default=4)
    # the Runge-Kutta stages in a loop (`_run_lanes`, `with_tangents`)
    rolled_stages: bool = eqx.field(static=True, default=False)


class _Lane(eqx.Module):
    t: Any
    x: Any  # tuple of the four state components
    f0: Any  # the field at x in the current mode (first stage of the next step)
    mode: Any
    dt: Any
    dt_max: Any  # the stability bound 2 / (the system's fast rate)
    done: Any
    result: Any
    num_steps: Any
    num_accepted: Any
    num_rejected: Any
    num_events: Any
    save_index: Any
    save_ys: Any
    event_times: Any
    event_states: Any
    event_kinds: Any
    event_modes: Any
    section_count: Any
    section_points: Any
    section_times: Any
    section_returns: Any
    section_last: Any


def _stack(x):
    return jnp.stack(x, axis=-1)


def _write(buffer, index, take, value):
    """`buffer[index] = value` where `take`. Lanes that do not write pass an
    out-of-range index, which the scatter drops: a read-select-write of the row
    would touch every lane's buffer at every step (most steps record nothing),
    and at hundreds of lanes those cache misses cost more than the step."""
    return buffer.at[jnp.where(take, index, buffer.shape[0])].set(value, mode="drop")


class _Step(NamedTuple):
    """One Runge-Kutta step of a lane and the controller's verdict on it."""

    dt: Any  # the step taken
    dt_to_end: Any
    y1: Any
    f1: Any  # the field at y1 (FSAL)
    accept: Any
    finite: Any
    proposal: Any  # the next step size
    coeffs: Any  # the dense output's coefficients, per component, in s = theta / dt
    svals: Any  # the event sample points in s

    def dense(self, s):
        return tuple(_horner(cs, s) for cs in self.coeffs)


class _Switch(NamedTuple):
    """The first event of an accepted step (placeholders where there is none)."""

    has_event: Any
    s_end: Any  # where the step ends, in s: the event, or 1
    t_new: Any
    x_new: Any  # the state the next step starts from
    x_event: Any
    mode_after: Any
    kind: Any
    f_event: Any  # the field at x_event in mode_after


def _take_step(
    lane: _Lane, f, t_end, save_ts, alg: EventDrivenSolver, opts, timed=False
) -> _Step:
    """Step and control: an explicit Runge-Kutta step of the current mode's field
    (`f(x)`, or `f(t, x)` if `timed`), never past the end time nor past more than
    `saves_per_step` save times (so that every save time is interpolated inside
    one step), and the ode45-style step-size proposal bounded by the lane's
    stability bound."""
    method = alg.method
    order = method.order(None)
    active = ~lane.done
    dt_to_end = t_end - lane.t
    dt = jnp.minimum(lane.dt, dt_to_end)
    clipped = lane.dt >= dt_to_end
    if opts.num_saves > 0:
        last = lane.save_index + opts.saves_per_step - 1
        limit = jnp.where(
            last < opts.num_saves,
            save_ts[jnp.minimum(last, opts.num_saves - 1)] - lane.t,
            jnp.inf,
        )
        save_clip = lax.stop_gradient(limit) < dt
        dt = jnp.where(save_clip, jnp.maximum(limit, 0.0), dt)
        clipped = clipped | save_clip
    # finished lanes step with a harmless dt so that nothing becomes NaN
    dt = jnp.where(active & (dt > 0), dt, 1e-6)

    y1, y_error, stages, f1 = _rk_step(
        method.tableau,
        f,
        lane.x,
        lane.f0,
        dt,
        lane.t if timed else None,
        rolled=opts.rolled_stages,
    )
    scale = [
        opts.atol + opts.rtol * jnp.maximum(jnp.abs(a), jnp.abs(b))
        for a, b in zip(lane.x, y1)
    ]
    err = lax.stop_gradient(_rms([e / s for e, s in zip(y_error, scale)]))
    finite = jnp.isfinite(err) & jnp.all(jnp.isfinite(jnp.stack(y1)))
    accept = (err <= 1.0) & finite & active
    factor = alg.controller.factor(err, order, finite)
    proposal = lax.stop_gradient(dt) * factor
    # a step shortened for the end or a save time must not shrink the next one
    proposal = jnp.where(
        accept & clipped, jnp.maximum(proposal, lax.stop_gradient(lane.dt)), proposal
    )
    proposal = jnp.minimum(proposal, lane.dt_max)

    # The dense output in the step's normalised time s = theta/dt in [0, 1]: the
    # sample points are constants, and evaluating needs no division. Its
    # coefficients are computed once, here: computed in each branch that uses them
    # (and per evaluation in the root finds) they cost 30-50 % more compile time.
    weights = _dense_weights(method.interpolation_cls, len(stages))
    coeffs = _dense_coefficients(weights, lane.x, y1, stages, dt)
    svals = alg.event_location.nodes()
    return _Step(dt, dt_to_end, y1, f1, accept, finite, proposal, coeffs, svals)


def _locate_switch(
    lane: _Lane, system: AbstractFilippovSystem, step: _Step, alg: EventDrivenSolver
) -> _Switch:
    """Event location on the accepted step, and the state and mode after it.
    Systems with several contacts (`AbstractDryFrictionSystem`) go to
    `_locate_contact_switch`; below is the one-contact case on $x_2 = 0$.

    The event function is $s\\dot y$ on side $s$, $F_s - |R|$ in stick. $\\dot y$
    alone has its own cheap interpolation, and the creep forces behind $R$ are
    computed only when some lane of the batch is stuck (`any_stick` is unbatched,
    so this is a real branch even under vmap)."""
    if isinstance(system, AbstractDryFrictionSystem):
        return _locate_contact_switch(lane, system, step, alg)
    active = ~lane.done
    location = alg.event_location
    any_stick = eqxi.unvmap_any(active & (lane.mode == Mode.STICK))
    modef = lane.mode.astype(lane.t.dtype)
    accept, svals, y1 = step.accept, step.svals, step.y1

    def slide_value(s):
        return modef * _horner(step.coeffs[1], s)

    def find_stick():
        def stick_value(s):
            r = _switching_force(system, step.dense(s))
            return jnp.where(
                lane.mode == Mode.STICK, system.stick_bound - jnp.abs(r), slide_value(s)
            )

        r0 = _switching_force(system, lane.x)
        start = jnp.where(
            lane.mode == Mode.STICK, system.stick_bound - jnp.abs(r0), modef * lane.x[1]
        )
        return location.find(stick_value, svals, start, accept)

    has_event, s_event = lax.cond(
        any_stick,
        find_stick,
        lambda: location.find(slide_value, svals, modef * lane.x[1], accept),
    )
    s_end = jnp.where(has_event, s_event, 1.0)  # the event, or the step's end
    theta_end = step.dt * s_end

    def at_event():
        x = step.dense(s_end)
        x = (x[0], jnp.zeros_like(x[1]), *x[2:])
        return (x, *system.after_event(x, lane.mode))

    def no_event():
        # placeholders of the same structure, masked by has_event below
        _, mode_shape, kind_shape, _ = jax.eval_shape(at_event)
        return (
            (y1[0], jnp.zeros_like(y1[1]), *y1[2:]),
            lane.mode.astype(mode_shape.dtype),
            jnp.zeros(kind_shape.shape, kind_shape.dtype),
            step.f1,
        )

    # the event state's creep forces and new field, only in steps with an event
    x_event, mode_after, kind, f_event = lax.cond(
        eqxi.unvmap_any(has_event), at_event, no_event
    )
    t_new = lane.t + theta_end
    x_new = tuple(jnp.where(has_event, a, b) for a, b in zip(x_event, y1))
    return _Switch(has_event, s_end, t_new, x_new, x_event, mode_after, kind, f_event)


def _locate_contact_switch(
    lane: _Lane, system: AbstractDryFrictionSystem, step: _Step, alg: EventDrivenSolver
) -> _Switch:
    """Event location for a system with contacts: the first zero of any of its
    contacts' event functions on the step (`AbstractDryFrictionSystem.event_values`),
    and the system's state, mode and field after it."""
    accept, y1 = step.accept, step.y1

    def find(slipping_only):
        # slipping_only (static): the event functions of slipping contacts, with no
        # branch per evaluation; else each evaluation branches on the stuck forces
        # itself, which measured faster than computing them unconditionally (2x at
        # 512 lanes: the branch keeps XLA from fusing the creep law into every
        # consumer of the forces)
        def values(s):
            return _event_values(
                system, lane.t + step.dt * s, step.dense(s), lane.mode, slipping_only
            )

        start = _event_values(system, lane.t, lane.x, lane.mode, slipping_only)
        return alg.event_location.find_first(values, step.svals, start, accept)

    # the stuck contacts' forces only when some lane of the batch has one (an
    # unbatched predicate, so a real branch under vmap), as in the one-contact case:
    # with the branch inside each evaluation only, a step with no stuck lane paid
    # one branch per sample and per Newton iteration (held vehicle at 64 lanes: 0.71
    # us per lane-step, now 0.55, the wheelset's path 0.36)
    any_stuck = eqxi.unvmap_any(~lane.done & system.any_stuck(lane.mode))
    has_event, s_event, contact = lax.cond(
        any_stuck, lambda: find(False), lambda: find(True)
    )
    s_end = jnp.where(has_event, s_event, 1.0)
    t_new = lane.t + step.dt * s_end

    def at_event():
        return system.event_state(t_new, step.dense(s_end), lane.mode, contact)

    def no_event():
        _, mode_shape, kind_shape, _ = jax.eval_shape(at_event)
        return (
            y1,
            lane.mode.astype(mode_shape.dtype),
            jnp.zeros(kind_shape.shape, kind_shape.dtype),
            step.f1,
        )

    x_event, mode_after, kind, f_event = lax.cond(
        eqxi.unvmap_any(has_event), at_event, no_event
    )
    x_new = tuple(jnp.where(has_event, a, b) for a, b in zip(x_event, y1))
    return _Switch(has_event, s_end, t_new, x_new, x_event, mode_after, kind, f_event)


def _record_saves(lane: _Lane, step: _Step, switch: _Switch, save_ts, opts):
    """The dense output at the save times inside the step (up to the event)."""
    save_index, save_ys = lane.save_index, lane.save_ys
    if opts.num_saves > 0:
        for _ in range(opts.saves_per_step):
            j = jnp.minimum(save_index, opts.num_saves - 1)
            tj = save_ts[j]
            take = step.accept & (save_index < opts.num_saves) & (tj <= switch.t_new)
            s = jnp.clip((tj - lane.t) / step.dt, 0.0, switch.s_end)
            save_ys = _write(save_ys, j, take, _stack(step.dense(s)))
            save_index = save_index + take.astype(save_index.dtype)
    return save_index, save_ys


def _record_event(lane: _Lane, switch: _Switch, opts):
    """The event record: time, state, kind and mode after, while there is room
    (`max_events`; an event past it ends the lane with `max_events_reached`)."""
    overflow = switch.has_event & (lane.num_events >= opts.max_events)
    record = switch.has_event & ~overflow
    ev_t, ev_x, ev_k, ev_m = (
        lane.event_times,
        lane.event_states,
        lane.event_kinds,
        lane.event_modes,
    )
    if opts.record_events:
        i = jnp.minimum(lane.num_events, opts.max_events - 1)
        ev_t = _write(ev_t, i, record, switch.t_new)
        ev_x = _write(ev_x, i, record, _stack(switch.x_event))
        ev_k = _write(ev_k, i, record, switch.kind)
        ev_m = _write(ev_m, i, record, switch.mode_after)
    num_events = lane.num_events + record.astype(lane.num_events.dtype)
    return overflow, record, (ev_t, ev_x, ev_k, ev_m), num_events


def _record_section(
    lane: _Lane,
    system: AbstractFilippovSystem,
    step: _Step,
    switch: _Switch,
    record,
    section: AbstractSection | None,
    transient,
    alg: EventDrivenSolver,
    opts,
):
    """Poincare section points crossed in the step, from `transient` on."""
    sec = (
        lane.section_count,
        lane.section_points,
        lane.section_times,
        lane.section_returns,
        lane.section_last,
    )
    if section is None:
        return sec
    sec_n, sec_x, sec_t, sec_r, sec_last = sec
    if isinstance(section, SystemSection):
        hit = record & system.on_section(switch.x_event, lane.mode, switch.mode_after)
        t_hit, x_hit = switch.t_new, _stack(switch.x_event)
    else:
        dtype = lane.t.dtype
        svals, s_end = step.svals, switch.s_end
        c = jnp.asarray(section.normal, dtype=dtype)
        d = jnp.asarray(section.offset, dtype=dtype)
        height = lambda x: sum(c[i] * x[i] for i in range(len(x))) - d  # noqa: E731
        sthetas = jnp.minimum(svals, lax.stop_gradient(s_end))
        h = height(lax.stop_gradient(step.dense(sthetas)))
        # the step starts at its given state and ends at the one the next step
        # starts from (on an event: ydot = 0 exactly), so no crossing is lost or
        # counted twice at a step boundary
        h = h.at[0].set(height(lane.x))
        h = jnp.where(svals >= s_end, height(lax.stop_gradient(switch.x_new)), h)
        up = (h[:-1] < 0) & (h[1:] >= 0)
        down = (h[:-1] > 0) & (h[1:] <= 0)
        crossing = {1: up, -1: down, 0: up | down}[section.direction]
        hit = jnp.any(crossing) & step.accept
        k_hit = jnp.argmax(crossing)
        sign = jnp.where(up[k_hit], -1.0, 1.0)  # the bracket must go from + to -
        s_hit = alg.event_location.locate_if_any(
            hit, lambda s: sign * height(step.dense(s)), sthetas, sign * h, k_hit
        )
        t_hit = lane.t + step.dt * s_hit
        x_hit = _stack(step.dense(s_hit))
    counted = hit & (t_hit >= transient) & (sec_n < opts.num_sections)
    i = jnp.minimum(sec_n, opts.num_sections - 1)
    sec_x = _write(sec_x, i, counted, x_hit)
    sec_t = _write(sec_t, i, counted, t_hit)
    sec_r = _write(sec_r, i, counted, t_hit - sec_last)
    sec_n = sec_n + counted.astype(sec_n.dtype)
    sec_last = jnp.where(hit, t_hit, sec_last)
    return sec_n, sec_x, sec_t, sec_r, sec_last


# The system's functions that the loop body calls several times (the field at each
# Runge-Kutta stage, the event functions at each sample and root-find iteration) as
# inner jits: traced once per program, and their JVP and batching rules cached with
# them, instead of traced (and transformed) at every call. XLA inlines them again,
# so the compiled program and its results are the same (bitwise, measured); a first
# `hunting_cycle` traced in 3.6 against 4.4 s.
@eqx.filter_jit
def _field(system, x, mode):
    return system.field(x, mode)


@eqx.filter_jit
def _vector_field(system, t, x, mode):
    return system.vector_field(t, x, mode)


@eqx.filter_jit
def _switching_force(system, x):
    return system.switching_force(x)


@eqx.filter_jit
def _event_values(system, t, x, mode, slipping_only):
    return system._event_values(t, x, mode, slipping_only)


def _lane_step(
    lane: _Lane,
    system: AbstractFilippovSystem,
    t_end,
    transient,
    num_target,
    save_ts,
    section: AbstractSection | None,
    alg: EventDrivenSolver,
    opts: _Options,
) -> _Lane:
    """One iteration of the loop for one lane: step and control, event location,
    the records (saves, events, section points), then the status."""
    active = ~lane.done
    timed = isinstance(system, AbstractDryFrictionSystem)
    if timed:
        f = lambda t, x: _vector_field(system, t, x, lane.mode)  # noqa: E731
    else:
        modef = lane.mode.astype(lane.t.dtype)
        f = lambda x: _field(system, x, modef)  # noqa: E731
    step = _take_step(lane, f, t_end, save_ts, alg, opts, timed)
    switch = _locate_switch(lane, system, step, alg)
    save_index, save_ys = _record_saves(lane, step, switch, save_ts, opts)
    overflow, record, events, num_events = _record_event(lane, switch, opts)
    sec_n, sec_x, sec_t, sec_r, sec_last = _record_section(
        lane, system, step, switch, record, section, transient, alg, opts
    )

    # --- status: the end reached, the target count reached, or a failure ---
    accept, finite, proposal = step.accept, step.finite, step.proposal
    num_steps = lane.num_steps + active.astype(jnp.int32)
    reached_end = accept & ~switch.has_event & (step.dt >= step.dt_to_end)
    reached_target = (num_target > 0) & (sec_n >= num_target)
    result = jnp.where(
        active & overflow, RESULTS.max_events_reached._value, lane.result
    )
    out_of_steps = active & ~reached_end & ~reached_target
    out_of_steps = out_of_steps & (num_steps >= opts.max_steps) & (result == 0)
    result = jnp.where(out_of_steps, RESULTS.max_steps_reached._value, result)
    tiny = proposal < 1e-14 * jnp.maximum(1.0, jnp.abs(lane.t))
    too_small = active & ~accept & tiny & (result == 0)
    result = jnp.where(
        too_small,
        jnp.where(
            finite, RESULTS.dt_min_reached._value, RESULTS.nonfinite_state._value
        ),
        result,
    )
    done = lane.done | reached_end | reached_target | (result != 0)

    moved = accept & ~overflow
    keep = lambda new, old: jnp.where(moved, new, old)  # noqa: E731
    has_event = switch.has_event
    f0 = tuple(
        keep(jnp.where(has_event, a, b), c)
        for a, b, c in zip(switch.f_event, step.f1, lane.f0)
    )
    ev_t, ev_x, ev_k, ev_m = events
    return _Lane(
        t=keep(switch.t_new, lane.t),
        x=tuple(keep(a, b) for a, b in zip(switch.x_new, lane.x)),
        f0=f0,
        mode=keep(jnp.where(has_event, switch.mode_after, lane.mode), lane.mode),
        dt=jnp.where(active, proposal, lane.dt),
        dt_max=lane.dt_max,
        done=done,
        result=result,
        num_steps=num_steps,
        num_accepted=lane.num_accepted + accept.astype(jnp.int32),
        num_rejected=lane.num_rejected + (active & ~accept).astype(jnp.int32),
        num_events=num_events,
        save_index=save_index,
        save_ys=save_ys,
        event_times=ev_t,
        event_states=ev_x,
        event_kinds=ev_k,
        event_modes=ev_m,
        section_count=sec_n,
        section_points=sec_x,
        section_times=sec_t,
        section_returns=sec_r,
        section_last=sec_last,
    )


def _init_lane(system, x0, t0, mode0, dt0, save_ts, alg, opts) -> _Lane:
    dtype = x0.dtype
    order = alg.method.order(None)
    nx = x0.shape[-1]
    # a non-finite lane (passed with throw=False) stops at once with its code; its
    # state is replaced so that nothing computed for it is NaN
    bad = ~jnp.all(jnp.isfinite(x0))
    x = tuple(jnp.where(bad, 0.0, x0[i]) for i in range(nx))
    if isinstance(system, AbstractDryFrictionSystem):
        t0 = jnp.asarray(t0, dtype)
        x, mode = system.initial_state(t0, x, mode0)
        f = lambda x: system.vector_field(t0, x, mode)  # noqa: E731
    else:
        start = start_mode(system, x)
        # a stick phase given with |R| >= F_s (start_mode would not stick) is left
        # at once: its exit function F_s - |R| would never change sign
        choose = (mode0 == CHOOSE_MODE) | (
            (mode0 == Mode.STICK) & (start != Mode.STICK)
        )
        mode = jnp.where(choose, start, mode0)
        mode = mode.astype(jnp.int32)
        # a stuck lane is on Sigma: x2 = 0 with no tangent (a perturbed x2 slides
        # back into stick, so the flow does not depend on it to first order)
        x = (x[0], jnp.where(mode == Mode.STICK, 0.0, x[1]), *x[2:])
        f = lambda x: system.field(x, mode.astype(dtype))  # noqa: E731
    dt_max = alg.controller.step_bound(system.fast_rate(x))
    dt_max = lax.stop_gradient(dt_max.astype(dtype))
    dt = jnp.where(dt0 > 0, dt0, _initial_dt(x, f, order, opts.rtol, opts.atol))
    dt = jnp.minimum(dt, dt_max)
    nan = jnp.asarray(jnp.nan, dtype)
    s = opts.num_saves
    e = opts.max_events if opts.record_events else 0
    n = opts.num_sections
    int_m1 = lambda k: jnp.full((k,), -1, jnp.int32)  # noqa: E731
    zero = jnp.asarray(0, jnp.int32)
    return _Lane(
        t=jnp.asarray(t0, dtype),
        x=x,
        f0=f(x),
        mode=mode,
        dt=jnp.asarray(dt, dtype),
        dt_max=dt_max,
        done=bad,
        result=jnp.where(bad, RESULTS.nonfinite_state._value, 0).astype(jnp.int32),
        num_steps=zero,
        num_accepted=zero,
        num_rejected=zero,
        num_events=zero,
        save_index=zero,
        save_ys=jnp.full((s, nx), nan),
        event_times=jnp.full((e,), nan),
        event_states=jnp.full((e, nx), nan),
        event_kinds=int_m1(e),
        event_modes=int_m1(e),
        section_count=zero,
        section_points=jnp.full((n, nx), nan),
        section_times=jnp.full((n,), nan),
        section_returns=jnp.full((n,), nan),
        section_last=nan,
    )


def run_lanes(
    system,
    x0,
    t0,
    t_end,
    mode0,
    dt0,
    transient,
    num_target,
    save_ts,
    section,
    alg: EventDrivenSolver,
    opts: _Options,
    system_per_lane: bool = True,
) -> _Lane:
    """Run a batch of lanes to completion (`_run_lanes`). The controller's `dtmax`
    enters as a traced value: a new one reuses the compiled loop. Under `jax.vmap`
    the vmapped axis joins the lanes (`jaxwheel._engine.batching`)."""
    alg = traced_numbers(alg)
    lanes = (x0, t0, t_end, mode0, dt0, transient, num_target)
    shared = (save_ts, section, alg, opts)
    if x0.shape[0] == 1 and unbatched((system, lanes)):
        return _one_lane(system, lanes, shared, system_per_lane)
    return batched_call(_run_lanes, system, lanes, shared, system_per_lane)


@analysis_jit(bounded=False)  # JAX's own linearization fails on the loop
def _one_lane(system, lanes, shared, system_per_lane):
    # One lane, not under a vmap of its start or parameters (a `simulate`,
    # `poincare` or `return_map` of one start, and its `jax.jacfwd`): compiled with
    # the analyses' classic emitters, which XLA compiles in 2.8 against 6.5 s for a
    # `poincare` (the same run time, 0.07 s). Batches keep XLA's default, which
    # runs them faster (`jaxwheel._misc.compile`).
    return batched_call(_run_lanes, system, lanes, shared, system_per_lane)


@eqx.filter_jit
def _run_lanes(
    system: AbstractFilippovSystem,
    x0,
    t0,
    t_end,
    mode0,
    dt0,
    transient,
    num_target,
    save_ts,
    section: AbstractSection | None,
    alg: EventDrivenSolver,
    opts: _Options,
    system_per_lane: bool = True,
    with_tangents: bool = False,
) -> _Lane:
    """Run a batch of lanes (the leading axis of every argument but `save_ts`,
    `section`, `alg`, `opts`, and of `system` if `system_per_lane`) to completion.
    `mode0 == CHOOSE_MODE` means "choose by the Filippov rules".

    `with_tangents`: the call is differentiated by `jax.jvp` (`batching`). Its loop
    then runs the Runge-Kutta stages as a loop (`_rk_step`, `rolled`), which holds
    the field and its tangents once instead of at each stage (6 for Dopri5): in
    optimised HLO instructions, a first `hunting_cycle` 18695 against 26271,
    `periodic_orbit` 11096 against 23800, `jax.jacfwd(return_map)` 9852 against
    17408 (benchmarks/program_sizes.py; the seconds of first calls fell in most
    paired runs, and later calls moved both ways, neither by more than the
    2-core VM's noise). Without tangents the stages stay unrolled: the
    sweeps run fastest so (each stage fused with the next), and a first `poincare`
    compiled no faster rolled.
    """
    if with_tangents:
        opts = dataclasses.replace(opts, rolled_stages=True)
    num_lanes = x0.shape[0]
    pad = _lane_padding(num_lanes)
    if pad:
        x0, t0, t_end, mode0, dt0, transient, num_target = _pad_lanes(
            (x0, t0, t_end, mode0, dt0, transient, num_target), pad
        )
        if system_per_lane:
            system = _pad_lanes(system, pad)
    s_axis = 0 if system_per_lane else None
    over_lanes = _on_the_lane if num_lanes == 1 else _vmap_lanes
    system = (
        over_lanes(lambda s: s._prepared(), (0,))(system)
        if system_per_lane
        else system._prepared()
    )
    init = over_lanes(_init_lane, (s_axis, 0, 0, 0, 0, None, None, None))(
        system, x0, t0, mode0, dt0, save_ts, alg, opts
    )
    if opts.num_saves > 0:
        at_start = save_ts[None, :] <= t0[:, None]
        first = jnp.where(at_start[..., None], x0[:, None, :], init.save_ys)
        init = eqx.tree_at(
            lambda lane: (lane.save_ys, lane.save_index),
            init,
            (first, jnp.sum(at_start, axis=1).astype(jnp.int32)),
        )

    step = over_lanes(_lane_step, (0, s_axis, 0, 0, 0, None, None, None, None))

    def cond(lanes):
        return jnp.any(~lanes.done)

    def body(lanes):
        return step(
            lanes,
            system,
            t_end,
            transient,
            num_target,
            save_ts,
            section,
            alg,
            opts,
        )

    final = lax.while_loop(cond, body, init)
    final = eqx.tree_at(lambda lane: lane.x, final, jnp.stack(final.x, axis=-1))
    if pad:
        final = jax.tree.map(lambda leaf: leaf[:num_lanes], final)
    return final


def _vmap_lanes(f, in_axes):
    """`f`, written for one lane, over the lanes (the leading axis of the arguments
    whose `in_axes` is 0)."""
    return jax.vmap(f, in_axes=in_axes)


def _on_the_lane(f, in_axes):
    """`_vmap_lanes` for a batch of one lane: `f` on that lane itself, no vmap.
    Tracing the loop under a vmap was the largest part of a first call after XLA's
    compile (a `poincare`: 4.8 s first call with the vmap, 3.9 without;
    `jax.jacfwd(return_map)` 13.7 and 8.5 s). The arithmetic is the same, rounded
    as XLA fuses the unbatched program."""

    def one(*args):
        args = [
            jax.tree.map(lambda a: a[0], x) if axis == 0 else x
            for x, axis in zip(args, in_axes)
        ]
        return jax.tree.map(lambda a: a[None], f(*args))

    return one


def _lane_padding(num_lanes: int) -> int:
    """Lanes to add to a batch of `num_lanes` so that the loop's per-lane arrays are
    not a multiple of 2 kB long.

    XLA places the loop's temporaries back to back in one buffer. With $n$ a
    multiple of 256, every `f64[n]` array is a multiple of 2 kB, so a fusion's 20-30
    operands start at one or two offsets modulo 4 kB, the L1 cache's way size: they
    compete for the same cache sets and the field's fusions ran 2x slower (512
    lanes inside `jax.jit`: 1.6x per step). Eight more lanes (one cache line per
    array) spread the offsets over all sets; the added lanes repeat lane 0, so
    they end with it and never lengthen the loop, and are cut off again.
    """
    return 8 if num_lanes >= 256 and num_lanes % 256 == 0 else 0


def _pad_lanes(tree, pad: int):
    """Every array leaf of `tree` with its first lane repeated `pad` times at the
    end of its leading (lane) axis."""

    def extend(leaf):
        return jnp.concatenate(
            [leaf, jnp.broadcast_to(leaf[:1], (pad, *leaf.shape[1:]))], axis=0
        )

    return jax.tree.map(lambda leaf: extend(leaf) if eqx.is_array(leaf) else leaf, tree)
