"""Differentiable objectives, sensitivities and tuning (issue 7).

Independent references: docs/model.md's V = 50 cycle; the scipy DOP853 section sequence
of `tests/data` at V = 44.48 (a cycle that sticks); central finite differences of
the converged objectives (computed at 1e-10/1e-9 tolerances, so that a difference
over a relative step of ~1e-3 is accurate to ~1e-6 and the tolerance rel 1e-4 has
two orders of margin); the host-side periodic-orbit analysis for the stick time; a
symmetry of the linearised model (V_H depends on conicity and rolling radius only
through their ratio); a quadratic with a closed-form optimum for the optimiser.
"""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwheel as jw
from jaxwheel.cli import main


DATA = pathlib.Path(__file__).parent / "data"
P50 = jw.WheelsetParams(speed=50.0)
GUESS50 = jnp.array([0.0223797, 0.00264452, -0.461615])  # docs/model.md
STEPS = {"static_friction": 10.0, "spring_stiffness": 1e3, "conicity": 1e-4}
# The static friction moves the 50 m/s cycle by only ~1e-8 m per 10 N (elasticity
# 6e-5): its finite difference needs the flow at 1e-12 and Newton converged below
# that, or integration noise (~1e-12 m at 1e-10) is 1e-4 of the difference.
TIGHT = jw.Shooting(rtol=1e-12, atol=1e-12, newton_rtol=1e-13, newton_atol=1e-16)


def _central(fn, params, name, h):
    v = float(getattr(params, name))
    up = np.asarray(fn(params.replace(**{name: v + h})))
    down = np.asarray(fn(params.replace(**{name: v - h})))
    return (up - down) / (2 * h)


def _cycle_measures(p, guess=GUESS50):
    c = jw.hunting_cycle(p, guess=guess, shooting=TIGHT)
    return jnp.stack([c.amplitude, c.period, c.stick_time])


def test_hunting_cycle_matches_model_reference():
    # docs/model.md: section point 1e-6 abs, period 1e-5; from a simulated start
    c = jw.hunting_cycle(P50)
    assert bool(c.converged) and bool(c.differentiable)
    ref = np.array([0.0223797, 0.00264452, -0.461615])
    np.testing.assert_allclose(np.asarray(c.point), ref, atol=1e-6)
    assert abs(float(c.period) - 0.194144) < 1e-5
    assert float(c.amplitude) == pytest.approx(float(c.point[0]))
    # no stick at 50 m/s (docs/model.md: stick only near the fold), a stable cycle
    assert float(c.stick_time) == 0.0 and int(c.num_stick) == 0
    assert np.all(np.abs(np.asarray(c.map_multipliers)) < 1)


def test_new_transient_and_tolerances_reuse_the_compiled_cycle():
    # Issue 16 item 5: the transient, the tolerances and Newton's options are traced
    # values, so equinox's cache of the kernel does not grow; the values are used:
    # the cycle found at 1e-8 differs from the default one (1e-10) by about the
    # integration error, not by 0 and not by more than 1e-6 relative.
    from jaxwheel._periodic.hunting_cycle import _hunting_cycle

    default = jw.hunting_cycle(P50)
    size = _hunting_cycle._cached._cache_size()
    later = jw.hunting_cycle(P50, transient=25.0)
    loose = jw.hunting_cycle(
        P50, shooting=jw.Shooting(rtol=1e-8, atol=1e-8, newton_rtol=1e-8)
    )
    assert _hunting_cycle._cached._cache_size() == size
    # another transient starts Newton elsewhere on the same cycle
    assert float(later.amplitude) == pytest.approx(float(default.amplitude), rel=1e-9)
    change = abs(float(loose.amplitude) / float(default.amplitude) - 1)
    assert 0 < change < 1e-6


def test_cycle_jacobian_against_finite_differences():
    jac = jax.jacfwd(_cycle_measures)(P50)
    for name, h in STEPS.items():
        d = np.asarray(getattr(jac, name))
        fd = _central(_cycle_measures, P50, name, h)
        # amplitude and period (stick time is 0 with zero derivative here)
        np.testing.assert_allclose(d[:2], fd[:2], rtol=1e-4, err_msg=name)
        assert d[2] == 0.0 and fd[2] == 0.0


def test_cycle_grad_equals_jacfwd():
    # reverse mode goes through the transposed implicit-function rule
    grad = jax.grad(
        lambda p: jw.hunting_cycle(p, guess=GUESS50, shooting=TIGHT).period
    )(P50)
    jac = jax.jacfwd(_cycle_measures)(P50)
    for name in STEPS:
        assert float(getattr(grad, name)) == pytest.approx(
            float(getattr(jac, name)[1]), rel=1e-10
        )


def test_stick_time_and_its_derivative_on_a_sticking_cycle():
    p = jw.WheelsetParams(speed=44.48)
    guess = np.load(DATA / "ref_sections_V44.48.npy")[-1][[0, 2, 3]]
    c = jw.hunting_cycle(p, guess=guess)
    assert bool(c.converged) and bool(c.differentiable)
    # two stick segments of ~0.44 ms (scipy reference loop), counted by the host
    # analysis of the same orbit independently of the JAX accounting
    orbit = jw.periodic_orbit(p, guess)
    assert int(c.num_stick) == int(orbit.num_stick) == 2
    assert float(c.stick_time) == pytest.approx(float(orbit.stick_time), rel=1e-6)
    assert 0.7e-3 < float(c.stick_time) < 1.0e-3

    def stick(q):
        return jw.hunting_cycle(q, guess=guess, shooting=TIGHT).stick_time

    grad = jax.grad(stick)(p)
    # 44.48 m/s lies 0.035 m/s below the crossing-sliding point, where the stick time
    # vanishes: steps that move it by ~5e-4 m/s keep the difference quotient linear
    for name, h in (
        ("static_friction", 1.0),
        ("spring_stiffness", 30.0),
        ("conicity", 3e-6),
    ):
        fd = float(_central(stick, p, name, h))
        assert float(getattr(grad, name)) == pytest.approx(fd, rel=1e-4), name


def test_vmapped_cycle_equals_loop():
    # a batch of conicities in one compiled shooting; lanes agree with single runs
    # to Newton's convergence (vectorised math differs in the last bits)
    conicities = (0.15, 0.16)
    stacked = jw.stack_params([P50.replace(conicity=c) for c in conicities])
    batched = jax.vmap(_cycle_measures)(stacked)
    for i, c in enumerate(conicities):
        single = _cycle_measures(P50.replace(conicity=c))
        np.testing.assert_allclose(
            np.asarray(batched[i]), np.asarray(single), rtol=1e-9, atol=1e-15
        )


def test_failed_cycle_says_so_without_nan():
    # at 40 m/s the motion decays to the stuck state: there is no hunting cycle
    p = jw.WheelsetParams(speed=40.0)
    c = jw.hunting_cycle(p, guess=GUESS50)
    assert not bool(c.converged) and not bool(c.differentiable)
    g = jax.grad(lambda q: jw.hunting_cycle(q, guess=GUESS50).amplitude)(p)
    assert all(np.isfinite(float(x)) for x in jax.tree_util.tree_leaves(g))


def test_objective_is_nan_where_its_solve_fails():
    # a failed solve must not read as a value: the cycle measure at 40 m/s (no
    # cycle, above) and the Hopf speed searched where there is none (V_H = 44.38 m/s,
    # docs/model.md) are NaN; `evaluate` keeps a finite number for `tune`, flagged
    # not differentiable, and the gradient stays finite
    p = jw.WheelsetParams(speed=40.0)
    for objective in (
        jw.CycleMeasure("amplitude", guess=GUESS50),
        jw.HopfSpeed(search=(10.0, 20.0)),
    ):
        assert np.isnan(float(objective(p)))
        value, ok = objective.evaluate(p)
        assert np.isfinite(float(value)) and not bool(ok)
        g = jax.grad(objective)(p)
        assert all(np.isfinite(float(x)) for x in jax.tree_util.tree_leaves(g))
    # where the solve succeeds, the value is evaluate's (the closed-form check of
    # the Hopf speed is tests/test_hopf.py's)
    hopf = jw.HopfSpeed(search=(10.0, 200.0))
    assert float(hopf(p)) == float(hopf.evaluate(p)[0])
    assert abs(float(hopf(p)) - 44.3788) < 1e-4


RMS_WINDOW = (1.0, 3.0)  # one window: it is static, so every test shares a compile


@pytest.mark.parametrize("speed", [50.0, 40.0])
def test_rms_response_gradient_against_finite_differences(speed):
    window = RMS_WINDOW
    p = jw.WheelsetParams(speed=speed)

    # 1e-11: static friction changes the RMS by only ~1e-5 relative per 10 N; at
    # 1e-9 integration noise is 5e-4 of that difference (measured), at 1e-11 1e-5
    def rms(q):
        return jw.rms_response(q, window=window, rtol=1e-11, atol=1e-11).rms

    r = jw.rms_response(p, window=window, rtol=1e-11, atol=1e-11)
    assert bool(r.differentiable) and int(r.num_events) > 0
    grad = jax.grad(rms)(p)
    for name, h in STEPS.items():
        fd = float(_central(rms, p, name, h))
        assert float(getattr(grad, name)) == pytest.approx(fd, rel=1e-4), name


def test_response_result_is_a_results_item():
    # as Trajectory.result: a jw.RESULTS item (per lane under vmap), by name in the
    # repr; 10 steps cannot reach t = 1 s (the period alone is 0.19 s)
    p = jw.WheelsetParams(speed=50.0)
    r = jw.rms_response(p, window=(0.0, 1.0), max_steps=10)
    assert isinstance(r.result, jw.RESULTS)
    assert bool(r.result == jw.RESULTS.max_steps_reached)
    assert "result=RESULTS.max_steps_reached" in repr(r)
    assert not bool(r.differentiable)
    batched = jax.vmap(
        lambda v: jw.rms_response(p.replace(speed=v), window=(0.0, 1.0), max_steps=10)
    )(jnp.array([40.0, 50.0]))
    assert np.all(np.asarray(batched.result == jw.RESULTS.max_steps_reached))


def test_rms_integral_against_sampled_trajectory():
    # the integrated Q' = y^2 against a trapezoid of a dense simulate() sampling
    p = jw.WheelsetParams(speed=50.0)
    r = jw.rms_response(p, window=(1.0, 3.0), quantity="lateral_displacement")
    ts = jnp.linspace(1.0, 3.0, 20001)
    traj = jw.simulate(
        p,
        jnp.array([0.01, 0, 0, 0]),
        3.0,
        ts=ts,
        rtol=1e-10,
        atol=1e-10,
        max_events=1000,
    )
    y = np.asarray(traj.ys[:, 0])
    ms = np.trapezoid(y * y, np.asarray(ts)) / 2.0
    # trapezoid error (h = 1e-4 s, period 0.19 s): ~1e-7 relative
    assert float(r.mean_square) == pytest.approx(ms, rel=1e-6)


def test_gradients_finite_at_zero_creepage_and_in_stick():
    # x0 = 0: every creepage is zero at the start (the guarded singularity); the
    # motion sticks at once at V = 40. Finite gradients over a small grid.
    for speed in (30.0, 40.0):
        for fs in (800.0, 1200.0):
            p = jw.WheelsetParams(speed=speed, static_friction=fs)
            g = jax.grad(
                lambda q: (
                    jw.rms_response(
                        q, (0.0, 0.0, 0.0, 0.0), window=(0.0, 1.0), quantity="yaw"
                    ).rms
                )
            )(p)
            leaves = np.array([float(x) for x in jax.tree_util.tree_leaves(g)])
            assert np.all(np.isfinite(leaves))


def test_vmapped_gradient_equals_loop():
    objective = jw.HopfSpeed()
    conicities = [0.1, 0.15, 0.2]
    stacked = jw.stack_params([jw.WheelsetParams(conicity=c) for c in conicities])
    batched = jax.vmap(jax.grad(objective))(stacked)
    for i, c in enumerate(conicities):
        single = jax.grad(objective)(jw.WheelsetParams(conicity=c))
        for name in ("static_friction", "spring_stiffness", "conicity"):
            assert float(getattr(batched, name)[i]) == pytest.approx(
                float(getattr(single, name)), rel=1e-12
            )
    s = jw.sensitivity(objective, stacked)
    assert s.gradient.shape == (3, 14)


def test_hopf_sensitivity_against_finite_differences_and_symmetry():
    p = jw.WheelsetParams()
    s = jw.sensitivity(jw.HopfSpeed(), p)
    assert bool(s.differentiable)
    assert float(s.value) == pytest.approx(44.37880, abs=1e-4)  # docs/model.md
    grads = dict(zip(s.fields, np.asarray(s.gradient)))
    ela = dict(zip(s.fields, np.asarray(s.elasticity)))

    def hopf(q):
        return jw.boundary_hopf(q, search=(1.0, 1000.0)).parameter

    for name, h in STEPS.items():
        assert grads[name] == pytest.approx(float(_central(hopf, p, name, h)), rel=1e-4)
    # the linear model sees conicity and rolling radius only as lambda / r0
    assert ela["conicity"] == pytest.approx(-ela["rolling_radius"], rel=1e-8)
    assert ela["speed"] == 0.0  # V_H does not depend on the speed it replaces
    assert "conicity" in s.table()


class _Quadratic(jw.AbstractObjective):
    name = "quadratic"
    unit = "-"

    def evaluate(self, p):
        j = ((p.spring_stiffness - 8e5) / 1e5) ** 2
        j = j + ((p.static_friction - 1500.0) / 1e3) ** 2 + 1.0
        return j, jnp.asarray(True)


def test_tune_finds_closed_form_optimum_from_several_starts():
    bounds = {"spring_stiffness": (5e5, 1.5e6), "static_friction": (1000.0, 3000.0)}
    res = jw.tune(
        _Quadratic(),
        jw.WheelsetParams(),
        ["spring_stiffness", "static_friction"],
        bounds=bounds,
        starts=[[1.4e6, 2500.0], [5.2e5, 1100.0]],
        progress=False,
    )
    # optimum (8e5, 1500), value 1; KKT tolerance 1e-6 (scaled gradient) on a
    # curvature ~200 (scaled): the point to ~1e-8 relative
    np.testing.assert_allclose(
        np.asarray(res.start_optima), [[8e5, 1500.0]] * 3, rtol=1e-6
    )
    assert float(res.value) == pytest.approx(1.0, abs=1e-10)
    pts = np.asarray(res.history_points)
    # every iterate within the bounds (projection; on a bound is allowed)
    assert np.all((pts[..., 0] >= 5e5) & (pts[..., 0] <= 1.5e6))
    assert np.all((pts[..., 1] >= 1000) & (pts[..., 1] <= 3000))
    assert res.converged.tolist() == [True] * 3


def test_tune_where_by_lens_equals_by_name():
    # One lens selecting two leaves (as for eqx.tree_at), a name and a lens mixed, and
    # the names: the same problem, so the same BFGS iterates, bitwise; `free` holds
    # the names in the lens's order (the optimum is the closed form (8e5, 1500)).
    bounds = {"spring_stiffness": (5e5, 1.5e6), "static_friction": (1000.0, 3000.0)}
    runs = [
        jw.tune(_Quadratic(), jw.WheelsetParams(), where, bounds=bounds, progress=False)
        for where in (
            ["spring_stiffness", "static_friction"],
            lambda p: (p.spring_stiffness, p.static_friction),
            ["spring_stiffness", lambda p: p.static_friction],
        )
    ]
    for res in runs:
        assert res.free == ("spring_stiffness", "static_friction")
        np.testing.assert_array_equal(res.history_points, runs[0].history_points)
    np.testing.assert_allclose(runs[0].optimum, [8e5, 1500.0], rtol=1e-6)
    with pytest.raises(ValueError, match="twice"):
        jw.tune(_Quadratic(), jw.WheelsetParams(), ["mass", lambda p: p.mass])


README_BOUNDS = {"static_friction": (1000.0, 2000.0), "spring_stiffness": (5e5, 2e6)}


def test_readme_tuning_reaches_the_corner_exactly():
    # issue 17: dV_H/dF_s > 0 and dV_H/dK_s > 0 everywhere in the box (the
    # sensitivity test above), so the optimum is the corner (2000 N, 2e6 N/m). The
    # logistic change of variables put it at infinity (50 steps, F_s 1287 N,
    # converged False); projection reaches it exactly, and the KKT test (projected
    # gradient 0 there) says converged. V_H there against boundary_hopf directly.
    res = jw.tune(
        jw.HopfSpeed(),
        jw.WheelsetParams(),
        ["static_friction", "spring_stiffness"],
        bounds=README_BOUNDS,
        maximize=True,
        progress=False,
    )
    assert res.converged.tolist() == [True] and res.reason == ("converged",)
    assert np.asarray(res.optimum).tolist() == [2000.0, 2e6]
    assert res.active_bounds == (
        ("static_friction", "upper"),
        ("spring_stiffness", "upper"),
    )
    assert float(res.projected_gradient[0]) == 0.0
    corner = jw.boundary_hopf(
        jw.WheelsetParams(static_friction=2000.0, spring_stiffness=2e6),
        search=(1.0, 1000.0),
    ).parameter
    assert abs(float(res.value) - float(corner)) <= 1e-6
    assert int(res.num_steps[0]) <= 10  # measured: 4
    out = res.as_dict()
    assert out["converged"] is True
    assert out["active_bounds"] == {
        "static_friction": "upper",
        "spring_stiffness": "upper",
    }


def test_target_solve_against_bisection():
    # V_H(lambda) = 50 m/s: V_H falls with the conicity (elasticity -0.503), so one
    # root in [0.05, 0.3]; bisection on boundary_hopf itself (60 halvings: 2e-19)
    # is the reference. Newton stops at |V_H - 50| <= 1e-10 * 50; with dV_H/dlambda
    # ~ -200 m/s that is 2.5e-11 in lambda, checked at 1e-10.
    p = jw.WheelsetParams()
    res = jw.tune(
        jw.HopfSpeed(),
        p,
        "conicity",
        target=50.0,
        bounds={"conicity": (0.05, 0.3)},
        progress=False,
    )
    assert bool(res.converged[0]) and res.target == 50.0
    vh = jax.jit(
        lambda c: (
            jw.boundary_hopf(p.replace(conicity=c), search=(1.0, 1000.0)).parameter
        )
    )
    a, b = 0.05, 0.3
    for _ in range(60):
        m = 0.5 * (a + b)
        a, b = (m, b) if float(vh(m)) > 50.0 else (a, m)
    assert abs(float(res.optimum[0]) - 0.5 * (a + b)) < 1e-10
    assert abs(float(res.value) - 50.0) <= 5e-9
    assert int(res.num_steps[0]) <= 8  # measured: 4 Newton steps
    # a target beyond the bounds is reported, not faked
    with pytest.warns(UserWarning, match="target not attained"):
        out = jw.tune(
            jw.HopfSpeed(),
            p,
            "conicity",
            target=500.0,
            bounds={"conicity": (0.05, 0.3)},
            progress=False,
        )
    assert not bool(out.converged[0])
    assert out.active_bounds == (("conicity", "lower"),)


class _Cost(jw.AbstractObjective):
    # a damper "cost" with a closed form, traded against the Hopf speed
    name = "cost"
    unit = "-"

    def evaluate(self, p):
        j = (p.static_friction / 1e4) ** 2 + (p.spring_stiffness / 1e6) ** 2
        return j, jnp.asarray(True)


def test_constrained_interior_optimum_against_a_grid():
    # min cost s.t. V_H >= 50 m/s: the start (V_H 44.4) is infeasible, the optimum lies
    # inside the box with the constraint active. References: a brute-force grid of
    # the same two functions (coarse over the box, then fine around its best feasible
    # point: spacing 2.5 N x 2500 N/m), and the KKT condition itself, grad cost =
    # mu grad V_H, with both gradients from jax.grad (independent of the optimiser).
    bounds = {"static_friction": (500.0, 3000.0), "spring_stiffness": (5e5, 2e6)}
    res = jw.tune(
        _Cost(),
        jw.WheelsetParams(),
        ["static_friction", "spring_stiffness"],
        bounds=bounds,
        constraints=[jw.Constraint(jw.HopfSpeed(), lower=50.0)],
        progress=False,
    )
    assert bool(res.converged[0]) and res.active_bounds == ()
    assert res.constraint_names == ("hopf",)
    assert bool(res.constraint_active[0])
    assert abs(float(res.constraint_values[0]) - 50.0) <= 1e-6

    base = jw.WheelsetParams()
    hopf = jax.jit(
        jax.vmap(
            lambda f, k: jw.HopfSpeed()(
                base.replace(static_friction=f, spring_stiffness=k)
            )
        )
    )

    def cost(f, k):
        return (f / 1e4) ** 2 + (k / 1e6) ** 2

    # the whole box on a 51 x 61 grid: no feasible grid point beats the optimum
    f, k = (
        a.ravel()
        for a in jnp.meshgrid(
            jnp.linspace(500.0, 3000.0, 51), jnp.linspace(5e5, 2e6, 61), indexing="ij"
        )
    )
    # in chunks of 800 lanes: one call on all 3111 deadlocks jaxlib 0.10.2 on a
    # 2-core CPU (two batched LAPACK triangular solves of the eigenvalue derivative,
    # each waiting in ParallelBatchMap for the intra-op pool that they both occupy;
    # native stacks in the session note of issue 17); 1020 lanes ran
    feasible = (
        jnp.concatenate(
            [hopf(f[i : i + 800], k[i : i + 800]) for i in range(0, f.size, 800)]
        )
        >= 50.0
    )
    assert bool(jnp.any(feasible))
    assert float(res.value) <= float(jnp.min(jnp.where(feasible, cost(f, k), jnp.inf)))
    # the constraint curve resolved on a grid of F_s (1 N): for each F_s the smallest
    # feasible K_s by bisection on V_H (increasing in K_s; 45 halvings of 1.5e6 N/m:
    # 4e-8 N/m), then the cheapest point of the profile. Along the curve the cost is
    # flat (curvature ~2e-8 per N^2), so the grid's best cost is within 1e-8 of the
    # optimum and its F_s within a few N. The optimiser's point satisfies V_H >= 50
    # to ctol (measured 2e-8 m/s above), worth mu * 2e-8 = 2.5e-9 in cost.
    fs = jnp.linspace(1500.0, 1900.0, 201)
    lo, hi = jnp.full_like(fs, 5e5), jnp.full_like(fs, 2e6)
    for _ in range(45):
        mid = 0.5 * (lo + hi)
        up = hopf(fs, mid) >= 50.0
        lo, hi = jnp.where(up, lo, mid), jnp.where(up, mid, hi)
    profile = cost(fs, hi)
    i = int(jnp.argmin(profile))
    assert 0 < i < fs.size - 1  # an interior minimum of the profile
    assert abs(float(profile[i]) - float(res.value)) < 1e-8
    assert abs(float(res.optimum[0]) - float(fs[i])) < 5.0  # measured 1696.0 N
    assert abs(float(res.optimum[1]) - float(hi[i])) < 1e2  # measured 1.25866e6 N/m
    g_cost = jax.grad(_Cost())(res.params)
    g_vh = jax.grad(jw.HopfSpeed())(res.params)
    mu = float(res.constraint_multipliers[0])
    for name in ("static_friction", "spring_stiffness"):
        assert float(getattr(g_cost, name)) == pytest.approx(
            mu * float(getattr(g_vh, name)), rel=1e-6
        )


class _Friction(jw.AbstractObjective):
    # the static friction itself [kN]: maximised against a bound on V*
    name = "friction"
    unit = "kN"

    def evaluate(self, p):
        return p.static_friction / 1e3, jnp.asarray(True)


def test_critical_speed_as_a_constraint():
    # max F_s s.t. V* >= 44.44 m/s: V* falls with F_s (dV*/dF_s = -1.57e-4 m/s per N
    # at 1200 N), so the optimum is on the constraint, at the F_s where V* = 44.44.
    # References, independent of the optimiser: that F_s by a secant on
    # `critical_speed` itself, and the KKT multiplier d(F_s/1e3)/dF_s / |dV*/dF_s|
    # with dV*/dF_s by a central difference (h = 2 N: V* is smooth here and located
    # to ~1e-10 m/s, so the difference is good to ~1e-6 relative).
    limit = 44.44
    res = jw.tune(
        _Friction(),
        jw.WheelsetParams(),
        "static_friction",
        bounds={"static_friction": (1000.0, 2500.0)},
        maximize=True,
        constraints=[jw.Constraint(jw.NonlinearCriticalSpeed(), lower=limit)],
        progress=False,
    )
    assert bool(res.converged[0]) and res.active_bounds == ()
    assert res.constraint_names == ("critical",) and bool(res.constraint_active[0])

    def critical(fs):
        cs = jw.critical_speed(jw.WheelsetParams(static_friction=fs), hopf=False)
        assert cs.result == jw.RESULTS.successful
        return float(cs.speed)

    a, b = 1200.0, 1260.0
    fa, fb = critical(a) - limit, critical(b) - limit
    assert fa > 0 > fb  # bracketed
    for _ in range(6):
        a, fa, b = b, fb, b - fb * (b - a) / (fb - fa)
        fb = critical(b) - limit
    assert abs(fb) < 1e-9
    # V* >= limit to ctol (1e-8 relative: 4e-7 m/s, i.e. 3e-3 N of F_s)
    assert abs(float(res.constraint_values[0]) - limit) <= 1e-6
    assert abs(float(res.optimum[0]) - b) < 1e-2
    h = 2.0
    slope = (critical(b + h) - critical(b - h)) / (2 * h)
    assert slope < 0
    mu = float(res.constraint_multipliers[0])
    assert abs(mu) == pytest.approx(1e-3 / abs(slope), rel=1e-4)  # measured 6.36299


def test_unconverged_run_warns_and_reports_every_start():
    # two starts of the closed-form quadratic, one step only: each is reported, the
    # warning names the reason and the last projected gradient
    bounds = {"spring_stiffness": (5e5, 1.5e6), "static_friction": (1000.0, 3000.0)}
    with pytest.warns(UserWarning, match="step limit reached; last projected"):
        res = jw.tune(
            _Quadratic(),
            jw.WheelsetParams(),
            ["spring_stiffness", "static_friction"],
            bounds=bounds,
            starts=[[1.4e6, 2500.0]],
            max_steps=1,
            progress=False,
        )
    assert res.reason == ("step limit reached",) * 2
    assert res.converged.tolist() == [False, False]
    out = res.as_dict()
    assert len(out["starts"]) == 2 and out["converged"] is False
    assert all(s["projected_gradient"] > 1e-6 for s in out["starts"])


def test_progress_estimates_from_the_step_time(monkeypatch):
    # the first step (compilation) is timed apart; the estimate is the mean of the
    # others times the steps left (an upper bound: a run may converge earlier)
    from jaxwheel._tuning import tune_problem as _tune

    clock = iter([0.0, 30.0, 30.5, 31.0])
    monkeypatch.setattr(_tune.time, "perf_counter", lambda: next(clock))
    bar = _tune._Progress(10, enabled=False)
    assert bar.estimate() is None
    bar.update(value=1.0)  # 30 s: the compiling first step
    assert bar.estimate() is None and bar.first == 30.0
    bar.update(value=1.0)
    bar.update(value=1.0)
    per, left = bar.estimate()
    assert per == 0.5 and left == 0.5 * 7
    bar.close()


def test_tune_rejects_bad_input():
    p = jw.WheelsetParams()
    with pytest.raises(ValueError, match="'stiffness' is not a field"):
        jw.tune(jw.HopfSpeed(), p, ["stiffness"])
    with pytest.raises(ValueError, match="within the bounds"):
        jw.tune(
            jw.HopfSpeed(),
            p,
            ["static_friction"],
            bounds={"static_friction": (1500.0, 2000.0)},
        )
    with pytest.raises(ValueError, match="low < high"):
        jw.tune(
            jw.HopfSpeed(),
            p,
            ["static_friction"],
            bounds={"static_friction": (2000.0, 1000.0)},
        )
    with pytest.raises(ValueError, match="quantity"):
        jw.rms_response(p, quantity="jerk")
    with pytest.raises(ValueError, match="window"):
        jw.rms_response(p, window=(2.0, 1.0))


def test_cycle_measure_is_one_objective_per_quantity():
    # one class for the cycle's measures: the quantity picks the HuntingCycle field,
    # and with it the name and the unit the sensitivity tables print
    units = {"amplitude": "m", "period": "s", "stick_time": "s"}
    for quantity, unit in units.items():
        objective = jw.objective_by_name(quantity, speed=50.0)
        assert type(objective) is jw.CycleMeasure
        assert objective == jw.CycleMeasure(quantity, speed=50.0)
        assert (objective.quantity, objective.name, objective.unit) == (
            quantity,
            quantity,
            unit,
        )
    with pytest.raises(ValueError, match="quantity must be one of"):
        jw.CycleMeasure("amplitud")


def test_static_at_least_kinetic():
    # J = ((K_s - 8e5)/1e5)^2 + ((F_s - 1500)/1e3)^2 + 1 with K_s = 1e6 fixed: the
    # free optimum is F_s = 1500 (J = 4 + 0 + 1 = 5); with F_s >= F_k = 1800
    # imposed it is F_s = F_k, J = 4 + 0.09 + 1 = 5.09 (closed form). The start,
    # 1900 N (J = 5.16), is neither, so tune must move onto the constraint.
    start = jw.WheelsetParams(kinetic_friction=1800.0, static_friction=1900.0)
    kwargs = dict(bounds={"static_friction": (1000.0, 3000.0)}, progress=False)
    res = jw.tune(
        _Quadratic(), start, ["static_friction"], static_at_least_kinetic=True, **kwargs
    )
    assert float(res.params.static_friction) == pytest.approx(1800.0, abs=1e-9)
    assert float(res.value) == pytest.approx(5.09, abs=1e-12)
    assert float(res.initial_value) == pytest.approx(5.16, abs=1e-12)
    # every evaluated parameter set obeys the constraint: no value below J(F_k)
    values = np.asarray(res.history_values)
    assert np.nanmin(values) >= 5.09 - 1e-12
    # without the constraint the same start goes to the free optimum (BFGS rtol 1e-8)
    free = jw.tune(_Quadratic(), start, ["static_friction"], **kwargs)
    assert float(free.params.static_friction) == pytest.approx(1500.0, rel=1e-6)
    assert float(free.value) == pytest.approx(5.0, abs=1e-10)


def test_second_tune_call_does_not_compile():
    # the compiled BFGS kernels are module-level functions of the problem: a second
    # call with a new start (and new fixed parameters) only runs them. Counted as
    # lowerings to MLIR, which every in-memory compilation-cache miss does (a
    # persistent-cache hit too), whatever the compilation cache on disk holds.
    bounds = {"static_friction": (1000.0, 3000.0)}
    free = ["static_friction"]
    jw.tune(_Quadratic(), jw.WheelsetParams(), free, bounds=bounds, progress=False)
    lowered = []

    def listen(event, duration, **kwargs):
        if event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
            lowered.append(kwargs.get("fun_name", "?"))

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        res = jw.tune(
            _Quadratic(),
            jw.WheelsetParams(static_friction=2500.0, spring_stiffness=9e5),
            free,
            bounds=bounds,
            progress=False,
        )
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert lowered == []
    # it did run: the free optimum of the quadratic (BFGS rtol 1e-8)
    assert float(res.params.static_friction) == pytest.approx(1500.0, rel=1e-6)


def test_cli_sensitivity_and_tune_json(capsys, tmp_path):
    assert main(["sensitivity", "--json", "--plot", str(tmp_path / "s.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["objective"] == "hopf"
    assert set(out["gradient"]) == set(jw.field_names())
    assert set(out["elasticity"]) == set(jw.field_names())
    assert out["value"] == pytest.approx(44.37880, abs=1e-4)
    assert (tmp_path / "s.png").stat().st_size > 0
    argv = [
        "tune",
        "--objective",
        "hopf",
        "--parameter",
        "static_friction",
        "--bounds",
        "static_friction=1000:2000",
        "--max-steps",
        "5",
        "--json",
    ]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    # the optimum on the upper bound, reached exactly and converged (issue 17: the
    # old CLI stopped unconverged inside the box without saying so)
    assert out["value"] > out["initial_value"]
    assert out["optimum"]["static_friction"] == 2000.0
    assert out["converged"] is True and out["reason"] == "converged"
    assert out["active_bounds"] == {"static_friction": "upper"}
    assert len(out["history"][0]) >= 2
    assert main(argv[:-1]) == 0  # the text output says so
    text = capsys.readouterr().out
    assert "(on its upper bound)" in text and "converged (projected gradient 0)" in text


def test_cli_target_and_constraint(capsys):
    # --target: the conicity where V_H = 50 m/s, as the API finds it (and the
    # bisection of test_target_solve_against_bisection: 0.118339081)
    argv = ["tune", "--objective", "hopf", "--free", "conicity", "--target", "50"]
    assert main(argv + ["--bounds", "conicity=0.05:0.3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["converged"] is True and out["target"] == 50.0
    assert out["optimum"]["conicity"] == pytest.approx(0.118339081, abs=1e-9)
    assert abs(out["value"] - 50.0) <= 5e-9
    # --constraint on a field: maximise V_H over K_s <= 1.5e6 N/m by the augmented
    # Lagrangian (inactive bound 2e6): active, with multiplier dV_H/dK_s there
    argv = [
        "tune",
        "--objective",
        "hopf",
        "--parameter",
        "spring_stiffness",
        "--bounds",
        "spring_stiffness=5e5:2e6",
        "--constraint",
        "spring_stiffness<=1.5e6",
        "--json",
    ]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["converged"] is True and out["active_bounds"] == {}
    base = argv[:-3]  # without the constraint and --json
    assert out["optimum"]["spring_stiffness"] == pytest.approx(1.5e6, rel=1e-7)
    (con,) = out["constraints"]
    assert con["name"] == "spring_stiffness" and con["active"] is True
    dvh = jax.grad(jw.HopfSpeed())(jw.WheelsetParams(spring_stiffness=1.5e6))
    assert con["multiplier"] == pytest.approx(float(dvh.spring_stiffness), rel=1e-5)
    for bad, message in (
        ("critical>50", "NAME>=VALUE"),
        ("mass>=x", "a number"),
        ("stiffness>=1", "neither an objective"),
    ):
        with pytest.raises(SystemExit) as e:
            main(base + ["--constraint", bad])
        assert e.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(base + ["--target", "50", "--maximize"])
    assert e.value.code == 2 and "--target excludes" in capsys.readouterr().err
