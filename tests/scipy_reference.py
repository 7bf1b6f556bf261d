"""Independent numpy/scipy reference for the nonsmooth wheelset model.

This module re-implements the model of ``docs/model.md`` (Zhang, True & Dai,
IJBC 2018, with the corrections stated there) from the equations alone, without
importing ``jaxwheel``.  The test suite uses it as ground truth for the JAX
event-driven integrator, so it favours clarity and tight tolerances over speed.

State ``x = [y, ydot, psi, psidot]``.  The switching surface is ``Sigma = {ydot = 0}``
and the integrator is a hybrid loop over three modes:

* ``+1``: ``ydot > 0``, damper friction ``-F_mu(ydot)``;
* ``-1``: ``ydot < 0``, damper friction ``+F_mu(ydot)``;
* ``0``: stick, ``y`` frozen, ``ydot = 0``, yaw follows ``I psiddot = -2 a F_x`` with
  ``xi_y = -psi``.

On ``Sigma`` the non-friction lateral force is ``R = 2 F_y + 2 Ks y + F_T(y)`` (``F_T``
the optional flange force, :func:`flange_force`).  Arriving on
``Sigma`` with ``|R| < F_static`` the damper sticks, otherwise the orbit crosses into
mode ``sign(-R)``; a stuck orbit leaves into mode ``sign(-R)`` when ``|R|`` reaches
``F_static``.  Every switch is located by a terminal ``solve_ivp`` event and the
integration restarts in the new mode.

The module also gives closed-form solutions of two 1-DOF Coulomb-friction problems
(:func:`coulomb_oscillator`, :func:`ramp_stick_slip`) used to validate the hybrid
logic independently of the wheelset equations.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp


__all__ = [
    "Params",
    "default_params",
    "creep_forces",
    "friction_magnitude",
    "flange_force",
    "rhs",
    "lateral_force",
    "decide_mode",
    "HybridResult",
    "simulate_hybrid",
    "section_points",
    "CoulombResult",
    "coulomb_oscillator",
    "RampStickSlipResult",
    "ramp_stick_slip",
]


# ---------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Params:
    """Model parameters (docs/model.md table), SI units.

    ``F_static`` is the friction force at zero sliding speed (the stick bound) and
    ``F_kinetic`` the high-speed limit; the printed paper swaps them (docs/model.md).
    """

    m: float = 1022.0
    I: float = 678.0  # noqa: E741 - the paper's symbol for the yaw inertia
    a: float = 0.75
    C: float = 6.5630e6
    Ks: float = 1.0e6
    Psi: float = 0.54219
    Phi: float = 0.60252
    r0: float = 0.4572
    lam: float = 0.15
    muN: float = 10.0e3
    alpha: float = 50.0
    F_static: float = 1200.0
    F_kinetic: float = 1000.0
    V: float = 50.0
    # the flange (off with k0 = 0): a dead band of half-width delta, stiffness k0,
    # smoothed over eps (softplus), as docs/model.md states it
    flange_k0: float = 0.0
    flange_delta: float = 0.0091
    flange_eps: float = 1e-4

    def replace(self, **changes: float) -> Params:
        """Return a copy with some fields overridden."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


def default_params(**overrides: float) -> Params:
    """Default parameters, with keyword overrides (e.g. ``V=44.48``)."""
    return Params(**overrides)


def _as_params(p: Params | dict | None) -> Params:
    if p is None:
        return Params()
    if isinstance(p, Params):
        return p
    return Params(**p)


# ---------------------------------------------------------------------------
# Force laws and vector fields
# ---------------------------------------------------------------------------


def creep_forces(xi_x: float, xi_y: float, p: Params) -> tuple[float, float]:
    """Vermeulen-Johnson creep forces ``(F_x, F_y)``.

    Uses ``F_R / xi_R = C (1 - u/3 + u^2/27)`` below saturation so the forces are
    finite at zero creepage (docs/model.md); ``F_R = mu N`` for ``u >= 3``.
    """
    sx = xi_x / p.Phi
    sy = xi_y / p.Psi
    xi_r = math.hypot(sx, sy)
    u = p.C * xi_r / p.muN
    if u < 3.0:
        g = p.C * (1.0 - u / 3.0 + u * u / 27.0)
    else:
        g = p.muN / xi_r
    return sx * g, sy * g


def friction_magnitude(ydot: float, p: Params) -> float:
    """``F_mu(ydot) = F_s sech(alpha ydot) + F_k (1 - sech(alpha ydot))``."""
    z = abs(p.alpha * ydot)
    # exp(-z) form of sech avoids cosh overflow at large speeds.
    e = math.exp(-z)
    sech = 2.0 * e / (1.0 + e * e)
    return p.F_kinetic + (p.F_static - p.F_kinetic) * sech


def _softplus(x: float) -> float:
    # log(1 + e^x) without overflow
    return max(x, 0.0) + math.log1p(math.exp(-abs(x)))


def flange_force(y: float, p: Params) -> float:
    """``F_T(y) = k0 eps [softplus((y - delta)/eps) - softplus((-y - delta)/eps)]``."""
    if p.flange_k0 == 0.0:
        return 0.0
    e, d = p.flange_eps, p.flange_delta
    return p.flange_k0 * e * (_softplus((y - d) / e) - _softplus((-y - d) / e))


def _derivs(x: np.ndarray, mode: int, p: Params) -> list[float]:
    # Python floats: scalar arithmetic on them is cheaper than on numpy scalars.
    y, ydot, psi, psidot = np.asarray(x, dtype=float).tolist()
    if mode == 0:
        fx, _ = creep_forces(p.a * psidot / p.V + p.lam * y / p.r0, -psi, p)
        return [0.0, 0.0, psidot, -2.0 * p.a * fx / p.I]
    fx, fy = creep_forces(p.a * psidot / p.V + p.lam * y / p.r0, ydot / p.V - psi, p)
    friction = mode * friction_magnitude(ydot, p)
    yddot = (-2.0 * fy - 2.0 * p.Ks * y - flange_force(y, p) - friction) / p.m
    return [ydot, yddot, psidot, -2.0 * p.a * fx / p.I]


def rhs(t: float, x, mode: int, p: Params | dict | None = None) -> np.ndarray:
    """Vector field of one mode: ``+1`` (ydot > 0), ``-1`` (ydot < 0), ``0`` (stick).

    In mode ``+-1`` the friction sign is the mode sign, whatever the sign of
    ``x[1]``: the mode, not the state, selects the smooth field (Filippov side
    fields extended across ``Sigma``).  ``t`` is unused (autonomous system).
    """
    del t
    return np.array(_derivs(x, mode, _as_params(p)))


def lateral_force(x, p: Params | dict | None = None) -> float:
    """``R = 2 F_y + 2 Ks y + F_T(y)`` evaluated at ``ydot = 0`` (all lateral forces
    but friction on ``Sigma``)."""
    p = _as_params(p)
    y, _, psi, psidot = (float(v) for v in x)
    _, fy = creep_forces(p.a * psidot / p.V + p.lam * y / p.r0, -psi, p)
    return 2.0 * fy + 2.0 * p.Ks * y + flange_force(y, p)


def decide_mode(x, p: Params | dict | None = None) -> int:
    """Mode for a state on ``Sigma``: stick if ``|R| < F_static``, else ``sign(-R)``."""
    p = _as_params(p)
    r = lateral_force(x, p)
    if abs(r) < p.F_static:
        return 0
    return -1 if r > 0 else 1


# ---------------------------------------------------------------------------
# Hybrid integrator
# ---------------------------------------------------------------------------

_KINDS = ("cross_up", "cross_down", "stick", "leave_up", "leave_down", "graze")


@dataclasses.dataclass
class HybridResult:
    """Output of :func:`simulate_hybrid`.

    ``event_kinds[i]`` is one of ``"cross_up"`` (mode -1 -> +1 through Sigma),
    ``"cross_down"`` (+1 -> -1), ``"stick"`` (arrival on Sigma, damper sticks),
    ``"leave_up"`` (stick -> +1), ``"leave_down"`` (stick -> -1), and the
    degenerate ``"graze"`` (touch of Sigma at ``|R| = F_s`` returning to the same
    side; not expected except at tangencies).
    ``event_from_modes`` records the mode each event ends (needed to tell a stick
    arrival from above or below).  ``section_*`` hold the Poincare section points.
    """

    event_times: np.ndarray
    event_states: np.ndarray
    event_kinds: list[str]
    event_from_modes: np.ndarray
    section_times: np.ndarray
    section_states: np.ndarray
    final_time: float
    final_state: np.ndarray
    final_mode: int
    initial_mode: int
    nfev: int
    wall_time: float

    @property
    def n_events(self) -> int:
        return len(self.event_kinds)

    @property
    def return_times(self) -> np.ndarray:
        """Differences of consecutive section times (length ``n_sections - 1``)."""
        return np.diff(self.section_times)

    def stick_intervals(self) -> np.ndarray:
        """``(n, 2)`` array of ``[t_stick, t_leave]`` for completed stick phases."""
        out = []
        t_start = None
        for t, kind in zip(self.event_times, self.event_kinds):
            if kind == "stick":
                t_start = t
            elif kind.startswith("leave") and t_start is not None:
                out.append((t_start, t))
                t_start = None
        return np.array(out, dtype=float).reshape(-1, 2)


def _make_events(mode: int, t_start: float, p: Params) -> list[Callable]:
    """Terminal events of a mode, blind at its start time.

    Returning a value on the mode's own side at ``t == t_start`` means a
    restart exactly on the event surface (e.g. leaving stick, where ``yddot = 0``)
    can never fire at once: the first accepted root lies strictly after the start.
    """
    if mode != 0:

        def hit_sigma(t, x):
            return float(mode) if t <= t_start else float(x[1])

        hit_sigma.terminal = True
        # Approaching Sigma from the mode's own side: ydot falls in +1, rises in -1.
        hit_sigma.direction = -float(mode)
        return [hit_sigma]

    fs = p.F_static

    def upper(t, x):
        return -1.0 if t <= t_start else lateral_force(x, p) - fs

    def lower(t, x):
        return 1.0 if t <= t_start else lateral_force(x, p) + fs

    upper.terminal = True
    upper.direction = 1.0
    lower.terminal = True
    lower.direction = -1.0
    return [upper, lower]


def simulate_hybrid(
    x0,
    t1: float,
    p: Params | dict | None = None,
    method: str = "DOP853",
    rtol: float = 1e-12,
    atol: float = 1e-12,
    max_events: int = 100000,
    section: str | None = "paper",
    *,
    t0: float = 0.0,
    mode0: int | None = None,
    section_after: float = -math.inf,
    max_sections: int | None = None,
) -> HybridResult:
    """Integrate the Filippov wheelset from ``(t0, x0)`` to ``t1``.

    Parameters
    ----------
    x0, t1, p : initial state, end time, parameters (``None``: defaults).
    method, rtol, atol : passed to :func:`scipy.integrate.solve_ivp` per segment.
    max_events : a :class:`RuntimeError` is raised if more switches are needed.
    section : ``"paper"`` records every arrival on ``ydot = 0`` from mode ``+1`` with
        ``y >= 0`` (the paper's section ``{x1 >= 0, x2 = 0}``, whether the orbit then
        crosses or sticks); ``"all"`` records every arrival on Sigma from a sliding
        mode; ``None`` records none.
    t0, mode0 : start time; start mode (default: ``sign(ydot)`` off Sigma, the
        switching rule on it).
    section_after, max_sections : stop early once ``max_sections`` section points
        with time ``>= section_after`` have been recorded.

    Event states have ``ydot`` set exactly to 0.
    """
    tic = time.perf_counter()
    p = _as_params(p)
    if section not in ("paper", "all", None):
        raise ValueError(f"unknown section {section!r}")
    x = np.array(x0, dtype=float).reshape(4)
    t = float(t0)
    if mode0 is None:
        mode = int(np.sign(x[1])) if x[1] != 0.0 else decide_mode(x, p)
    else:
        mode = int(mode0)
    if mode == 0:
        x[1] = 0.0
    initial_mode = mode

    ev_t: list[float] = []
    ev_x: list[np.ndarray] = []
    ev_k: list[str] = []
    ev_from: list[int] = []
    sec_t: list[float] = []
    sec_x: list[np.ndarray] = []
    n_after = 0
    nfev = 0
    fields = {m: (lambda tt, xx, m=m: _derivs(xx, m, p)) for m in (-1, 0, 1)}

    while t < t1:
        if len(ev_k) >= max_events:
            raise RuntimeError(
                f"max_events={max_events} exhausted at t={t:.6g} before t1={t1:.6g}"
            )
        sol = solve_ivp(
            fields[mode],
            (t, t1),
            x,
            method=method,
            rtol=rtol,
            atol=atol,
            events=_make_events(mode, t, p),
        )
        nfev += sol.nfev
        if sol.status == -1:
            raise RuntimeError(f"solve_ivp failed at t={t:.6g}: {sol.message}")
        if sol.status == 0:
            t, x = float(sol.t[-1]), sol.y[:, -1].copy()
            break

        # Terminal event: exactly one event list entry holds the stopping time.
        hit = [i for i, te in enumerate(sol.t_events) if te.size]
        i_ev = hit[0]
        t = float(sol.t_events[i_ev][0])
        x = np.array(sol.y_events[i_ev][0], dtype=float)
        x[1] = 0.0
        old = mode
        if old != 0:
            new = decide_mode(x, p)
            if new == 0:
                kind = "stick"
            elif new == old:
                # Only possible at a tangency (|R| = F_s with the field pointing
                # back into the old side): the orbit touches Sigma and returns.
                kind = "graze"
            else:
                kind = "cross_up" if new == 1 else "cross_down"
            in_section = section == "all" or (
                section == "paper" and old == 1 and x[0] >= 0.0
            )
            if in_section:
                sec_t.append(t)
                sec_x.append(x.copy())
                if t >= section_after:
                    n_after += 1
        else:
            # upper event (index 0): R = +F_s, leave into sign(-R) = -1.
            new = -1 if i_ev == 0 else 1
            kind = "leave_up" if new == 1 else "leave_down"
        ev_t.append(t)
        ev_x.append(x.copy())
        ev_k.append(kind)
        ev_from.append(old)
        mode = new
        if max_sections is not None and n_after >= max_sections:
            break

    return HybridResult(
        event_times=np.array(ev_t),
        event_states=np.array(ev_x).reshape(-1, 4),
        event_kinds=ev_k,
        event_from_modes=np.array(ev_from, dtype=int),
        section_times=np.array(sec_t),
        section_states=np.array(sec_x).reshape(-1, 4),
        final_time=t,
        final_state=x,
        final_mode=mode,
        initial_mode=initial_mode,
        nfev=nfev,
        wall_time=time.perf_counter() - tic,
    )


def section_points(
    V: float,
    x0,
    transient: float,
    n_points: int,
    *,
    p: Params | dict | None = None,
    t_max: float | None = None,
    **kw,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First ``n_points`` paper-section points with time ``>= transient``.

    Returns ``(points, times, return_times)``: ``points`` is ``(n, 4)``;
    ``return_times[i]`` is the time since the previous section point (which may lie
    before ``transient``; NaN if there is none).  Integration stops at ``t_max``
    (default ``transient + 1000``), so fewer points come back if the orbit settles
    (e.g. sticks for good) before that.  ``kw`` goes to :func:`simulate_hybrid`.
    """
    p = _as_params(p).replace(V=V)
    t_max = transient + 1000.0 if t_max is None else t_max
    res = simulate_hybrid(
        x0,
        t_max,
        p,
        section="paper",
        section_after=transient,
        max_sections=n_points,
        **kw,
    )
    times = res.section_times
    sel = np.nonzero(times >= transient)[0][:n_points]
    prev = np.concatenate([[np.nan], times])[sel]
    return res.section_states[sel], times[sel], times[sel] - prev


# ---------------------------------------------------------------------------
# Closed-form 1-DOF Coulomb problems (for validating hybrid logic)
# ---------------------------------------------------------------------------


@dataclasses.dataclass
class CoulombResult:
    """Turning points ``(t_n, x_n)`` (n = 0 is the start) and the final stop."""

    turning_times: np.ndarray
    turning_positions: np.ndarray
    stop_time: float
    stop_position: float


def coulomb_oscillator(
    m: float,
    k: float,
    F: float,
    x0: float,
    F_static: float | None = None,
    max_half_cycles: int = 100000,
) -> CoulombResult:
    """Exact motion of ``m x'' + k x = -F sign(x')`` released from rest at ``x0``.

    With ``w = sqrt(k/m)`` and ``d = F/k``: from a turning point ``x_n`` with
    ``k |x_n| > F_static`` (default ``F_static = F``) the mass moves towards the
    origin, friction opposes it, so the half-cycle is harmonic about
    ``c_n = d sign(x_n)``: ``x(t) = c_n + (x_n - c_n) cos(w (t - t_n))``.  It stops
    after ``pi / w`` at ``x_{n+1} = 2 c_n - x_n`` (amplitude about the centre kept,
    ``|x|`` reduced by ``2d`` while it passes the origin).  It sticks for good at
    the first turning point with ``k |x_n| <= F_static``.
    """
    fs = F if F_static is None else F_static
    w = math.sqrt(k / m)
    d = F / k
    ts, xs = [0.0], [float(x0)]
    while k * abs(xs[-1]) > fs:
        if len(ts) > max_half_cycles:
            raise RuntimeError("max_half_cycles exhausted")
        c = math.copysign(d, xs[-1])
        xs.append(2.0 * c - xs[-1])
        ts.append(ts[-1] + math.pi / w)
    return CoulombResult(np.array(ts), np.array(xs), ts[-1], xs[-1])


@dataclasses.dataclass
class RampStickSlipResult:
    """Closed-form stick-slip cycles of :func:`ramp_stick_slip`.

    ``leave_times[j]`` / ``leave_positions[j]``: end of the j-th stick phase;
    ``stick_times[j]`` / ``stick_positions[j]``: end of the j-th slip phase.
    """

    leave_times: np.ndarray
    leave_positions: np.ndarray
    stick_times: np.ndarray
    stick_positions: np.ndarray
    slip_duration: float
    stick_duration: float
    R_restick: float

    def velocity(self, t: float, j: int, m: float, k: float, c: float, df: float):
        """Velocity at ``t`` in slip phase ``j`` (between ``leave_times[j]`` and
        ``stick_times[j]``)."""
        w = math.sqrt(k / m)
        tau = t - self.leave_times[j]
        return c / k * (1.0 - math.cos(w * tau)) + df * w / k * math.sin(w * tau)


def ramp_stick_slip(
    m: float,
    k: float,
    F_static: float,
    F_kinetic: float,
    c: float,
    x_stuck: float,
    n_cycles: int,
) -> RampStickSlipResult:
    """Exact stick-slip of ``m x'' = -k x + c t - F sign(x')`` stuck at ``x_stuck``.

    The ramp force ``c t`` (``c > 0``) is equivalent to a spring anchor moving at
    ``c / k``.  The non-friction force is ``R(t) = c t - k x``; the mass is stuck
    while ``|R| < F_static`` and slides with kinetic friction ``F_kinetic``
    (``0 < F_kinetic < F_static``), starting at ``t = 0`` stuck at ``x_stuck`` with
    ``|k x_stuck| < F_static``.  With ``w = sqrt(k/m)``, ``dF = F_s - F_k``:

    * stick ends (``R = F_s``) at ``t_e = (F_s + k x_s) / c``;
    * slip: ``x = (c t - F_k)/k - (dF/k) cos(w tau) - c/(k w) sin(w tau)``,
      ``tau = t - t_e``, so ``x' = c/k (1 - cos w tau) + (dF w / k) sin w tau``;
    * ``x'`` returns to 0 at ``tau_s = 2 (pi - atan(dF w / c)) / w``, where
      ``R = 2 F_k - F_s`` (inside the stick band), so the mass sticks again;
    * the next stick lasts ``(F_s - (2 F_k - F_s)) / c = 2 dF / c``.

    Each later cycle is the first one shifted, so all events are closed form.
    """
    if not (c > 0 and 0 < F_kinetic < F_static and abs(k * x_stuck) < F_static):
        raise ValueError("need c > 0, 0 < F_kinetic < F_static, |k x_stuck| < F_s")
    w = math.sqrt(k / m)
    df = F_static - F_kinetic
    tau_s = 2.0 * (math.pi - math.atan(df * w / c)) / w
    t_stick = 2.0 * df / c
    r_re = 2.0 * F_kinetic - F_static
    te, xe = (F_static + k * x_stuck) / c, float(x_stuck)
    leave_t, leave_x, stick_t, stick_x = [], [], [], []
    for _ in range(n_cycles):
        leave_t.append(te)
        leave_x.append(xe)
        tr = te + tau_s
        xr = (c * tr - F_kinetic) / k - (df / k) * math.cos(w * tau_s)
        xr -= c / (k * w) * math.sin(w * tau_s)
        stick_t.append(tr)
        stick_x.append(xr)
        te, xe = tr + t_stick, xr
    return RampStickSlipResult(
        np.array(leave_t),
        np.array(leave_x),
        np.array(stick_t),
        np.array(stick_x),
        tau_s,
        t_stick,
        r_re,
    )
