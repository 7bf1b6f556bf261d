"""Continuation of periodic orbits: the `CycleContinuation` algorithm, the
`CycleBranch` it returns with its `CycleSpecialPoint`s, and `continue_cycles`, the
host-driven pseudo-arclength continuation around the shooting kernel of
`jaxwheel._periodic.orbit`, with the detection and location of cycle bifurcations
(folds, period doublings, pitchforks, Neimark-Sacker; the theory is in that module's
notes)."""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._continuation.lens import _speed, study_lens, Where
from .._continuation.types import (
    bifurcation_name,
    ContinuationStop,
    SpecialPoint,
)
from .._misc.user_warning import warn_user
from .._wheelset.params import WheelsetParams
from .cycle_types import CycleBranch, CycleContinuation, CycleSpecialPoint
from .orbit import (
    _Analysis,
    _correct,
    _evaluate,
    _lens_direction,
    _MapEval,
    _orbit,
    _set,
    _symmetric_tolerance,
    mirror_symmetric,
    PeriodicOrbit,
)
from .shooting import Shooting


# ---------------------------------------------------------------------------------
# Continuation of cycles
# ---------------------------------------------------------------------------------


class _Point:
    """An point of the branch on the host: u = (z, mu) in physical units, the
    tangent normalised in this point's own weighted norm. The monodromy (two more
    integrations) is computed only for accepted and located points. Without the
    wheelset's mirror symmetry (`symmetric` False) there is no symmetry-breaking
    test."""

    def __init__(self, u, tangent, ev, ana: _Analysis, weights, symmetric=True):
        self.u = u
        self.tangent = tangent
        self.ev = ev
        self.ana = ana
        self.w = weights
        self.orbit = None
        mult = ana.multipliers
        self.tests = {
            SpecialPoint.FOLD: tangent[-1],
            SpecialPoint.PERIOD_DOUBLING: float(np.real(np.prod(mult + 1))),
            SpecialPoint.NEIMARK_SACKER: _ns_test(mult),
            SpecialPoint.SYMMETRY_BREAKING: (
                float(np.real(np.prod(ana.half_multipliers + 1)))
                if symmetric and ana.symmetric
                else np.nan
            ),
        }
        # the arrivals on Sigma grouped by contact (in order within each): a
        # crossing-sliding point is a zero of one contact's s_i R_i - F_s,i, and
        # the contacts' arrivals may interleave differently from point to point
        order = np.argsort(ana.arrival_contact, kind="stable")
        self.arrival_force = ana.arrival_force[order]
        self.arrival_contact = ana.arrival_contact[order]


def _ns_test(mult) -> float:
    i, j = np.triu_indices(len(mult), 1)
    return float(np.real(np.prod(mult[i] * mult[j] - 1)))


class _Continuer:
    """The state of one continuation run (host-side driver around the kernel).

    The state part of the arclength is measured relative to the size of the current
    cycle, dz_i / max(|z_i|, floor), re-scaled at every accepted
    point: a hunting cycle shrinks by an order of magnitude on its way to the fold,
    where a fixed scale would make the turn a tiny, badly resolved region.

    `m` is the number of section coordinates (3 for the wheelset), u has m + 1
    entries; `symmetric` says whether the system has the wheelset's mirror
    symmetry (`mirror_symmetric`), without which the symmetry tests are skipped."""

    def __init__(self, orbit: PeriodicOrbit, where, alg: CycleContinuation):
        self.where = where
        self.alg = alg
        self.sh = alg.shooting
        self.k = orbit.k
        self.m = int(orbit.points.shape[-1])
        self.params = orbit.params
        self.dparams = _lens_direction(self.params, where)
        self.symmetric = mirror_symmetric(self.params)

    def _weights(self, z):
        z = np.abs(np.asarray(z))
        scale = np.maximum(z, 1e-3 * np.max(z) + 1e-12)
        th = float(self.alg.theta)
        return np.concatenate([th / self.m / scale**2, [1 - th]])

    def e_mu(self):
        """The unit vector of the parameter in u."""
        e = np.zeros(self.m + 1)
        e[-1] = 1.0
        return e

    def params_at(self, mu):
        return _set(self.params, self.where, mu)

    def evaluate(self, u) -> _MapEval:
        m = self.m
        return _evaluate(u[:m], self.params_at(u[m]), self.dparams, self.k, self.sh)

    def jacobian(self, ev):
        return ev.bordered_jacobian()

    def correct(self, u_pred, normal):
        """Newton on F = 0, normal . (u - u_pred) = 0 (the damped Newton of
        `jaxwheel._periodic.shooting`, from the host); returns (u, ev, steps) or
        None."""
        sh = eqx.tree_at(
            lambda s: s.max_iterations, self.sh, int(self.alg.max_corrector_steps)
        )
        u, steps, result, ev = _correct(
            u_pred, normal, self.params, self.dparams, self.where, self.k, sh
        )
        if result != 0 or not ev.ok:
            return None
        return u, ev, steps

    def point(self, u, ev, t_prev, w_prev, orbit=True, warn=False) -> _Point:
        a = np.concatenate([self.jacobian(ev), (w_prev * t_prev)[None, :]], axis=0)
        t = np.linalg.solve(a, self.e_mu())
        w = self._weights(u[: self.m])
        t = t / np.sqrt(np.sum(w * t * t))
        p = self.params_at(u[-1])
        point = _Point(u, t, ev, _Analysis(ev, p, self.sh), w, self.symmetric)
        if orbit:
            self.complete(point, warn)
        return point

    def complete(self, point: _Point, warn=False):
        if point.orbit is None:
            p = self.params_at(point.u[-1])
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


def _validate(kind, orbit: PeriodicOrbit, tol=1e-3, symmetric=True) -> bool:
    mult = np.asarray(orbit.map_multipliers)
    if kind == SpecialPoint.PERIOD_DOUBLING:
        return bool(np.min(np.abs(mult + 1)) < tol)
    if kind == SpecialPoint.NEIMARK_SACKER:
        complex_ = np.abs(mult.imag) > tol
        return bool(np.any(complex_ & (np.abs(np.abs(mult) - 1) < tol)))
    if kind == SpecialPoint.SYMMETRY_BREAKING:
        if not (symmetric and bool(orbit.symmetric)):
            return False
        nu = np.asarray(orbit.half_map_multipliers)
        return bool(np.nanmin(np.abs(nu + 1)) < tol)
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
    # the arrivals by contact: compared one to one where every contact arrives as
    # often at both points, else by their smallest s R - F_s
    fa, fb = a.arrival_force, b.arrival_force
    contacts = a.arrival_contact
    if np.array_equal(contacts, b.arrival_contact) and len(fa):
        changed = np.nonzero(fa * fb < 0)[0]
        if len(changed):
            j = int(changed[0])
            out.append(
                (
                    SpecialPoint.CROSSING_SLIDING,
                    lambda p, j=j, c=contacts: (
                        p.arrival_force[j]
                        if np.array_equal(p.arrival_contact, c)
                        else np.nan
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


def _on_parent_branch(orbit: PeriodicOrbit, sh: Shooting, symmetric=True) -> bool:
    """A period-k orbit that repeats after k/2 returns, or a symmetric one (of a
    system with the mirror symmetry): where a doubled or an asymmetric branch
    rejoins the branch it bifurcated from."""
    pts = np.asarray(orbit.points)
    tol = _symmetric_tolerance(sh)
    k = orbit.k
    if k % 2 == 0 and np.linalg.norm(pts[k // 2] - pts[0]) <= tol * np.linalg.norm(
        pts[0]
    ):
        return True
    return symmetric and bool(orbit.symmetric)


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

    `orbit` may be a periodic orbit of any system [`jaxwheel.periodic_orbit`][]
    takes: the wheelset, or an [`jaxwheel.AbstractFilippovSystem`][] of any
    `state_size` $n$ (a [`jaxwheel.systems.Vehicle`][], a
    [`jaxwheel.systems.BeltOscillator`][]), continued in its $m = n - 1$ section
    coordinates, its `orbit.params` the system and `where` a lens on it. Such a
    system gets every test but the symmetry-breaking one where it has no known
    mirror symmetry (an [`jaxwheel.AbstractDryFrictionSystem`][]: its cycles are
    never `symmetric`, as in `periodic_orbit`, so neither a symmetry-breaking point
    nor a return to a symmetric parent branch is detected), and its
    crossing-sliding points from each contact's arrival forces
    $s_iR_i - F_{s,i}$.

    **Arguments:**

    - `orbit`: a converged [`jaxwheel.PeriodicOrbit`][], the first point.
    - `where`: lens selecting the scalar leaf of the parameters to continue in
        (`lambda p: p.speed` by default; any leaf, e.g. `lambda p: p.conicity`), or
        its field name (`"conicity"`). On a system the lens applies to the system:
        `"belt_speed"` for the belt oscillator; for a system that holds the
        wheelset's parameters as `params` (the `Vehicle`) the default and the name
        `"speed"` are `lambda s: s.params.speed`, as in
        [`jaxwheel.critical_speed`][].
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
    belt = jw.periodic_orbit(jw.systems.BeltOscillator(1.5, 4.0, 0.3, 2.0, 1.2), [0.15])
    jw.continue_cycles(belt, where="belt_speed", parameter_bounds=(0.3, 1.0)).period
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
    if where is _speed and not isinstance(orbit.params, WheelsetParams):
        # the default names the speed: a Vehicle's is its wheelset's
        where = "speed"
    where = study_lens(where, orbit.params)
    try:
        mu0 = float(where(orbit.params))
    except (AttributeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(
            f"where: {where!r} does not select a scalar parameter of "
            f"{type(orbit.params).__name__} ({e})."
        ) from None
    alg = algorithm
    c = _Continuer(orbit, where, alg)
    lower, upper = (float(b) for b in parameter_bounds)
    u0 = np.concatenate([np.asarray(orbit.points[0]), [mu0]])
    ev0 = c.evaluate(u0)
    if not ev0.ok:
        raise RuntimeError("The start orbit does not return to the section.")
    e_mu = c.e_mu()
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
        if _on_parent_branch(b.orbit, c.sh, c.symmetric) and not _on_parent_branch(
            first.orbit, c.sh, c.symmetric
        ):
            stop = ContinuationStop.branch_point
            break
        if to_bound is None and not (lower <= u[-1] <= upper):
            bound = upper if u[-1] > upper else lower
            frac = (bound - a.u[-1]) / (u[-1] - a.u[-1])
            to_bound = a.u + frac * (u - a.u)
            to_bound[-1] = bound
            continue
        sigma = float(ds if to_bound is None else np.sum(a.w * a.tangent * (u - a.u)))
        found = _locate_all(c, a, b, sigma, len(points) - 1)
        if len(a.ana.durations) != len(b.ana.durations) and not any(
            s.kind == SpecialPoint.CROSSING_SLIDING for s in found
        ):
            warn_user(
                f"The number of stick segments changed from {len(a.ana.durations)} to "
                f"{len(b.ana.durations)} between {a.u[-1]:.8g} and {b.u[-1]:.8g} "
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
        if not _validate(kind, p.orbit, symmetric=c.symmetric):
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
                parameter=jnp.asarray(float(p.u[-1])),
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
        parameter=stack(lambda p: p.u[-1]),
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
