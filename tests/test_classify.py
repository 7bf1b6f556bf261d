"""Attractor classification on cases whose answer is known.

A period-3 window of the logistic map, a quasi-periodic linear flow on the torus,
Lorenz (chaotic, with the QR exponent), synthetic mirror pairs, and the wheelset:
symmetric period-1 at V = 50 m/s (docs/model.md), a mirror pair of asymmetric period-2
cycles at 60 m/s (the paper's period doubling of the asymmetric cycles, 59.5-61.5),
the stuck stationary state at 40 m/s.
"""

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
from test_lyapunov import BETA, LORENZ_SPECTRUM, LORENZ_X0, LorenzFlow, RHO, SIGMA

import jaxwheel as jw
from jaxwheel._analysis.attractor import classify_attractor
from jaxwheel._analysis.classification import AttractorKind, Symmetry
from jaxwheel._analysis.classify import classify_points
from jaxwheel._analysis.lyapunov_qr import flow_lyapunov_spectrum
from jaxwheel.cli._lyapunov import register


GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def logistic_points(r, n=60, burn=2000, x=0.3):
    for _ in range(burn):
        x = r * x * (1 - x)
    out = []
    for _ in range(n):
        x = r * x * (1 - x)
        out.append([x])
    return np.array(out)


def torus_section(n=100, phase=0.0, centre=2.0):
    r"""Section $\theta_1 = 0$ of $\dot\theta = (1, \alpha)$ on the torus embedded in
    $\mathbb{R}^4$ as $((c + \cos\theta_2)\cos\theta_1, 0, \sin\theta_2, \ldots)$:
    $\theta_2$ advances by $2\pi\alpha$ per return, $\alpha$ the golden mean."""
    theta = phase + 2 * np.pi * GOLDEN * np.arange(n)
    zero = np.zeros(n)
    return np.stack([centre + np.cos(theta), zero, np.sin(theta), zero], -1)


def torus_flow(x, dt):
    return x + jnp.array([1.0, GOLDEN]) * dt


def test_logistic_period_three():
    # r = 3.835 lies in the period-3 window (1 + sqrt 8 = 3.8284 .. 3.8415)
    c = classify_points(logistic_points(3.835))
    assert int(c.kind) == AttractorKind.PERIODIC
    assert int(c.period) == 3 and int(c.num_clusters) == 3
    assert c.describe() == "period-3"
    # and the fully chaotic r = 4 is not periodic: undecided without an exponent,
    # chaotic with its exponent log 2
    chaos = logistic_points(4.0)
    assert int(classify_points(chaos).kind) == AttractorKind.UNDECIDED
    c = classify_points(chaos, largest_exponent=np.log(2.0), exponent_stderr=0.02)
    assert int(c.kind) == AttractorKind.CHAOTIC
    assert float(c.confidence) == pytest.approx(np.log(2.0) / 0.02)


def test_quasi_periodic_torus():
    spec = flow_lyapunov_spectrum(torus_flow, jnp.zeros(2), time=10.0)
    np.testing.assert_allclose(spec.exponents, 0.0, atol=1e-12)
    c = classify_points(
        torus_section(),
        largest_exponent=spec.exponents[0],
        exponent_stderr=spec.stderr[0],
    )
    assert int(c.kind) == AttractorKind.QUASIPERIODIC
    assert float(c.curve_violations) == 0.0
    assert int(c.num_clusters) == 100
    # a cloud of points is no closed curve; a clearly positive exponent is chaos
    cloud = np.random.default_rng(0).normal(size=(100, 4))
    assert float(classify_points(cloud).curve_violations) > 0.3
    assert int(classify_points(cloud).kind) == AttractorKind.UNDECIDED


def lorenz_section(n=80):
    """Downward crossings of z = rho - 1 by an orbit on the attractor (scipy)."""

    def plane(t, x):
        return x[2] - (RHO - 1.0)

    plane.direction = -1
    sol = scipy.integrate.solve_ivp(
        lambda t, x: [
            SIGMA * (x[1] - x[0]),
            x[0] * (RHO - x[2]) - x[1],
            x[0] * x[1] - BETA * x[2],
        ],
        (0.0, 200.0),
        LORENZ_X0,
        method="DOP853",
        rtol=1e-10,
        atol=1e-10,
        events=plane,
    )
    points = sol.y_events[0]
    return points[points.shape[0] - n :]


def test_lorenz_is_chaotic_with_confidence():
    spec = flow_lyapunov_spectrum(
        LorenzFlow(), LORENZ_X0, time=100.0, transient=10.0, interval=0.5
    )
    lam, sigma = spec.exponents[0], spec.stderr[0]
    assert float(lam) == pytest.approx(LORENZ_SPECTRUM[0], abs=0.15)
    c = classify_points(lorenz_section(), largest_exponent=lam, exponent_stderr=sigma)
    assert int(c.kind) == AttractorKind.CHAOTIC
    assert float(c.confidence) > 10  # lambda_1 is > 10 standard errors above zero
    assert "chaotic" in c.describe() and "standard errors" in c.describe()


def test_geometric_decay_to_zero_is_stationary_decay_to_a_cycle_is_not():
    # The wheelset below the critical speed: section amplitudes shrink by a constant
    # factor per return (0.962 measured at 40 m/s) and never reach zero in finite
    # time. Aitken's extrapolation of a geometric sequence is exactly its limit, 0.
    n = np.arange(12)
    decay = np.zeros((12, 4))
    decay[:, 0] = 1e-3 * 0.962**n
    to_cycle = decay.copy()
    to_cycle[:, 0] = 0.02 + 1e-3 * 0.9**n  # limit 0.02: a cycle, not the origin
    growing = decay[::-1].copy()
    c = classify_points(
        np.stack([decay, to_cycle, growing]),
        rtol=1e-6,
        atol=1e-12,
        amplitude_component=0,
    )
    kind = np.asarray(c.kind)
    assert kind[0] == jw.AttractorKind.STATIONARY
    assert np.all(kind[1:] != jw.AttractorKind.STATIONARY)


def test_mirror_symmetry_of_point_sets():
    points = torus_section()
    # the same curve at other phases: symmetric; a displaced curve: not
    same = torus_section(phase=1.0)
    moved = torus_section(centre=2.5)
    c = classify_points(points, mirror_points=same, largest_exponent=0.0)
    assert int(c.symmetry) == Symmetry.SYMMETRIC
    c = classify_points(points, mirror_points=moved, largest_exponent=0.0)
    # the two circles intersect: a hard case, decided by a small margin
    assert int(c.symmetry) == Symmetry.ASYMMETRIC
    assert float(c.mirror_distance) > 1.2
    apart = classify_points(points, mirror_points=torus_section(centre=5.0))
    assert float(apart.mirror_distance) > 3
    assert int(classify_points(points).symmetry) == Symmetry.UNKNOWN


def test_batched_like_a_diagram():
    # (ndir, nval, nsample, d) with NaN padding; each entry as if classified alone
    cases = [
        np.pad(logistic_points(3.835), ((0, 40), (0, 3))),
        np.pad(logistic_points(3.2), ((0, 40), (0, 3))),
        torus_section(),
        np.full((100, 4), np.nan),
    ]
    cases[0][:60, 1:] = 0.0
    cases[1][:60, 1:] = 0.0
    cases[0][60:] = cases[0][:40]  # keep the orbit going, not padded
    cases[1][60:] = np.nan  # fewer points than asked: stationary
    points = np.stack(cases).reshape(2, 2, 100, 4)
    lam = np.array([[-0.1, -0.5], [0.0, np.nan]])
    c = classify_points(points, largest_exponent=lam)
    assert c.kind.shape == (2, 2)
    expected = [
        AttractorKind.PERIODIC,
        AttractorKind.STATIONARY,
        AttractorKind.QUASIPERIODIC,
        AttractorKind.STATIONARY,
    ]
    np.testing.assert_array_equal(np.ravel(c.kind), expected)
    for i, case in enumerate(cases):
        alone = classify_points(case, largest_exponent=np.ravel(lam)[i])
        assert int(alone.kind) == expected[i]
        assert int(alone.period) == int(np.ravel(c.period)[i])


# --- the wheelset ---------------------------------------------------------------------
P = jw.WheelsetParams()
# one configuration for every wheelset run below and the CLI test: one compilation
WHEELSET_RUN = dict(transient=60.0, n_points=20)


def test_wheelset_symmetric_period_one_at_50():
    c = classify_attractor(P.replace(speed=50.0), [0.01, 0.0, 0.0, 0.0], **WHEELSET_RUN)
    assert int(c.kind) == AttractorKind.PERIODIC and int(c.period) == 1
    assert int(c.symmetry) == Symmetry.SYMMETRIC
    assert c.describe() == "symmetric period-1"
    assert np.isnan(float(c.largest_exponent))  # the points decided; none computed


def test_wheelset_asymmetric_period_two_at_60_and_stationary_at_40():
    c = classify_attractor(P.replace(speed=60.0), [0.01, 0.0, 0.0, 0.0], **WHEELSET_RUN)
    assert int(c.kind) == AttractorKind.PERIODIC and int(c.period) == 2
    assert int(c.symmetry) == Symmetry.ASYMMETRIC
    c = classify_attractor(P.replace(speed=40.0), [0.01, 0.0, 0.0, 0.0], **WHEELSET_RUN)
    assert int(c.kind) == AttractorKind.STATIONARY
    assert int(c.num_points) < 20


def test_cli_classify_json(capsys):
    parser = argparse.ArgumentParser(prog="jaxwheel")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(
        "classify --speed 50 --transient 60 --points 20 --json".split()
    )
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["attractor"] == "periodic" and out["period"] == 1
    assert out["symmetry"] == "symmetric"
    assert out["largest_exponent"] is None


@pytest.mark.slow
def test_unconverged_period_four_decided_by_shooting():
    # issue 14 item 8: at 60.205 m/s, in the period-doubling cascade (period-4
    # between about 60.11 and 60.78 m/s), the runs at the diagram's defaults (20 s
    # transient, 40 points) have not converged: their points are not periodic
    # within the cluster tolerance but already form 4 separate clusters. Shooting on
    # P^4 from the latest point decides them; a brute-force run with a 1000 s
    # transient is the independent check.
    from jaxwheel._analysis.classify import wheelset_thresholds
    from jaxwheel._analysis.classify_shooting import (
        _clustered_periods,
        refine_undecided,
    )

    v = 60.205
    sec = jw.poincare(
        P.replace(speed=v),
        [[0.01, 0, 0, 0], [-0.01, 0, 0, 0]],
        transient=20.0,
        n_points=40,
        t_max=70.0,
        throw=False,
    )
    options = wheelset_thresholds(1e-7, 1e-7, 1e-6, 0.01, 3.0)
    plain = classify_points(sec.points, mirror_points=sec.points[::-1], **options)
    np.testing.assert_array_equal(plain.kind, AttractorKind.UNDECIDED)  # as before
    z = np.asarray(sec.points[0])[:, [0, 2, 3]]
    assert [k for k, _ in _clustered_periods(z, 20, 1e-3)][:1] == [4]
    c, _ = refine_undecided(plain, sec.points, lambda i: P.replace(speed=v), rtol=1e-7)
    np.testing.assert_array_equal(c.kind, AttractorKind.PERIODIC)
    np.testing.assert_array_equal(c.period, 4)
    np.testing.assert_array_equal(c.refined, True)
    mu = np.abs(np.asarray(c.multipliers))
    assert np.all(mu[:, 0] < 1) and np.all(mu[:, 0] > 0.5)  # stable, slowly (0.599)
    assert (
        "period-4 (by shooting on P^4"
        in jax.tree_util.tree_map(lambda a: a[0], c).describe()
    )
    # brute force: after 1000 s the run sits on a period-4 orbit, the shot one
    long = jw.poincare(
        P.replace(speed=v),
        [0.01, 0, 0, 0],
        transient=1000.0,
        n_points=40,
        t_max=1100.0,
    )
    brute = classify_points(long.points, **options)
    assert int(brute.kind) == AttractorKind.PERIODIC and int(brute.period) == 4
    orbit = jw.periodic_orbit(P.replace(speed=v), z[-4], k=4)
    last = np.asarray(long.points)[-4:][:, [0, 2, 3]]
    # each brute-force point is a point of the shot orbit, to the scatter of
    # section points at rtol 1e-7 (1e-5 in y, 1e-4 in psi and psidot: MODEL.md)
    near = np.abs(last[:, None] - np.asarray(orbit.points)[None])
    assert np.all(np.min(np.max(near / [1e-5, 1e-4, 1e-3], axis=-1), axis=1) < 1)
    # the diagram's classification does the same
    diag = jw.BifurcationDiagram(
        values=np.array([v]),
        points=np.asarray(sec.points)[None, None],
        num_points=np.asarray(sec.num_points)[None, None],
        final_states=np.asarray(sec.x_final)[None, None],
        result=np.zeros((1, 1, 2), int),
        final_times=np.asarray(sec.t_final)[None, None],
        x0=np.array([[0.01, 0, 0, 0], [-0.01, 0, 0, 0]]),
        base=P.replace(speed=v),
        directions=("independent",),
        parameter="speed",
        transient=20.0,
        rtol=1e-7,
        atol=1e-7,
    )
    off = jw.classify_diagram(diag, progress=False, refine=False)
    assert off.segments() == [(v, v, "undecided")]
    on = jw.classify_diagram(diag, progress=False)
    assert on.segments() == [(v, v, "asymmetric period-4")]
    np.testing.assert_array_equal(on.classification.refined, True)


def test_failed_run_is_failed_whatever_its_points():
    # a run stopped at a limit has no or few points: never stationary
    points = np.full((2, 10, 4), np.nan)
    points[1, :3] = [0.02, 0.0, 0.003, -0.46]
    c = classify_points(points, failed=np.array([True, True]))
    np.testing.assert_array_equal(c.kind, AttractorKind.FAILED)
    np.testing.assert_array_equal(c.symmetry, Symmetry.UNKNOWN)
    alone = jax.tree_util.tree_map(lambda a: a[0], c)
    assert alone.describe() == "failed (the run stopped at a limit or diverged)"
    assert int(classify_points(points[0]).kind) == AttractorKind.STATIONARY
