"""Periodic orbits, Floquet multipliers, cycle continuation, critical speed.

Independent references: closed forms of a Stuart-Landau / Bautin oscillator and of a
piecewise-linear relay oscillator (cycle, return map and half map) run
through the same shooting code as a Filippov system; docs/model.md's V = 50 cycle; the
scipy DOP853 section sequences of `tests/data` (`scipy_reference.py`, 1e-12);
central finite differences of the public `return_map` at rtol 1e-12; brute-force
simulation on both sides of each bifurcation; finite differences of the critical
speed. One compiled integrator (per system) serves every wheelset test here.
"""

import json
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import Array
from test_lyapunov import A_STAR, C_RELAY, F_RELAY, OMEGA, Relay, RHO_RELAY

import jaxwheel as jw
from jaxwheel._continuation.types import SpecialPoint
from jaxwheel._periodic.critical import critical_speed
from jaxwheel._periodic.cycle_continuation import continue_cycles
from jaxwheel._periodic.orbit import _prepare, periodic_orbit, Shooting
from jaxwheel.cli._periodic import register


DATA = pathlib.Path(__file__).parent / "data"
P = jw.WheelsetParams()
Z50 = np.array([0.0223797, 0.00264452, -0.461615])  # docs/model.md, 1e-6
Z55 = np.array([0.02622818, 0.00489282, -0.51870281])
Z4448 = np.array([0.00225155, 0.00016412, -0.04354899])


class RadialNormalForm(jw.AbstractFilippovSystem):
    r"""$\dot r = r(\mu + c_1\rho + c_2\rho^2 + c_3\rho^3 + c_4\rho^4)$, $\rho = r^2$,
    $\dot\theta = -\omega$ in $(x_1, x_2)$, and $\dot x_3 = -x_3$, $\dot x_4 = -3x_4$;
    no friction ($F_s = 0$), so every arrival on $\{x_2 = 0\}$ crosses. Its cycles
    are the circles $\mu = -(c_1\rho + \dots + c_4\rho^4)$, reached on the section
    $\{x_2 = 0, x_1 \ge 0\}$ from $x_2 > 0$ once per turn, $T = 2\pi/\omega$. With
    $c_3 = c_4 = 0$ it is the Stuart-Landau ($c_2 = 0$) and the Bautin normal form;
    one class for all, so that the tests share its compiled kernels."""

    mu: Array
    c1: Array
    c2: Array
    c3: Array
    c4: Array
    omega: Array
    stick_bound: Array

    def field(self, x, mode):
        x1, x2, x3, x4 = x
        rho = x1 * x1 + x2 * x2
        inner = self.c2 + rho * (self.c3 + rho * self.c4)
        g = self.mu + rho * (self.c1 + rho * inner)
        s = jnp.abs(mode)
        w = self.omega
        return (s * (g * x1 + w * x2), s * (g * x2 - w * x1), -x3, -3 * x4)

    def switching_force(self, x):
        return self.omega * x[0]


def radial(mu, c1, c2, c3=0.0, c4=0.0):
    f = lambda v: jnp.asarray(v, dtype=float)  # noqa: E731
    return RadialNormalForm(*(f(v) for v in (mu, c1, c2, c3, c4, 1.0, 0.0)))


def bautin(mu, c, d):
    r"""$\dot r = r(\mu + c r^2 + d r^4)$."""
    return radial(mu, c, d)


def brute_force(speed, x0, t1):
    """Plain simulation (no Newton): the run and its section points (arrivals on
    ydot = 0 from ydot > 0 with y >= 0), from the event record."""
    params, direction = _prepare(P.replace(speed=speed))
    run = Shooting()._run(
        jnp.asarray(x0), params, direction, t_end=t1, k=1, num_target=0
    )
    hit = (run.previous_modes() == 1) & (run.event_states[:, 0] >= 0)
    return run, run.event_states[hit]


@pytest.fixture(scope="module")
def orbit50():
    return periodic_orbit(P.replace(speed=50.0), Z50)


@pytest.fixture(scope="module")
def orbit55():
    return periodic_orbit(P.replace(speed=55.0), Z55)


@pytest.fixture(scope="module")
def orbit4448():
    return periodic_orbit(P.replace(speed=44.48), Z4448)


@pytest.fixture(scope="module")
def critical():
    return critical_speed(P)


def test_stuart_landau_and_bautin_fold_closed_forms():
    # Stuart-Landau (c = -1, d = 0, mu = 1): r = 1, T = 2 pi, multipliers of the
    # map exp(2 rho (c + 2 d rho) T) = exp(-2T), exp(-T), exp(-3T).
    T = 2 * np.pi
    orbit = periodic_orbit(bautin(1.0, -1.0, 0.0), [0.9, 0.1, 0.1])
    np.testing.assert_allclose(orbit.points[0], [1.0, 0.0, 0.0], atol=1e-9)
    assert abs(float(orbit.period) - T) < 1e-8
    expected = np.array([np.exp(-T), np.exp(-2 * T), np.exp(-3 * T)])
    np.testing.assert_allclose(np.abs(orbit.map_multipliers), expected, atol=1e-7)
    assert float(orbit.trivial_error) < 1e-6
    assert bool(orbit.symmetric) and int(orbit.num_stick) == 0
    # Bautin (c = 1, d = -1): cycles rho = (1 +- sqrt(1 + 4 mu))/2 fold at
    # mu = -1/4, rho = 1/2, where the radial multiplier is 1.
    orbit = periodic_orbit(bautin(0.0, 1.0, -1.0), [0.9, 0.0, 0.0])
    branch = continue_cycles(
        orbit, where=lambda s: s.mu, direction=-1, stop_at=(SpecialPoint.FOLD,)
    )
    (fold,) = [s for s in branch.special if s.kind == SpecialPoint.FOLD]
    assert abs(float(fold.parameter) + 0.25) < 1e-6
    assert abs(float(fold.orbit.points[0, 0]) - np.sqrt(0.5)) < 1e-6
    assert abs(float(np.max(np.abs(fold.orbit.map_multipliers))) - 1) < 1e-6
    assert bool(branch.stable[0])
    # the field name is the same lens: the same run, bitwise; the branch answers
    # with the names of a branch of equilibria (AbstractBranch)
    by_name = continue_cycles(
        orbit, where="mu", direction=-1, stop_at=(SpecialPoint.FOLD,)
    )
    np.testing.assert_array_equal(by_name.parameter, branch.parameter)
    assert isinstance(by_name, jw.AbstractBranch)
    assert by_name.stop == jw.ContinuationStop.stop_point
    k = by_name.num_special
    assert int(by_name.special_kind[k - 1]) == SpecialPoint.FOLD
    assert float(by_name.special_parameter[k - 1]) == float(fold.parameter)
    np.testing.assert_array_equal(by_name.states[:, :, [0, 2, 3]], by_name.points)
    with pytest.raises(ValueError, match="'nu' is not a field of RadialNormalForm"):
        continue_cycles(orbit, where="nu")


def test_relay_cycle_and_return_map_closed_form():
    # The planar piecewise-linear relay oscillator q'' + 2c q' + q = F sign(q')
    # (tests/test_lyapunov.py: Relay, with the closed form derived there): every
    # half-turn is a half-period pi/omega of a linear spiral about -+F, so the
    # turning amplitude obeys A -> F + (A + F) e^{-rho} (then mirrored), fixed point
    # A* = F coth(rho/2), period 2 pi/omega. Return map multipliers: e^{-2 rho}
    # (amplitude), e^{-T}, e^{-2T} (the padding); the half map (half-turn, then the
    # mirror x -> -x): e^{-rho}, -e^{-T/2}, -e^{-T}.
    T = 2 * np.pi / OMEGA
    orbit = periodic_orbit(Relay(C_RELAY, F_RELAY), [0.5 * A_STAR, 0.2, -0.1])
    np.testing.assert_allclose(orbit.points[0], [A_STAR, 0.0, 0.0], atol=1e-9)
    assert float(orbit.period) == pytest.approx(T, rel=1e-9)
    # the map's Jacobian by forward mode through both switch times per period, at
    # Shooting's rtol 1e-10: ~1e-6 relative (the documented accuracy)
    expected = [np.exp(-2 * RHO_RELAY), np.exp(-T), np.exp(-2 * T)]
    np.testing.assert_allclose(
        np.real(orbit.map_multipliers), expected, rtol=1e-6, atol=1e-9
    )
    assert bool(orbit.symmetric) and int(orbit.num_stick) == 0
    half = [np.exp(-RHO_RELAY), -np.exp(-T / 2), -np.exp(-T)]
    np.testing.assert_allclose(
        np.real(orbit.half_map_multipliers), half, rtol=1e-6, atol=1e-9
    )


def test_v50_cycle_against_model_and_scipy(orbit50):
    np.testing.assert_allclose(orbit50.points[0], Z50, rtol=0, atol=1e-6)
    assert abs(float(orbit50.period) - 0.194144) < 1e-5
    ref = np.load(DATA / "ref_sections_V50.npy")  # DOP853 after 300 s
    np.testing.assert_allclose(orbit50.states[0], ref[-1], rtol=0, atol=1e-8)
    ref_t = np.load(DATA / "ref_sections_V50_times.npy")
    assert abs(float(orbit50.period) - np.mean(np.diff(ref_t))) < 1e-8
    assert int(orbit50.num_stick) == 0 and bool(orbit50.stable)
    assert bool(orbit50.symmetric) and float(orbit50.mirror_distance) < 1e-7
    # from a simulated state instead of a section point: the same orbit
    again = periodic_orbit(P.replace(speed=50.0), [0.01, 0, 0, 0], transient=5.0)
    np.testing.assert_allclose(again.points, orbit50.points, rtol=0, atol=1e-9)


def test_floquet_multipliers_monodromy_and_half_map(orbit50, orbit55):
    for orbit in (orbit50, orbit55):
        # the trivial multiplier, from the full-state monodromy
        assert float(orbit.trivial_error) < 1e-6
        assert abs(complex(orbit.trivial_multiplier) - 1) < 1e-6
        m = np.asarray(orbit.monodromy)
        f = np.asarray(jw.mode_field(orbit.monodromy_state, 1.0, orbit.params))
        if float(orbit.monodromy_state[1]) < 0:
            f = np.asarray(jw.mode_field(orbit.monodromy_state, -1.0, orbit.params))
        np.testing.assert_allclose(m @ f, f, atol=1e-6 * np.linalg.norm(f))
        # the other three are the map's
        mono = np.asarray(orbit.monodromy_multipliers)
        trivial = np.argmin(np.abs(mono - complex(orbit.trivial_multiplier)))
        rest = np.delete(mono, trivial)
        for mu in np.asarray(orbit.map_multipliers):
            assert np.min(np.abs(rest - mu)) < 1e-5
        # symmetric cycles: P = G o G, so the map multipliers are nu^2
        nu2 = np.asarray(orbit.half_map_multipliers) ** 2
        for mu in np.asarray(orbit.map_multipliers):
            assert np.min(np.abs(nu2 - mu)) < 1e-5
    mu55 = np.asarray(orbit55.map_multipliers)
    np.testing.assert_allclose(mu55[0], -0.5419 + 0.1818j, atol=2e-4)
    assert bool(orbit55.stable)


def test_untrustworthy_multipliers_warn_and_no_retrace(orbit50):
    # the AUTO-style accuracy check: a tolerance below the achieved trivial-multiplier
    # error (~1e-7 at rtol 1e-10) warns; a new speed and a new tolerance reuse the
    # compiled integrator, the host-driven Newton iteration and the analysis kernels
    from jaxwheel._periodic.orbit import _flow_direction, _period_events
    from jaxwheel._periodic.shooting import _host_iteration, _kernel

    kernels = (_kernel, _host_iteration, _period_events, _flow_direction)
    sizes = [f._cached._cache_size() for f in kernels]
    assert min(sizes) >= 1  # orbit50 compiled each of them
    with pytest.warns(UserWarning, match="not trustworthy"):
        orbit = periodic_orbit(
            P.replace(speed=50.5),
            Z50,
            shooting=Shooting(trivial_tolerance=1e-12, newton_rtol=2e-9),
        )
    assert [f._cached._cache_size() for f in kernels] == sizes
    assert float(orbit.trivial_error) > 1e-12 and bool(orbit.stable)


def test_map_jacobian_against_finite_differences(orbit50, orbit55):
    # central differences of the public return map at rtol = atol = 1e-12, all 12
    # perturbed points as lanes of one run
    h = 1e-6
    orbits = (orbit50, orbit55)
    zs, speeds = [], []
    for orbit in orbits:
        z = np.asarray(orbit.points[0])
        for j in range(3):
            for sign in (1, -1):
                zs.append(z + sign * h * np.abs(z[j]) * np.eye(3)[j])
                speeds.append(float(orbit.params.speed))
    z_next, _ = jw.return_map(
        P.replace(speed=jnp.asarray(speeds)), jnp.asarray(zs), rtol=1e-12, atol=1e-12
    )
    z_next = np.asarray(z_next).reshape(2, 3, 2, 3)
    for i, orbit in enumerate(orbits):
        z = np.asarray(orbit.points[0])
        fd = ((z_next[i, :, 0] - z_next[i, :, 1]) / (2 * h * np.abs(z))[:, None]).T
        ad = np.asarray(orbit.map_jacobian)
        assert np.max(np.abs(fd - ad)) < 1e-5 * np.max(np.abs(ad))
        mu_fd = np.sort_complex(np.linalg.eigvals(fd))
        mu_ad = np.sort_complex(np.asarray(orbit.map_multipliers))
        np.testing.assert_allclose(mu_fd, mu_ad, atol=1e-5)


def test_stick_cycle_at_44_48(orbit4448):
    # two stick phases of 0.445 ms, at the turning points; the DOP853 sequence after
    # 600 s still contracts with the dominant multiplier, and its Aitken limit is
    # the shooting fixed point
    assert int(orbit4448.num_stick) == 2
    n = int(orbit4448.num_stick)
    np.testing.assert_allclose(orbit4448.stick_durations[:n], 4.4506e-4, atol=2e-7)
    assert bool(orbit4448.symmetric) and bool(orbit4448.stable)
    m = int(orbit4448.num_arrivals)
    assert m >= n and np.all(np.asarray(orbit4448.arrival_force[:m]) < 0)
    # fixed shapes (4k, k = 1), padded with NaN after the counts
    assert orbit4448.stick_durations.shape == orbit4448.arrival_force.shape == (4,)
    assert np.all(np.isnan(orbit4448.stick_durations[n:]))
    assert np.all(np.isnan(orbit4448.arrival_force[m:]))
    ref = np.load(DATA / "ref_sections_V44.48.npy")[:, [0, 2, 3]]
    mu = float(np.real(orbit4448.map_multipliers[0]))
    ratio = ((ref[19] - ref[10]) / (ref[10] - ref[1]))[0] ** (1 / 9)
    assert abs(ratio - mu) < 2e-4
    limit = ref[19] + (ref[19] - ref[18]) * mu / (1 - mu)
    np.testing.assert_allclose(orbit4448.points[0], limit, rtol=1e-4, atol=1e-9)
    assert float(orbit4448.trivial_error) < 1e-6


def test_orbit_cycle_view_is_hunting_cycle(orbit4448):
    # one shooting: `periodic_orbit(...).cycle` and `hunting_cycle` run the same
    # damped Newton iteration (`_newton_update`; driven from the host there, in a
    # while_loop here) from the same guess, so the point agrees to round-off; the
    # Jacobian comes from two integrations of the tangents (host kernel with five,
    # JAX measure with four) at 1e-10, so 1e-7 relative covers both
    view = orbit4448.cycle
    cycle = jw.hunting_cycle(P.replace(speed=44.48), Z4448)
    assert type(view) is type(cycle)
    np.testing.assert_allclose(view.point, cycle.point, rtol=0, atol=1e-12)
    for field in ("amplitude", "period", "stick_time"):
        np.testing.assert_allclose(getattr(view, field), getattr(cycle, field), 1e-10)
    np.testing.assert_allclose(view.map_jacobian, cycle.map_jacobian, 1e-7, 1e-9)
    np.testing.assert_allclose(view.condition, cycle.condition, 1e-6)
    np.testing.assert_allclose(view.arrival_margin, cycle.arrival_margin, 1e-8)
    assert int(view.num_stick) == int(cycle.num_stick) == 2
    assert int(view.newton_steps) == int(cycle.newton_steps)
    assert view.result == cycle.result == jw.RESULTS.successful
    assert bool(view.converged) and bool(view.differentiable == cycle.differentiable)


def test_fold_and_crossing_sliding_against_brute_force(orbit4448, critical):
    up = continue_cycles(
        orbit4448,
        direction=1,
        parameter_bounds=(44.48, 44.6),
        stop_at=(SpecialPoint.CROSSING_SLIDING,),
    )
    down = continue_cycles(
        orbit4448,
        direction=-1,
        parameter_bounds=(44.0, 44.48),
        stop_at=(SpecialPoint.FOLD,),
    )
    assert [s.kind for s in up.special] == [SpecialPoint.CROSSING_SLIDING]
    assert [s.kind for s in down.special] == [SpecialPoint.FOLD]
    cs, fold = up.special[0], down.special[0]
    v_cs, v_fold = float(cs.parameter), float(fold.parameter)
    assert 44.50 < v_cs < 44.53 and 44.43 < v_fold < 44.46
    # the same fold as the critical speed found from V = 50
    assert abs(v_fold - float(critical.speed)) < 1e-7
    assert abs(v_cs - float(critical.crossing_sliding_speed)) < 1e-7
    # crossing-sliding: R = F_s at the section point; sticks below, none above
    assert abs(float(cs.orbit.arrival_force[0])) < 1e-3
    for dv, sticks in ((-0.01, True), (0.01, False)):
        run, _ = brute_force(v_cs + dv, cs.orbit.states[0], 2.0)
        assert bool(np.any(run.event_kinds == jw.SigmaKind.STICK)) == sticks
    # fold: the multiplier is 1, and from the fold cycle the amplitude drifts down
    # (no cycle left) below it and up (to the stable cycle) above it
    assert abs(float(np.max(np.abs(fold.orbit.map_multipliers))) - 1) < 1e-6
    for dv, sign in ((-0.01, -1), (0.01, 1)):
        _, sections = brute_force(v_fold + dv, fold.orbit.states[0], 8.0)
        assert np.all(sign * np.diff(sections[:, 0]) > 0)
    assert np.all(down.stable[:-1]) and int(down.num_stick[-1]) == 2


def test_neimark_sacker_against_brute_force(orbit55):
    branch = continue_cycles(
        orbit55,
        direction=1,
        parameter_bounds=(55.0, 57.0),
        stop_at=(SpecialPoint.NEIMARK_SACKER,),
    )
    (ns,) = branch.special
    v_ns = float(ns.parameter)
    assert 56.0 < v_ns < 56.5
    # the README's values (rounded there: one unit in the last digit)
    assert abs(v_ns - 56.235735) <= 1e-6 and abs(ns.rotation_number - 0.44821) <= 1e-5
    mult = np.asarray(ns.orbit.map_multipliers)
    assert abs(abs(mult[0]) - 1) < 1e-6 and abs(mult[0].imag) > 0.1
    assert abs(float(ns.rotation_number) - np.angle(mult[0]) / (2 * np.pi)) < 1e-12
    # below: a perturbation of the cycle dies out; above: it grows (a torus)
    for dv, grows in ((-0.3, False), (0.3, True)):
        orbit = periodic_orbit(P.replace(speed=v_ns + dv), ns.orbit.points[0])
        x0 = np.asarray(orbit.states[0]) * (1 + 1e-3)
        _, sections = brute_force(v_ns + dv, x0, 8.0)
        d = np.abs(sections[:, 0] - float(orbit.points[0, 0]))
        assert (np.max(d[-5:]) > 10 * np.max(d[:5])) == grows
        assert (np.max(d[-5:]) < 0.1 * np.max(d[:5])) == (not grows)


def test_critical_speed_is_the_continuation_fold(critical):
    # the JAX critical speed (tests/test_critical.py: closed forms, derivatives,
    # batches) at the fold the host continuation finds (the test above)
    assert 44.43 < float(critical.speed) < 44.46
    assert abs(float(critical.hopf_speed) - 44.37880) < 1e-4
    assert int(np.sum(np.asarray(critical.state) != 0)) == 3
    assert abs(float(np.max(np.abs(critical.map_multipliers))) - 1) < 1e-6
    assert float(critical.stick_time) > 0
    values = [float(critical.speed), float(critical.period)]
    assert np.all(np.isfinite(values)) and np.all(np.isfinite(critical.state))
    # the tuning objective, warm-started, finds the same fold: Newton converges to
    # a residual of 1e-9 relative in the section point, which fixes V to ~1e-8
    objective = jw.NonlinearCriticalSpeed(start=critical)
    assert abs(float(objective(P)) - float(critical.speed)) < 1e-7


def test_cli_critical_speed(capsys, critical):
    import argparse

    parser = argparse.ArgumentParser(prog="jaxwheel")
    register(parser.add_subparsers(dest="command", required=True))
    # warm: from the stable cycle just above the fold, by section state
    y, psi, psidot = map(float, np.asarray(critical.approach_point))
    argv = ["critical", "--json", "--no-hopf", "--transient", "0"]
    argv += ["--start-speed", repr(float(critical.approach_speed))]
    argv += [f"--x0={y!r},0,{psi!r},{psidot!r}"]
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["critical_speed"] - float(critical.speed)) < 1e-7
    assert len(out["state"]) == 4 and out["hopf_speed"] is None
    assert out["at_hunting_amplitude"] is False
    # a hunting amplitude above the start's: a code, exit status 1
    args = parser.parse_args(argv + ["--hunting-amplitude", "0.5"])
    assert args.func(args) == 1
    assert "hunting_amplitude" in capsys.readouterr().err
