"""The nonlinear critical speed of any dry-friction system (`jw.critical_speed` on a
`jw.systems.Vehicle`): the fold of its hunting-cycle branch.

Independent references: the seed wheelset's own critical speed (README, and the
wheelset path of the same search, which the Vehicle with its body held reduces to);
long simulations just above and below the fold (hunting persists above, decays
below); central differences of the critical speed itself for its derivative.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwheel as jw
from jaxwheel.cli import main


SUCCESS = jw.RESULTS.successful
SEED_CRITICAL = 44.445005  # README / docs/model.md, the seed wheelset's fold [m/s]
# the default Vehicle's search starts on its hunting cycle at 75 m/s (a simulation
# from y = 5 mm hunts there, README)
START = 75.0


def _car(**fields):
    return jw.systems.Vehicle(jw.WheelsetParams(**fields))


@pytest.fixture(scope="module")
def vehicle():
    return jw.critical_speed(_car(), start_speed=START, hopf=False)


@pytest.mark.slow  # ~3 min on the shared 2-core machine (6-state shooting)
def test_vehicle_with_its_body_held_has_the_seed_critical_speed():
    # body held, no yaw stiffness, perfect track: the seed's equations with two
    # idle states (y_c, ydot_c; tests/test_vehicle.py), which the map leaves
    # unchanged, so they are held (each an exact multiplier 1, which makes the
    # fold's defining system singular). The README's value is given to 1e-6 m/s
    # (2e-8 relative); the two integrations differ at the shooting tolerance
    # (1e-10), far below the 1e-6 relative asked. Started, like the seed's own
    # search, on the cycle at 1.125 V_H ~ 50 m/s.
    car = jw.systems.Vehicle(jw.WheelsetParams(), body_fixed=True, yaw_stiffness=0.0)
    cs = jw.critical_speed(car, start_speed=50.0, hold=(3, 4), hopf=False)
    assert cs.result == SUCCESS
    assert abs(float(cs.speed) / SEED_CRITICAL - 1) < 1e-6
    # the stick phases appear where the seed's do (README: 44.514706 m/s)
    assert abs(float(cs.crossing_sliding_speed) / 44.514706 - 1) < 1e-6
    # the held body did not move: its displacement is exactly the start's 0
    assert float(cs.state[4]) == 0.0
    # at the fold: the multiplier 1 of the fold and the two of the idle states
    mult = np.sort(np.abs(np.asarray(cs.map_multipliers)))[::-1]
    np.testing.assert_allclose(mult[:3], 1.0, atol=1e-6)
    # the first coordinate is the amplitude the branch is parametrised by
    with pytest.raises(ValueError, match="hold"):
        jw.critical_speed(car, start_speed=50.0, hold=(0,))


@pytest.mark.slow  # ~1.5 min (the search from 75 m/s, then two 40 s simulations)
def test_default_vehicle_critical_speed_separates_hunting_from_decay(vehicle):
    # measured: V* = 64.935978 m/s, the cycle's section y = 14.0 mm there, period
    # 0.147 s, no stick phase; the branch's section amplitude turns at ~67.15 m/s
    # on the way down from 75 m/s (the search steps in the speed there)
    cs = vehicle
    assert cs.result == SUCCESS
    assert 60.0 < float(cs.speed) < 70.0
    assert abs(float(cs.speed) - 64.935978) < 1e-5  # the value reported
    # at a fold of cycles the return map has the multiplier 1 (to the Jacobian's
    # 1e-6 accuracy at the default shooting tolerance)
    assert np.min(np.abs(np.asarray(cs.map_multipliers) - 1)) < 1e-6
    assert float(cs.approach_speed) > float(cs.speed)
    # independent: long simulations 1 % above and below from y = 30 mm. Above, the
    # motion grows to the hunting attractor (measured: |y| 46.7 mm after 30 s);
    # below, it falls away from it to a small oscillation (|y| <= 0.74 mm, ydot
    # <= 0.03 m/s, not the hunting cycle: a fortieth of the start). The 1 %
    # margin keeps the slow passage near the fold (a ghost lasting ~1/sqrt(dV))
    # well inside 40 s.
    x0 = jnp.array([0.03, 0.0, 0.0, 0.0, 0.0, 0.0])
    ts = jnp.linspace(30.0, 40.0, 4001)
    peak = []
    for factor in (1.01, 0.99):
        car = _car(speed=float(cs.speed) * factor)
        traj = jw.simulate(car, x0, 40.0, ts=ts, rtol=1e-8, atol=1e-8)
        peak.append(float(jnp.max(jnp.abs(traj.ys[:, 0]))))
    above, below = peak
    assert above > 0.03, peak  # hunting: larger than the start
    assert below < 0.002, peak  # decayed below a tenth of the fold cycle's y


@pytest.mark.slow  # ~4 min (the derivative's kernel, then two warm searches)
def test_vehicle_critical_speed_derivative_against_central_differences(vehicle):
    # d V*/d F_k by the implicit function theorem at the fold against a central
    # difference of the searches (warm started at `vehicle`). Measured: 2.2020e-4
    # (m/s)/N; the difference agrees to 5e-6 relative at h = 5 N (3.4e-5 at
    # h = 20 N: the h^2 truncation). Its noise is the fold's speed error at the
    # shooting tolerance (~1e-8 m/s) over 2h, ~1e-9 (m/s)/N, and the derivative's
    # own error that of the map's Jacobian (1e-6 relative at rtol 1e-10); 1e-4
    # relative leaves a margin of 20. (F_s hardly matters here: the fold cycle
    # never sticks, d V*/d F_s = -1.9e-6 (m/s)/N, a difference of 2e-5 m/s at the
    # same h, at the noise's 3e-4 relative.)
    def speed(fk):
        return jw.critical_speed(
            _car(kinetic_friction=fk), start=vehicle, hopf=False
        ).speed

    fk, h = 1000.0, 5.0
    value, derivative = jax.jvp(speed, (fk,), (1.0,))
    assert abs(float(value) - float(vehicle.speed)) < 1e-7
    # the two searches as one vmapped call (two lanes of one compiled search)
    plus, minus = np.asarray(jax.vmap(speed)(jnp.array([fk + h, fk - h])))
    fd = (plus - minus) / (2 * h)
    assert float(derivative) != 0.0
    assert abs(float(derivative) / fd - 1) < 1e-4, (float(derivative), fd)
    # the tuning objective is the same search with the parameters put in the system
    # (the same compiled kernels, vmapped the same way: equal to rounding)
    objective = jw.NonlinearCriticalSpeed(system=_car(), start=vehicle)
    stack = jw.stack_params(
        [jw.WheelsetParams(kinetic_friction=f) for f in (fk + h, fk - h)]
    )
    np.testing.assert_allclose(jax.vmap(objective)(stack), [plus, minus], rtol=1e-12)
    with pytest.raises(ValueError, match="start"):
        jw.NonlinearCriticalSpeed(system=_car())
    with pytest.raises(TypeError, match="params"):
        jw.NonlinearCriticalSpeed(
            system=jw.systems.CoulombOscillator(1.0, 1.0, 0.1, 0.1)
        )


# the run of notebook 08 before the flange (its critical speed the first fold, on the
# vehicle without one): its 70 m/s solve ended here
END70 = dict(
    static_friction=3798.769598685749,
    kinetic_friction=1073.0715562416062,
    spring_stiffness=1123058.801610199,
)

# and its 66 m/s point
END66 = dict(
    static_friction=3552.1033578649462,
    kinetic_friction=1162.962835619017,
    spring_stiffness=1052448.2056025283,
)


@pytest.mark.slow  # ~1.5 min: warm and cold searches, a simulation
def test_vehicle_hunts_below_its_first_fold(vehicle):
    # At the dampers of notebook 08's 70 m/s end the branch from the hunting cycle
    # folds (tightly, an S) at 67.3454 m/s and then goes on down as stable
    # stick-slip cycles of a millimetre or two: the first fold met is not the lowest
    # speed of hunting. Measured: the warm search's first fold 67.3454 m/s (7.8 mm);
    # the cold one from 80 m/s passes it (no sign change of dV/da at its steps) and
    # shrinks to 0.07 mm at 30 m/s (no fold); down to a hunting amplitude both give
    # 62.2362 m/s (1 mm) and 66.3220 m/s (2 mm). The host continuation
    # (`continue_cycles` from 80 m/s, an independent corrector) puts 1.019 mm at
    # 62.470 m/s and 0.965 mm at 61.764 m/s, so 1 mm at 62.2 m/s.
    car = _car(**END70)
    first = jw.critical_speed(car, start=vehicle, hopf=False)
    assert first.result == SUCCESS and not bool(first.at_hunting_amplitude)
    assert abs(float(first.speed) - 67.3454) < 1e-4
    assert jw.critical_speed(car, start_speed=80.0, hopf=False).result == (
        jw.RESULTS.no_fold
    )
    found = {}
    for h, expected in ((1e-3, 62.2362), (2e-3, 66.3220)):
        search = jw.FoldSearch(hunting_amplitude=h)
        warm = jw.critical_speed(car, start=vehicle, hopf=False, search=search)
        cold = jw.critical_speed(car, start_speed=80.0, hopf=False, search=search)
        for cs in (warm, cold):
            assert cs.result == SUCCESS and bool(cs.at_hunting_amplitude)
            assert abs(float(cs.amplitude) - h) < 1e-12
        # the same cycle from both sides, to the shooting's accuracy (~1e-8 m/s)
        assert abs(float(warm.speed) - float(cold.speed)) < 1e-6
        assert abs(float(warm.speed) - expected) < 1e-4
        found[h] = warm
    # independent: a long simulation 1 m/s above V*(1 mm), started on its cycle,
    # still hunts after 40 s with a peak |y| of 1-2 mm (the stable stick-slip cycle,
    # 4 m/s below the first fold), where the first fold says nothing hunts
    cs = found[1e-3]
    x0 = jnp.asarray(cs.state)
    ts = jnp.linspace(30.0, 40.0, 4001)
    traj = jw.simulate(
        _car(**END70, speed=float(cs.speed) + 1.0),
        x0,
        40.0,
        ts=ts,
        rtol=1e-8,
        atol=1e-8,
    )
    peak = float(jnp.max(jnp.abs(traj.ys[:, 0])))
    assert 1e-3 < peak < 2e-3, peak
    # the front's 66 m/s point (restored onto its target: first fold 66.0000 m/s)
    # has the same shape: 61.1747 m/s down to 1 mm, from the warm start as from
    # cold starts at 72 and 80 m/s (measured)
    car = _car(**END66)
    first = jw.critical_speed(car, start=vehicle, hopf=False)
    assert abs(float(first.speed) - 66.0) < 1e-3
    search = jw.FoldSearch(hunting_amplitude=1e-3)
    low = jw.critical_speed(car, start=vehicle, hopf=False, search=search)
    assert low.result == SUCCESS and bool(low.at_hunting_amplitude)
    assert abs(float(low.speed) - 61.1747) < 1e-4


@pytest.mark.slow  # ~2.5 min: searches with a flange, two simulations, two starts
def test_flange_makes_the_vehicle_critical_speed_one_branch(vehicle, capsys):
    # Without a flange the default vehicle's cycles from 80 m/s are another branch
    # (63 mm at its fold, 66.8934 m/s) than those from 75 m/s (14 mm, 64.9360):
    # which fold is found depends on the start. `cold_starts` takes the lowest of
    # several searches. With the flange (clearance 9.1 mm) the cycles stay near
    # 9-12 mm and both starts meet one fold (measured 64.97862 m/s at 8.63 mm,
    # 43 and 49 evaluations, against 98 and 302 without).
    assert abs(float(vehicle.speed) - 64.935978) < 1e-5
    high = jw.critical_speed(_car(), start_speed=80.0, hopf=False)
    assert abs(float(high.speed) - 66.8934) < 1e-4 and float(high.amplitude) > 0.05
    lowest = jw.NonlinearCriticalSpeed(
        system=_car(), start_speed=80.0, cold_starts=(75.0, 80.0)
    )
    # the min over the searches: the 75 m/s one, to the vmapped search's rounding
    value = float(lowest(jw.WheelsetParams()))
    assert abs(value - float(vehicle.speed)) < 1e-9, value
    with pytest.raises(ValueError, match="cold_starts"):
        jw.NonlinearCriticalSpeed(cold_starts=(80.0, -1.0))

    flanged = jw.systems.Vehicle(jw.WheelsetParams(), flange=jw.systems.Flange())
    cs = jw.critical_speed(flanged, start_speed=80.0, hopf=False)
    assert cs.result == SUCCESS
    assert abs(float(cs.speed) - 64.97862) < 1e-5
    assert abs(float(cs.amplitude) - 8.628e-3) < 1e-5
    assert np.min(np.abs(np.asarray(cs.map_multipliers) - 1)) < 1e-6
    other = jw.critical_speed(flanged, start_speed=75.0, hopf=False)
    assert abs(float(other.speed) - float(cs.speed)) < 1e-6
    # the CLI runs the same search (the same compiled kernel)
    argv = ["critical-speed", "--vehicle", "--flange", "--start-speed", "80"]
    assert main(argv + ["--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["system"] == "vehicle" and out["flange"] is True
    assert abs(out["critical_speed"] - float(cs.speed)) < 1e-9
    assert len(out["state"]) == 6 and out["hopf_speed"] is None
    with pytest.raises(SystemExit):
        main(["critical-speed", "--flange"])
    assert "--vehicle" in capsys.readouterr().err
    # independent: simulations from the fold's cycle 0.2 m/s above and below.
    # Measured peaks over 50-60 s: 9.15 mm above (hunting, in flange contact),
    # 0.84 mm below (decayed from the 8.6 mm start)
    ts = jnp.linspace(50.0, 60.0, 2001)
    peak = []
    for dv in (0.2, -0.2):
        moved = jw.systems.Vehicle(
            jw.WheelsetParams(speed=float(cs.speed) + dv), flange=jw.systems.Flange()
        )
        traj = jw.simulate(moved, cs.state, 60.0, ts=ts)
        peak.append(float(jnp.max(jnp.abs(traj.ys[:, 0]))))
    above, below = peak
    assert above > 0.0091, peak
    assert below < 0.002, peak


@pytest.mark.slow  # ~1.5 min: one floor search with a flange, three simulations
def test_floor_search_steps_across_a_grazing_crossing_sliding_point():
    # Notebook 08's 62 m/s optimum (rounded) with the flange: from 80 m/s the branch
    # folds at 62.1072 m/s (8.62 mm), turns back up to 62.1659 m/s (5.06 mm), and its
    # stick phases appear at 61.9958 m/s (3.08 mm); below, stable stick-slip cycles
    # shrink to 1 mm at 57.32 m/s. At the crossing-sliding point the cycle grazes the
    # stick bound and Newton does not settle within the located bracket (5e-11 m
    # wide): the location repeated the failing correction until its step limit and
    # the search ended continuation_failed after 2005 evaluations (measured before
    # the fix). Now it takes the bracket as the point and goes on, in 122.
    # Independent: the host continuation (`continue_cycles` from the 70 m/s cycle,
    # step 0.71 m/s) puts 1.0009 mm at 57.3367 m/s and 0.9545 mm at 56.6305 m/s; and
    # simulations below.
    fields = dict(static_friction=3128.0, kinetic_friction=1138.5)
    fields["spring_stiffness"] = 853400.0
    flange = jw.systems.Flange()
    car = jw.systems.Vehicle(jw.WheelsetParams(**fields), flange=flange)
    search = jw.FoldSearch(hunting_amplitude=1e-3)
    cs = jw.critical_speed(car, hopf=False, start_speed=80.0, search=search)
    assert cs.result == SUCCESS and bool(cs.at_hunting_amplitude)
    assert abs(float(cs.amplitude) - 1e-3) < 1e-12
    assert int(cs.evaluations) < 300, int(cs.evaluations)
    # the linear interpolation of the host branch to 1 mm gives 57.3223 m/s (its
    # curvature over the 0.71 m/s step: ~0.01 m/s)
    assert abs(float(cs.speed) - 57.3223) < 0.02, float(cs.speed)
    assert 61.9 < float(cs.crossing_sliding_speed) < 62.1
    assert abs(float(cs.crossing_sliding_state[0]) - 3.0824e-3) < 1e-6
    assert float(cs.stick_time) > 0.0  # a stick-slip cycle
    # multipliers of modulus 0.81 and 0.67: the cycle is stable, so simulations
    # from it settle (0.81^100 ~ 1e-9) on the cycles beside it. Measured final
    # section amplitudes 1.0228 mm at V* + 0.3 m/s and 0.9792 mm at V* - 0.3 (the
    # branch's slope 0.073 mm per m/s: below V* no cycle reaches 1 mm); at V* the
    # section repeats its point
    assert np.max(np.abs(np.asarray(cs.map_multipliers))) < 0.9
    final = []
    for dv in (0.3, -0.3, 0.0):
        moved = jw.systems.Vehicle(
            jw.WheelsetParams(speed=float(cs.speed) + dv, **fields), flange=flange
        )
        sec = jw.poincare(moved, cs.state, transient=0.0, n_points=100)
        final.append(np.asarray(sec.points[-3:, 0]))
    above, below, at = final
    assert np.all((above > 1.02e-3) & (above < 1.03e-3)), above
    assert np.all((below > 0.975e-3) & (below < 0.985e-3)), below
    np.testing.assert_allclose(at, 1e-3, rtol=0, atol=1e-9)


@pytest.mark.slow  # ~1.5 min: the searches' and the comfort's compiles, 2 s a point
def test_notebook_08_front_reproduces_from_the_current_code():
    # The gallery's front (notebooks/figures/08_pareto.json, `python
    # docs/make_figures.py 08`) recomputed at its 62 m/s point as the notebook
    # evaluates it: V*(1 mm) of the flanged vehicle, warm-started from the default
    # vehicle's fold at 75 m/s, and a_w at 50 m/s over 4 s of the ERRI low track
    # (seed 0) after 1 s, at every point. Each solve ended on its constraint
    # (restored), so V* is its target (to 3e-5 m/s above). Measured agreement with
    # the JSON: 1e-13 m/s and 5e-13 relative (the notebook evaluated inside tune's
    # kernels, other programs); bounds 1e-8 and 1e-10. Also stated in README: the
    # points rise with the target, and every optimum has F_s = F_k.
    import pathlib

    front = json.loads(
        (
            pathlib.Path(__file__).parents[1] / "notebooks/figures/08_pareto.json"
        ).read_text()
    )
    points = front["points"]
    assert [pt["target"] for pt in points] == [58.0, 62.0, 66.0, 70.0]
    values = [pt["value"] for pt in points]
    assert np.all(np.diff(values) > 0), values
    for pt in points:
        assert pt["constraint_value"] >= pt["target"] * (1 - 1e-6)
        fs, fk = pt["optimum"]["static_friction"], pt["optimum"]["kinetic_friction"]
        assert 0 <= fs - fk < 1e-3 * fk, pt["optimum"]
    np.testing.assert_allclose(values, [0.2210, 0.2729, 0.3385, 0.4776], atol=5e-5)
    flange = jw.systems.Flange()
    p = jw.WheelsetParams()
    cs = jw.critical_speed(
        jw.systems.Vehicle(p, flange=flange), start_speed=75.0, hopf=False
    )
    stability = jw.NonlinearCriticalSpeed(
        system=jw.systems.Vehicle(p, flange=flange),
        start=cs,
        search=jw.FoldSearch(hunting_amplitude=1e-3),
    )
    track = jw.track_irregularity(jw.ERRISpectrum(level="low"), 0)
    comfort = jw.ComfortMeasure(
        "weighted_rms",
        jw.systems.Vehicle(p, track=track, flange=flange),
        speed=50.0,
        duration=4.0,
        transient=1.0,
    )
    for pt in points:
        q = p.replace(**pt["optimum"])
        assert abs(float(stability(q)) - pt["constraint_value"]) < 1e-8
        assert abs(pt["constraint_value"] - pt["target"]) < 1e-4
        np.testing.assert_allclose(float(comfort(q)), pt["value"], rtol=1e-10)
