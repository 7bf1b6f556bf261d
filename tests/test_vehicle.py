"""The vehicle model (`jw.systems.Vehicle`) and its ride comfort: the reduction to
the seed's wheelset, the car body's acceleration against a difference of its
velocity, and the pathwise derivatives of the comfort indices against central
differences with the track held fixed."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy_reference as sr

import jaxwheel as jw


TRACK = jw.track_irregularity(jw.ERRISpectrum(level="low"), 0)


def test_vehicle_with_its_body_held_on_a_perfect_track_is_the_seed_wheelset():
    # body held, no yaw stiffness, no track: the seed's equations with two idle
    # states. The section points agree to the integration error (1e-9 at rtol
    # 1e-10 after 10 s: the two runs take different steps, the general system's
    # contact path against the wheelset's own)
    p = jw.WheelsetParams(speed=60.0)
    x0 = np.array([0.01, 0.0, 0.0, 0.0])
    tol = dict(rtol=1e-10, atol=1e-10)
    seed = jw.poincare(p, x0, transient=10.0, n_points=4, **tol)
    car = jw.systems.Vehicle(p, body_fixed=True, yaw_stiffness=0.0)
    sec = jw.poincare(car, np.r_[x0, 0.0, 0.0], transient=10.0, n_points=4, **tol)
    np.testing.assert_allclose(sec.points[:, :4], seed.points, rtol=0, atol=1e-8)
    np.testing.assert_allclose(sec.times, seed.times, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(sec.points[:, 4], 0.0)


def test_flange_force_is_the_dead_band_spring_smoothed():
    # against the closed forms of the Flange docstring: the dead band F_0, the
    # bound |F_T - F_0| <= k0 eps ln 2 reached at |u| = delta, the exponential
    # approach away from the kinks, the slopes; and the independent numpy version
    # the defaults (docs/model.md): 9.1 mm of play, 14.6 MN/m, smoothed over 0.1 mm
    k0, delta, eps = 1.46e7, 0.0091, 1e-4
    flange = jw.systems.Flange()
    assert (flange.clearance, flange.stiffness, flange.smoothing) == (delta, k0, eps)
    u = np.linspace(-0.02, 0.02, 4001)
    f = np.asarray(flange(u))
    dead_band = k0 * np.sign(u) * np.maximum(np.abs(u) - delta, 0.0)
    gap = np.abs(f - dead_band)
    assert gap.max() <= k0 * eps * np.log(2) * (1 + 1e-12)
    np.testing.assert_allclose(
        flange(jnp.array([delta, -delta])),
        k0 * eps * np.log(2) * np.array([1, -1]),
        rtol=1e-12,
    )
    d = np.abs(np.abs(u) - delta)
    far = d > 5 * eps
    roundoff = 1e-9  # N: k0 |u| ~ 1.5e5 N carries 3e-11 N of rounding
    assert np.all(gap[far] <= k0 * eps * np.exp(-d[far] / eps) + roundoff)
    np.testing.assert_array_equal(flange(-u), -f)  # odd
    ref = sr.default_params(flange_k0=k0)
    np.testing.assert_allclose(
        f, [sr.flange_force(x, ref) for x in u], rtol=1e-12, atol=1e-9
    )
    slope = jax.vmap(jax.grad(flange))(jnp.array([0.0, delta, 0.015]))
    np.testing.assert_allclose(slope, [0.0, k0 / 2, k0], rtol=1e-12, atol=1e-20)
    with pytest.raises(ValueError, match="clearance"):
        jw.systems.Flange(clearance=-0.001)


def test_vehicle_with_a_flange_against_the_scipy_reference():
    # body held, no yaw stiffness, perfect track: the seed's wheelset with the
    # flange, against scipy's hybrid integrator of the same equations (DOP853 at
    # 1e-12). At 70 m/s the seed's motion reaches y = 22 mm; the flange holds the
    # cycle at 12.04 mm. Measured agreement 2.4e-10 (points) and 5e-10 s (times)
    # at rtol = atol = 1e-10 after 5 s: bound 1e-8
    p = jw.WheelsetParams(speed=70.0)
    car = jw.systems.Vehicle(
        p, body_fixed=True, yaw_stiffness=0.0, flange=jw.systems.Flange()
    )
    x0 = np.array([0.01, 0.0, 0.0, 0.0])
    tol = dict(rtol=1e-10, atol=1e-10)
    sec = jw.poincare(car, np.r_[x0, 0.0, 0.0], transient=5.0, n_points=4, **tol)
    points, times, _ = sr.section_points(
        70.0, x0, 5.0, 4, p=sr.default_params(V=70.0, flange_k0=1.46e7)
    )
    np.testing.assert_allclose(sec.points[:, :4], points, rtol=0, atol=1e-8)
    np.testing.assert_allclose(sec.times, times, rtol=0, atol=1e-8)
    assert np.all(sec.points[:, 0] > 0.0091 + 2e-3)  # in flange contact


def test_body_acceleration_matches_a_difference_of_the_body_velocity():
    # the field of the recorded mode against (v(t + h) - v(t - h)) / 2h from the
    # dense output, away from events (h = 1e-5 s: truncation ~ h^2 |jerk| ~ 1e-6)
    car = jw.systems.Vehicle(jw.WheelsetParams(speed=40.0), track=TRACK)
    h = 1e-5
    centre = jnp.linspace(0.5, 1.5, 41)
    ts = jnp.sort(jnp.concatenate([centre - h, centre, centre + h]))
    traj = jw.simulate(car, jnp.zeros(6), 1.6, ts=ts, rtol=1e-11, atol=1e-12)
    acc = np.asarray(car.body_acceleration(traj))[1::3]
    v = np.asarray(traj.ys[:, 5])
    cd = (v[2::3] - v[0::3]) / (2 * h)
    events = np.asarray(traj.event_times[: int(traj.num_events)])
    clear = np.all(np.abs(np.asarray(centre)[:, None] - events[None, :]) > 2 * h, 1)
    assert clear.sum() >= 35
    scale = np.max(np.abs(acc))
    assert scale > 0.1  # the track moves the body
    np.testing.assert_allclose(acc[clear], cd[clear], rtol=0, atol=1e-5 * scale)


def _ride(values):
    fs, fk, ks = values
    p = jw.WheelsetParams(
        speed=40.0, static_friction=fs, kinetic_friction=fk, spring_stiffness=ks
    )
    car = jw.systems.Vehicle(p, track=TRACK)
    ride = jw.vehicle_comfort(car, duration=2.0, transient=0.5)
    c = ride.comfort
    return jnp.stack([c.weighted_rms, c.sperling, ride.stick_fraction])


def test_comfort_gradients_match_central_differences():
    # pathwise derivative through the event-driven flow, the track's realisation
    # fixed. Central differences with steps of 1e-3 of each parameter: their
    # truncation error is ~1e-6 relative, integration noise at rtol 1e-8 below
    # (measured for F_s: 2e-7 relative); 1e-4 relative leaves room for both
    x = jnp.array([1200.0, 1000.0, 1.0e6])
    jac = np.asarray(jax.jacfwd(_ride)(x))
    for j, step in enumerate(1e-3 * np.asarray(x)):
        e = np.zeros(3)
        e[j] = step
        cd = (np.asarray(_ride(x + e)) - np.asarray(_ride(x - e))) / (2 * step)
        np.testing.assert_allclose(jac[:, j], cd, rtol=1e-4, atol=1e-12)
    assert np.all(np.isfinite(jac))


def test_comfort_averaged_over_realisations_is_a_vmapped_batch():
    # common random numbers: realisations by key, vmapped; each lane equals its
    # own run (the batching rule runs the lanes of one loop)
    def sperling(key):
        track = jw.track_irregularity(jw.ERRISpectrum(level="low"), key)
        car = jw.systems.Vehicle(jw.WheelsetParams(speed=40.0), track=track)
        return jw.vehicle_comfort(car, duration=1.0, transient=0.5).comfort.sperling

    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    batch = np.asarray(jax.vmap(sperling)(keys))
    one = np.asarray([sperling(k) for k in keys])
    np.testing.assert_allclose(batch, one, rtol=1e-9)
    assert np.ptp(batch) > 0  # the realisations differ


def test_vehicle_comfort_names_bad_input():
    car = jw.systems.Vehicle(jw.WheelsetParams(speed=40.0), track=TRACK)
    with pytest.raises(ValueError, match="duration"):
        jw.vehicle_comfort(car, duration=0.0)
    with pytest.raises(ValueError, match="body_mass"):
        jw.systems.Vehicle(jw.WheelsetParams(), body_mass=-1.0)
    with pytest.raises(TypeError, match="vehicle"):
        jw.vehicle_comfort(jw.systems.BeltOscillator(1.0, 1.0, 1.0, 1.0, 0.5))


def test_comfort_measure_is_vehicle_comfort_with_the_parameters_put_in():
    # the objective tune uses: vehicle_comfort on the vehicle with the evaluated
    # WheelsetParams in place of its own (and the service speed), the same numbers
    car = jw.systems.Vehicle(jw.WheelsetParams(), track=TRACK)
    objective = jw.ComfortMeasure(
        "sperling", car, speed=40.0, duration=1.0, transient=0.5
    )
    p = jw.WheelsetParams(static_friction=1500.0)
    value, ok = objective.evaluate(p)
    direct = jw.vehicle_comfort(
        jw.systems.Vehicle(p.replace(speed=40.0), track=TRACK),
        duration=1.0,
        transient=0.5,
    )
    assert float(value) == float(direct.comfort.sperling) and bool(ok)
    assert objective.name == "sperling" and objective.unit == "1"
    # a run that fails (too few events recorded) is reported, not raised
    short = jw.ComfortMeasure(
        "rms", car, speed=40.0, duration=1.0, transient=0.5, max_events=2
    )
    failed_value, failed_ok = short.evaluate(p)
    assert not bool(failed_ok) and np.isnan(float(failed_value))
    with pytest.raises(ValueError, match="quantity"):
        jw.ComfortMeasure("wz", car)
    with pytest.raises(TypeError, match="vehicle"):
        jw.ComfortMeasure("rms", jw.WheelsetParams())
