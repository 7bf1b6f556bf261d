"""Foundation: parameters, creep and friction laws, side fields, Sigma rules."""

import equinox as eqx
import hypothesis.extra.numpy as hnp
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings

import jaxwheel as jw


P = jw.WheelsetParams()

states = hnp.arrays(
    np.float64,
    4,
    elements=st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False),
).map(lambda a: a * np.array([0.02, 0.5, 0.01, 0.5]))


def test_boundary_yaw_reference():
    # docs/model.md reference value, tolerance 1e-9 absolute.
    assert abs(float(jw.boundary_yaw(P)) - 5.05937e-5) < 1e-9


def test_boundary_yaw_balances_static_friction():
    # Independent check: the returned psi* makes 2 F_y = -F_s (for f+), both for the
    # default stick bound and for the printed variant's 1000 N.
    for fs in (1200.0, 1000.0):
        p = P.replace(static_friction=fs)
        psi = jw.boundary_yaw(p)
        _, fy = jw.creep_forces(jnp.array([0.0, 0.0, psi, 0.0]), p)
        np.testing.assert_allclose(2 * fy, -fs, rtol=1e-12)
        # and it is an equilibrium of f+ (on Sigma, sliding side)
        xp, xm = jw.boundary_equilibria(p)
        np.testing.assert_allclose(jw.f_plus(0.0, xp, p), 0.0, atol=1e-9)
        np.testing.assert_allclose(jw.f_minus(0.0, xm, p), 0.0, atol=1e-9)
    assert float(jw.boundary_yaw(P.replace(static_friction=1000.0))) < 5.05937e-5


def test_boundary_yaw_gradient_matches_finite_difference():
    g = jax.grad(lambda fs: jw.boundary_yaw(P.replace(static_friction=fs)))(1200.0)
    h = 1e-2
    fd = (
        jw.boundary_yaw(P.replace(static_friction=1200.0 + h))
        - jw.boundary_yaw(P.replace(static_friction=1200.0 - h))
    ) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-7)


@pytest.mark.parametrize("component", ["x", "y"])
def test_creep_small_creepage_limit(component):
    # u = C xi_R / (mu N) = 1e-8: F = C xi / Phi (or / Psi) up to a relative u/3 ~ 3e-9.
    xi_r_target = 1e-8 * float(P.adhesion_force / P.creep_constant)
    if component == "x":
        xi_x, xi_y = xi_r_target * float(P.longitudinal_contact), 0.0
    else:
        xi_x, xi_y = 0.0, xi_r_target * float(P.lateral_contact)
    ratio = jw.creep_force_ratio(jnp.asarray(xi_x), jnp.asarray(xi_y), P)
    fx = xi_x * ratio / P.longitudinal_contact
    fy = xi_y * ratio / P.lateral_contact
    if component == "x":
        np.testing.assert_allclose(
            fx, P.creep_constant * xi_x / P.longitudinal_contact, rtol=1e-6
        )
    else:
        np.testing.assert_allclose(
            fy, P.creep_constant * xi_y / P.lateral_contact, rtol=1e-6
        )


def test_creep_saturation_and_continuity():
    mu_n = float(P.adhesion_force)
    phi = float(P.longitudinal_contact)

    def f_r(u):
        xi_x = u * mu_n / float(P.creep_constant) * phi
        return jw.resultant_creep_force(jnp.asarray(xi_x), jnp.asarray(0.0), P)

    for u in (3.0, 3.5, 10.0, 1e3):
        np.testing.assert_allclose(f_r(u), mu_n, rtol=1e-12)
    # Value and slope continuous at u = 3: the cubic has F_R(3) = mu N and dF_R/du = 0.
    eps = 1e-6
    np.testing.assert_allclose(f_r(3.0 - eps), mu_n, rtol=1e-11)
    slope_left = jax.grad(f_r)(3.0 - 1e-9)
    slope_right = jax.grad(f_r)(3.0 + 1e-9)
    assert abs(float(slope_left)) < 1e-3 * mu_n
    assert float(slope_right) == 0.0
    # Cubic law against its closed form below saturation
    u = 1.7
    np.testing.assert_allclose(f_r(u), mu_n * (u - u**2 / 3 + u**3 / 27), rtol=1e-13)


def test_friction_law():
    np.testing.assert_allclose(jw.friction_magnitude(0.0, P), 1200.0, rtol=1e-15)
    np.testing.assert_allclose(jw.friction_magnitude(10.0, P), 1000.0, rtol=1e-12)
    v = 0.013
    closed = 1000.0 + 200.0 / np.cosh(50.0 * v)
    np.testing.assert_allclose(jw.friction_magnitude(v, P), closed, rtol=1e-14)
    np.testing.assert_allclose(jw.friction_magnitude(-v, P), closed, rtol=1e-14)
    g = jax.grad(jw.friction_magnitude)(1e6, P)  # huge argument: no inf/inf NaN
    assert np.isfinite(g)


@settings(max_examples=60, deadline=None)
@given(states)
def test_side_fields_mirror_symmetry(x):
    x = jnp.asarray(x)
    # f+(-x) = -f-(x): the mirror (y, ydot, psi, psidot) -> -(...) swaps the sides.
    np.testing.assert_allclose(
        jw.f_plus(0.0, -x, P), -jw.f_minus(0.0, x, P), rtol=1e-13, atol=1e-9
    )
    np.testing.assert_allclose(
        jw.stick_field(0.0, -x, P), -jw.stick_field(0.0, x, P), rtol=1e-13, atol=1e-9
    )
    np.testing.assert_allclose(
        jw.lateral_force(-x, P), -jw.lateral_force(x, P), rtol=1e-13, atol=1e-9
    )


_JAC0 = jax.jacfwd(jw.f_plus, argnums=1)(0.0, jnp.zeros(4), P) + jnp.eye(4)


@settings(max_examples=40, deadline=None)
@given(states)
def test_jacobian_against_central_differences(x):
    x = jnp.asarray(x)
    xi_x, xi_y = jw.creepages(x, P)
    u = (
        P.creep_constant
        * jnp.hypot(xi_x / P.longitudinal_contact, xi_y / P.lateral_contact)
        / P.adhesion_force
    )
    # away from the cone at xi_R = 0 and from the kink at u = 3
    if u < 1e-3 or abs(u - 3.0) < 1e-2:
        return
    scale = jnp.array([0.02, 0.5, 0.01, 0.5])
    for f in (jw.f_plus, jw.f_minus, jw.stick_field):
        jac = jax.jacfwd(f, argnums=1)(0.0, x, P)
        # central differences with a step 1e-6 of each coordinate's scale: truncation
        # error ~ h^2 f''' and rounding ~ eps f / h, both far below 1e-6 relative.
        cols = []
        for i in range(4):
            h = 1e-6 * scale[i]
            e = jnp.zeros(4).at[i].set(h)
            cols.append((f(0.0, x + e, P) - f(0.0, x - e, P)) / (2 * h))
        fd = jnp.stack(cols, axis=1)
        # relative per row, floored at 1e-3 of the linear-creep row scale so that rows
        # that vanish analytically (saturated, pure creepage) compare in absolute terms
        floor = 1e-3 * jnp.max(jnp.abs(_JAC0), axis=1, keepdims=True)
        norm = jnp.maximum(jnp.max(jnp.abs(jac), axis=1, keepdims=True), floor)
        np.testing.assert_allclose(jac / norm, fd / norm, atol=1e-6)


@pytest.mark.parametrize(
    "x",
    [
        jnp.zeros(4),
        jnp.array([0.0, 0.05, 0.001, 0.0]),
        # xi_R = 0 off the origin: xi_x = a psidot/V + lambda y/r0 = 0,
        # xi_y = ydot/V - psi = 0
        jnp.array([0.01, 0.05, 0.001, -0.01 * 0.15 / 0.4572 * 50 / 0.75]),
    ],
)
def test_no_nan_at_zero_creepage(x):
    xi_x, xi_y = jw.creepages(x, P)
    assert abs(float(xi_x)) < 1e-15 and abs(float(xi_y)) < 1e-15
    for f in (jw.f_plus, jw.f_minus, jw.stick_field):
        assert np.all(np.isfinite(f(0.0, x, P)))
        assert np.all(np.isfinite(jax.jacfwd(f, argnums=1)(0.0, x, P)))
        assert np.all(np.isfinite(jax.jacrev(f, argnums=1)(0.0, x, P)))
        grads = jax.grad(lambda p: jnp.sum(f(0.0, x, p) ** 2))(P)
        assert all(np.all(np.isfinite(g)) for g in jax.tree_util.tree_leaves(grads))
        hess = jax.hessian(lambda x: f(0.0, x, P)[1])(x)
        assert np.all(np.isfinite(hess))
    # at zero creepage the Jacobian is the linear-creep one (F = C xi / Psi, C xi / Phi)
    jac = jax.jacfwd(jw.f_plus, argnums=1)(0.0, x, P)
    np.testing.assert_allclose(
        jac[1, 2], 2 * P.creep_constant / P.lateral_contact / P.mass, rtol=1e-12
    )
    np.testing.assert_allclose(
        jac[3, 3],
        -2
        * P.half_gauge**2
        * P.creep_constant
        / (P.longitudinal_contact * P.speed * P.yaw_inertia),
        rtol=1e-12,
    )


def _sigma_point_with_force(r_target):
    # On Sigma at psi = psidot = 0 and small y the lateral force is linear in y to good
    # accuracy, so solve R(y) = r_target by a few Newton steps (hand-computable case).
    y = 0.0
    for _ in range(30):
        x = jnp.array([y, 0.0, 0.0, 0.0])
        r = jw.lateral_force(x, P)
        dr = jax.grad(lambda yy: jw.lateral_force(jnp.array([yy, 0.0, 0.0, 0.0]), P))(y)
        y = y - (r - r_target) / dr
    return jnp.array([y, 0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    "r, kind, mode",
    [
        (1500.0, jw.SigmaKind.CROSSING_DOWN, -1),
        (-1500.0, jw.SigmaKind.CROSSING_UP, 1),
        (800.0, jw.SigmaKind.STICK, 0),
        (-800.0, jw.SigmaKind.STICK, 0),
        (1200.0, jw.SigmaKind.LEAVING_DOWN, -1),
        (-1200.0, jw.SigmaKind.LEAVING_UP, 1),
    ],
)
def test_classifier(r, kind, mode):
    x = _sigma_point_with_force(r)
    np.testing.assert_allclose(jw.lateral_force(x, P), r, rtol=1e-12)
    assert int(jw.classify_on_sigma(x, P)) == kind
    assert int(jw.sigma_mode(x, P)) == mode
    # The rule agrees with the side fields themselves: crossing means both fields push
    # ydot the same way, sticking means they point into Sigma from both sides.
    a_plus = float(jw.f_plus(0.0, x, P)[1])
    a_minus = float(jw.f_minus(0.0, x, P)[1])
    if kind == jw.SigmaKind.CROSSING_DOWN:
        assert a_plus < 0 and a_minus < 0
    elif kind == jw.SigmaKind.CROSSING_UP:
        assert a_plus > 0 and a_minus > 0
    elif kind == jw.SigmaKind.STICK:
        assert a_plus < 0 < a_minus
    # a hand check of R at y: 2 F_y + 2 K_s y with F_y = C xi_y / Psi (1 - u/3 + u^2/27)
    y = float(x[0])
    xi_x = 0.15 * y / 0.4572
    u = 6.563e6 * abs(xi_x) / 0.60252 / 1e4
    assert u < 3
    # xi_y = 0 on this line, so the creep part of R vanishes: R = 2 Ks y
    np.testing.assert_allclose(r, 2e6 * y, rtol=1e-12)


BAD = [
    ("speed", 0.0),
    ("speed", -10.0),
    ("mass", 0.0),
    ("mass", -1.0),
    ("yaw_inertia", -678.0),
    ("rolling_radius", 0.0),
    ("creep_constant", 0.0),
    ("adhesion_force", -1.0),
    ("lateral_contact", 0.0),
    ("longitudinal_contact", -0.6),
    ("half_gauge", 0.0),
    ("static_friction", -1.0),
    ("kinetic_friction", -5.0),
    ("spring_stiffness", -1.0),
    ("conicity", -0.1),
    ("friction_velocity_scale", -1.0),
    ("speed", float("nan")),
    ("mass", float("inf")),
    ("conicity", float("nan")),
]


@pytest.mark.parametrize("name, value", BAD)
def test_bad_values_raise(name, value):
    with pytest.raises(ValueError, match=name):
        jw.WheelsetParams(**{name: value})
    with pytest.raises(ValueError, match=name):
        P.replace(**{name: value})
    # traced values are caught at the API boundary
    bad = eqx.tree_at(lambda p: getattr(p, name), P, jnp.asarray(value))

    @jax.jit
    def run(p):
        return jw.check_params(p).speed

    with pytest.raises(Exception, match=name):
        jax.block_until_ready(run(bad))


def test_params_of_an_eager_grad_are_checked_at_once():
    # a tracer of an eager jax.grad or jax.jvp of a concrete value has that value:
    # an invalid one raises a plain ValueError at once, naming the field (the
    # constructor's and check_params's), a valid one passes through unchanged
    with pytest.raises(ValueError, match="speed"):
        jax.grad(lambda v: P.replace(speed=v).speed)(-1.0)

    def checked_conicity(c):
        return jw.check_params(eqx.tree_at(lambda p: p.conicity, P, c)).conicity

    one = (jnp.asarray(1.0),)
    with pytest.raises(ValueError, match="conicity"):
        jax.jvp(checked_conicity, (jnp.asarray(-0.1),), one)
    assert jax.jvp(checked_conicity, (jnp.asarray(0.2),), one) == (0.2, 1.0)
    assert float(jax.grad(checked_conicity)(0.2)) == 1.0


def test_stacked_params_batch_error_names_field():
    with pytest.raises(ValueError, match="speed"):
        jw.WheelsetParams(speed=jnp.array([40.0, -1.0]))
    with pytest.raises(ValueError, match="Unknown"):
        P.replace(velocity=3.0)


def test_vmap_equals_loop_and_no_retrace():
    rng = np.random.default_rng(0)
    speeds = rng.uniform(30.0, 70.0, 100)
    conicities = rng.uniform(0.05, 0.4, 100)
    plist = [P.replace(speed=v, conicity=c) for v, c in zip(speeds, conicities)]
    stacked = jw.stack_params(plist)
    x = jnp.array([0.003, 0.02, 0.0004, -0.05])

    traces = []

    @jax.jit
    def batched(p, x):
        traces.append(1)
        return jax.vmap(lambda q: jw.f_plus(0.0, x, q))(p)

    out = batched(stacked, x)
    loop = np.stack([np.asarray(jw.f_plus(0.0, x, q)) for q in plist])
    np.testing.assert_allclose(out, loop, rtol=1e-14, atol=1e-12)
    stacked2 = eqx.tree_at(lambda p: p.speed, stacked, stacked.speed + 1.0)
    batched(stacked2, x)
    batched(stacked2, x + 1e-3)
    assert len(traces) == 1
    psi = jax.jit(jax.vmap(jw.boundary_yaw))(
        jw.broadcast_params(P.replace(static_friction=jnp.linspace(500.0, 1500.0, 100)))
    )
    loop = [
        float(jw.boundary_yaw(P.replace(static_friction=fs)))
        for fs in np.linspace(500.0, 1500.0, 100)[::33]
    ]
    np.testing.assert_allclose(psi[::33], loop, rtol=1e-12)
