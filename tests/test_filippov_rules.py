"""The Filippov rules at every event, derivatives where the state is at rest, and
the input checks of the solvers (issue 20, items 1, 2 and 6).

References: the rules of docs/model.md (a stick phase holds only while |R| < F_s),
the run at rtol = atol = 1e-10, central differences, and the result codes' meaning.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, HealthCheck, settings, strategies as st

import jaxwheel as jw
from jaxwheel._engine.integrate import _Options, run_lanes
from jaxwheel._engine.solver import EventDrivenSolver
from jaxwheel._engine.system import filippov_rule


F_S = 1200.0  # the default static friction, the stick bound [N]


def _modes_at(traj, params):
    """The mode in force at each save time of a single run, from its event record."""
    n = int(traj.num_events)
    times = np.asarray(traj.event_times[:n])
    modes = np.asarray(traj.event_modes[:n])
    mode0 = int(jw.initial_mode(params, traj.ys[0]))
    index = np.searchsorted(times, np.asarray(traj.ts), side="right")
    return np.concatenate([[mode0], modes])[index]


def _stick_forces(traj, params):
    """|R| at every save time spent in stick and at every stick entry, per lane."""
    saved, entries = [], []
    batch = traj.t_final.shape
    for i in range(batch[0]):
        run = jax.tree_util.tree_map(lambda a: a[i], traj)
        p = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, batch)[i], params)
        stuck = _modes_at(run, p) == 0
        r = np.abs(np.asarray(jw.lateral_force(run.ys.at[:, 1].set(0.0), p)))
        saved.append(r[stuck])
        n = int(run.num_events)
        kinds = np.asarray(run.event_kinds[:n])
        r_event = np.abs(np.asarray(jw.lateral_force(run.event_states[:n], p)))
        entries.append(r_event[kinds == jw.SigmaKind.STICK])
    return saved, entries


def test_filippov_rule_at_an_arrival():
    # arrival from side s: stick if |R| < F_s, else cross (sR > 0) or return (sR < 0)
    cases = [  # (mode before, R, mode after, kind)
        (1, 1300.0, -1, jw.SigmaKind.CROSSING_DOWN),
        (1, -1300.0, 1, jw.SigmaKind.RETURNING),
        (1, -1199.0, 0, jw.SigmaKind.STICK),
        (1, 1199.0, 0, jw.SigmaKind.STICK),
        (-1, -1300.0, 1, jw.SigmaKind.CROSSING_UP),
        (-1, 1300.0, -1, jw.SigmaKind.RETURNING),
        (-1, 1200.0, -1, jw.SigmaKind.RETURNING),  # |R| = F_s: never stick
        (0, -1200.0, 1, jw.SigmaKind.LEAVING_UP),
        (0, 1200.0, -1, jw.SigmaKind.LEAVING_DOWN),
    ]
    for mode, r, new, kind in cases:
        got_new, got_kind = filippov_rule(jnp.asarray(mode), jnp.asarray(r), F_S)
        assert (int(got_new), int(got_kind)) == (new, kind), (mode, r)


def test_no_stick_phase_holds_more_than_the_bound():
    # Issue 20.1: with the old rule 25 of 87 speeds in 1-44 m/s ended trapped in a
    # stick phase entered with |R| > F_s (here at 2, 5, 8 m/s after 34, 40, 42 s).
    # Every stick phase must hold |R| < F_s, and the default tolerance must agree
    # with 1e-10 on which runs end stuck.
    speeds = jnp.arange(2.0, 44.1, 3.0)
    params = jw.WheelsetParams(speed=speeds)
    t1 = 45.0
    ts = jnp.linspace(0.0, t1, 1801)
    stuck = {}
    for tol in (1e-7, 1e-10):
        traj = jw.simulate(
            params,
            [0.01, 0, 0, 0],
            t1,
            ts=ts,
            rtol=tol,
            atol=tol,
            max_events=4096,
            max_steps=2_000_000,
        )
        saved, entries = _stick_forces(traj, params)
        for v, r_saved, r_entry in zip(np.asarray(speeds), saved, entries):
            # the exit is located to ~1e-10 of F_s; saves fall strictly inside
            assert np.all(r_saved <= F_S * (1 + 1e-9)), (tol, v, r_saved.max())
            assert np.all(r_entry < F_S), (tol, v, r_entry.max())
        stuck[tol] = np.asarray(traj.mode_final) == 0
        # stuck runs sit in the stuck set: y frozen at rest, |R| < F_s
        r_final = np.asarray(jw.lateral_force(traj.x_final, params))
        assert np.all(np.abs(r_final[stuck[tol]]) < F_S)
    np.testing.assert_array_equal(stuck[1e-7], stuck[1e-10])
    assert stuck[1e-7].sum() >= 10  # most end stuck (the rest mid-slip at t1)


def test_stick_given_with_force_above_the_bound_is_left_at_once():
    # a lane started in stick (mode0 = 0) where |R| >= F_s leaves at once, into
    # sign(-R), instead of holding a stick phase whose exit never comes
    p = jw.WheelsetParams(speed=20.0)
    system = jw.WheelsetSystem(jax.tree_util.tree_map(jnp.atleast_1d, p))
    x0 = jnp.array([[0.01, 0.0, 0.0, 0.0]])  # R = 2 K_s y = 2e4 N > F_s
    opts = _Options(
        rtol=1e-8, atol=1e-8, max_steps=100_000, max_events=64, num_saves=0,
        record_events=True, num_sections=0,
    )  # fmt: skip
    one = lambda v, dtype=float: jnp.full((1,), v, dtype)  # noqa: E731
    lanes = run_lanes(
        system, x0, one(0.0), one(1.0), one(0, jnp.int32), one(0.0), one(jnp.inf),
        one(0, jnp.int32), jnp.zeros((0,)), None, EventDrivenSolver(), opts, True,
    )  # fmt: skip
    free = jw.simulate(p, x0[0], 1.0, rtol=1e-8, atol=1e-8)
    # the same run as one started by the rules (mode -1 here)
    np.testing.assert_allclose(lanes.x[0], free.x_final, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    "speed, x0, t1",
    [
        (50.0, [0.0, 0.0, 0.0, 0.0], 1.0),  # at rest (stuck at the origin)
        (40.0, [0.0, 0.0, 0.0, 0.0], 2.0),
        (40.0, [5e-4, 0.0, 1e-5, 0.0], 2.0),  # in stick, yaw creeping
        (44.378799, [0.0, 0.0, 0.0, 0.0], 1.0),  # at the B(V) Hopf speed
    ],
)
def test_jacobian_where_the_state_is_at_rest(speed, x0, t1):
    # Issue 20.2: at an exact equilibrium the error estimate is 0, the steps grew
    # by factormax and the tangents (a -361 /s mode) were integrated outside the
    # stability region: entries of 1e17-1e35. Central differences at 1e-12 have
    # noise ~1e-12/h ~ 1e-5 of the entries; the perturbations keep the mode.
    p = jw.WheelsetParams(speed=speed)
    x0 = jnp.asarray(x0)

    def flow(x):
        return jw.simulate(p, x, t1, rtol=1e-12, atol=1e-12).x_final

    jac = np.asarray(jax.jacfwd(flow)(x0))
    steps = np.array([1e-7, 1e-7, 1e-9, 1e-8])  # y [m], ydot, psi [rad], psidot
    fd = np.stack(
        [
            (np.asarray(flow(x0.at[j].add(h))) - np.asarray(flow(x0.at[j].add(-h))))
            / (2 * h)
            for j, h in enumerate(steps)
        ],
        axis=1,
    )
    assert np.all(np.isfinite(jac))
    scale = np.abs(fd).max(axis=0)
    np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-4 * scale.max())
    np.testing.assert_allclose(jac[:, 0], fd[:, 0], rtol=0, atol=1e-4 * scale[0])


def test_fast_rate_bounds_the_step():
    # the wheelset's fast rate is the spectral radius at zero creepage: at 50 m/s
    # the eigenvalues are -460.6, -375.8, 0.57 +- 32.9i (numpy's eig, 1e-2 for the
    # Gelfand estimate's 2^-10 power of the units' mixing)
    p = jw.WheelsetParams(speed=50.0)
    system = jw.WheelsetSystem(p)
    x = tuple(jnp.asarray(c) for c in (0.01, 0.0, 0.0, 0.0))
    jac = jax.jacfwd(lambda v: jw.mode_field(v, 1.0, p))(jnp.zeros(4))
    exact = np.abs(np.linalg.eigvals(np.asarray(jac))).max()
    np.testing.assert_allclose(float(system.fast_rate(x)), exact, rtol=1e-2)


# --- input checks (issue 20.6) ---


def test_return_map_refuses_a_state():
    p = jw.WheelsetParams(speed=50.0)
    with pytest.raises(ValueError, match="z must have a last axis of size 3"):
        jw.return_map(p, jnp.array([0.02, 0.0, 0.003, -0.46]))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(ts=jnp.array([0.0, 1.0, jnp.nan])), "ts must be finite"),
        (dict(ts=jnp.array([0.0, 2.0, 1.0])), "ts must be strictly increasing"),
        (dict(rtol=0.01), "rtol must be in"),
        (dict(atol=0.5), "atol must be in"),
        (dict(rtol=1e-20), "rtol must be in"),
        (dict(t1="5"), "t1 must be a real number"),
        (dict(t1=float("nan")), "t1 must be finite"),
        (dict(t1=-1.0), "t1 must be > 0"),
        (dict(x0=["a", 0, 0, 0]), "x0 must be an array of real numbers"),
        (dict(max_steps=0), "max_steps must be a positive integer"),
        (dict(max_events=2.5), "max_events must be a positive integer"),
    ],
)
def test_simulate_refuses_bad_input(kwargs, match):
    args = dict(params=jw.WheelsetParams(), x0=[0.01, 0, 0, 0], t1=1.0) | kwargs
    with pytest.raises(ValueError, match=match):
        jw.simulate(**args)


def test_empty_save_times_mean_no_saves():
    traj = jw.simulate(jw.WheelsetParams(), [0.01, 0, 0, 0], 0.5, ts=jnp.array([]))
    assert traj.ys.shape == (0, 4) and bool(traj.result == jw.RESULTS.successful)


def test_poincare_names_the_bad_transient():
    p = jw.WheelsetParams(speed=50.0)
    with pytest.raises(ValueError, match="transient must be finite"):
        jw.poincare(p, [0.01, 0, 0, 0], transient=float("nan"))
    with pytest.raises(ValueError, match="transient must be >= 0"):
        jw.poincare(p, [0.01, 0, 0, 0], transient=-1.0)


def test_a_nonfinite_lane_is_reported_per_lane():
    p = jw.WheelsetParams(speed=50.0)
    x0 = jnp.array([[0.01, 0, 0, 0], [jnp.nan, 0, 0, 0], [0.02, 0, 0, 0]])
    with pytest.raises(ValueError, match=r"1 of its \(3,\) states are not, at index"):
        jw.simulate(p, x0, 1.0)
    traj = jw.simulate(p, x0, 1.0, throw=False)
    codes = np.asarray(traj.result._value)
    assert codes.tolist() == [0, jw.RESULTS.nonfinite_state._value, 0]
    alone = jw.simulate(p, x0[2], 1.0)
    # lanes agree with single runs to the tolerance (vectorised math differs in
    # the last bit, which can flip a step's acceptance)
    np.testing.assert_allclose(traj.x_final[2], alone.x_final, rtol=1e-5, atol=1e-8)
    assert np.all(np.isfinite(np.asarray(traj.x_final)))


# --- property: the rules hold and the result codes tell the truth ---

_STATE = st.tuples(
    st.floats(-0.02, 0.02),  # y [m]: within the flange clearance
    st.floats(-0.3, 0.3),  # ydot [m/s]
    st.floats(-5e-3, 5e-3),  # psi [rad]
    st.floats(-0.5, 0.5),  # psidot [rad/s]
)


@settings(
    max_examples=6,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    speeds=st.lists(st.floats(1.0, 70.0), min_size=4, max_size=4),
    states=st.lists(_STATE, min_size=4, max_size=4),
    max_steps=st.sampled_from([300, 400_000]),
)
def test_rules_and_result_codes_on_random_runs(speeds, states, max_steps):
    params = jw.WheelsetParams(speed=jnp.asarray(speeds))
    x0 = jnp.asarray(states)
    t1 = 4.0
    traj = jw.simulate(
        params,
        x0,
        t1,
        ts=jnp.linspace(0.0, t1, 401),
        max_steps=max_steps,
        max_events=2048,
        throw=False,
    )
    codes = np.asarray(traj.result._value)
    saved, entries = _stick_forces(traj, params)
    for i, code in enumerate(codes):
        steps = int(traj.stats.num_steps[i])
        reached = float(traj.t_final[i]) == t1
        if code == jw.RESULTS.successful._value:
            assert reached and steps <= max_steps
            assert np.all(np.isfinite(np.asarray(traj.ys[i])))
            assert np.all(saved[i] <= F_S * (1 + 1e-9))
        elif code == jw.RESULTS.max_steps_reached._value:
            assert steps == max_steps and not reached
        elif code == jw.RESULTS.max_events_reached._value:
            assert int(traj.num_events[i]) == 2048 and not reached
        else:
            pytest.fail(f"unexpected result {code} at V = {speeds[i]}")
        assert np.all(entries[i] < F_S)
