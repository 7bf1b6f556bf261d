"""General dry-friction systems (`jw.AbstractDryFrictionSystem`, `jw.systems`):
closed forms of textbook oscillators, a two-contact system whose stick forces are
coupled against an independent scipy hybrid integration, and the analyses (return
map, its Jacobian, vmap) on a system that is not the wheelset."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxwheel as jw
from jaxwheel._misc import compile as jw_compile


TOL = dict(rtol=1e-12, atol=1e-12)


def _belt_closed_form(m, k, vb, fs, fk):
    omega, delta = np.sqrt(k / m), (fs - fk) / k
    return 2 * delta / vb, (np.pi + 2 * np.arctan2(vb / omega, delta)) / omega


def test_belt_oscillator_stick_slip_durations_match_the_closed_form():
    # From the stick phase the cycle alternates stick (x from (2F_k - F_s)/k to
    # F_s/k at belt speed) and slip (a half-turn and more of the oscillator centred
    # at F_k/k); 1e-8 on durations of order 1 s is what rtol = 1e-12 allows after
    # ten events with margin.
    m, k, vb, fs, fk = 1.5, 4.0, 0.3, 2.0, 1.2
    belt = jw.systems.BeltOscillator(m, k, vb, fs, fk)
    traj = jw.simulate(belt, [0.0, vb], 30.0, **TOL)
    n = int(traj.num_events)
    times = np.asarray(traj.event_times[:n])
    kinds = np.asarray(traj.event_kinds[:n])
    t_stick, t_slip = _belt_closed_form(m, k, vb, fs, fk)
    # starts stuck at x = 0, slips when k x = F_s
    assert times[0] == pytest.approx(fs / k / vb, rel=1e-10)
    assert kinds[0] == jw.SigmaKind.LEAVING_DOWN
    assert np.all(kinds[1::2] == jw.SigmaKind.STICK)
    assert np.all(kinds[2::2] == jw.SigmaKind.LEAVING_DOWN)
    durations = np.diff(times)
    assert n >= 8
    np.testing.assert_allclose(durations[0::2], t_slip, rtol=0, atol=1e-8)
    np.testing.assert_allclose(durations[1::2], t_stick, rtol=0, atol=1e-8)
    # stick entry at x = (2 F_k - F_s)/k with the mass exactly at belt speed
    entries = np.asarray(traj.event_states[1:n:2])
    np.testing.assert_allclose(entries[:, 0], (2 * fk - fs) / k, atol=1e-8)
    np.testing.assert_array_equal(entries[:, 1], vb)
    np.testing.assert_array_equal(belt.contact_modes(traj.event_modes[1:n:2]), 0)


def test_coulomb_oscillator_turning_points_match_the_closed_form():
    # half-periods pi sqrt(m/k), amplitude down by 2 F_k / k each, rest at the
    # first turning point with k|q| < F_s
    m, k, fs, fk = 2.0, 8.0, 0.9, 0.5
    osc = jw.systems.CoulombOscillator(m, k, fs, fk)
    traj = jw.simulate(osc, [1.0, 0.0], 20.0, **TOL)
    n = int(traj.num_events)
    amplitudes = [1.0]
    while k * abs(amplitudes[-1]) >= fs:
        a = amplitudes[-1]
        amplitudes.append(-np.sign(a) * (abs(a) - 2 * fk / k))
    assert n == len(amplitudes) - 1
    half = np.pi * np.sqrt(m / k)
    np.testing.assert_allclose(
        traj.event_times[:n], half * np.arange(1, n + 1), atol=1e-9
    )
    np.testing.assert_allclose(traj.event_states[:n, 0], amplitudes[1:], atol=1e-9)
    assert int(traj.event_kinds[n - 1]) == jw.SigmaKind.STICK
    assert int(traj.mode_final) == 0
    np.testing.assert_allclose(traj.x_final, [amplitudes[-1], 0.0], atol=1e-9)


def test_two_uncoupled_oscillators_in_one_system_follow_their_closed_forms():
    # two contacts, no coupling spring: each mass is its own Coulomb oscillator,
    # with half-periods pi and pi/2, so events of both contacts coincide at
    # multiples of pi (ties the engine must handle)
    chain = jw.systems.FrictionChain(
        [1.0, 2.0], [1.0, 8.0], [0.0], [0.25, 0.3], [0.1, 0.25]
    )
    traj = jw.simulate(chain, [1.0, 0.0, 0.5, 0.0], 30.0, **TOL)
    n = int(traj.num_events)
    modes = np.asarray(chain.contact_modes(traj.event_modes[:n]))
    before = np.vstack([[-1, -1], modes[:-1]])
    times = np.asarray(traj.event_times[:n])
    states = np.asarray(traj.event_states[:n])
    for i, (m, k, fs, fk, q0) in enumerate(
        [(1.0, 1.0, 0.25, 0.1, 1.0), (2.0, 8.0, 0.3, 0.25, 0.5)]
    ):
        switched = modes[:, i] != before[:, i]
        amplitudes = [q0]
        while k * abs(amplitudes[-1]) >= fs:
            a = amplitudes[-1]
            amplitudes.append(-np.sign(a) * (abs(a) - 2 * fk / k))
        count = len(amplitudes) - 1
        assert switched.sum() == count
        half = np.pi * np.sqrt(m / k)
        np.testing.assert_allclose(
            times[switched], half * np.arange(1, count + 1), atol=1e-9
        )
        np.testing.assert_allclose(states[switched, 2 * i], amplitudes[1:], atol=1e-9)
    np.testing.assert_array_equal(chain.contact_modes(traj.mode_final), [0, 0])


class _BeltPair(jw.AbstractDryFrictionSystem):
    """Mass 1 on a belt (contact 0: v1 - v_b), mass 2 on a spring to mass 1 and
    rubbing on it (contact 1: v2 - v1): the stick forces of the two contacts are
    coupled (c . B is not diagonal)."""

    m1: float
    m2: float
    k1: float
    k2: float
    vb: float
    static_friction: jax.Array = eqx.field(converter=jnp.asarray)
    kinetic_friction: jax.Array = eqx.field(converter=jnp.asarray)
    state_size = 4

    def dynamics(self, t, x, friction):
        q1, v1, q2, v2 = x
        la, lb = friction
        a1 = (-self.k1 * q1 + self.k2 * (q2 - q1) + la - lb) / self.m1
        a2 = (-self.k2 * (q2 - q1) + lb) / self.m2
        return v1, a1, v2, a2

    def sliding_velocity(self, t, x):
        return x[1] - self.vb, x[3] - x[1]


def _scipy_belt_pair(p, x0, t1):
    """An independent hybrid integration: each mode's equations and stick forces
    written out by hand, solve_ivp with terminal events, the same Filippov rules."""
    m1, m2, k1, k2, vb = p["m1"], p["m2"], p["k1"], p["k2"], p["vb"]
    fs, fk = np.asarray(p["fs"]), np.asarray(p["fk"])

    def forces(x, s):
        q1, v1, q2, v2 = x
        s1 = k2 * (q2 - q1) - k1 * q1  # spring force on mass 1
        s2 = -k2 * (q2 - q1)  # on mass 2
        la, lb = -s[0] * fk[0], -s[1] * fk[1]
        if s[0] == 0 and s[1] == 0:  # both at belt speed, no acceleration
            lb = -s2
            la = -s1 + lb
        elif s[0] == 0:  # mass 1 at belt speed: a1 = 0
            la = -s1 + lb
        elif s[1] == 0:  # masses together: a1 = a2 = a
            a = (s1 + s2 + la) / (m1 + m2)
            lb = m2 * a - s2
        return la, lb

    def rhs(t, x, s):
        la, lb = forces(x, s)
        q1, v1, q2, v2 = x
        a1 = (-k1 * q1 + k2 * (q2 - q1) + la - lb) / m1
        a2 = (-k2 * (q2 - q1) + lb) / m2
        return [v1, a1, v2, a2]

    def velocities(x):
        return np.array([x[1] - vb, x[3] - x[1]])

    def rule(x, s, i):
        held = list(s)
        held[i] = 0
        r = forces(x, held)[i]
        if s[i] == 0:
            return 1 if r < 0 else -1
        return 0 if abs(r) < fs[i] else (1 if r < 0 else -1)

    v = velocities(x0)
    s = [int(np.sign(v[0])), int(np.sign(v[1]))]
    t, x, events = 0.0, np.array(x0, float), []
    while t < t1 and len(events) < 30:

        def make(i):
            def g(tt, xx, *_):
                if s[i] == 0:
                    return fs[i] - abs(forces(xx, s)[i])
                return s[i] * velocities(xx)[i]

            g.terminal, g.direction = True, -1
            return g

        sol = solve_ivp(
            rhs,
            (t, t1),
            x,
            args=(s,),
            events=[make(0), make(1)],
            rtol=1e-12,
            atol=1e-13,
            method="DOP853",
        )
        if sol.status != 1:
            break
        i = 0 if len(sol.t_events[0]) else 1
        t, x = sol.t_events[i][0], sol.y_events[i][0].copy()
        if i == 0:
            x[1] = vb
        elif s[1] != 0:
            x[1] = x[3] = 0.5 * (x[1] + x[3])  # onto v2 = v1
        s[i] = rule(x, s, i)
        for j in range(2):  # release stuck contacts pushed past their bound
            if s[j] == 0 and abs(forces(x, s)[j]) >= fs[j]:
                s[j] = 1 if forces(x, s)[j] < 0 else -1
        events.append((t, i, tuple(s)))
    return events


def test_coupled_contacts_match_an_independent_scipy_hybrid_integration():
    # both contacts stick and slip, alone and together; 1e-7 on the event times
    # (solve_ivp DOP853 at rtol 1e-12 and the engine at 1e-12 over ~20 events)
    # (parameters chosen so that five of the nine modes are visited, (0, 0) among
    # them, in 16 events)
    p = dict(m1=1.0, m2=0.5, k1=2.0, k2=0.5, vb=0.5, fs=[2.0, 0.4], fk=[1.0, 0.3])
    system = _BeltPair(p["m1"], p["m2"], p["k1"], p["k2"], p["vb"], p["fs"], p["fk"])
    x0 = [0.0, 0.5, 0.1, 0.5]
    reference = _scipy_belt_pair(p, x0, 20.0)
    traj = jw.simulate(system, x0, 20.0, **TOL)
    n = int(traj.num_events)
    modes = np.asarray(system.contact_modes(traj.event_modes[:n]))
    assert n == len(reference)
    assert n >= 12
    assert len({e[2] for e in reference}) >= 5
    both_stuck = [e for e in reference if e[2] == (0, 0)]
    assert both_stuck, "the case must visit the mode with both contacts stuck"
    np.testing.assert_allclose(
        traj.event_times[:n], [e[0] for e in reference], atol=1e-7
    )
    np.testing.assert_array_equal(modes, [e[2] for e in reference])


def test_return_map_and_its_jacobian_on_the_belt_oscillator():
    # the stick-entry section of the belt oscillator is a single point (every
    # slip ends at x = (2F_k - F_s)/k): the map is constant, its derivative 0
    # on the stick branch; from a point that starts slipping the map and its
    # Jacobian agree with a central difference
    m, k, vb, fs, fk = 1.0, 4.0, 0.5, 2.0, 1.0
    belt = jw.systems.BeltOscillator(m, k, vb, fs, fk)
    z = jnp.array([0.2])
    z1, period = jw.return_map(belt, z)
    t_stick, t_slip = _belt_closed_form(m, k, vb, fs, fk)
    assert float(z1[0]) == pytest.approx((2 * fk - fs) / k, abs=1e-9)
    assert float(period) == pytest.approx((fs / k - 0.2) / vb + t_slip, abs=1e-9)
    jac = jax.jacfwd(lambda z: jw.return_map(belt, z)[0])(z)
    assert abs(float(jac[0, 0])) < 1e-9
    dperiod = jax.jacfwd(lambda z: jw.return_map(belt, z)[1])(z)
    assert float(dperiod[0]) == pytest.approx(-1 / vb, rel=1e-8)


def test_vmap_and_gradients_of_a_general_system_against_differences():
    # d(first slip time)/d(belt speed) by forward mode through the event, against
    # the closed form F_s/(k v_b) -> -F_s/(k v_b^2), and vmap over belt speeds
    def first_slip(vb):
        belt = jw.systems.BeltOscillator(1.0, 4.0, vb, 2.0, 1.0)
        traj = jw.simulate(belt, jnp.stack([0.0, vb]), 3.0, **TOL)
        return traj.event_times[0]

    vbs = jnp.array([0.3, 0.5, 0.7])
    np.testing.assert_allclose(jax.vmap(first_slip)(vbs), 2.0 / (4.0 * vbs), rtol=1e-10)
    np.testing.assert_allclose(
        jax.vmap(jax.jacfwd(first_slip))(vbs), -2.0 / (4.0 * vbs**2), rtol=1e-8
    )


def _belt_in_first_slip(m, k, vb, fs, fk, t1):
    # stuck at x = 0 until k x = F_s (t_r = F_s/(k v_b)), then the oscillator
    # centred at F_k/k from x = F_s/k at belt speed
    omega, delta = jnp.sqrt(k / m), (fs - fk) / k
    tau = t1 - fs / (k * vb)
    x = fk / k + delta * jnp.cos(omega * tau) + vb / omega * jnp.sin(omega * tau)
    v = -delta * omega * jnp.sin(omega * tau) + vb * jnp.cos(omega * tau)
    return x, v


def test_reverse_mode_through_a_stick_slip_event_against_the_closed_form(monkeypatch):
    # jax.jacrev of the state in the first slip phase in all five
    # parameters and the end time, eager and under jit: the release time
    # F_s/(k v_b) moves with them, so the event's sensitivity is part of the
    # answer. The reference is the closed form's derivative; 1e-8 relative is what
    # rtol = 1e-12 allows through one event.
    def simulated(q, t1):
        belt = jw.systems.BeltOscillator(*q)
        return jw.simulate(belt, jnp.stack([0.0, q[2]]), t1, **TOL).x_final

    def closed(q, t1):
        return jnp.stack(_belt_in_first_slip(*q, t1))

    q, t1 = (1.0, 4.0, 0.5, 2.0, 1.0), 2.5  # release at 1 s, slips until 3.36 s
    np.testing.assert_allclose(simulated(q, t1), closed(q, t1), rtol=1e-10)
    expected = jax.jacfwd(closed, argnums=(0, 1))(q, t1)
    for jacrev in (jax.jacrev, lambda f, **kw: jax.jit(jax.jacrev(f, **kw))):
        got = jacrev(simulated, argnums=(0, 1))(q, t1)
        for g, e in zip(jax.tree.leaves(got), jax.tree.leaves(expected)):
            np.testing.assert_allclose(g, e, rtol=1e-8, atol=1e-10)
    # the loop's own kernel takes its columns however many components there are
    # (JAX's own linearization, the analyses' fallback beyond them, would fail)
    monkeypatch.setattr(jw_compile, "_MAX_COLUMNS", 0)
    again = jax.jacrev(simulated, argnums=(0, 1))(q, t1)
    for g, e in zip(jax.tree.leaves(again), jax.tree.leaves(expected)):
        np.testing.assert_allclose(g, e, rtol=1e-8, atol=1e-10)


def test_state_size_is_checked_and_bad_parameters_are_named():
    belt = jw.systems.BeltOscillator(1.0, 4.0, 0.5, 2.0, 1.0)
    with pytest.raises(ValueError, match="last axis of size 2"):
        jw.simulate(belt, [0.0, 0.5, 0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="mass"):
        jw.systems.BeltOscillator(-1.0, 4.0, 0.5, 2.0, 1.0)
    with pytest.raises(ValueError, match="kinetic_friction <= static_friction"):
        jw.systems.CoulombOscillator(1.0, 1.0, 0.1, 0.2)
    with pytest.raises(ValueError, match="coupling"):
        jw.systems.FrictionChain([1.0, 1.0], [1.0, 1.0], [], [0.1, 0.1], [0.1, 0.1])


def test_a_field_that_cannot_be_compiled_is_named_at_construction():
    # the kernels key their compiled code on a system's non-array values: one that
    # does not hash (a set) is named when the system is made, not by JAX's hash
    # error deep inside the first integration
    class Tagged(jw.systems.CoulombOscillator):
        tags: set = eqx.field(default_factory=lambda: {"a", "b"})

    with pytest.raises(TypeError, match=r"Tagged\.tags holds a set"):
        Tagged(1.0, 1.0, 0.3, 0.2)

    class Labelled(jw.systems.CoulombOscillator):
        tags: tuple = ("a", "b")  # hashable: accepted, and it integrates

    traj = jw.simulate(Labelled(1.0, 1.0, 0.3, 0.2), [1.0, 0.0], 5.0)
    plain = jw.simulate(
        jw.systems.CoulombOscillator(1.0, 1.0, 0.3, 0.2), [1.0, 0.0], 5.0
    )
    np.testing.assert_array_equal(traj.event_times, plain.event_times)
