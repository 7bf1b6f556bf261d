r"""Periodic orbits of the wheelset: shooting on the Poincare return map, Floquet
multipliers, and the theory behind the continuation of cycles and their bifurcations
(`jaxwheel._periodic.cycle_continuation`, `jaxwheel._periodic.branch_switching`).

**The fixed-point problem.** A period-$k$ orbit is a fixed point of the $k$-th iterate
of the paper's return map (see [`jaxwheel.return_map`][]) on the section
$\{\dot y = 0,\ y \ge 0\}$ reached from $\dot y > 0$, in the section coordinates
$z = (y, \psi, \dot\psi)$:

$$F(z, \mu) = P^k(z; \mu) - z = 0 .$$

The section lies in the switching surface $\Sigma$, so a section point is an arrival
on $\Sigma$: the orbit then either crosses (the lateral force $R$ exceeds the stick
bound $F_s$) or sticks. $P$ is smooth (piecewise smooth at grazing and sliding
bifurcations), and its Jacobian $D_zP^k$ comes from forward-mode automatic
differentiation through the event-driven flow, switch-time sensitivities (saltation)
included. Newton's method on $F$ is *shooting* (Keller 1968; Seydel, *Practical
Bifurcation and Stability Analysis*, 3rd ed., sec. 7.3).

**Floquet multipliers.** The eigenvalues of $D_zP^k$ are the nontrivial Floquet
multipliers. The full-state monodromy matrix $M = \partial\phi_T/\partial x$ is computed
from a point $x(\tau)$ a fraction of the period after the section point, inside a
sliding-free segment (off $\Sigma$, so the initial mode is unambiguous). Its
eigenvalues are the map's plus the trivial multiplier 1 (eigenvector
$f(x(\tau))$) and, for orbits with stick phases, zeros (a stick phase collapses the
$\dot y$ direction). The trivial multiplier's distance from 1 measures the accuracy
of all of them; like AUTO (Doedel et al.), detections are reported untrustworthy
where it exceeds a tolerance.

**Symmetry.** The model is odd, $f(-x) = -f(x)$ with the modes exchanged. A symmetric
orbit satisfies $x(t + T/2) = -x(t)$: its section point $x_s$ reappears mirrored as an
arrival $-x_s$ on $\Sigma$ from $\dot y < 0$. Then $P = G^2$ with the half map
$G(z) = -H(z)$, $H$ the flow from the section to that arrival, and the eigenvalues
$\nu$ of $D G$ classify its bifurcations (Swift & Wiesenfeld 1984; Kuznetsov,
*Elements of Applied Bifurcation Theory*, 3rd ed., sec. 7.4): $\nu = +1$ fold,
$\nu = -1$ symmetry-breaking pitchfork (multiplier $\mu = \nu^2 = +1$ of $P$ without a
turn of the branch), a complex pair on the unit circle a Neimark-Sacker bifurcation;
symmetric orbits do not period-double generically. An asymmetric orbit has a distinct
mirror image (a mirror pair).

**Implementation.** Newton's method is the damped Newton of
`jaxwheel._periodic.shooting`, in JAX (one kernel evaluation per iteration), for
`periodic_orbit` and for every correction of the continuation. The host analysis of a
converged orbit (its events, stick phases, symmetry and half map, the monodromy) uses
one more compiled kernel, the event-driven integrator with five forward-mode tangents
(the four state directions and one parameter direction); its compilation depends only on
the integrator options and $k$, never on parameter values. The continuation driver and
the location of special points run in Python around them, so `continue_cycles` is not
`jit`-able itself (`jaxwheel.critical_speed`, which needs only the fold, is).
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Complex, Float, Int

from .._continuation.lens import _speed
from .._continuation.types import bifurcation_name as bifurcation_name
from .._engine.friction_system import AbstractDryFrictionSystem
from .._engine.solution import RESULTS
from .._engine.system import AbstractFilippovSystem, as_system, state_size
from .._misc.compile import analysis_jit
from .._misc.repr import pretty_repr
from .._misc.traced import as_float_leaves
from .._misc.user_warning import warn_user
from .._wheelset.params import check_params, WheelsetParams
from .hunting_cycle import cycle_result, HuntingCycle
from .shooting import (
    _Run,
    Linearization,
    newton_on_host,
    period_events,
    run_lane,  # noqa: F401 (re-exported for the older import path)
    section_jacobian,
    section_tangent,
    Shooting,
    to_section_coordinates,
    to_section_state,
)


# ---------------------------------------------------------------------------------
# The kernel
# ---------------------------------------------------------------------------------


def _prepare(params):
    """Checked float parameters and the default parameter direction (the speed of a
    wheelset; none for another Filippov system)."""
    if isinstance(params, WheelsetParams):
        params = as_float_leaves(check_params(params))
        return params, _lens_direction(params, _speed)
    params = as_float_leaves(params)
    zeros = jtu.tree_map(
        lambda leaf: jnp.zeros_like(leaf) if eqx.is_inexact_array(leaf) else leaf,
        params,
    )
    return params, zeros


def _lens_direction(params: WheelsetParams, where: Callable) -> WheelsetParams:
    mu = jnp.asarray(where(params), dtype=float)
    return jax.jvp(
        lambda m: eqx.tree_at(where, params, m), (mu,), (jnp.ones_like(mu),)
    )[1]


def _set(params: WheelsetParams, where: Callable, value) -> WheelsetParams:
    return eqx.tree_at(where, params, jnp.asarray(value, dtype=float))


# ---------------------------------------------------------------------------------
# Algorithms, results
# ---------------------------------------------------------------------------------


class _MapEval:
    """$P^k(z)$, its derivatives and the events along it, from one kernel run."""

    def __init__(self, z, run: _Run, k: int, params):
        self.z = np.asarray(z, dtype=float)
        self.run = run
        self.k = k
        self.params = params
        self.period_events = None  # `_events`, when asked for
        self.ok = run.ok and run.count >= k
        if not self.ok:
            return
        last = run.points[k - 1]
        self.z_next = np.asarray(to_section_coordinates(params, last))
        self.period = float(run.times[k - 1])
        n = last.shape[-1]
        # d points[k-1] / d x0 (rows the output components) reduced to the section
        jx = run.dpoints[:n, k - 1].T
        self.jacobian = section_jacobian(params, jx, self.z, last)
        self.d_mu = section_tangent(params, run.dpoints[n, k - 1], last)
        self.residual = self.z_next - self.z
        self.points = run.points[:k]
        self.times = run.times[:k]
        inside = run.event_times <= self.period * (1 + 1e-12)
        self.events = np.nonzero(inside)[0]

    def bordered_jacobian(self, mu_column: bool = True) -> np.ndarray:
        r"""$[D_zP^k - I,\ \partial_\mu P^k]$, the Jacobian of $F(z, \mu)$ (a zero
        last column where $\mu$ is no parameter)."""
        m = len(self.z)
        d_mu = self.d_mu if mu_column else np.zeros(m)
        return np.concatenate([self.jacobian - np.eye(m), d_mu[:, None]], axis=1)


@pretty_repr
class PeriodicOrbit(eqx.Module):
    r"""A periodic orbit of the wheelset (or of another Filippov system) and its
    Floquet multipliers.

    Shapes are the wheelset's, $n = 4$ states and $n - 1 = 3$ section
    coordinates; for another system $n$ is its `state_size` and the coordinates
    those of its `section_coordinates`.

    **Fields:**

    - `params`: the parameters of the orbit.
    - `points`: its $k$ section points in section coordinates $(y, \psi, \dot\psi)$,
        shape `(k, 3)`; `states`: the same as states `(k, 4)` ($\dot y = 0$).
    - `period`: $T$ [s], the time of $k$ returns; `return_times`: each return.
    - `map_jacobian`: $D_zP^k$ at `points[0]`, shape `(3, 3)`.
    - `map_multipliers`: its eigenvalues (the nontrivial Floquet multipliers), by
        decreasing modulus.
    - `monodromy`: the 4x4 monodromy matrix at `monodromy_state`, a point of the orbit
        off $\Sigma$ (a time `monodromy_time` after `points[0]`).
    - `monodromy_multipliers`: its eigenvalues, by decreasing modulus.
    - `trivial_multiplier`: the eigenvalue of `monodromy` whose eigenvector is closest
        to the field $f$ there (exactly 1 in exact arithmetic); `trivial_error`: its
        distance from 1 measured as $\|Mf - f\|/\|f\|$, the accuracy indicator of
        the multipliers (well-conditioned even at a fold, where the trivial and the
        critical multiplier coalesce and $|\mu - 1|$ is only accurate to the square
        root of the error in $M$).
    - `stable`: all map multipliers inside the unit circle.
    - `num_stick`: stick (sliding) segments per period; `stick_durations`: their
        durations [s] in order from `points[0]`, shape `(4k,)`: the first
        `num_stick` entries are valid, the rest NaN (take
        `stick_durations[:num_stick]`); `stick_time`: their sum.
    - `num_arrivals`: arrivals on $\Sigma$ during one period; `arrival_force`:
        $sR - F_s$ [N] at each, in order, $s$ the side arrived from (negative: the
        damper sticks; zero: a crossing-sliding bifurcation), shape `(4k,)`, NaN
        after the first `num_arrivals`.
    - `cycle` ([`jaxwheel.HuntingCycle`][]) is the wheelset's.

    The two counts vary with the orbit, the shapes do not: a hunting orbit arrives
    on $\Sigma$ twice per return (at the extremes of $y$), so $2k$ is the regular
    count and the bound $4k$ (`jaxwheel._periodic.orbit.max_arrivals`) leaves room
    for small extra loops; a stick segment begins at an arrival, so the same bound
    holds for both. An orbit with more keeps its counts and `stick_time` exact and
    stores only the first $4k$ values (with a warning).
    - For an [`jaxwheel.AbstractDryFrictionSystem`][] with several contacts the
        stick segments are those of every contact, in the order they begin
        (contacts stuck at once each count, so `stick_time` may exceed $T$), each
        lasting until its contact slips again; the arrivals are those of every
        contact from slip, with $s_iR_i - F_{s,i}$ of the contact that arrived
        ($R_i$ the force that would hold it, the others in their modes before the
        event, as the engine's rule has it).
    - `symmetric`: the orbit is its own mirror image, $x(t + T/2) = -x(t)$;
        `mirror_distance`: the relative distance of $-x_s$ from the nearest arrival on
        $\Sigma$ from $\dot y < 0$; `half_map_multipliers`: eigenvalues $\nu$ of $DG$
        (module docstring) for a symmetric orbit (NaN otherwise), $\nu^2$ are the map
        multipliers. For an [`jaxwheel.AbstractDryFrictionSystem`][], whose
        symmetry is not known, `symmetric` is False and the other two NaN.
    - `residual`: $\max_i |F_i|$ at the solution; `newton_steps`; `result`: a
        [`jaxwheel.RESULTS`][].
    """

    params: WheelsetParams
    points: Float[Array, "k 3"]
    states: Float[Array, "k 4"]
    period: Float[Array, ""]
    return_times: Float[Array, " k"]
    map_jacobian: Float[Array, "3 3"]
    map_multipliers: Complex[Array, " 3"]
    monodromy: Float[Array, "4 4"]
    monodromy_state: Float[Array, " 4"]
    monodromy_time: Float[Array, ""]
    monodromy_multipliers: Complex[Array, " 4"]
    trivial_multiplier: Complex[Array, ""]
    trivial_error: Float[Array, ""]
    stable: Bool[Array, ""]
    num_stick: Int[Array, ""]
    stick_durations: Float[Array, " 4k"]
    stick_time: Float[Array, ""]
    num_arrivals: Int[Array, ""]
    arrival_force: Float[Array, " 4k"]
    symmetric: Bool[Array, ""]
    mirror_distance: Float[Array, ""]
    half_map_multipliers: Complex[Array, " 3"]
    residual: Float[Array, ""]
    newton_steps: Int[Array, ""]
    result: RESULTS

    @property
    def k(self) -> int:
        """Number of section returns per period."""
        return self.points.shape[0]

    @property
    def cycle(self) -> HuntingCycle:
        """This orbit as a [`jaxwheel.HuntingCycle`][], the result of
        [`jaxwheel.hunting_cycle`][]: the same fields with the same meanings (the
        amplitude is the largest $y$ of `points`, the arrival margin the smallest
        $|$`arrival_force`$|/F_s$, the condition the smallest singular value of
        $D_zP^k - I$), without the host analysis."""
        # the padding is NaN: the smallest over the valid entries, inf for none
        force = jnp.where(
            jnp.arange(self.arrival_force.shape[0]) < self.num_arrivals,
            jnp.abs(self.arrival_force),
            jnp.inf,
        )
        margin = jnp.min(force, initial=jnp.inf) / self.params.static_friction
        return cycle_result(
            point=self.points[0],
            amplitude=jnp.max(self.points[:, 0]),
            period=self.period,
            stick_time=self.stick_time,
            num_stick=self.num_stick,
            map_jacobian=self.map_jacobian,
            map_multipliers=self.map_multipliers,
            arrival_margin=margin,
            residual=self.residual,
            newton_steps=self.newton_steps,
            result=self.result,
        )


_ARRIVALS_PER_RETURN = 4


def max_arrivals(k: int) -> int:
    """The static length of `PeriodicOrbit.stick_durations` and `arrival_force`:
    twice the two arrivals on Sigma per return of a hunting orbit (the
    `PeriodicOrbit` docstring says why)."""
    return _ARRIVALS_PER_RETURN * int(k)


def _padded(values, k: int, what: str):
    """`values` NaN-padded (or cut) to `max_arrivals(k)` entries, as a JAX array."""
    n = max_arrivals(k)
    values = np.asarray(values, dtype=float)
    if len(values) > n:
        warn_user(
            f"The orbit has {len(values)} {what} per period, more than the {n} "
            f"(4k) that PeriodicOrbit stores: only the first {n} are kept (the "
            "count and the stick time are exact)."
        )
    out = np.full(n, np.nan)
    out[: min(n, len(values))] = values[:n]
    return jnp.asarray(out)


def _by_modulus(values):
    values = np.asarray(values, dtype=complex)
    return values[np.argsort(-np.abs(values), kind="stable")]


@analysis_jit
def _period_events(times, modes, states, num_events, mode0, period, system, kinds):
    return period_events(times, modes, states, num_events, mode0, period, system, kinds)


def _events(ev: _MapEval, params):
    """`period_events` of the run, in one small kernel on the kernel's fixed-length
    record (eagerly, each of its operations compiled once per event count), cut to
    the run's events."""
    if ev.period_events is None:
        raw = ev.run.padded
        e = _period_events(
            raw.event_times,
            raw.event_modes,
            raw.event_states,
            raw.num_events,
            raw.mode0,
            np.asarray(ev.period),
            as_system(params, check=False),
            raw.event_kinds,
        )
        n = len(ev.run.event_times)
        ev.period_events = jtu.tree_map(lambda a: np.asarray(a)[:n], e)
    return ev.period_events


@analysis_jit
def _flow_direction(system, x, mode):
    """The field at the state `x` in `mode` (for a system without contacts, the
    side of `x`), as one array."""
    x = tuple(x[i] for i in range(x.shape[-1]))
    if isinstance(system, AbstractDryFrictionSystem):
        return jnp.stack(system.vector_field(jnp.zeros_like(x[0]), x, mode))
    return jnp.stack(system.field(x, jnp.sign(x[1])))


def _stick_segments(ev: _MapEval, params):
    """Stick segments per period from the events of one period started at a section
    point (`jaxwheel._periodic.shooting.period_events`): their durations in order."""
    e = _events(ev, params)
    return np.asarray(e.duration)[np.asarray(e.entry)]


def _arrivals(ev: _MapEval, params):
    """Arrivals on Sigma during one period: indices into the run's events, the side
    arrived from, s*R - F_s there and the contact that arrived (0 for the
    wheelset)."""
    e = _events(ev, params)
    arrive = np.asarray(e.arrival)
    idx = np.nonzero(arrive)[0]
    return (
        idx,
        np.asarray(e.previous)[arrive],
        np.asarray(e.arrival_force)[arrive],
        np.asarray(e.contact)[arrive],
    )


def mirror_symmetric(params) -> bool:
    r"""Whether the system has the wheelset's symmetry $f(-x) = -f(x)$ (modes
    exchanged) that `PeriodicOrbit.symmetric` and the half map test: the wheelset
    and a Filippov system with one switching surface do; an
    [`jaxwheel.AbstractDryFrictionSystem`][] is not known to."""
    return not isinstance(as_system(params, check=False), AbstractDryFrictionSystem)


def _mirror(ev: _MapEval, params):
    """The arrival from ydot < 0 nearest the mirror image -x_s of the section point:
    its event index and the relative distance (NaN for a system with contacts:
    no symmetry is known for it)."""
    if not mirror_symmetric(params):
        return None, np.nan
    idx, side, _, _ = _arrivals(ev, params)
    minus = idx[side == -1]
    if len(minus) == 0:
        return None, np.inf
    x_s = np.asarray(to_section_state(params, jnp.asarray(ev.z)))
    scale = np.maximum(np.abs(x_s), 1e-6 * np.max(np.abs(x_s)) + 1e-300)
    dist = [np.max(np.abs(ev.run.event_states[i] + x_s) / scale) for i in minus]
    j = int(np.argmin(dist))
    return int(minus[j]), float(dist[j])


def _half_jacobian(ev: _MapEval, i: int):
    r"""$DG = -DH$ in section coordinates for the arrival event `i`."""
    run = ev.run
    n = run.event_states.shape[-1]
    jx = run.devent_states[:n, i].T
    return -section_jacobian(ev.params, jx, ev.z, -run.event_states[i])


def _symmetric_tolerance(alg: Shooting) -> float:
    return max(1e-6, 1e3 * alg.newton_rtol)


class _Analysis:
    """Everything about a converged fixed point that the branch records."""

    def __init__(self, ev: _MapEval, params, alg: Shooting):
        self.ev = ev
        self.multipliers = _by_modulus(np.linalg.eigvals(ev.jacobian))
        self.durations = _stick_segments(ev, params)
        _, _, self.arrival_force, self.arrival_contact = _arrivals(ev, params)
        i, dist = _mirror(ev, params)
        self.mirror_distance = dist
        self.symmetric = i is not None and dist < _symmetric_tolerance(alg)
        if self.symmetric:
            self.half_jacobian = _half_jacobian(ev, i)
            self.half_multipliers = _by_modulus(np.linalg.eigvals(self.half_jacobian))
        else:
            self.half_jacobian = None
            self.half_multipliers = np.full(len(ev.z), np.nan + 0j)


def _evaluate(z, params, dparams, k, alg: Shooting) -> _MapEval:
    run = alg._run(
        to_section_state(params, jnp.asarray(z)),
        params,
        dparams,
        t_end=k * alg.t_max,
        k=k,
    )
    ev = _MapEval(z, run, k, params)
    if ev.ok and isinstance(params, AbstractFilippovSystem):
        extra = _section_maps_tangent(ev, params, dparams)
        if extra is not None:
            ev.d_mu = ev.d_mu + extra
    return ev


def _section_maps_tangent(ev: _MapEval, params, dparams):
    r"""What a system's own section maps add to $\partial_\mu P^k$: the kernel
    moves the parameters along `dparams` at a fixed start state, but
    `section_state` may depend on them (the belt oscillator's section state
    $(x, v_b)$ on its belt speed), and so may `section_coordinates`. Zero for the
    wheelset's maps, which depend on the state only (None where it is zero)."""

    def start(p):
        return to_section_state(p, jnp.asarray(ev.z))

    def coordinates(p):
        return to_section_coordinates(p, jnp.asarray(ev.points[ev.k - 1]))

    dx0 = np.asarray(jax.jvp(start, (params,), (dparams,))[1])
    dz = np.asarray(jax.jvp(coordinates, (params,), (dparams,))[1])
    if np.any(dx0 != 0):
        n = dx0.shape[-1]
        jx = ev.run.dpoints[:n, ev.k - 1].T
        dz = dz + section_tangent(params, jx @ dx0, ev.points[ev.k - 1])
    return dz if np.any(dz != 0) else None


def _linearization(ev: _MapEval, mu_column: bool) -> Linearization:
    """The Newton iteration's view of a kernel run: $F$ and its bordered Jacobian
    (`_MapEval.bordered_jacobian`)."""
    m = len(ev.z)
    if not ev.ok:
        return Linearization(
            residual=np.full((m,), np.inf),
            jacobian=np.zeros((m, m + 1)),
            ok=np.asarray(False),
        )
    return Linearization(
        residual=np.asarray(ev.residual, dtype=float),
        jacobian=ev.bordered_jacobian(mu_column),
        ok=np.asarray(True),
    )


def _correct(u_pred, normal, params, dparams, where, k: int, alg: Shooting):
    r"""Damped Newton on $F(z, \mu) = 0$, $n\cdot(u - u_\text{pred}) = 0$ from the
    host, each iteration one run of the shooting kernel (`newton_on_host`); `where`
    the lens of $\mu$ (None: $\mu$ is no parameter, and stays 0), `dparams` its
    direction. Returns `(u, steps, result, ev)`, `ev` the `_MapEval` at `u`."""
    u_pred = np.asarray(u_pred, dtype=float)
    normal = np.asarray(normal, dtype=float)
    m = len(u_pred) - 1

    def linearize(u):
        p = params if where is None else _set(params, where, u[m])
        ev = _evaluate(u[:m], p, dparams, k, alg)
        return _linearization(ev, where is not None), ev

    sol, ev = newton_on_host(u_pred, normal, normal @ u_pred, linearize, alg)
    return np.asarray(sol.u), int(sol.steps), int(sol.result), ev


def _newton(z, params, dparams, k, alg: Shooting):
    """Newton on P^k(z) - z at fixed parameters (the damped Newton of
    `jaxwheel._periodic.shooting`); returns (evaluation at the solution, steps,
    ok)."""
    z = np.asarray(z, dtype=float)
    u0 = np.concatenate([z, [0.0]])
    e_mu = np.zeros(len(u0))
    e_mu[-1] = 1.0
    _, steps, result, ev = _correct(u0, e_mu, params, dparams, None, k, alg)
    return ev, steps, result == 0 and ev.ok


def _monodromy(ev: _MapEval, params, dparams, alg: Shooting):
    """Monodromy matrix from a point inside the longest sliding-free segment (for
    a system with contacts: with the most contacts slipping, the longest of those),
    and the mode there."""
    run = ev.run
    idx = ev.events
    times = np.concatenate([[0.0], run.event_times[idx], [ev.period]])
    modes = np.concatenate([[run.mode0], run.event_modes[idx]])
    system = as_system(params, check=False)
    contacts = isinstance(system, AbstractDryFrictionSystem)
    segments = modes[: len(times) - 1]
    if contacts:
        slipping = np.sum(np.asarray(system.contact_modes(segments)) != 0, axis=-1)
        length = np.diff(times)
        best = slipping == np.max(np.where(length > 0, slipping, -1))
        lengths = np.where(best, length, -1.0)
    else:
        lengths = np.where(segments != 0, np.diff(times), -1.0)
    j = int(np.argmax(lengths))
    tau = 0.5 * (times[j] + times[j + 1])
    k = ev.k
    x_s = to_section_state(params, jnp.asarray(ev.z))
    start = alg._run(x_s, params, dparams, t_end=tau, k=k, num_target=0)
    x_tau = start.x
    # a system with contacts restarts in the mode it has there: a stuck contact's
    # sliding velocity is zero only to rounding, whose sign must not choose a mode
    mode = {"mode0": start.mode} if contacts else {}
    full = alg._run(x_tau, params, dparams, t_end=ev.period, k=k, num_target=0, **mode)
    m = full.dx[: len(x_tau)].T
    return x_tau, tau, m, full.ok and start.ok, start.mode


def _orbit(
    ev: _MapEval, params, dparams, alg: Shooting, steps, converged, warn=True, ana=None
):
    if ana is None:
        ana = _Analysis(ev, params, alg)
    x_tau, tau, m, ok, mode = _monodromy(ev, params, dparams, alg)
    eig, vec = np.linalg.eig(m)
    system = as_system(params, check=False)
    f = np.asarray(_flow_direction(system, np.asarray(x_tau), np.asarray(mode)))
    align = np.abs(vec.conj().T @ f) / (np.linalg.norm(f) * np.linalg.norm(vec, axis=0))
    trivial = eig[int(np.argmax(align))]
    # |Mf - f|/|f| rather than |mu - 1|: at a fold the trivial and the critical
    # multiplier coalesce into a Jordan block, where an eigenvalue error grows like
    # the square root of the matrix error
    trivial_error = float(np.linalg.norm(m @ f - f) / np.linalg.norm(f))
    if warn and trivial_error > alg.trivial_tolerance:
        warn_user(
            f"The monodromy maps the flow direction with a relative error "
            f"{trivial_error:.2e} (tolerance {alg.trivial_tolerance:g}; the trivial "
            f"multiplier is {trivial:.6g}): the multipliers, and "
            "bifurcations detected from them, are not trustworthy; tighten "
            "Shooting.rtol/atol.",
        )
    ok = ok and converged
    result = RESULTS.successful if ok else RESULTS.newton_failed
    k = ev.k
    return PeriodicOrbit(
        params=params,
        points=jnp.asarray(to_section_coordinates(params, ev.points)),
        states=jnp.asarray(ev.points),
        period=jnp.asarray(ev.period),
        return_times=jnp.asarray(np.diff(np.concatenate([[0.0], ev.times[:k]]))),
        map_jacobian=jnp.asarray(ev.jacobian),
        map_multipliers=jnp.asarray(ana.multipliers),
        monodromy=jnp.asarray(m),
        monodromy_state=jnp.asarray(x_tau),
        monodromy_time=jnp.asarray(tau),
        monodromy_multipliers=jnp.asarray(_by_modulus(eig)),
        trivial_multiplier=jnp.asarray(trivial),
        trivial_error=jnp.asarray(trivial_error),
        stable=jnp.asarray(bool(np.max(np.abs(ana.multipliers)) < 1)),
        num_stick=jnp.asarray(len(ana.durations)),
        stick_durations=_padded(ana.durations, k, "stick segments"),
        stick_time=jnp.asarray(float(np.sum(ana.durations))),
        num_arrivals=jnp.asarray(len(ana.arrival_force)),
        arrival_force=_padded(ana.arrival_force, k, "arrivals on Sigma"),
        symmetric=jnp.asarray(bool(ana.symmetric)),
        mirror_distance=jnp.asarray(ana.mirror_distance),
        half_map_multipliers=jnp.asarray(ana.half_multipliers),
        residual=jnp.asarray(float(np.max(np.abs(ev.residual)))),
        newton_steps=jnp.asarray(steps),
        result=result,
    )


def _start_point(params, guess, k, transient, alg: Shooting, dparams):
    guess = np.asarray(guess, dtype=float)
    n = state_size(params)
    if guess.shape == (n - 1,):
        return guess
    if guess.shape != (n,):
        raise ValueError(
            f"guess must be {n - 1} section coordinates (for the wheelset (y, psi, "
            f"psidot)) or a state of {n}, got shape {guess.shape}."
        )
    run = alg._run(
        guess,
        params,
        dparams,
        t_end=transient + alg.t_max,
        k=k,
        transient=transient,
        num_target=1,
    )
    if not run.ok or run.count < 1:
        raise RuntimeError(
            f"No section point was reached within {alg.t_max} s after the transient "
            f"of {transient} s from {guess.tolist()}: the motion decays (to the stuck "
            "state, or an equilibrium)."
        )
    return np.asarray(to_section_coordinates(params, run.points[0]))


def periodic_orbit(
    params: WheelsetParams | AbstractFilippovSystem,
    guess: Float[ArrayLike, " n-1"] | Float[ArrayLike, " n"],
    *,
    k: int = 1,
    transient: float = 0.0,
    shooting: Shooting = Shooting(),
    throw: bool = True,
) -> PeriodicOrbit:
    r"""Find a period-$k$ orbit by shooting: Newton's method on $P^k(z) - z = 0$.

    **Arguments:**

    - `params`: the wheelset parameters (scalar leaves), or any
        [`jaxwheel.AbstractFilippovSystem`][] of any `state_size` $n$, an
        [`jaxwheel.AbstractDryFrictionSystem`][] with several contacts included
        (a textbook oscillator, say), on its own section (`on_section`, with the
        coordinates of `section_state` / `section_coordinates`). Its fields are
        read from $t = 0$ at the section point: an orbit of a system whose fields
        depend on time is one of the system frozen at that phase.
    - `guess`: either section coordinates $z$ (for the wheelset
        $(y, \psi, \dot\psi)$ of a point on $\{\dot y = 0, y \ge 0\}$), $n - 1$ of
        them, near the orbit, or a state $x_0$ of $n$ from which the motion is
        integrated for `transient` seconds and its next section point taken.
    - `k`: the number of returns to the section per period.
    - `transient`: see `guess`.
    - `shooting`: the algorithm and its tolerances, [`jaxwheel.Shooting`][].
    - `throw`: raise if Newton fails; otherwise `result` says so (and a start that
        never returns to the section gives NaN fields).

    **Returns:** a [`jaxwheel.PeriodicOrbit`][], with its Floquet multipliers from the
    map and from the monodromy matrix, its stick segments and its symmetry. The
    monodromy of a system with contacts starts at a point where most contacts
    slip, in the mode the orbit has there.

    **Example:**

    ```python
    orbit = jw.periodic_orbit(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0],
                              transient=20.0)
    orbit.points[0]  # (0.0223797, 0.00264452, -0.461615)
    orbit.period     # 0.194144 s
    ```
    """
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k}.")
    params, dparams = _prepare(params)
    z0 = _start_point(params, guess, k, transient, shooting, dparams)
    ev, steps, ok = _newton(z0, params, dparams, k, shooting)
    if not ev.ok:
        if throw:
            raise RuntimeError(RESULTS[RESULTS.flow_failed])
        return _failed_orbit(params, z0, k, steps)
    if not ok and throw:
        raise RuntimeError(RESULTS[RESULTS.newton_failed])
    return _orbit(ev, params, dparams, shooting, steps, ok)


def _failed_orbit(params, z, k, steps) -> PeriodicOrbit:
    """NaN-filled result for a start that never returned to the section."""
    nan = np.nan
    cnan = complex(nan, nan)
    n = state_size(params)
    states = np.full((k, n), nan)
    states[0] = np.asarray(to_section_state(params, jnp.asarray(z)))
    points = np.full((k, n - 1), nan)
    points[0] = z
    return PeriodicOrbit(
        params=params,
        points=jnp.asarray(points),
        states=jnp.asarray(states),
        period=jnp.asarray(nan),
        return_times=jnp.full((k,), nan),
        map_jacobian=jnp.full((n - 1, n - 1), nan),
        map_multipliers=jnp.full((n - 1,), cnan),
        monodromy=jnp.full((n, n), nan),
        monodromy_state=jnp.full((n,), nan),
        monodromy_time=jnp.asarray(nan),
        monodromy_multipliers=jnp.full((n,), cnan),
        trivial_multiplier=jnp.asarray(cnan),
        trivial_error=jnp.asarray(nan),
        stable=jnp.asarray(False),
        num_stick=jnp.asarray(0),
        stick_durations=jnp.full((max_arrivals(k),), nan),
        stick_time=jnp.asarray(nan),
        num_arrivals=jnp.asarray(0),
        arrival_force=jnp.full((max_arrivals(k),), nan),
        symmetric=jnp.asarray(False),
        mirror_distance=jnp.asarray(nan),
        half_map_multipliers=jnp.full((n - 1,), cnan),
        residual=jnp.asarray(nan),
        newton_steps=jnp.asarray(steps),
        result=RESULTS.flow_failed,
    )
