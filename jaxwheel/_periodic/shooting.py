r"""Shooting in JAX: the kernels and the one damped Newton of every periodic-orbit task.

A period-$k$ orbit is a fixed point of the $k$-th return map on the section
$\{x_2 = 0,\ x_1 \ge 0\}$ reached from $x_2 > 0$, in the section coordinates
$z = (x_1, x_3, x_4)$ (for the wheelset $(y, \psi, \dot\psi)$), or any system's own
section (`on_section`) in its coordinates (`section_state`, `section_coordinates`:
$n - 1$ of them for $n$ states), at the value $\mu$ of one parameter (a lens
`where`, the speed by default):

$$F(z, \mu) = P^k(z; \mu) - z = 0 .$$

**The kernel.** One integration over $k$ returns from $z$ gives $F$, the Jacobian
$[D_zP^k - I,\ \partial_\mu P^k]$ (forward mode through the event-driven flow: $n$
tangents, switch-time sensitivities included) and the measures of one period: the
period $T$, the amplitude $\max y$ over the section points, the stick time, the
number of stick segments, and the signed arrival margin
$\min_{\text{arrivals}} (sR - F_s)/F_s$ ($s$ the side arrived from: negative when
the damper sticks at some arrival, zero at a crossing-sliding bifurcation).

**The Newton iteration.** With one linear condition $c\cdot u = d$ on
$u = (z, \mu)$, which selects the problem (a fixed parameter, $c = e_\mu$; a fixed
amplitude, $c = e_1$; a pseudo-arclength hyperplane, $c$ the tangent), Newton's
step solves the bordered system

$$\begin{bmatrix} D_zP^k - I & \partial_\mu P^k \\ c^T \end{bmatrix}\Delta u
  = -\begin{bmatrix} F \\ c\cdot u - d \end{bmatrix},$$

shortened to at most `max_step` times $\max(|z_i|, \text{floor})$ componentwise, and
damped by backtracking: a trial $u + \lambda\Delta u$ is accepted when it returns to
the section and its weighted residual
$\|F_i/(\text{atol} + \text{rtol}|z_i|)\|_\infty$ falls by the Armijo factor
$1 - 10^{-4}\lambda$ (or is already converged); otherwise $\lambda$ halves, eight
times at most. Converged when the weighted residual is at most 1 (Deuflhard,
*Newton Methods for Nonlinear Problems*, 2004, ch. 3).

**Two drivers of one iteration** (`_newton_update`). `newton` is a `lax.while_loop`
whose body evaluates the kernel once, so the compiled program holds one copy of it;
it is traceable (`hunting_cycle`, the critical speed, under `jax.vmap` and
`jax.grad`). `newton_on_host` iterates from Python for the host-driven analyses
(`periodic_orbit`, the continuation of cycles): each iteration is one run of the
host kernel `_kernel`, the integration with tangents that their analysis of the
converged orbit (monodromy, events) runs anyway, so a periodic orbit compiles one
integration instead of two (a first `periodic_orbit` 14.6 against 24.2 s).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from .._engine.friction_system import AbstractDryFrictionSystem
from .._engine.integrate import _Options, run_lanes
from .._engine.poincare import section_state
from .._engine.sections import SystemSection
from .._engine.simulate import broadcast_inputs
from .._engine.solution import RESULTS
from .._engine.solver import EventDrivenSolver
from .._engine.system import (
    AbstractFilippovSystem,
    as_system,
    CHOOSE_MODE,
    SigmaKind,
    start_mode,
    state_size,
)
from .._misc.compile import analysis_jit
from .._misc.custom_types import Array, Bool, Float, Int
from .._misc.repr import pretty_repr
from .._misc.traced import traced_numbers


_Z = np.array([0, 2, 3])  # the wheelset's section coordinates in the state
_MAX_HALVINGS = 8  # backtracking: lambda >= 2^-8


def to_section_state(params, z):
    """The state of section coordinates `z`: a system's own `section_state`, the
    wheelset's [`jaxwheel.section_state`][] for its parameters."""
    if isinstance(params, AbstractFilippovSystem):
        return params.section_state(z)
    return section_state(z)


def to_section_coordinates(params, x):
    """The section coordinates of the state `x` (a point of the section): the
    inverse of `to_section_state`; the wheelset's are `x[_Z]`."""
    if isinstance(params, AbstractFilippovSystem):
        return params.section_coordinates(x)
    return x[..., _Z]


def section_index(params):
    """The indices of the section coordinates in the state where they are
    components of it (the default section maps: $z$ is $x$ without $x_2$), else
    None (a system's own maps, taken through their Jacobians)."""
    if not isinstance(params, AbstractFilippovSystem):
        return _Z
    default = (
        type(params).section_state is AbstractFilippovSystem.section_state
        and type(params).section_coordinates
        is AbstractFilippovSystem.section_coordinates
    )
    n = state_size(params)
    return np.array([0, *range(2, n)]) if default else None


def section_tangent(params, dx, x_out):
    r"""Tangents `dx` of states (last axis $n$) at the section point `x_out` in
    section coordinates: $C(x_{\text{out}})\,dx$, $C$ the Jacobian of
    `section_coordinates` (a selection for the default maps)."""
    dx = np.asarray(dx)
    index = section_index(params)
    if index is not None:
        return dx[..., index]
    c = jax.jacfwd(params.section_coordinates)(jnp.asarray(x_out, dtype=float))
    return dx @ np.asarray(c).T


def section_jacobian(params, jx, z, x_out):
    r"""$\partial z_{\text{out}}/\partial z$ from the state Jacobian
    $J = \partial x_{\text{out}}/\partial x_0$ (rows the output components):
    $C(x_{\text{out}})\,J\,S(z)$ with $S$, $C$ the Jacobians of the section maps
    (a selection of rows and columns for the default maps)."""
    jx = np.asarray(jx)
    index = section_index(params)
    if index is not None:
        return jx[index][:, index]
    s = jax.jacfwd(params.section_state)(jnp.asarray(z, dtype=float))
    return section_tangent(params, jx.T, x_out).T @ np.asarray(s)


@pretty_repr
class Shooting(eqx.Module):
    r"""Shooting by Newton's method on $F(z) = P^k(z) - z$ (module docstring of
    `jaxwheel._periodic.shooting`).

    Each iteration integrates once, returning $P^k(z)$ and $D_zP^k$ together (forward
    mode); the step $\Delta z = -(D_zP^k - I)^{-1}F$ is shortened to at most
    `max_step` times $\max(|z|, \text{floor})$ componentwise, and halved while the
    trial point does not return to the section or does not lower the weighted
    residual (backtracking). Converged when the weighted residual
    $\|F_i/(\text{atol} + \text{rtol}|z_i|)\|_\infty \le 1$.

    **Arguments:**

    - `rtol`, `atol`: tolerances of the integrator. The map's Jacobian is accurate to
        about 1e-3 relative at 1e-7 and 1e-6 at 1e-10.
    - `newton_rtol`, `newton_atol`: convergence test of the residual.
    - `max_iterations`: Newton iterations.
    - `max_step`: the damping bound above.
    - `t_max`: time allowed per return to the section [s].
    - `trivial_tolerance`: above this distance of the trivial monodromy multiplier
        from 1, a warning says the multipliers (and bifurcations detected from them)
        are not trustworthy.
    - `solver`: the event-driven integrator.
    - `max_steps`, `max_events`: limits of one integration (`max_events` is the size
        of the event record, so a new value compiles again).
    """

    rtol: float = 1e-10
    atol: float = 1e-10
    newton_rtol: float = 1e-9
    newton_atol: float = 1e-12
    max_iterations: int = 30
    max_step: float = 0.5
    t_max: float = 20.0
    trivial_tolerance: float = 1e-4
    solver: EventDrivenSolver = EventDrivenSolver()
    max_steps: int = eqx.field(default=1_000_000, static=True)
    max_events: int = eqx.field(default=4096, static=True)

    def __check_init__(self):
        if not (0 < self.rtol < 1 and 0 < self.atol < 1):
            raise ValueError("Shooting tolerances must lie in (0, 1).")
        if not (self.max_iterations >= 1 and self.max_step > 0 and self.t_max > 0):
            raise ValueError("Shooting needs max_iterations >= 1, max_step, t_max > 0.")

    def _options(self, k: int) -> _Options:
        return _Options(
            rtol=self.rtol,
            atol=self.atol,
            max_steps=self.max_steps,
            max_events=int(self.max_events),
            num_saves=0,
            record_events=True,
            num_sections=int(k),
        )

    def _run(
        self,
        x0,
        params,
        dparams,
        *,
        t_end,
        k,
        transient=0.0,
        num_target=None,
        mode0=CHOOSE_MODE,
    ):
        out = _kernel(
            jnp.asarray(x0, dtype=float),
            params,
            dparams,
            jnp.asarray(t_end, dtype=float),
            jnp.asarray(transient, dtype=float),
            jnp.asarray(k if num_target is None else num_target, dtype=jnp.int32),
            jnp.asarray(mode0, dtype=jnp.int32),
            self.solver,
            self._options(k),
        )
        return _Run(out)

    def _weights(self, z):
        return self.newton_atol + self.newton_rtol * np.abs(z)


def run_lane(x0, params, t_end, transient, num_target, solver, opts, mode0=CHOOSE_MODE):
    """One lane of the integrator from the state `x0` at t = 0 (mode by the
    Filippov rules, or `mode0`), stopping at `t_end` or after `num_target` section
    points recorded from `transient` on."""
    one = lambda v, dtype=x0.dtype: jnp.reshape(jnp.asarray(v, dtype), (1,))  # noqa: E731
    # the entries (periodic_orbit, hunting_cycle, ...) checked the parameters: no
    # runtime check here, so the shooting kernels hold no host callback (cacheable)
    _, _, system, flat_x0, per_lane = broadcast_inputs(params, x0[None], check=False)
    lanes = run_lanes(
        system,
        flat_x0,
        one(0.0),
        one(t_end),
        jnp.full((1,), mode0, jnp.int32),
        one(0.0),
        one(transient),
        one(num_target, jnp.int32),
        jnp.zeros((0,), x0.dtype),
        SystemSection(),
        solver,
        opts,
        per_lane,
    )
    return jtu.tree_map(lambda a: a[0], lanes)


class _RunOutput(eqx.Module):
    # One lane of the integrator with n + 1 forward-mode tangents: index 0..n-1 of
    # the leading tangent axis are the state directions e_0..e_{n-1} of x0, index n
    # the parameter direction.
    x: Array
    t: Array
    mode: Array
    result: Array
    count: Array
    points: Array
    times: Array
    num_events: Array
    event_times: Array
    event_states: Array
    event_kinds: Array
    event_modes: Array
    event_force: Array
    mode0: Array
    dx: Array
    dpoints: Array
    dtimes: Array
    devent_states: Array
    devent_times: Array


def _parts(x):
    return tuple(x[..., i] for i in range(x.shape[-1]))


@analysis_jit
def _kernel(x0, params, dparams, t_end, transient, num_target, mode0, solver, opts):
    def run(x0, params):
        lanes = run_lane(x0, params, t_end, transient, num_target, solver, opts, mode0)
        diff = (
            lanes.x,
            lanes.t,
            lanes.section_points,
            lanes.section_times,
            lanes.event_states,
            lanes.event_times,
        )
        aux = (
            lanes.mode,
            lanes.result,
            lanes.section_count,
            lanes.num_events,
            lanes.event_kinds,
            lanes.event_modes,
        )
        return diff, aux

    n = x0.shape[-1]
    basis = jnp.eye(n, dtype=x0.dtype)
    dx0 = jnp.concatenate([basis, jnp.zeros((1, n), x0.dtype)])
    zero = jtu.tree_map(jnp.zeros_like, dparams)
    dps = jtu.tree_map(lambda z, d: jnp.stack([z] * n + [d]), zero, dparams)

    def tangent(dx, dp):
        return jax.jvp(run, (x0, params), (dx, dp), has_aux=True)

    primal, tangents, aux = jax.vmap(tangent, out_axes=(None, 0, None))(dx0, dps)
    x, t, points, times, ev_x, ev_t = primal
    mode, result, count, num_events, kinds, modes = aux
    system = as_system(params, check=False)
    force = system.switching_force(_parts(jnp.where(jnp.isfinite(ev_x), ev_x, 0.0)))
    return _RunOutput(
        x=x,
        t=t,
        mode=mode,
        result=result,
        count=count,
        points=points,
        times=times,
        num_events=num_events,
        event_times=ev_t,
        event_states=ev_x,
        event_kinds=kinds,
        event_modes=modes,
        event_force=force,
        mode0=jnp.where(mode0 == CHOOSE_MODE, start_mode(system, _parts(x0)), mode0),
        dx=tangents[0],
        dpoints=tangents[2],
        dtimes=tangents[3],
        devent_states=tangents[4],
        devent_times=tangents[5],
    )


class _Run:
    """A kernel run on the host (numpy), events cut to their count."""

    def __init__(self, out: _RunOutput):
        # slice on the host: a device slice would compile once per event count
        out = jtu.tree_map(np.asarray, out)
        self.padded = out  # the kernel's fixed-length record, for jitted consumers
        n = int(out.num_events)
        self.x = out.x
        self.t = float(out.t)
        self.mode = int(out.mode)
        self.result = int(out.result)
        self.count = int(out.count)
        self.points = out.points
        self.times = out.times
        self.event_times = out.event_times[:n]
        self.event_states = out.event_states[:n]
        self.event_kinds = out.event_kinds[:n]
        self.event_modes = out.event_modes[:n]
        self.event_force = out.event_force[:n]
        self.mode0 = int(out.mode0)
        self.dx = out.dx
        self.dpoints = out.dpoints
        self.dtimes = out.dtimes
        self.devent_states = out.devent_states[:, :n]
        self.devent_times = out.devent_times[:, :n]

    @property
    def ok(self) -> bool:
        return self.result == 0

    def previous_modes(self) -> np.ndarray:
        """The mode before each event."""
        return np.concatenate([[self.mode0], self.event_modes[:-1]]).astype(int)


def at(params, where, mu):
    """`params` with `where(params)` set to `mu` (unchanged where `where` is None)."""
    if where is None:
        return params
    return eqx.tree_at(where, params, jnp.asarray(mu, dtype=jnp.result_type(float)))


class PeriodEvents(eqx.Module):
    """The events of one period started at a section point, per event (the one
    definition of the stick segments and arrivals that every result reports).

    For a system with contacts ([`jaxwheel.AbstractDryFrictionSystem`][], $m$
    contacts) `entry` and `duration` are per event and contact, shape `(e, m)`
    (contact $i$ enters stick at that event, and stays stuck that long), and the
    arrival fields are those of the event's contact: the one slipping before the
    event that arrived at its surface."""

    valid: Bool[Array, " e"]  # the event lies in (0, T]
    entry: Bool[Array, " e"]  # it enters stick
    arrival: Bool[Array, " e"]  # it is an arrival on Sigma (from slip)
    previous: Int[Array, " e"]  # the mode before it (of the event's contact)
    duration: Float[Array, " e"]  # how long the mode it enters lasts
    arrival_force: Float[Array, " e"]  # s R - F_s [N], s the side arrived from
    bound: Float[Array, " e"]  # F_s of the event's contact
    contact: Int[Array, " e"]  # the contact that arrived (0: the wheelset), else -1


def period_events(times, modes, states, num_events, mode0, period, system, kinds):
    r"""[`PeriodEvents`] from an event record (arrays of any length, the first
    `num_events` valid; numpy or traced). A stick entered at $T$ lasts as long as
    the one the period started in (periodicity); $sR - F_s < 0$ at an arrival
    means the damper sticks there, $= 0$ a crossing-sliding bifurcation. `kinds`
    (the events' [`jaxwheel.SigmaKind`][]) tell arrivals from the ends of stick
    phases for systems with contacts."""
    if isinstance(system, AbstractDryFrictionSystem):
        return _contact_period_events(
            times, modes, states, num_events, mode0, period, system, kinds
        )
    times = jnp.asarray(times)
    modes = jnp.asarray(modes)
    states = jnp.asarray(states)
    mode0 = jnp.asarray(mode0, modes.dtype)
    e = times.shape[0]
    valid = (jnp.arange(e) < num_events) & (times <= period * (1 + 1e-12))
    times = jnp.where(valid, times, 0.0)
    first_end = jnp.where(mode0 == 0, times[0], 0.0) if e else 0.0
    nxt_valid = jnp.concatenate([valid[1:], jnp.zeros((1,), bool)])[:e]
    nxt = jnp.concatenate([times[1:], jnp.zeros((1,), times.dtype)])[:e]
    duration = jnp.where(nxt_valid, nxt - times, first_end)
    previous = jnp.concatenate([mode0[None], modes[:-1]])[:e]
    states = jnp.where(valid[:, None], states, 0.0)
    n = states.shape[-1]
    force = jax.vmap(lambda x: system.switching_force(tuple(x[i] for i in range(n))))(
        states
    )
    return PeriodEvents(
        valid=valid,
        entry=valid & (modes == 0),
        arrival=valid & (previous != 0),
        previous=previous,
        duration=duration,
        arrival_force=previous * force - system.stick_bound,
        bound=jnp.broadcast_to(jnp.asarray(system.stick_bound, times.dtype), (e,)),
        contact=jnp.where(valid & (previous != 0), 0, -1),
    )


def _contact_period_events(
    times, modes, states, num_events, mode0, period, system, kinds
):
    r"""`period_events` for a system with $m$ contacts. An event is an arrival
    unless its kind is a leaving one; its contact is the one, slipping before it,
    nearest its surface (the engine puts it exactly there), and the arrival force
    is $s_iR_i - F_{s,i}$ with $R_i$ the force that holds contact $i$, the others
    in their modes before the event (the engine's rule). Contact $i$ enters stick
    at every event where its mode goes from slip to 0 (ties included); it stays
    stuck until the next event that releases it, or, stuck at $T$, until the first
    release after 0 plus $T$ minus its entry (periodicity)."""
    times = jnp.asarray(times)
    modes = jnp.asarray(modes)
    states = jnp.asarray(states)
    kinds = jnp.asarray(kinds)
    mode0 = jnp.asarray(mode0, modes.dtype)
    e = times.shape[0]
    n = states.shape[-1]
    m = system.num_contacts
    valid = (jnp.arange(e) < num_events) & (times <= period * (1 + 1e-12))
    times = jnp.where(valid, times, 0.0)
    states = jnp.where(valid[:, None], states, 0.0)
    codes = jnp.concatenate([mode0[None], modes[:-1]])[:e]
    before = system.contact_modes(codes)  # (e, m)
    after = system.contact_modes(jnp.where(valid, modes, mode0))
    start = system.contact_modes(mode0)  # (m,)
    bounds = jnp.broadcast_to(jnp.asarray(system.stick_bound, times.dtype), (m,))

    def arrival_of(t, x, s):
        x = tuple(x[i] for i in range(n))
        v = system.sliding_velocity(t, x)
        dist = jnp.stack(
            [jnp.where(s[i] != 0, jnp.abs(v[i]), jnp.inf) for i in range(m)]
        )
        i = jnp.argmin(dist)
        held = tuple(jnp.where(i == j, 0, s[j]) for j in range(m))
        r = jnp.stack(system._forces(t, x, held)[0])[i]
        side = s[i]
        bound = bounds[i]
        return side, side.astype(r.dtype) * r - bound, bound, jnp.isfinite(dist[i]), i

    side, force, bound, slipping, contact = jax.vmap(arrival_of)(times, states, before)
    leaving = (kinds == SigmaKind.LEAVING_UP) | (kinds == SigmaKind.LEAVING_DOWN)
    arrival = valid & ~leaving & slipping
    entry = valid[:, None] & (before != 0) & (after == 0)
    # the next release of each contact after each event (inf: none in the period)
    release = jnp.where(valid[:, None] & (after != 0), times[:, None], jnp.inf)
    release = jnp.concatenate([release, jnp.full((1, m), jnp.inf, times.dtype)])
    upto = jax.lax.cummin(release, axis=0, reverse=True)
    later, first = upto[1:], upto[0]  # after each event; the first after 0
    wrap = jnp.where(start == 0, period + first, period)
    duration = jnp.where(jnp.isfinite(later), later, wrap[None]) - times[:, None]
    return PeriodEvents(
        valid=valid,
        entry=entry,
        arrival=arrival,
        previous=jnp.where(arrival, side, 0).astype(modes.dtype),
        duration=duration,
        arrival_force=force,
        bound=bound,
        contact=jnp.where(arrival, contact, -1),
    )


def measure(z, params, k: int, sh: Shooting, live=True):
    r"""One period from the section point `z`: the differentiable values
    `(F, T, amplitude, stick_time)` and undifferentiated diagnostics
    `(ok, num_stick, margin, closeness)`: the signed arrival margin of the module
    docstring and $\min |sR - F_s|/F_s$. A lane that is not `live` (finished, in a
    vmapped loop) integrates for no time: under `vmap` every lane runs the body."""
    x0 = to_section_state(params, z)
    t_end = jnp.where(live, k * sh.t_max, 0.0)
    lane = run_lane(x0, params, t_end, 0.0, k, sh.solver, sh._options(k))
    ok = (lane.result == 0) & (lane.section_count >= k)
    points = jnp.where(ok, lane.section_points, 0.0)
    period = jnp.where(ok, lane.section_times[k - 1], 1.0)
    residual = to_section_coordinates(params, points[k - 1]) - z
    amplitude = jnp.max(points[:, 0])

    system = as_system(params, check=False)
    mode0 = start_mode(system, tuple(x0[i] for i in range(x0.shape[-1])))
    ev = period_events(
        lane.event_times,
        lane.event_modes,
        lane.event_states,
        lane.num_events,
        mode0,
        period,
        system,
        lane.event_kinds,
    )
    entry = ev.entry
    stick = jnp.sum(jnp.where(entry, ev.duration, 0.0))
    relative = ev.arrival_force / jnp.maximum(ev.bound, 1e-300)
    # signed: > 0 when every arrival crosses, < 0 when one sticks
    margin = jnp.min(jnp.where(ev.arrival, relative, jnp.inf))
    # unsigned: how close the event sequence is to changing
    closeness = jnp.min(jnp.where(ev.arrival, jnp.abs(relative), jnp.inf))
    diagnostics = (
        ok,
        jnp.sum(entry).astype(jnp.int32),
        jax.lax.stop_gradient(margin),
        jax.lax.stop_gradient(closeness),
    )
    return (residual, period, amplitude, stick), diagnostics


class CycleEval(eqx.Module):
    r"""The kernel at one $u = (z, \mu)$ (module docstring)."""

    residual: Float[Array, " 3"]
    jacobian: Float[Array, "3 4"]  # d F / d(z, mu)
    period: Float[Array, ""]
    amplitude: Float[Array, ""]
    stick_time: Float[Array, ""]
    num_stick: Int[Array, ""]
    margin: Float[Array, ""]
    closeness: Float[Array, ""]
    ok: Bool[Array, ""]
    # with `evaluate(..., dparams=...)`: the JVPs of (F, T, amplitude, stick time)
    # along the state directions of z, then along `dparams`, on a trailing axis
    columns: tuple | None = None


def evaluate(
    u, params, where, k: int, sh: Shooting, live=True, dparams=None
) -> CycleEval:
    """$F$, its Jacobian in $(z, \\mu)$ and the period's measures at `u`.

    With `dparams` (parameter tangents on a leading axis, `where` None), the
    forward pass carries the state directions of $z$ and then `dparams` instead of
    $(z, \\mu)$'s (the $\\mu$ column, zero where `where` is None, is not computed),
    and `columns` holds the JVPs of all four measures along them: a Newton on such
    evaluations ends with the implicit derivative's columns (`hunting_cycle`), and
    the differentiated program holds one integration with tangents, not two."""
    if dparams is not None:
        if where is not None:
            # that path differentiates `params` as given: it never sets mu
            raise ValueError("evaluate: dparams needs where=None.")
        return _evaluate_with_parameters(u, params, k, sh, live, dparams)
    nz = u.shape[-1] - 1
    # without `where`, F does not depend on mu: its column is zero, not computed
    basis = jnp.eye(nz + (where is not None), nz + 1, dtype=u.dtype)

    def f(v):
        out, diag = measure(v[:-1], at(params, where, v[-1]), k, sh, live)
        return out, diag

    def jvp(d):
        return jax.jvp(f, (u,), (d,), has_aux=True)

    values, columns, diag = jax.vmap(jvp, out_axes=(None, 0, None))(basis)
    jac = columns[0].T
    if where is None:
        jac = jnp.concatenate([jac, jnp.zeros((nz, 1), u.dtype)], axis=1)
    return _cycle_eval(values, diag, jac)


def _cycle_eval(values, diag, jac, columns=None) -> CycleEval:
    residual, period, amplitude, stick = values
    ok, num_stick, margin, closeness = diag
    return CycleEval(
        residual=jnp.where(ok, residual, jnp.inf),
        jacobian=jnp.where(ok, jac, 0.0),
        period=period,
        amplitude=amplitude,
        stick_time=stick,
        num_stick=num_stick,
        margin=margin,
        closeness=closeness,
        ok=ok,
        columns=columns,
    )


def _evaluate_with_parameters(u, params, k, sh, live, dparams) -> CycleEval:
    nz = u.shape[-1] - 1
    n = jtu.tree_leaves(dparams)[0].shape[0]
    du = jnp.concatenate(
        [jnp.eye(nz, nz + 1, dtype=u.dtype), jnp.zeros((n, nz + 1), u.dtype)]
    )
    dp = jtu.tree_map(
        lambda b: jnp.concatenate([jnp.zeros((nz,) + b.shape[1:], b.dtype), b]),
        dparams,
    )

    def f(v, p):
        return measure(v[:-1], p, k, sh, live)

    def jvp(d):
        return jax.jvp(f, (u, params), d, has_aux=True)

    values, columns, diag = jax.vmap(jvp, out_axes=(None, 0, None))((du, dp))
    jac = jnp.concatenate([columns[0][:nz].T, jnp.zeros((nz, 1), u.dtype)], axis=1)
    return _cycle_eval(
        values, diag, jac, tuple(jnp.moveaxis(c, 0, -1) for c in columns)
    )


def hold_rows(a, rhs, hold, shift=0):
    r"""The linear system `a x = rhs` with the rows of the held section coordinates
    `hold` (a tuple of indices) replaced by $x_{i - \text{shift}} = 0$ (`shift`: how
    many leading coordinates the columns of `a` lack). A coordinate that the map
    leaves unchanged (an idle state: a held body's position) is a row of zeros of
    $D_zP - I$: held, the system is regular again."""
    if not hold:
        return a, rhs
    index = np.asarray(hold)
    eye = jnp.eye(a.shape[1], dtype=a.dtype)
    return a.at[index].set(eye[index - shift]), rhs.at[index].set(0.0)


def weighted_residual(ev: CycleEval, u, sh: Shooting, hold=()):
    scale = sh.newton_atol + sh.newton_rtol * jnp.abs(u[:-1])
    ratio = jnp.abs(ev.residual) / scale
    if hold:  # not solved for: their residual is not asked to vanish
        ratio = ratio.at[np.asarray(hold)].set(0.0)
    return jnp.where(ev.ok, jnp.max(ratio), jnp.inf)


class NewtonSolution(eqx.Module):
    """The damped Newton's result (module docstring)."""

    u: Float[Array, " 4"]
    eval: CycleEval
    steps: Int[Array, ""]  # accepted Newton steps
    evaluations: Int[Array, ""]
    result: Int[Array, ""]  # a RESULTS value (shooting's)


def _direction(ev: CycleEval, u, c, d, sh: Shooting, hold=()):
    a = jnp.concatenate([ev.jacobian, c[None]], axis=0)
    rhs = -jnp.concatenate([ev.residual, (c @ u - d)[None]])
    a, rhs = hold_rows(a, rhs, hold)
    du = jnp.linalg.solve(a, rhs)
    du = jnp.where(jnp.all(jnp.isfinite(du)), du, 0.0)
    z = u[:-1]
    floor = 1e-2 * jnp.max(jnp.abs(z)) + 1e-12
    bound = sh.max_step * jnp.concatenate(
        [jnp.maximum(jnp.abs(z), floor), jnp.maximum(jnp.abs(u[-1:]), 1.0)]
    )
    scale = jnp.minimum(1.0, jnp.min(bound / jnp.maximum(jnp.abs(du), 1e-300)))
    return scale * du


_RUNNING, _DONE, _FAILED, _NO_FLOW = 0, 1, 2, 3


def _newton_start(u0, ev0, active):
    """The loop state `(u, ev, du, lam, steps, evals, status)` before the first
    evaluation (which is at `u0` itself)."""
    zero = jnp.asarray(0, jnp.int32)
    status = jnp.where(active, _RUNNING, _FAILED).astype(jnp.int32)
    return (u0, ev0, jnp.zeros_like(u0), jnp.asarray(1.0, u0.dtype), zero, zero, status)


def _newton_trial(carry):
    """Where the next evaluation is: `u` first, then `u + lam du`."""
    u, _, du, lam, _, evals, _ = carry
    return jnp.where(evals == 0, u, u + lam * du)


def _newton_update(carry, trial, ev_t, c, d, sh: Shooting, hold, max_iterations):
    """One iteration after the evaluation `ev_t` at `trial`: accept or halve, the
    next direction, the status; returns the new loop state and whether `trial` was
    accepted. `ev_t` needs `residual`, `jacobian` and `ok` (a `CycleEval` or a
    `Linearization`)."""
    u, ev, du, lam, steps, evals, status = carry
    first = evals == 0
    norm = jnp.where(first, jnp.inf, weighted_residual(ev, u, sh, hold))
    norm_t = weighted_residual(ev_t, trial, sh, hold)
    accept = ev_t.ok & (first | (norm_t <= (1 - 1e-4 * lam) * norm) | (norm_t <= 1))
    constraint_ok = jnp.abs(c @ trial - d) <= 1e-10 * (
        jnp.abs(d) + jnp.abs(c) @ jnp.abs(trial)
    )
    converged = accept & (norm_t <= 1) & constraint_ok
    new_u = jnp.where(accept, trial, u)
    new_ev = jtu.tree_map(lambda a, b: jnp.where(accept, a, b), ev_t, ev)
    new_du = jnp.where(accept, _direction(ev_t, trial, c, d, sh, hold), du)
    new_steps = steps + (accept & ~first).astype(jnp.int32)
    new_lam = jnp.where(accept, 1.0, 0.5 * lam)
    status = jnp.where(
        converged,
        _DONE,
        jnp.where(
            first & ~ev_t.ok,
            _NO_FLOW,
            jnp.where(
                (new_lam < 2.0**-_MAX_HALVINGS) | (new_steps >= max_iterations),
                _FAILED,
                _RUNNING,
            ),
        ),
    )
    status = status.astype(jnp.int32)
    return (new_u, new_ev, new_du, new_lam, new_steps, evals + 1, status), accept


def _newton_solution(carry) -> NewtonSolution:
    u, ev, _, _, steps, evals, status = carry
    result = jnp.where(
        status == _DONE,
        RESULTS.successful._value,
        jnp.where(
            status == _NO_FLOW,
            RESULTS.flow_failed._value,
            RESULTS.newton_failed._value,
        ),
    )
    return NewtonSolution(u=u, eval=ev, steps=steps, evaluations=evals, result=result)


def newton(
    u0,
    c,
    d,
    params,
    where,
    k: int,
    sh: Shooting,
    active=True,
    max_iterations=None,
    hold=(),
    dparams=None,
) -> NewtonSolution:
    r"""Damped Newton on $\{F(u) = 0,\ c\cdot u = d\}$ from `u0` (module docstring).
    Traceable: `u0`, `c`, `d` and `params` may be batched or traced; a lane that is
    not `active` returns at once (result `newton_failed`). `max_iterations` (traced
    allowed) overrides `sh.max_iterations`. The section coordinates `hold` (a tuple
    of indices) stay at their values in `u0` (`hold_rows`). `dparams`: parameter
    tangents carried by every evaluation (`evaluate`)."""
    if max_iterations is None:
        max_iterations = sh.max_iterations
    u0 = jnp.asarray(u0, dtype=float)
    c = jnp.asarray(c, dtype=u0.dtype)
    d = jnp.asarray(d, dtype=u0.dtype)
    empty = jax.eval_shape(lambda: evaluate(u0, params, where, k, sh, dparams=dparams))
    ev0 = jtu.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), empty)

    def body(carry):
        trial = _newton_trial(carry)
        live = carry[-1] == _RUNNING
        ev_t = evaluate(trial, params, where, k, sh, live, dparams)
        return _newton_update(carry, trial, ev_t, c, d, sh, hold, max_iterations)[0]

    carry = _newton_start(u0, ev0, active)
    carry = jax.lax.while_loop(lambda carry: carry[-1] == _RUNNING, body, carry)
    return _newton_solution(carry)


class Linearization(eqx.Module):
    r"""$F$ and $[D_zP^k - I,\ \partial_\mu P^k]$ at one $u$, evaluated on the host
    (`newton_on_host`); a failed evaluation has $F = \infty$ and a zero Jacobian, as
    in `evaluate`."""

    residual: Float[Array, " m"]
    jacobian: Float[Array, "m m+1"]
    ok: Bool[Array, ""]


@analysis_jit
def _host_iteration(carry, trial, lin, c, d, sh: Shooting, hold, max_iterations):
    carry, accept = _newton_update(carry, trial, lin, c, d, sh, hold, max_iterations)
    return carry, accept, _newton_trial(carry), _newton_solution(carry)


def newton_on_host(u0, c, d, linearize, sh: Shooting, hold=()):
    r"""The damped Newton of `newton`, iterated from the host: `linearize(u)` returns
    a `Linearization` and any payload of its own (a `_MapEval`: one run of the
    shooting kernel `_kernel`, the integration that a periodic orbit's analysis runs
    too, so the orbit compiles one integration, not two). The iteration's own
    arithmetic is the same function as `newton`'s, in one small kernel with traced
    tolerances. Returns the `NewtonSolution` (its `eval` a `Linearization`) and the
    payload of its `u` (of the first evaluation where none was accepted)."""
    u0 = np.asarray(u0, dtype=float)
    m = u0.shape[-1] - 1
    ev0 = Linearization(
        residual=np.zeros((m,)), jacobian=np.zeros((m, m + 1)), ok=np.asarray(False)
    )
    # `_newton_start`'s state, built on the host: eager jnp operations would each
    # compile a kernel of their own
    zero = np.asarray(0, np.int32)
    running = np.asarray(_RUNNING, np.int32)  # an array: a numpy scalar is static
    carry = (u0, ev0, np.zeros_like(u0), np.asarray(1.0), zero, zero, running)
    args = (
        np.asarray(c, dtype=float),
        np.asarray(d, dtype=float),
        traced_numbers(sh),
        tuple(hold),
        np.asarray(sh.max_iterations, np.int32),
    )
    trial, payload = u0, None
    while True:  # `newton`'s while_loop; the start state is running
        lin, out = linearize(np.asarray(trial))
        carry, accept, trial, solution = _host_iteration(carry, trial, lin, *args)
        if payload is None or bool(accept):
            payload = out
        if int(carry[-1]) != _RUNNING:
            return solution, payload
