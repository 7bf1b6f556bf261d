"""Validation of the independent scipy reference (``scipy_reference.py``).

These tests make the reference trustworthy before it is used to check the JAX
engine: they compare it with docs/model.md's reference values and check its hybrid
logic against closed-form Coulomb-friction solutions, using a separate tiny
1-DOF hybrid loop written here.

Tolerances: the wheelset runs use DOP853 at rtol = atol = 1e-10 (at V = 50 this
agrees with 1e-12 to ~1e-10, well inside the 1e-6 check) so that each test stays
at a few seconds on a slow 2-core machine.
"""

import math
import pathlib

import numpy as np
import pytest
import scipy_reference as sr
from scipy.integrate import solve_ivp
from scipy.optimize import brentq


TOL = dict(method="DOP853", rtol=1e-10, atol=1e-10)
PSI_STAR = 5.05937e-5
DATA = pathlib.Path(__file__).parent / "data"
X50 = np.array([0.0223797, 0.0, 0.00264452, -0.461615])
T50 = 0.194144


# ---------------------------------------------------------------------------
# Force laws
# ---------------------------------------------------------------------------


def test_psi_star_boundary_equilibrium():
    p = sr.default_params()
    psi = brentq(lambda s: sr.lateral_force([0, 0, s, 0], p) + p.F_static, 0, 1e-3)
    assert abs(psi - PSI_STAR) < 1e-9
    # The boundary equilibrium is a rest point of the sliding field on its side.
    f = sr.rhs(0.0, [0.0, 0.0, psi, 0.0], 1, p)
    assert np.allclose(f, 0.0, atol=1e-9)


def test_creep_law_finite_at_zero_and_continuous_at_saturation():
    p = sr.default_params()
    assert sr.creep_forces(0.0, 0.0, p) == (0.0, 0.0)
    # Small creepage: linear law F = C xi / (Phi or Psi) (unit F_R/xi_R = C).
    fx, fy = sr.creep_forces(1e-12, -2e-12, p)
    assert fx == pytest.approx(p.C * 1e-12 / p.Phi, rel=1e-6)
    assert fy == pytest.approx(-p.C * 2e-12 / p.Psi, rel=1e-6)
    # u = 3 at xi_R = 3 mu N / C; with xi_y = 0, F_x = F_R, and both branches give
    # F_R = mu N there.
    xi_r = 3.0 * p.muN / p.C
    below = sr.creep_forces(xi_r * p.Phi * (1 - 1e-12), 0.0, p)[0]
    above = sr.creep_forces(xi_r * p.Phi * (1 + 1e-12), 0.0, p)[0]
    assert below == pytest.approx(p.muN, rel=1e-9)
    assert above == pytest.approx(p.muN, rel=1e-9)


def test_friction_law_order():
    p = sr.default_params()
    assert sr.friction_magnitude(0.0, p) == p.F_static
    assert sr.friction_magnitude(10.0, p) == pytest.approx(p.F_kinetic, rel=1e-12)
    assert sr.friction_magnitude(0.01, p) == sr.friction_magnitude(-0.01, p)


def test_stick_field_freezes_lateral_motion():
    p = sr.default_params(V=40)
    x = [1e-3, 0.0, 2e-5, 0.1]
    f = sr.rhs(0.0, x, 0, p)
    assert f[0] == 0.0 and f[1] == 0.0 and f[2] == 0.1
    # Sliding fields differ by exactly the two friction forces at ydot = 0.
    df = sr.rhs(0.0, x, -1, p)[1] - sr.rhs(0.0, x, 1, p)[1]
    assert df == pytest.approx(2 * p.F_static / p.m, rel=1e-12)


# ---------------------------------------------------------------------------
# Hybrid loop on the wheelset
# ---------------------------------------------------------------------------


def test_start_on_stationary_segment_stays_put():
    p = sr.default_params(V=40)
    x0 = [0.0, 0.0, 3e-5, 0.0]
    res = sr.simulate_hybrid(x0, 5.0, p, **TOL)
    assert res.initial_mode == 0 and res.final_mode == 0 and res.n_events == 0
    np.testing.assert_array_equal(res.final_state, x0)


def test_initial_mode_rules():
    p = sr.default_params(V=50)
    off = sr.simulate_hybrid([0.0, -0.1, 0.0, 0.0], 1e-3, p, **TOL)
    assert off.initial_mode == -1
    on = sr.simulate_hybrid([0.01, 0.0, 0.0, 0.0], 1e-3, p, **TOL)
    assert on.initial_mode == -1  # R = 2 Ks y = 2e4 N > F_s: mode sign(-R)


def test_max_events_guard():
    with pytest.raises(RuntimeError, match="max_events"):
        sr.simulate_hybrid([0.01, 0, 0, 0], 10.0, sr.default_params(), max_events=5)


@pytest.fixture(scope="module")
def run40():
    return sr.simulate_hybrid([0.01, 0, 0, 0], 100.0, sr.default_params(V=40), **TOL)


def test_v40_ends_stuck_near_stationary_segment(run40):
    res, p = run40, sr.default_params(V=40)
    assert res.final_mode == 0
    y, ydot, psi, psidot = res.final_state
    assert ydot == 0.0
    assert abs(y) < 5e-6
    assert abs(psi) <= PSI_STAR
    # While stuck, yaw creeps at the docs/model.md rate: psidot = -lam y V/(a r0).
    assert psidot == pytest.approx(-p.lam * y * p.V / (p.a * p.r0), rel=1e-3)


def test_v40_stick_slip_converges_to_segment(run40):
    """Late motion: long stick phases joined by short slips, |y| shrinking.

    With y frozen at y_s != 0 the yaw drifts, so sticking is never final in
    finite time; |psi| at leave (resp. stick) events approaches psi* from below
    (resp. above) as y -> 0.
    """
    res = run40
    kinds = np.array(res.event_kinds)
    late = res.event_times > 50.0
    assert set(kinds[late]) <= {"stick", "leave_up", "leave_down"}
    ys = np.abs(res.event_states[late & (kinds == "stick"), 0])
    assert np.all(np.diff(ys) < 0) and ys[-1] < 3e-6
    psi_leave = np.abs(res.event_states[late & (kinds != "stick"), 2])
    psi_stick = np.abs(res.event_states[late & (kinds == "stick"), 2])
    assert np.all(psi_leave < PSI_STAR) and np.all(psi_stick > PSI_STAR)
    assert np.all(np.diff(psi_leave) > 0) and np.all(np.diff(psi_stick) < 0)
    assert psi_stick[-1] - psi_leave[-1] < 5e-7
    durations = np.diff(res.stick_intervals(), axis=1).ravel()
    assert durations[-1] > 2.0


def test_switching_rules_hold_at_every_event(run40):
    res, p = run40, sr.default_params(V=40)
    assert "graze" not in res.event_kinds
    assert np.all(res.event_states[:, 1] == 0.0)
    mode = res.initial_mode
    for x, kind, old in zip(res.event_states, res.event_kinds, res.event_from_modes):
        assert old == mode
        r = sr.lateral_force(x, p)
        if kind == "stick":
            assert abs(r) < p.F_static and mode != 0
            mode = 0
        elif kind.startswith("cross"):
            assert abs(r) >= p.F_static
            mode = 1 if kind == "cross_up" else -1
            assert mode == -old == -np.sign(r)
        else:
            assert old == 0 and abs(abs(r) - p.F_static) < 1e-6
            mode = 1 if kind == "leave_up" else -1
            assert mode == -np.sign(r)
    assert mode == res.final_mode


@pytest.mark.slow
def test_v50_symmetric_cycle_matches_model_md():
    pts, times, ret = sr.section_points(50.0, [0.01, 0, 0, 0], 100.0, 3, **TOL)
    assert pts.shape == (3, 4)
    assert np.all(times >= 100.0)
    np.testing.assert_allclose(pts, np.tile(X50, (3, 1)), rtol=0, atol=1e-6)
    np.testing.assert_allclose(ret, T50, rtol=0, atol=1e-5)


def test_v50_saved_reference_data():
    pts = np.load(DATA / "ref_sections_V50.npy")
    times = np.load(DATA / "ref_sections_V50_times.npy")
    assert pts.shape == (20, 4) and times.shape == (20,)
    np.testing.assert_allclose(pts, np.tile(X50, (20, 1)), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.diff(times), T50, rtol=0, atol=1e-5)


# ---------------------------------------------------------------------------
# Closed-form 1-DOF Coulomb problems against a tiny independent hybrid loop
# ---------------------------------------------------------------------------


def _one_dof(m, k, fs, fk, force, x0, t1, max_events=1000):
    """Hybrid loop for m x'' = -k x + force(t) - F_k sign(x'), stick |R| < F_s.

    ``R = -k x + force(t)``; starts at rest.  Returns ``[(t, x, kind), ...]`` with
    kinds ``"stop"`` (slide -> stick), ``"turn"`` (slide -> slide) and ``"leave"``.
    """
    tol = dict(method="DOP853", rtol=1e-12, atol=1e-13)

    def resultant(t, x):
        return -k * x + force(t)

    def decide(t, x):
        r = resultant(t, x)
        return 0 if abs(r) < fs else (1 if r > 0 else -1)

    t, state, events = 0.0, np.array([x0, 0.0]), []
    mode = decide(t, x0)
    while t < t1 and len(events) < max_events:
        t_start = t
        if mode == 0:
            xs = state[0]

            def up(tt, s, xs=xs):
                return -1.0 if tt <= t_start else resultant(tt, xs) - fs

            def down(tt, s, xs=xs):
                return 1.0 if tt <= t_start else resultant(tt, xs) + fs

            up.terminal, up.direction = True, 1.0
            down.terminal, down.direction = True, -1.0
            sol = solve_ivp(lambda tt, s: [0.0, 0.0], (t, t1), state, events=[up, down])
        else:

            def rest(tt, s, md=mode):
                return float(md) if tt <= t_start else s[1]

            rest.terminal, rest.direction = True, -float(mode)
            sol = solve_ivp(
                lambda tt, s, md=mode: [s[1], (-k * s[0] + force(tt) - md * fk) / m],
                (t, t1),
                state,
                events=[rest],
                **tol,
            )
        if sol.status == 0:
            break
        i = next(j for j, te in enumerate(sol.t_events) if te.size)
        t = float(sol.t_events[i][0])
        state = np.array([sol.y_events[i][0][0], 0.0])
        if mode == 0:
            mode = 1 if i == 0 else -1
            events.append((t, state[0], "leave"))
        else:
            mode = decide(t, state[0])
            events.append((t, state[0], "stop" if mode == 0 else "turn"))
    return events


def test_coulomb_free_oscillator_closed_form():
    m, k, F, x0 = 1.0, 100.0, 1.0, 0.095
    exact = sr.coulomb_oscillator(m, k, F, x0)
    # 0.095 -> -0.075 -> 0.055 -> -0.035 -> 0.015 -> 0.005 (same side, then stuck)
    np.testing.assert_allclose(
        exact.turning_positions, [0.095, -0.075, 0.055, -0.035, 0.015, 0.005]
    )
    assert exact.stop_time == pytest.approx(5 * math.pi / 10.0)
    events = _one_dof(m, k, F, F, lambda t: 0.0, x0, 10.0)
    kinds = [e[2] for e in events]
    assert kinds == ["turn"] * 4 + ["stop"]
    np.testing.assert_allclose(
        [e[0] for e in events], exact.turning_times[1:], atol=1e-9
    )
    np.testing.assert_allclose(
        [e[1] for e in events], exact.turning_positions[1:], atol=1e-10
    )


def test_coulomb_static_bound_changes_stop():
    exact = sr.coulomb_oscillator(1.0, 100.0, 1.0, 0.095, F_static=1.6)
    # |x| = 0.015 is now inside the stick band 0.016: it stops one turn earlier.
    np.testing.assert_allclose(exact.turning_positions[-1], 0.015)
    events = _one_dof(1.0, 100.0, 1.6, 1.0, lambda t: 0.0, 0.095, 10.0)
    assert [e[2] for e in events][-1] == "stop" and len(events) == 4
    assert events[-1][1] == pytest.approx(exact.stop_position, abs=1e-10)


def test_ramp_stick_slip_closed_form():
    m, k, fs, fk, c, xs = 1.0, 100.0, 1.2, 1.0, 0.5, 0.003
    n = 3
    exact = sr.ramp_stick_slip(m, k, fs, fk, c, xs, n)
    assert exact.R_restick == pytest.approx(2 * fk - fs)
    assert exact.stick_duration == pytest.approx(2 * (fs - fk) / c)
    t1 = exact.stick_times[-1] + 0.5 * exact.stick_duration
    events = _one_dof(m, k, fs, fk, lambda t: c * t, xs, t1)
    assert [e[2] for e in events] == ["leave", "stop"] * n
    t_num = np.array([e[0] for e in events]).reshape(n, 2)
    x_num = np.array([e[1] for e in events]).reshape(n, 2)
    np.testing.assert_allclose(t_num[:, 0], exact.leave_times, atol=1e-9)
    np.testing.assert_allclose(t_num[:, 1], exact.stick_times, atol=1e-9)
    np.testing.assert_allclose(x_num[:, 0], exact.leave_positions, atol=1e-11)
    np.testing.assert_allclose(x_num[:, 1], exact.stick_positions, atol=1e-11)
    # Slip velocity is positive strictly inside each slip phase.
    taus = np.linspace(0, exact.slip_duration, 50)[1:-1]
    v = [exact.velocity(exact.leave_times[0] + s, 0, m, k, c, fs - fk) for s in taus]
    assert min(v) > 0
