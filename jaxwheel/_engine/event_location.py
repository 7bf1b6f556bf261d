r"""Event location on a step's dense output: the first sign change among the
sample points, then a safeguarded Newton iteration, then one Newton step with
derivatives so that forward-mode autodiff gives the implicit-function derivative of
the switch time (module docstring of `jaxwheel._engine.integrate`, step 3)."""

import equinox.internal as eqxi
import jax
import jax.lax as lax
import jax.numpy as jnp


def _find_event(value, thetas, start_value, iterations, accept):
    """First zero of `value` (positive at the start) in an accepted step sampled at
    `thetas` (the step's normalised time): returns whether there is one and where
    (the step's end if not)."""
    g = lax.stop_gradient(jax.vmap(value)(thetas))
    g = g.at[0].set(start_value)  # the step starts exactly at the state it was given
    has, k = _first_sign_change(g[:-1], g[1:])
    has = has & accept
    return has, _locate_if_any(has, value, thetas, g, k, iterations)


def _find_first_event(values, thetas, start_values, iterations, accept):
    """The first zero among several event functions (`values(s)` a tuple, each
    positive at the start): each is bracketed on its own samples, so one that
    starts at 0 (a contact that has just switched) hides no other. Returns whether
    there is one, where, and which function it is."""
    m = len(start_values)
    g = lax.stop_gradient(jnp.stack(jax.vmap(lambda s: jnp.stack(values(s)))(thetas)))
    g = g.at[0].set(jnp.stack(start_values))
    roots, hits = [], []
    for i in range(m):
        has, k = _first_sign_change(g[:-1, i], g[1:, i])
        has = has & accept
        roots.append(
            _locate_if_any(
                has, lambda s, i=i: values(s)[i], thetas, g[:, i], k, iterations
            )
        )
        hits.append(has)
    s_first, which, found = roots[0], jnp.zeros((), jnp.int32), hits[0]
    for i in range(1, m):
        earlier = hits[i] & (~found | (roots[i] < lax.stop_gradient(s_first)))
        s_first = jnp.where(earlier, roots[i], s_first)
        which = jnp.where(earlier, i, which)
        found = found | hits[i]
    return found, s_first, which


def _locate_if_any(has, fun, nodes, values, k, iterations):
    """The root of `fun` in [nodes[k], nodes[k + 1]] where `has`, else nodes[-1].
    The root find runs only when some lane of the batch has one (an unbatched
    predicate, so a real branch under vmap, not a select): most steps have none."""
    return lax.cond(
        eqxi.unvmap_any(has),
        lambda: _locate(
            fun, nodes[k], nodes[k + 1], values[k], values[k + 1], iterations
        ),
        lambda: nodes[-1],
    )


def _first_sign_change(g_left, g_right):
    hit = (g_left > 0) & (g_right <= 0)
    return jnp.any(hit), jnp.argmax(hit)


def _locate(fun, ta, tb, ga, gb, iterations):
    r"""Root of `fun` in the bracket [ta, tb] with fun(ta) > 0 >= fun(tb).

    Safeguarded Newton from the secant point (bisection whenever Newton would leave
    the bracket), `iterations` times in a loop; then one Newton step from the
    converged point held constant, so that derivatives are the implicit-function
    ones.
    """
    ta, tb, ga, gb = map(lax.stop_gradient, (ta, tb, ga, gb))
    denom = jnp.where(ga - gb > 0, ga - gb, 1.0)
    t = jnp.clip(ta + ga * (tb - ta) / denom, ta, tb)

    def iteration(_, carry):
        t, a, b = carry
        g, dg = jax.jvp(fun, (t,), (jnp.ones_like(t),))
        g, dg = lax.stop_gradient(g), lax.stop_gradient(dg)
        a = jnp.where(g > 0, t, a)
        b = jnp.where(g > 0, b, t)
        newton = t - g / jnp.where(dg == 0, 1.0, dg)
        ok = (dg != 0) & (newton > a) & (newton < b)
        return jnp.where(ok, newton, 0.5 * (a + b)), a, b

    # a loop, not unrolled: one copy of the event function and its derivative in
    # the program instead of `iterations` (each copy cost about 8 % of a first
    # `hunting_cycle`'s compile and trace)
    t, _, _ = lax.fori_loop(0, iterations, iteration, (t, ta, tb))
    t0 = lax.stop_gradient(t)
    g, dg = jax.jvp(fun, (t0,), (jnp.ones_like(t0),))
    # the correction is ~1e-16 in value; it exists for its derivative
    return t0 - jnp.where(dg == 0, 0.0, g / jnp.where(dg == 0, 1.0, dg))
