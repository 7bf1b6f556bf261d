"""The nonlinear critical speed in JAX: the fold's defining system, jit/vmap/grad.

Independent references: the closed-form fold of cycles of a Bautin normal form
(run through the same shooting as a Filippov system without friction) and of a
quartic one whose branch folds twice (the search down to a hunting amplitude); the host
pseudo-arclength continuation of `continue_cycles`, which locates the fold by the
sign change of its tangent's speed component (`test_periodic`); central finite
differences of the critical speed itself; single calls against the vmapped batch.
"""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_periodic import radial

import jaxwheel as jw


P = jw.WheelsetParams()
SUCCESS = jw.RESULTS.successful


@pytest.fixture(scope="module")
def default():
    return jw.critical_speed(P)


def test_default_critical_speed(default):
    # README and docs/model.md: 44.445005 m/s (the fold), 44.514706 m/s (stick
    # phases appear), V_H = 44.3788; stated to the last digit shown
    assert default.result == SUCCESS
    assert abs(float(default.speed) - 44.445005) < 1e-6
    assert abs(float(default.crossing_sliding_speed) - 44.514706) < 1e-6
    assert abs(float(default.hopf_speed) - 44.37880) < 1e-5
    # at a fold the map has the multiplier 1 (to the Jacobian's 1e-6 accuracy at
    # the default shooting tolerance 1e-10)
    assert abs(float(np.max(np.abs(default.map_multipliers))) - 1) < 1e-6
    assert float(default.stick_time) > 0 and float(default.amplitude) > 0
    assert float(default.state[1]) == 0.0
    assert float(default.approach_speed) > float(default.speed)


def _f(rho):
    return 10 * rho**4 - 18.8 * rho**3 + 10.72 * rho**2 - 1.62 * rho


# the radial normal form whose branch folds twice (test_periodic.RadialNormalForm):
# f'(rho) = 40 (rho - 0.1)(rho - 0.5)(rho - 0.81); going down from r = 1 the branch
# folds at r = 0.9 (mu = 0.0347733), turns back at r = sqrt(0.5) and folds again,
# lower, at r = sqrt(0.1) (mu = -0.0726)
QUARTIC = radial(0.3, 1.62, -10.72, 18.8, -10.0)


def _mu(system):
    return system.mu


def _quartic_speed(system, h=0.0, start=0.3, guess=0.99):
    return jw.critical_speed(
        system,
        where=_mu,
        start_speed=start,
        guess=[guess, 0.0, 0.0],
        search=jw.FoldSearch(hunting_amplitude=h),
        hopf=False,
    )


def test_bautin_fold_closed_form():
    # r' = r(mu + r^2 - r^4): cycles r^2 = (1 +- sqrt(1 + 4 mu))/2 fold at
    # mu = -1/4, r = 1/sqrt(2); the search starts on the stable cycle r = 1 at mu = 0
    system = radial(0.0, 1.0, -1.0)
    cs = _quartic_speed(system, start=0.0, guess=0.9)
    assert cs.result == SUCCESS
    # the fold's speed is quadratic in the amplitude error: both to 1e-8
    assert abs(float(cs.speed) + 0.25) < 1e-8
    assert abs(float(cs.amplitude) - np.sqrt(0.5)) < 1e-6
    assert abs(float(cs.period) - 2 * np.pi) < 1e-8
    # the fold of r' = r(mu + c r^2 + d r^4) is the extremum of mu = -c rho - d rho^2
    # over rho = r^2: mu* = c^2/(4d), so d mu*/dc = c/(2d) = -1/2,
    # d mu*/dd = -c^2/(4 d^2) = -1/4, and nothing depends on the frequency
    grad = jax.grad(lambda s: _quartic_speed(s, start=0.0, guess=0.9).speed)(system)
    assert abs(float(grad.c1) + 0.5) < 1e-6
    assert abs(float(grad.c2) + 0.25) < 1e-6
    assert abs(float(grad.omega)) < 1e-6
    assert float(grad.mu) == 0.0  # the continued parameter itself


def test_derivatives_against_central_differences(default):
    # jacfwd through the tuning objective (value where successful, else 0), warm
    # started at the default fold. (jax.grad of critical_speed is the same custom_jvp
    # rule transposed: the README's block checks its dV*/dF_s, test_readme.)
    jac = jax.jacfwd(jw.NonlinearCriticalSpeed(start=default))(P)
    # README: dV*/dF_s = -1.566e-4 (m/s)/N
    assert abs(float(jac.static_friction) + 1.566e-4) < 5e-8

    def speed(p):
        # a cold search (the fixture's compiled kernel: no compile of its own),
        # which locates the fold independently of the warm start
        cs = jw.critical_speed(p)
        assert cs.result == SUCCESS
        return float(cs.speed)

    # central differences with steps where truncation (~h^2) and the fold's
    # location error (~1e-10 m/s) are both below 1e-5 of the derivative
    for name, h in (
        ("static_friction", 2.0),
        ("conicity", 1e-4),
        ("spring_stiffness", 1e3),
    ):
        v = float(getattr(P, name))
        fd = (speed(P.replace(**{name: v + h})) - speed(P.replace(**{name: v - h}))) / (
            2 * h
        )
        assert float(getattr(jac, name)) == pytest.approx(fd, rel=1e-4), name
    assert float(jac.speed) == 0.0


# The fold of the same branch located independently by the host pseudo-arclength
# continuation (`continue_cycles` from a cycle at 1.125 V_H, fold = sign change of the
# tangent's speed component, refined to 1e-7 in arclength): conicity from
# docs/band_study.json, the others by the same procedure (static friction with
# F_k = 800 N)
HOST_FOLDS = {
    ("conicity", 0.03): 100.70509148929033,
    ("conicity", 0.05): 77.52975991709853,
    ("conicity", 0.08): 61.063615686078656,
    ("conicity", 0.1): 54.542883654499015,
    ("conicity", 0.12): None,
    ("conicity", 0.3): None,
    ("conicity", 0.4): 27.11701183946935,
    ("conicity", 0.6): 22.104562814477184,
    ("static_friction", 800.0): 44.43355972331159,
    ("static_friction", 2500.0): 44.17296186875914,
    ("spring_stiffness", 0.5e6): 31.32097192766196,
    ("spring_stiffness", 3e6): 79.08307385470142,
}


def _lane(field, value):
    base = P.replace(kinetic_friction=800.0) if field == "static_friction" else P
    return base.replace(**{field: value})


@pytest.fixture(scope="module")
def batch():
    # the range (conicity 0.03-0.6, static friction 800-2500 N with
    # F_k <= F_s, spring stiffness 0.5-3 MN/m) in one vmapped, jitted call
    stacked = jw.stack_params([_lane(*key) for key in HOST_FOLDS])
    return jax.jit(jax.vmap(jw.critical_speed))(stacked)


def test_parameter_range(batch):
    # every lane finds its fold, without raising (V* may lie below V_H: above
    # conicity 0.3256, and at high friction)
    codes = np.asarray(batch.result._value)
    assert np.all(codes == SUCCESS._value), codes
    # a fold: the map's leading multiplier is 1 (Jacobian accuracy 1e-6)
    mult = np.max(np.abs(np.asarray(batch.map_multipliers)), axis=-1)
    np.testing.assert_allclose(mult, 1.0, atol=1e-5)
    for key, speed in zip(HOST_FOLDS, np.asarray(batch.speed)):
        if HOST_FOLDS[key] is not None:
            # both locate the fold to ~1e-8 m/s; 1e-7 leaves room for either
            assert abs(speed - HOST_FOLDS[key]) < 1e-7, key
    # the branch above the fold (the warm start) is a cycle at a higher speed
    assert np.all(np.asarray(batch.approach_speed) > np.asarray(batch.speed))


def test_vmap_equals_single_calls_and_no_retrace(batch):
    keys = list(HOST_FOLDS)
    for key in (("conicity", 0.12), ("conicity", 0.3), ("static_friction", 2500.0)):
        i = keys.index(key)
        one = jw.critical_speed(_lane(*key))
        assert one.result == SUCCESS
        # the same loop, batched: equal to rounding in the event location
        assert abs(float(batch.speed[i]) - float(one.speed)) < 1e-9
        assert abs(float(batch.hopf_speed[i]) - float(one.hopf_speed)) < 1e-9
    # the band widths (V* - V_H): 0.092 m/s at 0.12, 0.0057 at 0.30
    width = np.asarray(batch.speed - batch.hopf_speed)
    assert abs(width[keys.index(("conicity", 0.12))] - 0.092) < 1e-3
    assert abs(width[keys.index(("conicity", 0.3))] - 0.0057) < 1e-4
    # new parameter values reuse the compiled search
    from jaxwheel._periodic.critical import _critical_speed

    size = _critical_speed._cached._cache_size()
    jw.critical_speed(P.replace(static_friction=1300.0))
    assert _critical_speed._cached._cache_size() == size


def test_crossing_location_is_superlinear():
    # conicity 0.5457 (lane 57 of the 64-lane benchmark): the crossing-sliding point
    # lies 1.1 mm/s above the fold, where the arrival margin's round-off (1e-14) at
    # the moving end held a non-cumulative Illinois secant there, 1e-16 per step
    # (554 evaluations; the other lanes take 43-65). Checked independently: the host
    # analysis of the orbit at the located point has an arrival on the stick bound.
    p = P.replace(conicity=float(np.linspace(0.03, 0.6, 64)[57]))
    cs = jw.critical_speed(p)
    assert cs.result == SUCCESS and int(cs.evaluations) < 150
    assert 0 < float(cs.crossing_sliding_speed - cs.speed) < 2e-3
    state = np.asarray(cs.crossing_sliding_state)
    z = state[[0, 2, 3]]
    orbit = jw.periodic_orbit(p.replace(speed=cs.crossing_sliding_speed), z)
    force = np.min(np.abs(np.asarray(orbit.arrival_force[: int(orbit.num_arrivals)])))
    # located to locate_rtol in amplitude: |sR - F_s| ~ 1e-6 F_s at most
    assert force / float(p.static_friction) < 1e-6


def test_bad_input():
    with pytest.raises(ValueError, match="transient"):
        jw.critical_speed(P, transient=-1.0)
    with pytest.raises(ValueError, match="guess"):
        jw.critical_speed(P, guess=[0.01, 0.0])
    with pytest.raises(ValueError, match="start_speed"):
        jw.critical_speed(radial(0.0, 1.0, -1.0), where=_mu)
    with pytest.raises(ValueError, match="min_amplitude"):
        jw.FoldSearch(min_amplitude=2.0)
    with pytest.raises(ValueError, match="speed"):
        jw.critical_speed(P.replace(speed=-1.0))


def test_no_threads_in_the_package():
    root = pathlib.Path(jw.__file__).parent
    for path in root.rglob("*.py"):
        text = path.read_text()
        for name in ("threading", "concurrent"):
            assert f"import {name}" not in text, path
            assert f"from {name}" not in text, path


def test_start_failure_is_a_code_not_an_exception():
    # from the stuck state there is no cycle to start from: a code, NaN
    cs = jw.critical_speed(P, guess=jnp.zeros(4))
    assert cs.result == jw.RESULTS.start_failed
    assert np.isnan(float(cs.speed))
    # the tuning objective says so too: NaN, not a speed of 0 (evaluate flags it)
    objective = jw.NonlinearCriticalSpeed(guess=(0.0, 0.0, 0.0, 0.0))
    assert np.isnan(float(objective(P)))
    assert not bool(objective.evaluate(P)[1])


def test_band_closes_once_at_an_ordinary_fold():
    # V* - V_H falls with conicity and changes sign near 0.3256 (docs/band_study.py
    # brackets it by bisection with the host continuation in [0.32531, 0.32563]);
    # here a secant on the JAX critical speed. At the crossing the fold still has
    # its amplitude (1.75 mm) and stick phases: not where the fold meets a Hopf point
    def width(c):
        cs = jw.critical_speed(P.replace(conicity=c))
        assert cs.result == SUCCESS
        return float(cs.speed - cs.hopf_speed), cs

    a, b = 0.32, 0.33
    wa, wb = width(a)[0], width(b)[0]
    assert wa > 0 > wb
    for _ in range(3):
        a, wa, b = b, wb, b - wb * (b - a) / (wb - wa)
        wb, cs = width(b)
    assert abs(wb) < 1e-6
    assert 0.32531 < b < 0.32563
    assert abs(float(cs.amplitude) - 1.75e-3) < 0.01e-3
    assert float(cs.stick_time) > 1e-3


def test_hunting_amplitude_on_an_s_shaped_branch():
    # closed forms of the Quartic's branch (its docstring): the first fold without a
    # hunting amplitude; with one, the lowest point of the branch above it, a fold or
    # the cycle of that amplitude. The speeds to 2e-8 (the cycle's parameter at a
    # fixed amplitude holds Newton's 1e-10 tolerance on the map, times |F_mu|^-1 ~ 1e2;
    # measured 3e-11 to 7e-9), a fold's amplitude to 1e-6 (quadratic: the speed's
    # error is its square), an imposed amplitude to 1e-12.
    cases = {
        0.0: (_f(0.81), 0.9, False),  # the first fold only
        0.2: (_f(0.1), np.sqrt(0.1), False),  # on through both folds: the lower one
        0.5: (_f(0.25), 0.5, True),  # between them: the cycle at 0.5 is lower
        0.95: (_f(0.95**2), 0.95, True),  # above the first fold
    }
    for h, (speed, amplitude, floor) in cases.items():
        cs = _quartic_speed(QUARTIC, h)
        assert cs.result == SUCCESS, h
        assert abs(float(cs.speed) - speed) < 2e-8, h
        assert abs(float(cs.amplitude) - amplitude) < (1e-12 if floor else 1e-6), h
        assert bool(cs.at_hunting_amplitude) == floor, h
        # the warm start's approach point lies on the branch above the result
        assert float(cs.approach_point[0]) > float(cs.amplitude), h
    # the hunting amplitude is a traced number: a new value does not recompile (0,
    # the first fold alone, is a kernel of its own)
    from jaxwheel._periodic.critical import _critical_speed

    size = _critical_speed._cached._cache_size()
    _quartic_speed(QUARTIC, 0.6)
    assert _critical_speed._cached._cache_size() == size
    # a start below the hunting amplitude: a code and NaN
    cs = _quartic_speed(QUARTIC, 1.5)
    assert cs.result == jw.RESULTS.below_hunting_amplitude
    assert np.isnan(float(cs.speed))
    with pytest.raises(ValueError, match="hunting_amplitude"):
        jw.FoldSearch(hunting_amplitude=-1e-3)


def test_hunting_amplitude_derivatives():
    # mu* = f(rho*) = -(c1 rho* + ... + c4 rho*^4): d mu*/d c_k = -rho*^k at the
    # cycle of the hunting amplitude (rho* = 0.25, exactly: the amplitude is held)
    # and at the lower fold (rho* = 0.1, by the envelope theorem); the tangent is
    # solved to the shooting's accuracy, 1e-8 here
    for h, rho in ((0.5, 0.25), (0.2, 0.1)):
        grad = jax.grad(lambda s: _quartic_speed(s, h).speed)(QUARTIC)
        got = [float(grad.c1), float(grad.c2), float(grad.c3), float(grad.c4)]
        np.testing.assert_allclose(got, [-(rho**k) for k in (1, 2, 3, 4)], atol=1e-8)
        assert float(grad.mu) == 0.0

    # a failed search (started below the hunting amplitude) has no derivative, and
    # reverse mode must give 0, not NaN, through its singular solve: a min over
    # searches (`NonlinearCriticalSpeed.cold_starts`) has failing lanes that lose
    def guarded(s):
        cs = _quartic_speed(s, 1.5)
        return jnp.where(cs.result == SUCCESS, cs.speed, 0.0)

    grad = jax.grad(guarded)(QUARTIC)
    leaves = [float(g) for g in jax.tree.leaves(grad)]
    assert len(leaves) == 7 and leaves == [0.0] * 7, leaves


def test_wheelset_speed_at_a_hunting_amplitude(default):
    # 5 mm, between the default fold's amplitude and the 50 m/s start's: V* is the
    # speed of the branch's cycle of exactly 5 mm, above the fold; periodic_orbit at
    # that speed (Newton at a fixed speed, not at a fixed amplitude) from the
    # result's state converges to the same cycle: amplitude 5 mm to 1e-8 m (the
    # shooting tolerance on the section point)
    h = 0.005
    assert float(default.amplitude) < h
    cs = jw.critical_speed(P, search=jw.FoldSearch(hunting_amplitude=h))
    assert cs.result == SUCCESS and bool(cs.at_hunting_amplitude)
    assert float(cs.speed) > float(default.speed)
    orbit = jw.periodic_orbit(
        P.replace(speed=float(cs.speed)), np.asarray(cs.state)[[0, 2, 3]]
    )
    assert abs(float(orbit.points[0, 0]) - h) < 1e-8
    assert abs(float(orbit.period) - float(cs.period)) < 1e-8
