"""`jax.vmap` of the engine runs as its native batching (issue 19 item 1): the vmapped
axis joins the lanes of one loop, and forward-mode derivatives compose with it.

The references are the native batched runs (stacked parameters or states), which are
independent of the batching rule: the same lanes run through the same loop, so the
eager results must agree bitwise, and derivatives to rounding (1e-12 relative: the
order of the tangent stack differs, not the arithmetic of a lane).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwheel as jw


P = jw.WheelsetParams()
X0 = jnp.array([0.01, 0.0, 0.0, 0.0])
SPEEDS = jnp.array([50.0, 52.0, 54.0, 56.0])
Z = jnp.array([0.0, 0.3, 0.0])
SECTION = dict(transient=20.0, n_points=2, t_max=60.0)


def _points(speed):
    return jw.poincare(P.replace(speed=speed), X0, **SECTION).points


def _next(speed):
    return jw.return_map(P.replace(speed=speed), Z)[0]


def test_vmap_of_poincare_is_the_native_batch():
    native = jw.poincare(P.replace(speed=SPEEDS), X0, **SECTION).points
    np.testing.assert_array_equal(jax.vmap(_points)(SPEEDS), native)
    # nested: a 2 x 2 grid of speeds is the 4-lane native batch
    grid = jax.vmap(jax.vmap(_points))(SPEEDS.reshape(2, 2))
    np.testing.assert_array_equal(grid.reshape(native.shape), native)


def test_vmap_over_states_and_simulate_with_save_times():
    # states vmapped, the system shared: the lanes of the native state batch
    z = jnp.array([[0.0, 0.3, 0.0], [0.0, 0.31, 0.01], [0.0, 0.29, -0.01]])
    p = P.replace(speed=55.0)
    np.testing.assert_array_equal(
        jax.vmap(lambda zz: jw.return_map(p, zz)[0])(z), jw.return_map(p, z)[0]
    )
    ts = jnp.linspace(0.0, 2.0, 5)
    starts = jnp.array([0.01, 0.02, 0.005])

    def run(speed, y):
        x = jnp.array([1.0, 0.0, 0.0, 0.0]) * y
        return jw.simulate(P.replace(speed=speed), x, 2.0, ts=ts).ys

    native = jw.simulate(
        P.replace(speed=SPEEDS[:3]),
        jnp.zeros((3, 4)).at[:, 0].set(starts),
        2.0,
        ts=ts,
    ).ys
    np.testing.assert_array_equal(jax.vmap(run)(SPEEDS[:3], starts), native)


def test_jacfwd_inside_and_outside_vmap_is_the_native_jacobian():
    # d(next section point)/d(speed) per speed: the diagonal of the native batch's
    # Jacobian (lanes are independent, so the off-diagonal blocks are zero)
    def native_next(speeds):
        return jw.return_map(P.replace(speed=speeds), Z)[0]

    native = jax.jacfwd(native_next)(SPEEDS[:3])  # (3, 3, 3): lane, component, speed
    diagonal = jnp.stack([native[i, :, i] for i in range(3)])
    np.testing.assert_allclose(
        jax.vmap(jax.jacfwd(_next))(SPEEDS[:3]), diagonal, rtol=1e-12, atol=1e-15
    )
    np.testing.assert_allclose(
        jax.jacfwd(jax.vmap(_next))(SPEEDS[:3]), native, rtol=1e-12, atol=1e-15
    )
    # and against a central difference of the map itself (1e-10 tolerance of the
    # return map; step 1e-4 m/s: truncation ~1e-8, noise ~1e-10/1e-4 = 1e-6)
    h = 1e-4
    fd = (native_next(SPEEDS[:3] + h) - native_next(SPEEDS[:3] - h)) / (2 * h)
    np.testing.assert_allclose(diagonal, fd, rtol=1e-4, atol=1e-6)


def test_state_jacobian_under_vmap_over_speed():
    # jacfwd with respect to the state inside a vmap over the parameters
    def jac(speed):
        return jax.jacfwd(lambda z: jw.return_map(P.replace(speed=speed), z)[0])(Z)

    batched = jax.vmap(jac)(SPEEDS[:2])
    # the references inside a jit, with XLA's default emitters as the batch: an eager
    # one-lane call compiles with the classic ones (`jaxwheel._misc.compile`), and
    # then the two take other steps and agree to the map's tolerance (2e-9), not
    # to rounding. Inside the jit the steps are the same and the program another:
    # measured 1.6e-11 relative; bound 1e-10
    for i in range(2):
        reference = jax.jit(jac)(SPEEDS[i])
        np.testing.assert_allclose(batched[i], reference, rtol=1e-10, atol=1e-13)


def test_reverse_mode_is_the_forward_jacobian_contracted():
    # jax.grad through the loop runs it with one tangent per differentiated
    # component (here the speed, in every lane at once: lanes are independent) and
    # contracts (jaxwheel._engine.batching). Under vmap it is the same loop as
    # vmap(jacfwd), so equal to rounding (1e-12); for the native batch jacfwd
    # pushes one tangent per lane (3, not 1: another program, whose derivatives
    # round otherwise, by up to 7e-11 measured on a batch of starts): 1e-9
    speeds = SPEEDS[:3]

    def native_next(speeds):
        return jw.return_map(P.replace(speed=speeds), Z)[0]

    native = jax.jacfwd(native_next)(speeds)  # lane, component, speed
    np.testing.assert_allclose(
        jax.grad(lambda s: jnp.sum(native_next(s)))(speeds),
        native.sum(axis=(0, 1)),
        rtol=1e-9,
    )
    np.testing.assert_allclose(
        jax.vmap(jax.grad(lambda s: jnp.sum(_next(s))))(speeds),
        jax.vmap(jax.jacfwd(_next))(speeds).sum(axis=1),
        rtol=1e-12,
    )


def test_second_derivatives_through_the_loop_are_refused():
    # the switch times' derivatives come from one Newton step off the root, exact to
    # first order only: a nested jax.jvp used to return d2/dV2 of |x(1 s)|^2 as
    # 0.0075610 (rtol 1e-11) where central differences of the gradient converge to
    # 0.0076353 (h = 1e-2 ... 3e-4), 1 % off with 10 events; jax.hessian failed with
    # a bare AssertionError. Both now say why.
    def f(speed):
        return jnp.sum(jw.simulate(P.replace(speed=speed), X0, 1.0).x_final ** 2)

    def nested(speed):
        return jax.jvp(lambda v: jax.jvp(f, (v,), (1.0,))[1], (speed,), (1.0,))[1]

    for second in (nested, jax.hessian(f)):
        with pytest.raises(NotImplementedError, match="Second derivatives"):
            second(SPEEDS[0])


def test_reverse_mode_through_a_users_jit():
    # jax.grad(jax.jit(f)) hands the loop's JVP rule to the linearization as a jaxpr
    # traced once for both modes; it used to fail with JAX's "Linearization failed
    # to produce known values". The rule's primitive (jaxwheel._misc.joint_jvp)
    # takes the columns form there. References: jax.jit(jax.grad(f)) is the same
    # program (equal to rounding, 1e-13), forward mode through the same jit (one
    # tangent, the joint loop) its dot with the direction (1e-9: another loop, the
    # same steps), the eager gradient another program (1e-6 relative at rtol 1e-10);
    # vmapped, it is vmap of jacfwd (1e-9) and grad of a vmapped jit's sum
    def f(speed):
        out = jw.simulate(P.replace(speed=speed), X0, 0.5, rtol=1e-10, atol=1e-10)
        return jnp.sum(out.x_final**2)

    grad = float(jax.grad(jax.jit(f))(SPEEDS[0]))
    assert grad != 0.0
    assert float(jax.jit(jax.grad(f))(SPEEDS[0])) == pytest.approx(grad, rel=1e-13)
    _, vjp = jax.vjp(jax.jit(f), SPEEDS[0])
    assert float(vjp(1.0)[0]) == pytest.approx(grad, rel=1e-13)
    tangent = float(jax.jvp(jax.jit(f), (SPEEDS[0],), (1.0,))[1])
    assert tangent == pytest.approx(grad, rel=1e-9)
    assert float(jax.grad(f)(SPEEDS[0])) == pytest.approx(grad, rel=1e-6)
    speeds = SPEEDS[:2]
    forward = jax.vmap(jax.jacfwd(f))(speeds)
    np.testing.assert_allclose(
        jax.vmap(jax.grad(jax.jit(f)))(speeds), forward, rtol=1e-9
    )
    np.testing.assert_allclose(
        jax.grad(lambda s: jnp.sum(jax.vmap(jax.jit(f))(s)))(speeds), forward, rtol=1e-9
    )


def test_vmap_over_a_shared_option_falls_back_and_is_right():
    # tolerances are shared by the lanes of a native batch: a vmap over them uses
    # JAX's own rule, run by run
    def final(tol):
        return jw.simulate(P, X0, 0.5, rtol=tol, atol=tol).x_final

    tols = jnp.array([1e-7, 1e-9])
    batched = jax.vmap(final)(tols)
    for i, tol in enumerate((1e-7, 1e-9)):
        np.testing.assert_allclose(batched[i], final(tol), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("jit", [False, True])
def test_vmap_reports_failures_per_lane(jit):
    # throw=False results stay per lane through the batching rule
    def result(max_steps):
        out = jw.simulate(P, X0, 1.0, max_steps=max_steps, throw=False)
        return out.result._value

    steps = jnp.array([5, 10**6])
    fun = jax.jit(jax.vmap(result)) if jit else jax.vmap(result)
    codes = np.asarray(fun(steps))
    assert codes[0] == jw.RESULTS.max_steps_reached._value
    assert codes[1] == jw.RESULTS.successful._value


def test_padded_batch_is_the_unpadded_lanes():
    # a batch of a multiple of 256 lanes runs with 8 more (copies of lane 0) so that
    # its arrays do not share cache sets (`_engine/integrate.py: _lane_padding`); the
    # lanes are independent, so the 256-lane result must be the two 128-lane
    # batches' (which are not padded) bit for bit, and the copies must not show
    from jaxwheel._engine.integrate import _lane_padding

    assert (_lane_padding(256), _lane_padding(128), _lane_padding(255)) == (8, 0, 0)
    speeds = jnp.linspace(50.0, 60.0, 256)
    x0 = jnp.zeros((256, 4)).at[:, 0].set(jnp.linspace(0.005, 0.01, 256))
    opts = dict(transient=0.0, n_points=3, t_max=3.0)

    def points(lanes):
        return jw.poincare(P.replace(speed=speeds[lanes]), x0[lanes], **opts)

    whole = points(slice(None))
    halves = [points(slice(0, 128)), points(slice(128, 256))]
    assert whole.points.shape == (256, 3, 4)
    for field in ("points", "times", "num_points", "x_final", "t_final"):
        np.testing.assert_array_equal(
            getattr(whole, field),
            np.concatenate([getattr(h, field) for h in halves]),
        )
    np.testing.assert_array_equal(
        whole.stats.num_steps,
        np.concatenate([h.stats.num_steps for h in halves]),
    )
