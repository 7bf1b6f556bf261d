r"""Periodic orbits of the wheelset: shooting on the Poincare return map, Floquet
multipliers, continuation of cycles and their bifurcations.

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

import math
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Complex, Float, Int

from .._continuation.continuation import (
    AbstractBranch,
    AbstractContinuationAlgorithm,
    bifurcation_name as bifurcation_name,
    ContinuationStop,
    SpecialPoint,
)
from .._continuation.lens import _speed, as_lens, Where
from .._engine.poincare import section_state
from .._engine.system import AbstractFilippovSystem
from .._misc.repr import pretty_repr
from .._misc.traced import as_float_leaves, traced_float, traced_numbers
from .._misc.user_warning import warn_user
from .._wheelset.params import check_params, WheelsetParams
from .hunting_cycle import cycle_result, HuntingCycle
from .shooting import (
    _Run,
    _Z,
    newton,
    period_events,
    run_lane,  # noqa: F401 (re-exported for the older import path)
    Shooting,
    ShootingResult,
    system_of as _system,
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

    def __init__(self, z, run: _Run, k: int):
        self.z = np.asarray(z, dtype=float)
        self.run = run
        self.k = k
        self.ok = run.ok and run.count >= k
        if not self.ok:
            return
        last = run.points[k - 1]
        self.z_next = last[_Z]
        self.period = float(run.times[k - 1])
        # d points[k-1] / d x0[j] for the section directions j, rows the coordinates
        self.jacobian = run.dpoints[_Z][:, k - 1][:, _Z].T
        self.d_mu = run.dpoints[4, k - 1][_Z]
        self.residual = self.z_next - self.z
        self.points = run.points[:k]
        self.times = run.times[:k]
        inside = run.event_times <= self.period * (1 + 1e-12)
        self.events = np.nonzero(inside)[0]


@pretty_repr
class PeriodicOrbit(eqx.Module):
    r"""A periodic orbit of the wheelset and its Floquet multipliers.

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
        durations [s] in order from `points[0]` (`num_stick` entries: the shape
        varies with the orbit); `stick_time`: their sum.
    - `arrival_force`: $sR - F_s$ [N] at each arrival on $\Sigma$ during one period,
        $s$ the side arrived from (negative: the damper sticks; zero: a
        crossing-sliding bifurcation).
    - `symmetric`: the orbit is its own mirror image, $x(t + T/2) = -x(t)$;
        `mirror_distance`: the relative distance of $-x_s$ from the nearest arrival on
        $\Sigma$ from $\dot y < 0$; `half_map_multipliers`: eigenvalues $\nu$ of $DG$
        (module docstring) for a symmetric orbit (NaN otherwise), $\nu^2$ are the map
        multipliers.
    - `residual`: $\max_i |F_i|$ at the solution; `newton_steps`; `result`: a
        [`jaxwheel.ShootingResult`][].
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
    stick_durations: Float[Array, " nstick"]
    stick_time: Float[Array, ""]
    arrival_force: Float[Array, " narrival"]
    symmetric: Bool[Array, ""]
    mirror_distance: Float[Array, ""]
    half_map_multipliers: Complex[Array, " 3"]
    residual: Float[Array, ""]
    newton_steps: Int[Array, ""]
    result: ShootingResult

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
        force = jnp.abs(self.arrival_force)
        margin = (
            jnp.min(force) / self.params.static_friction
            if force.size
            else jnp.asarray(jnp.inf)
        )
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


def _by_modulus(values):
    values = np.asarray(values, dtype=complex)
    return values[np.argsort(-np.abs(values), kind="stable")]


def _events(ev: _MapEval, params):
    run = ev.run
    return period_events(
        run.event_times,
        run.event_modes,
        run.event_states,
        len(run.event_times),
        run.mode0,
        ev.period,
        _system(params),
    )


def _stick_segments(ev: _MapEval, params):
    """Stick segments per period from the events of one period started at a section
    point (`jaxwheel._periodic.shooting.period_events`): their durations in order."""
    e = _events(ev, params)
    return np.asarray(e.duration)[np.asarray(e.entry)]


def _arrivals(ev: _MapEval, params):
    """Arrivals on Sigma during one period: indices into the run's events, the side
    arrived from, and s*R - F_s there."""
    e = _events(ev, params)
    arrive = np.asarray(e.arrival)
    idx = np.nonzero(arrive)[0]
    return idx, np.asarray(e.previous)[arrive], np.asarray(e.arrival_force)[arrive]


def _mirror(ev: _MapEval, params):
    """The arrival from ydot < 0 nearest the mirror image -x_s of the section point:
    its event index and the relative distance."""
    idx, side, _ = _arrivals(ev, params)
    minus = idx[side == -1]
    if len(minus) == 0:
        return None, np.inf
    x_s = np.asarray(section_state(ev.z))
    scale = np.maximum(np.abs(x_s), 1e-6 * np.max(np.abs(x_s)) + 1e-300)
    dist = [np.max(np.abs(ev.run.event_states[i] + x_s) / scale) for i in minus]
    j = int(np.argmin(dist))
    return int(minus[j]), float(dist[j])


def _half_jacobian(ev: _MapEval, i: int):
    r"""$DG = -DH$ in section coordinates for the arrival event `i`."""
    return -ev.run.devent_states[_Z][:, i][:, _Z].T


def _symmetric_tolerance(alg: Shooting) -> float:
    return max(1e-6, 1e3 * alg.newton_rtol)


class _Analysis:
    """Everything about a converged fixed point that the branch records."""

    def __init__(self, ev: _MapEval, params, alg: Shooting):
        self.ev = ev
        self.multipliers = _by_modulus(np.linalg.eigvals(ev.jacobian))
        self.durations = _stick_segments(ev, params)
        _, _, self.arrival_force = _arrivals(ev, params)
        i, dist = _mirror(ev, params)
        self.mirror_distance = dist
        self.symmetric = i is not None and dist < _symmetric_tolerance(alg)
        if self.symmetric:
            self.half_jacobian = _half_jacobian(ev, i)
            self.half_multipliers = _by_modulus(np.linalg.eigvals(self.half_jacobian))
        else:
            self.half_jacobian = None
            self.half_multipliers = np.full(3, np.nan + 0j)


def _evaluate(z, params, dparams, k, alg: Shooting) -> _MapEval:
    run = alg._run(
        section_state(jnp.asarray(z)), params, dparams, t_end=k * alg.t_max, k=k
    )
    return _MapEval(z, run, k)


@eqx.filter_jit
def _correct_kernel(u_pred, normal, params, where, k: int, alg: Shooting):
    params = jax.lax.stop_gradient(params)
    sol = newton(u_pred, normal, normal @ u_pred, params, where, k, alg)
    return sol.u, sol.steps, sol.result


def _correct(u_pred, normal, params, where, k: int, alg: Shooting):
    # traced tolerances and times: a new value reuses the compiled Newton
    return _correct_kernel(u_pred, normal, params, where, k, traced_numbers(alg))


def _newton(z, params, dparams, k, alg: Shooting):
    """Newton on P^k(z) - z at fixed parameters (the damped Newton of
    `jaxwheel._periodic.shooting`, in JAX), then the host's evaluation of the result;
    returns (evaluation, steps, ok)."""
    z = jnp.asarray(z, dtype=float)
    u0 = jnp.concatenate([z, jnp.zeros((1,), z.dtype)])
    e_mu = jnp.zeros((4,), z.dtype).at[3].set(1.0)
    u, steps, result = _correct(u0, e_mu, params, None, k, alg)
    z = u[:3]
    ev = _evaluate(np.asarray(z), params, dparams, k, alg)
    return ev, int(steps), bool(int(result) == 0) and ev.ok


def _monodromy(ev: _MapEval, params, dparams, alg: Shooting):
    """Monodromy matrix from a point inside the longest sliding-free segment."""
    run = ev.run
    idx = ev.events
    times = np.concatenate([[0.0], run.event_times[idx], [ev.period]])
    modes = np.concatenate([[run.mode0], run.event_modes[idx]])
    lengths = np.where(modes[: len(times) - 1] != 0, np.diff(times), -1.0)
    j = int(np.argmax(lengths))
    tau = 0.5 * (times[j] + times[j + 1])
    k = ev.k
    x_s = section_state(jnp.asarray(ev.z))
    start = alg._run(x_s, params, dparams, t_end=tau, k=k, num_target=0)
    x_tau = start.x
    full = alg._run(x_tau, params, dparams, t_end=ev.period, k=k, num_target=0)
    m = full.dx[:4].T
    return x_tau, tau, m, full.ok and start.ok


def _orbit(
    ev: _MapEval, params, dparams, alg: Shooting, steps, converged, warn=True, ana=None
):
    if ana is None:
        ana = _Analysis(ev, params, alg)
    x_tau, tau, m, ok = _monodromy(ev, params, dparams, alg)
    eig, vec = np.linalg.eig(m)
    f = _system(params).field(tuple(jnp.asarray(x_tau)), float(np.sign(x_tau[1])))
    f = np.asarray(jnp.stack(f))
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
    result = ShootingResult.successful if ok else ShootingResult.newton_failed
    k = ev.k
    return PeriodicOrbit(
        params=params,
        points=jnp.asarray(ev.points[:, _Z]),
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
        stick_durations=jnp.asarray(ana.durations),
        stick_time=jnp.asarray(float(np.sum(ana.durations))),
        arrival_force=jnp.asarray(ana.arrival_force),
        symmetric=jnp.asarray(bool(ana.symmetric)),
        mirror_distance=jnp.asarray(ana.mirror_distance),
        half_map_multipliers=jnp.asarray(ana.half_multipliers),
        residual=jnp.asarray(float(np.max(np.abs(ev.residual)))),
        newton_steps=jnp.asarray(steps),
        result=result,
    )


def _start_point(params, guess, k, transient, alg: Shooting, dparams):
    guess = np.asarray(guess, dtype=float)
    if guess.shape == (3,):
        return guess
    if guess.shape != (4,):
        raise ValueError(
            "guess must be section coordinates (y, psi, psidot) or a state of 4, got "
            f"shape {guess.shape}."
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
    return run.points[0][_Z]


def periodic_orbit(
    params: WheelsetParams | AbstractFilippovSystem,
    guess: Float[ArrayLike, " 3"] | Float[ArrayLike, " 4"],
    *,
    k: int = 1,
    transient: float = 0.0,
    shooting: Shooting = Shooting(),
    throw: bool = True,
) -> PeriodicOrbit:
    r"""Find a period-$k$ orbit by shooting: Newton's method on $P^k(z) - z = 0$.

    **Arguments:**

    - `params`: the wheelset parameters (scalar leaves), or any
        [`jaxwheel.AbstractFilippovSystem`][] (a textbook oscillator, say) whose
        section $\{x_2 = 0, x_1 \ge 0\}$ is reached from $x_2 > 0$.
    - `guess`: either section coordinates $z = (y, \psi, \dot\psi)$ of a point on
        $\{\dot y = 0, y \ge 0\}$ near the orbit, or a state $x_0$ of 4 from which the
        motion is integrated for `transient` seconds and its next section point taken.
    - `k`: the number of returns to the section per period.
    - `transient`: see `guess`.
    - `shooting`: the algorithm and its tolerances, [`jaxwheel.Shooting`][].
    - `throw`: raise if Newton fails; otherwise `result` says so (and a start that
        never returns to the section gives NaN fields).

    **Returns:** a [`jaxwheel.PeriodicOrbit`][], with its Floquet multipliers from the
    map and from the monodromy matrix, its stick segments and its symmetry.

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
            raise RuntimeError(ShootingResult[ShootingResult.flow_failed])
        return _failed_orbit(params, z0, k, steps)
    if not ok and throw:
        raise RuntimeError(ShootingResult[ShootingResult.newton_failed])
    return _orbit(ev, params, dparams, shooting, steps, ok)


def _failed_orbit(params, z, k, steps) -> PeriodicOrbit:
    """NaN-filled result for a start that never returned to the section."""
    nan = np.nan
    cnan = complex(nan, nan)
    states = np.full((k, 4), nan)
    states[0] = np.asarray(section_state(jnp.asarray(z)))
    return PeriodicOrbit(
        params=params,
        points=jnp.asarray(states[:, _Z]),
        states=jnp.asarray(states),
        period=jnp.asarray(nan),
        return_times=jnp.full((k,), nan),
        map_jacobian=jnp.full((3, 3), nan),
        map_multipliers=jnp.full((3,), cnan),
        monodromy=jnp.full((4, 4), nan),
        monodromy_state=jnp.full((4,), nan),
        monodromy_time=jnp.asarray(nan),
        monodromy_multipliers=jnp.full((4,), cnan),
        trivial_multiplier=jnp.asarray(cnan),
        trivial_error=jnp.asarray(nan),
        stable=jnp.asarray(False),
        num_stick=jnp.asarray(0),
        stick_durations=jnp.zeros((0,)),
        stick_time=jnp.asarray(nan),
        arrival_force=jnp.zeros((0,)),
        symmetric=jnp.asarray(False),
        mirror_distance=jnp.asarray(nan),
        half_map_multipliers=jnp.full((3,), cnan),
        residual=jnp.asarray(nan),
        newton_steps=jnp.asarray(steps),
        result=ShootingResult.flow_failed,
    )


# ---------------------------------------------------------------------------------
# Continuation of cycles
# ---------------------------------------------------------------------------------


@pretty_repr
class CycleContinuation(AbstractContinuationAlgorithm):
    r"""Pseudo-arclength continuation of the fixed point $F(z, \mu) = P^k(z;\mu) - z$.

    With $u = (z/s, \mu)$ ($s$ the componentwise scale of the first point) and the
    inner product $\langle u, v\rangle = \frac{\theta}{3}\zeta\cdot\zeta' +
    (1-\theta)\mu\mu'$, a step from $u_j$ with unit tangent $t_j$ predicts
    $u^{(0)} = u_j + \Delta s\,t_j$ and corrects by Newton's method on

    $$F(z, \mu) = 0,\qquad \langle t_j, u - u^{(0)}\rangle = 0,$$

    the Jacobian $[D_zP^k - I,\ \partial_\mu P^k]$ coming with each evaluation of the
    map. The new tangent solves the bordered system with $t_j$ as last row, so its
    orientation is kept through folds (Keller 1977; Doedel, Keller & Kernevez 1991).
    A step is accepted when the corrector converges within `max_corrector_steps`, the
    point lies within $2\Delta s$ of the last and the tangent turned by less than
    `max_turn` radians; $\Delta s$ then grows by `grow` if the corrector took at most
    `fast_steps` iterations, and otherwise a failed step shrinks it by `shrink`.

    Special points are flagged by sign changes of test functions between accepted
    points and located by the Illinois (modified regula falsi) method on the
    arclength $\sigma \in [0, \Delta s]$ of the step, each trial point corrected onto
    its hyperplane:

    - fold: the $\mu$-component of the tangent;
    - period doubling: $\det(D_zP + I) = \prod(\mu_i + 1)$;
    - Neimark-Sacker: $\prod_{i<j}(\mu_i\mu_j - 1)$ (the bialternate product; real
        pairs with $\mu_i\mu_j = 1$, neutral saddles, are rejected);
    - symmetry breaking (symmetric cycles): $\det(DG + I)$, $G$ the half map;
    - crossing-sliding: $sR - F_s$ at an arrival on $\Sigma$ (the orbit reaches the
        boundary $|R| = F_s$ of the stick region: a stick segment is born or dies;
        di Bernardo, Budd, Champneys & Kowalczyk, *Piecewise-smooth Dynamical
        Systems*, Springer 2008, ch. 8).

    **Arguments:**

    - `ds`, `ds_min`, `ds_max`, `theta`, `grow`, `shrink`, `fast_steps`: the step
        control, shared with [`jaxwheel.PseudoArclength`][] (see
        [`jaxwheel.AbstractContinuationAlgorithm`][]).
    - `max_corrector_steps`, `max_turn`: the corrector's iteration limit and the
        largest accepted turn of the tangent [rad].
    - `max_trivial_error`: a corrected point whose `trivial_error` (see
        [`jaxwheel.PeriodicOrbit`][]) exceeds this is rejected: it is not a periodic
        orbit (e.g. the corrector converged onto the stuck boundary equilibrium).
    - `period_limit`: the run stops at a period this many times the first one (the
        approach to a homoclinic orbit, where the period grows without bound).
    - `locate_tol`: arclength tolerance of the location of special points.
    - `max_locate_steps`: iterations of that location.
    - `shooting`: the integrator options and Newton tolerances
        ([`jaxwheel.Shooting`][]).
    """

    ds: Array = eqx.field(default=0.05, converter=traced_float)
    ds_min: Array = eqx.field(default=1e-5, converter=traced_float)
    ds_max: Array = eqx.field(default=0.5, converter=traced_float)
    theta: Array = eqx.field(default=0.5, converter=traced_float)
    grow: Array = eqx.field(default=1.5, converter=traced_float)
    shrink: Array = eqx.field(default=0.5, converter=traced_float)
    fast_steps: int = eqx.field(default=3, static=True)
    max_corrector_steps: int = 8
    max_turn: float = 0.6
    max_trivial_error: float = 1e-2
    period_limit: float = 10.0
    locate_tol: float = 1e-7
    max_locate_steps: int = 40
    shooting: Shooting = Shooting()


@pretty_repr(codes={"kind": SpecialPoint})
class CycleSpecialPoint(eqx.Module):
    r"""A located special point of a branch of cycles.

    **Fields:** `kind` (a [`jaxwheel.SpecialPoint`][] value), `parameter`
    ($\mu$ there), `orbit` (the [`jaxwheel.PeriodicOrbit`][] there, with its
    multipliers and stick segments), `rotation_number` ($\arg\mu/2\pi$ of the
    critical pair at a Neimark-Sacker point, NaN otherwise), `index` (it lies between
    the branch points `index` and `index + 1`), `trustworthy` (the orbit's trivial
    multiplier is within `Shooting.trivial_tolerance` of 1).
    """

    kind: int = eqx.field(static=True)
    parameter: Float[Array, ""]
    orbit: PeriodicOrbit
    rotation_number: Float[Array, ""]
    index: int = eqx.field(static=True)
    trustworthy: bool = eqx.field(static=True)

    @property
    def name(self) -> str:
        return bifurcation_name(self.kind)


@pretty_repr
class CycleBranch(AbstractBranch):
    r"""A branch of cycles: one entry per accepted point, in order (see
    [`jaxwheel.AbstractBranch`][] for the names it shares with a branch of
    equilibria).

    **Fields:**

    - `parameter`: $\mu$ at each point; `points`: the section points, `(n, k, 3)`;
        `states`: the same as states, `(n, k, 4)` ($\dot y = 0$); `period`: $T$.
    - `map_multipliers`: `(n, 3)`, by decreasing modulus; `half_map_multipliers`: of
        the half map of symmetric cycles (NaN for asymmetric ones).
    - `stable`: all map multipliers inside the unit circle.
    - `symmetric`, `num_stick`, `stick_time`, `trivial_error`: as in
        [`jaxwheel.PeriodicOrbit`][].
    - `tangent`: the unit tangent $(\dot z/s, \dot\mu)$, `(n, 4)`.
    - `special`: the located special points ([`jaxwheel.CycleSpecialPoint`][]),
        with their orbits; `special_kind`, `special_parameter`, `special_index`,
        `num_special` (properties) give the same as arrays, as on a
        [`jaxwheel.Branch`][].
    - `stop`: a [`jaxwheel.ContinuationStop`][], why the run ended.
    - `num_points` (a property): the number of points.
    """

    parameter: Float[Array, " n"]
    points: Float[Array, "n k 3"]
    states: Float[Array, "n k 4"]
    period: Float[Array, " n"]
    map_multipliers: Complex[Array, "n 3"]
    half_map_multipliers: Complex[Array, "n 3"]
    stable: Bool[Array, " n"]
    symmetric: Bool[Array, " n"]
    num_stick: Int[Array, " n"]
    stick_time: Float[Array, " n"]
    trivial_error: Float[Array, " n"]
    tangent: Float[Array, "n 4"]
    special: tuple
    stop: ContinuationStop

    @property
    def num_points(self) -> int:
        return self.parameter.shape[0]

    @property
    def special_kind(self) -> Int[Array, " special"]:
        return jnp.asarray([int(s.kind) for s in self.special], dtype=int)

    @property
    def special_parameter(self) -> Float[Array, " special"]:
        return jnp.asarray([float(s.parameter) for s in self.special], dtype=float)

    @property
    def special_index(self) -> Int[Array, " special"]:
        return jnp.asarray([s.index for s in self.special], dtype=int)

    @property
    def num_special(self) -> int:
        return len(self.special)


class _Point:
    """An point of the branch on the host: u = (z, mu) in physical units, the
    tangent normalised in this point's own weighted norm. The monodromy (two more
    integrations) is computed only for accepted and located points."""

    def __init__(self, u, tangent, ev, ana: _Analysis, weights):
        self.u = u
        self.tangent = tangent
        self.ev = ev
        self.ana = ana
        self.w = weights
        self.orbit = None
        mult = ana.multipliers
        self.tests = {
            SpecialPoint.FOLD: tangent[3],
            SpecialPoint.PERIOD_DOUBLING: float(np.real(np.prod(mult + 1))),
            SpecialPoint.NEIMARK_SACKER: _ns_test(mult),
            SpecialPoint.SYMMETRY_BREAKING: (
                float(np.real(np.prod(ana.half_multipliers + 1)))
                if ana.symmetric
                else np.nan
            ),
        }
        self.arrival_force = ana.arrival_force


def _ns_test(mult) -> float:
    i, j = np.triu_indices(len(mult), 1)
    return float(np.real(np.prod(mult[i] * mult[j] - 1)))


class _Continuer:
    """The state of one continuation run (host-side driver around the kernel).

    The state part of the arclength is measured relative to the size of the current
    cycle, dz_i / max(|z_i|, floor), re-scaled at every accepted
    point: a hunting cycle shrinks by an order of magnitude on its way to the fold,
    where a fixed scale would make the turn a tiny, badly resolved region."""

    def __init__(self, orbit: PeriodicOrbit, where, alg: CycleContinuation):
        self.where = where
        self.alg = alg
        self.sh = alg.shooting
        self.k = orbit.k
        self.params = orbit.params
        self.dparams = _lens_direction(self.params, where)

    def _weights(self, z):
        z = np.abs(np.asarray(z))
        scale = np.maximum(z, 1e-3 * np.max(z) + 1e-12)
        th = float(self.alg.theta)
        return np.concatenate([th / 3 / scale**2, [1 - th]])

    def params_at(self, mu):
        return _set(self.params, self.where, mu)

    def evaluate(self, u) -> _MapEval:
        return _evaluate(u[:3], self.params_at(u[3]), self.dparams, self.k, self.sh)

    def jacobian(self, ev):
        return np.concatenate([ev.jacobian - np.eye(3), ev.d_mu[:, None]], axis=1)

    def correct(self, u_pred, normal):
        """Newton on F = 0, normal . (u - u_pred) = 0 (the damped Newton of
        `jaxwheel._periodic.shooting`, in JAX); returns (u, ev, steps) or None."""
        sh = eqx.tree_at(
            lambda s: s.max_iterations, self.sh, int(self.alg.max_corrector_steps)
        )
        u, steps, result = _correct(
            jnp.asarray(u_pred, dtype=float),
            jnp.asarray(normal, dtype=float),
            self.params,
            self.where,
            self.k,
            sh,
        )
        if int(result) != 0:
            return None
        u = np.asarray(u)
        ev = self.evaluate(u)
        if not ev.ok:
            return None
        return u, ev, int(steps)

    def point(self, u, ev, t_prev, w_prev, orbit=True, warn=False) -> _Point:
        a = np.concatenate([self.jacobian(ev), (w_prev * t_prev)[None, :]], axis=0)
        t = np.linalg.solve(a, np.array([0.0, 0.0, 0.0, 1.0]))
        w = self._weights(u[:3])
        t = t / np.sqrt(np.sum(w * t * t))
        p = self.params_at(u[3])
        point = _Point(u, t, ev, _Analysis(ev, p, self.sh), w)
        if orbit:
            self.complete(point, warn)
        return point

    def complete(self, point: _Point, warn=False):
        if point.orbit is None:
            p = self.params_at(point.u[3])
            point.orbit = _orbit(
                point.ev, p, self.dparams, self.sh, 0, True, warn, point.ana
            )
        return point

    def acceptable(self, p: _Point) -> bool:
        return float(p.orbit.trivial_error) <= self.alg.max_trivial_error

    def step_to(self, a: _Point, sigma):
        """The point at arclength `sigma` along a's tangent, corrected onto its
        hyperplane."""
        u_pred = a.u + sigma * a.tangent
        out = self.correct(u_pred, a.w * a.tangent)
        if out is None:
            return None
        u, ev, _ = out
        return self.point(u, ev, a.tangent, a.w, orbit=False)


def _illinois(fun, s_a, g_a, s_b, g_b, tol, max_steps):
    """Root of `fun` in [s_a, s_b] with g_a, g_b of opposite signs (Illinois)."""
    best = None
    side = 0
    for _ in range(max_steps):
        s = s_b - g_b * (s_b - s_a) / (g_b - g_a)
        if not (min(s_a, s_b) < s < max(s_a, s_b)):
            s = 0.5 * (s_a + s_b)
        g, payload = fun(s)
        if payload is None:
            return best
        best = (s, payload)
        if g == 0 or abs(s_b - s_a) <= tol:
            return best
        if g * g_b < 0:
            s_a, g_a = s_b, g_b
            side = 0
        else:
            g_a = g_a * 0.5 if side == -1 else g_a
            side = -1
        s_b, g_b = s, g
        if abs(s_b - s_a) <= tol:
            return best
    return best


def _rotation_number(mult) -> float:
    mult = np.asarray(mult)
    complex_ = np.abs(mult.imag) > 1e-12
    if not np.any(complex_):
        return np.nan
    c = mult[complex_]
    m = c[np.argmin(np.abs(np.abs(c) - 1))]
    return float(abs(np.angle(m)) / (2 * np.pi))


def _validate(kind, orbit: PeriodicOrbit, tol=1e-3) -> bool:
    mult = np.asarray(orbit.map_multipliers)
    if kind == SpecialPoint.PERIOD_DOUBLING:
        return bool(np.min(np.abs(mult + 1)) < tol)
    if kind == SpecialPoint.NEIMARK_SACKER:
        complex_ = np.abs(mult.imag) > tol
        return bool(np.any(complex_ & (np.abs(np.abs(mult) - 1) < tol)))
    if kind == SpecialPoint.SYMMETRY_BREAKING:
        nu = np.asarray(orbit.half_map_multipliers)
        return bool(orbit.symmetric) and bool(np.nanmin(np.abs(nu + 1)) < tol)
    return True


def _flagged(a: _Point, b: _Point):
    """(kind, test function on a _Point) for every test that changed sign a -> b."""
    out = []
    for kind in (
        SpecialPoint.FOLD,
        SpecialPoint.PERIOD_DOUBLING,
        SpecialPoint.NEIMARK_SACKER,
        SpecialPoint.SYMMETRY_BREAKING,
    ):
        ga, gb = a.tests[kind], b.tests[kind]
        if np.isfinite(ga) and np.isfinite(gb) and ga * gb < 0:
            out.append((kind, lambda p, kind=kind: p.tests[kind]))
    fa, fb = a.arrival_force, b.arrival_force
    if len(fa) == len(fb) and len(fa):
        changed = np.nonzero(fa * fb < 0)[0]
        if len(changed):
            j = int(changed[0])
            out.append(
                (
                    SpecialPoint.CROSSING_SLIDING,
                    lambda p, j=j, n=len(fa): (
                        p.arrival_force[j] if len(p.arrival_force) == n else np.nan
                    ),
                )
            )
    elif np.min(fa, initial=np.inf) * np.min(fb, initial=np.inf) < 0:
        out.append(
            (
                SpecialPoint.CROSSING_SLIDING,
                lambda p: np.min(p.arrival_force, initial=np.nan),
            )
        )
    return out


def _on_parent_branch(orbit: PeriodicOrbit, sh: Shooting) -> bool:
    """A period-k orbit that repeats after k/2 returns, or a symmetric one: where a
    doubled or an asymmetric branch rejoins the branch it bifurcated from."""
    pts = np.asarray(orbit.points)
    tol = _symmetric_tolerance(sh)
    k = orbit.k
    if k % 2 == 0 and np.linalg.norm(pts[k // 2] - pts[0]) <= tol * np.linalg.norm(
        pts[0]
    ):
        return True
    return bool(orbit.symmetric)


def continue_cycles(
    orbit: PeriodicOrbit,
    *,
    where: Where = _speed,
    algorithm: CycleContinuation = CycleContinuation(),
    parameter_bounds: tuple[float, float] = (-np.inf, np.inf),
    direction: int = 1,
    max_points: int = 200,
    stop_at: tuple[int, ...] = (),
) -> CycleBranch:
    r"""Continue a branch of cycles from `orbit` in the parameter $\mu$ =
    `where(orbit.params)`, detecting and locating folds, period doublings,
    Neimark-Sacker, symmetry-breaking and crossing-sliding bifurcations (see
    [`jaxwheel.CycleContinuation`][] for the method and the test functions).

    **Arguments:**

    - `orbit`: a converged [`jaxwheel.PeriodicOrbit`][], the first point.
    - `where`: lens selecting the scalar leaf of the parameters to continue in
        (`lambda p: p.speed` by default; any leaf, e.g. `lambda p: p.conicity`), or
        its field name (`"conicity"`).
    - `algorithm`: the method and its knobs.
    - `parameter_bounds`: `(lower, upper)`: the run stops at the first point past a
        bound, corrected onto the bound.
    - `direction`: `+1` or `-1`, the initial sense of $\mu$.
    - `max_points`: the most points of the branch.
    - `stop_at`: kinds of special point after whose location the run stops (e.g.
        `(SpecialPoint.FOLD,)` for the critical speed).

    **Returns:** a [`jaxwheel.CycleBranch`][].

    **Example:**

    ```python
    orbit = jw.periodic_orbit(jw.WheelsetParams(speed=50.0), z50)
    branch = jw.continue_cycles(orbit, direction=-1, parameter_bounds=(40.0, 50.0))
    [(s.name, float(s.parameter)) for s in branch.special]
    ```
    """
    if direction not in (1, -1):
        raise ValueError("direction must be +1 or -1.")
    if max_points < 1:
        raise ValueError("max_points must be positive.")
    if not isinstance(algorithm, CycleContinuation):
        raise TypeError(
            "continue_cycles takes a CycleContinuation, got "
            f"{type(algorithm).__name__}."
        )
    where = as_lens(where, orbit.params)
    alg = algorithm
    c = _Continuer(orbit, where, alg)
    lower, upper = (float(b) for b in parameter_bounds)
    mu0 = float(where(orbit.params))
    u0 = np.concatenate([np.asarray(orbit.points[0]), [mu0]])
    ev0 = c.evaluate(u0)
    if not ev0.ok:
        raise RuntimeError("The start orbit does not return to the section.")
    e_mu = np.array([0.0, 0.0, 0.0, 1.0])
    first = c.point(u0, ev0, float(direction) * e_mu, e_mu, warn=True)
    points = [first]
    special: list[CycleSpecialPoint] = []
    # the step control on the host, as Python floats
    ds, ds_min, ds_max = float(alg.ds), float(alg.ds_min), float(alg.ds_max)
    grow, shrink = float(alg.grow), float(alg.shrink)
    stop = ContinuationStop.max_points
    to_bound = None
    while len(points) < max_points:
        a = points[-1]
        if to_bound is not None:
            out = c.correct(to_bound, e_mu)
        else:
            out = c.correct(a.u + ds * a.tangent, a.w * a.tangent)
        ok = out is not None
        if ok:
            u, ev, steps = out
            distance = float(np.sqrt(np.sum(a.w * (u - a.u) ** 2)))
            ok = distance <= 2 * ds or to_bound is not None
        if ok:
            b = c.point(u, ev, a.tangent, a.w)
            cos = float(np.sum(a.w * a.tangent * b.tangent)) / float(
                np.sqrt(np.sum(a.w * b.tangent**2))
            )
            ok = c.acceptable(b) and (
                cos >= math.cos(alg.max_turn) or to_bound is not None
            )
        if not ok:
            if to_bound is not None:
                stop = ContinuationStop.parameter_bound
                break
            ds *= shrink
            if ds < ds_min:
                stop = ContinuationStop.step_size_too_small
                break
            continue
        if float(b.orbit.period) > alg.period_limit * float(first.orbit.period):
            stop = ContinuationStop.period_limit
            break
        if _on_parent_branch(b.orbit, c.sh) and not _on_parent_branch(
            first.orbit, c.sh
        ):
            stop = ContinuationStop.branch_point
            break
        if to_bound is None and not (lower <= u[3] <= upper):
            bound = upper if u[3] > upper else lower
            frac = (bound - a.u[3]) / (u[3] - a.u[3])
            to_bound = a.u + frac * (u - a.u)
            to_bound[3] = bound
            continue
        sigma = float(ds if to_bound is None else np.sum(a.w * a.tangent * (u - a.u)))
        found = _locate_all(c, a, b, sigma, len(points) - 1)
        if len(a.ana.durations) != len(b.ana.durations) and not any(
            s.kind == SpecialPoint.CROSSING_SLIDING for s in found
        ):
            warn_user(
                f"The number of stick segments changed from {len(a.ana.durations)} to "
                f"{len(b.ana.durations)} between {a.u[3]:.8g} and {b.u[3]:.8g} "
                "without a crossing-sliding point (a grazing or another sliding "
                "bifurcation, not located).",
            )
        special.extend(found)
        points.append(b)
        if to_bound is not None:
            stop = ContinuationStop.parameter_bound
            break
        if any(s.kind in stop_at for s in found):
            stop = ContinuationStop.stop_point
            break
        if steps <= alg.fast_steps:
            ds = min(ds * grow, ds_max)
    return _branch(points, special, stop)


def _locate_all(c: _Continuer, a: _Point, b: _Point, sigma, index):
    found = []
    for kind, test in _flagged(a, b):

        def fun(s, test=test):
            if s <= 0:
                return test(a), a
            if s >= sigma:
                return test(b), b
            p = c.step_to(a, s)
            if p is None:
                return np.nan, None
            return test(p), p

        ga, gb = test(a), test(b)
        res = _illinois(
            fun, 0.0, ga, sigma, gb, c.alg.locate_tol, c.alg.max_locate_steps
        )
        if res is None:
            warn_user(
                f"A {bifurcation_name(kind)} was flagged between "
                f"{c.where(a.orbit.params):.6g} and {c.where(b.orbit.params):.6g} "
                "but could not be located.",
            )
            continue
        _, p = res
        c.complete(p)
        if not _validate(kind, p.orbit):
            continue
        trust = bool(float(p.orbit.trivial_error) <= c.sh.trivial_tolerance)
        if not trust:
            warn_user(
                f"The {bifurcation_name(kind)} at {float(c.where(p.orbit.params)):.8g} "
                f"has a trivial-multiplier error {float(p.orbit.trivial_error):.2e} "
                "(PeriodicOrbit.trivial_error): not trustworthy; tighten the "
                "tolerances."
            )
        rot = (
            _rotation_number(p.orbit.map_multipliers)
            if kind == SpecialPoint.NEIMARK_SACKER
            else np.nan
        )
        found.append(
            CycleSpecialPoint(
                kind=int(kind),
                parameter=jnp.asarray(float(p.u[3])),
                orbit=p.orbit,
                rotation_number=jnp.asarray(rot),
                index=index,
                trustworthy=trust,
            )
        )
    return found


def _branch(points: list[_Point], special, stop) -> CycleBranch:
    def stack(fn, dtype=None):
        return jnp.asarray(np.stack([fn(p) for p in points]), dtype=dtype)

    return CycleBranch(
        parameter=stack(lambda p: p.u[3]),
        points=stack(lambda p: np.asarray(p.orbit.points)),
        states=stack(lambda p: np.asarray(p.orbit.states)),
        period=stack(lambda p: float(p.orbit.period)),
        map_multipliers=stack(lambda p: np.asarray(p.orbit.map_multipliers)),
        half_map_multipliers=stack(lambda p: np.asarray(p.orbit.half_map_multipliers)),
        stable=stack(lambda p: bool(p.orbit.stable)),
        symmetric=stack(lambda p: bool(p.orbit.symmetric)),
        num_stick=stack(lambda p: int(p.orbit.num_stick)),
        stick_time=stack(lambda p: float(p.orbit.stick_time)),
        trivial_error=stack(lambda p: float(p.orbit.trivial_error)),
        tangent=stack(lambda p: p.tangent),
        special=tuple(special),
        stop=stop,
    )


# ---------------------------------------------------------------------------------
# Branch switching
# ---------------------------------------------------------------------------------


def _critical_vector(matrix, value):
    """The real unit eigenvector of `matrix` for its eigenvalue nearest `value`,
    its largest component positive (a reproducible sense for `amplitude`)."""
    eig, vec = np.linalg.eig(matrix)
    j = int(np.argmin(np.abs(eig - value)))
    v = np.real(vec[:, j])
    v = v / np.linalg.norm(v)
    return v * np.sign(v[int(np.argmax(np.abs(v)))])


def switch_branch(
    point: CycleSpecialPoint,
    *,
    where: Where = _speed,
    amplitude: float = 1e-3,
    algorithm: CycleContinuation = CycleContinuation(),
) -> PeriodicOrbit:
    r"""Switch from a located period-doubling or symmetry-breaking point onto the
    branch that bifurcates there: the period-doubled cycle, or an asymmetric cycle.

    Both are pitchforks of a fixed-point problem $F(z, \mu) = 0$ through the old
    cycle $(z^*, \mu^*)$, with a critical eigenvector $v$ ($|v| = 1$):

    - period doubling of a period-$k$ cycle: $D_zP^k v = -v$, and the new problem is
        $F(z, \mu) = P^{2k}(z;\mu) - z$, in which $D_zP^{2k} = (D_zP^k)^2$ has the
        multiplier $+1$ with the same $v$;
    - symmetry breaking of a symmetric cycle ($P^k = G^2$, $G$ the half map; see the
        module docstring): $DG\,v = -v$, so $D_zP^k v = v$, and the new problem is
        $F(z, \mu) = P^k(z;\mu) - z$ itself.

    In either, $(v, 0)$ and the old branch's tangent $t_1 = (z^{*\prime}, 1)$ span
    the null space of $[D_zF,\ \partial_\mu F]$ at the branch point, and the new
    branch leaves it along $(v, 0)$. As in AUTO's branch switching (Doedel, Keller
    & Kernevez 1991), the predictor is a step $\varepsilon$ along $v$,

    $$u^{(0)} = (z^* + \varepsilon v,\ \mu^*),\qquad
    \varepsilon = \text{amplitude}\cdot|z^*| ,$$

    and Newton's method (the corrector of [`jaxwheel.continue_cycles`][], $\mu$ free)
    solves

    $$F(z, \mu) = 0,\qquad \langle n, u - u^{(0)}\rangle = 0,\qquad
    n = (v, 0) - \frac{\langle (v, 0), t_1\rangle}{\langle t_1, t_1\rangle}\,t_1 ,$$

    in the weighted inner product of [`jaxwheel.CycleContinuation`][]. Making $n$
    orthogonal to $t_1$ keeps the old branch off the hyperplane near $u^*$ (with
    $n = (v, 0)$ it would cross it at $\mu - \mu^* = \varepsilon /
    (v\cdot z^{*\prime})$, which a large $\varepsilon$ can reach first); $t_1$ comes
    from $(D_zP^k - I)z^{*\prime} = -\partial_\mu P^k$ at a period doubling and from
    the half map, $(DG - I)z^{*\prime} = -\partial_\mu G$, at a symmetry breaking
    (where $D_zP^k - I$ is singular). On a pitchfork the new cycle lies at
    $\mu - \mu^* = O(\varepsilon^2)$; the sign of `amplitude` selects the half of
    it: (near $\mu^*$) the doubled cycle started at its other section point, or the
    mirror image.

    The result is checked to be new: a doubled orbit must not repeat after $k$
    returns, $|z_k - z_0| > \delta|z_0|$, and an asymmetric one must not be its own
    mirror image (`mirror_distance` $> \delta$), with $\delta$ the tolerance by
    which [`jaxwheel.PeriodicOrbit`][] decides symmetry
    ($\max(10^{-6}, 10^3\,$`newton_rtol`$)$).

    **Arguments:**

    - `point`: a [`jaxwheel.CycleSpecialPoint`][] of kind `PERIOD_DOUBLING` or
        `SYMMETRY_BREAKING`, from [`jaxwheel.continue_cycles`][].
    - `where`: the lens (or field name) of the continuation parameter that located
        it.
    - `amplitude`: $\varepsilon/|z^*|$, the size of the predictor step relative to
        the cycle (Euclidean norm of the section coordinates); negative for the other
        half of the new branch. Small enough for the pitchfork's leading terms to
        dominate: at the wheelset's period doubling of the asymmetric period-2 cycle
        (60.128 m/s), $\pm 10^{-2}$ already lands 0.2 and 1 m/s away, and
        $5\cdot 10^{-2}$ on another cycle at 46 m/s.
    - `algorithm`: the corrector's options and shooting tolerances.

    **Returns:** the new [`jaxwheel.PeriodicOrbit`][] (`k` doubled at a period
    doubling), a start for [`jaxwheel.continue_cycles`][]. Away from the branch
    point, `direction` $= \operatorname{sign}(\mu - \mu^*)$, the run follows the
    new branch. Towards it, the run reaches the branch point, where the corrector
    may either turn onto the branch's other half (a fold there) or cross onto the
    old branch, whose cycles then repeat after $k$ returns or are symmetric
    (the wheelset's period-4 branch from 60.128 m/s does the latter even at
    `ds = 0.002`): the other half is better reached by the opposite `amplitude`.
    For a period doubling it is the same set of orbits anyway.

    **Example:**

    ```python
    branch = jw.continue_cycles(orbit, stop_at=(jw.SpecialPoint.PERIOD_DOUBLING,))
    (pd,) = branch.special
    doubled = jw.switch_branch(pd)  # doubled.k == 2 * orbit.k
    jw.continue_cycles(doubled, parameter_bounds=(pd.parameter, pd.parameter + 0.5))
    ```
    """
    kind = SpecialPoint(int(point.kind))
    if kind not in (
        SpecialPoint.PERIOD_DOUBLING,
        SpecialPoint.SYMMETRY_BREAKING,
    ):
        raise ValueError(
            "switch_branch starts from a period_doubling or symmetry_breaking point, "
            f"got a {bifurcation_name(kind)}."
        )
    if not np.isfinite(amplitude) or amplitude == 0:
        raise ValueError(f"amplitude must be finite and nonzero, got {amplitude}.")
    orbit = point.orbit
    where = as_lens(where, orbit.params)
    c = _Continuer(orbit, where, algorithm)
    sh = c.sh
    mu0 = float(where(orbit.params))
    z0 = np.asarray(orbit.points[0], dtype=float)
    ev = c.evaluate(np.concatenate([z0, [mu0]]))
    if not ev.ok:
        raise RuntimeError("The cycle at the special point does not return.")
    eye = np.eye(3)
    if kind == SpecialPoint.PERIOD_DOUBLING:
        matrix, d_mu = ev.jacobian, ev.d_mu
        k_new = 2 * c.k
    else:
        i, dist = _mirror(ev, c.params)
        if i is None or dist >= _symmetric_tolerance(sh):
            raise ValueError("A symmetry-breaking point needs a symmetric cycle.")
        matrix = _half_jacobian(ev, i)
        d_mu = -ev.run.devent_states[4, i][_Z]
        k_new = c.k
    nu = np.linalg.eigvals(matrix)
    if np.min(np.abs(nu + 1)) > 1e-2:
        raise ValueError(
            f"No multiplier near -1 at the {bifurcation_name(kind)} point (nearest "
            f"{nu[int(np.argmin(np.abs(nu + 1)))]:.6g}): locate it first."
        )
    v = _critical_vector(matrix, -1.0)
    t_old = np.concatenate([np.linalg.solve(matrix - eye, -d_mu), [1.0]])
    w = c._weights(z0)
    e_v = np.concatenate([v, [0.0]])
    normal = e_v - np.sum(w * e_v * t_old) / np.sum(w * t_old * t_old) * t_old
    u_pred = np.concatenate([z0 + amplitude * np.linalg.norm(z0) * v, [mu0]])
    # the same corrector and shooting kernel, on the new problem (k_new returns)
    c.k = k_new
    out = c.correct(u_pred, w * normal)
    if out is None:
        raise RuntimeError(
            f"The corrector did not converge from the {bifurcation_name(kind)} point "
            f"with amplitude {amplitude:g}: try a smaller amplitude (or raise "
            "CycleContinuation.max_corrector_steps)."
        )
    u, ev_new, steps = out
    params = c.params_at(u[3])
    new = _orbit(ev_new, params, c.dparams, sh, steps, True)
    pts = np.asarray(new.points)
    if kind == SpecialPoint.PERIOD_DOUBLING:
        gap = float(np.linalg.norm(pts[orbit.k] - pts[0]) / np.linalg.norm(pts[0]))
        repeated = gap <= _symmetric_tolerance(sh)
        what = f"a period-{orbit.k} cycle (|z_k - z_0|/|z_0| = {gap:.2e})"
    else:
        repeated = bool(new.symmetric)
        what = f"a symmetric cycle (mirror distance {float(new.mirror_distance):.2e})"
    if repeated:
        # near the start the step was too small to leave the old cycle; far from it
        # Newton left the neighbourhood of the branch point (a step too large)
        moved = np.sqrt(np.sum(w * (u - u_pred) ** 2))
        step = np.sqrt(np.sum(w * (u_pred - np.concatenate([z0, [mu0]])) ** 2))
        hint = (
            "use a larger amplitude"
            if moved <= 10 * step
            else f"far from the {bifurcation_name(kind)} at {mu0:.8g}: use a smaller "
            "amplitude"
        )
        raise RuntimeError(
            f"switch_branch converged onto {what} at {float(u[3]):.8g}, {hint}."
        )
    return new
