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

from .._continuation.lens import _speed, as_lens, Where
from .._continuation.types import (
    bifurcation_name,
    ContinuationStop,
    SpecialPoint,
)
from .._misc.user_warning import warn_user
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
    PeriodicOrbit,
)
from .shooting import Shooting


# ---------------------------------------------------------------------------------
# Continuation of cycles
# ---------------------------------------------------------------------------------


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
