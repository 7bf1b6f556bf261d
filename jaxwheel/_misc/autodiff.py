r"""Reverse-mode derivatives of forward-mode-only computations.

The event-driven integrator is a `lax.while_loop`, which JAX differentiates in
forward mode only. A scalar objective $J(p)$ of the parameters computed through it
still supports `jax.grad` when its JVP rule is written as
$\dot J = \nabla J(p)\cdot\dot p$ with the gradient $\nabla J$ computed from the primal
values alone, by one forward pass carrying a tangent per parameter leaf (fourteen for
`WheelsetParams`): the rule is then linear in $\dot p$, so JAX can transpose it.
"""

from collections.abc import Callable

import jax
import jax.numpy as jnp
import jax.tree_util as jtu


def leaf_basis(tree):
    """One-hot tangents of a pytree of scalar float leaves, stacked on a leading axis
    (one direction per leaf)."""
    leaves, treedef = jtu.tree_flatten(tree)
    n = len(leaves)
    stacked = []
    for i, leaf in enumerate(leaves):
        column = jnp.zeros((n,) + jnp.shape(leaf), jnp.result_type(leaf))
        stacked.append(column.at[i].set(1))
    return jtu.tree_unflatten(treedef, stacked)


def tangent_vector(tree) -> jax.Array:
    """The leaves of a tangent pytree of scalars as one vector."""
    return jnp.stack([jnp.asarray(leaf) for leaf in jtu.tree_leaves(tree)], axis=-1)


def value_and_columns(fn: Callable, primal, directions):
    """`fn(primal)` and its JVPs along every direction of `directions` (a pytree
    with a leading axis), in one vmapped forward pass: `(value, columns)` with the
    columns on a trailing axis of each output leaf."""

    def jvp(d):
        return jax.jvp(fn, (primal,), (d,))

    value, cols = jax.vmap(jvp, out_axes=(None, 0))(directions)
    return value, jtu.tree_map(lambda c: jnp.moveaxis(c, 0, -1), cols)


def forward_gradient_rule(fn: Callable) -> Callable:
    r"""`fn(params, *rest)`, a pytree of arrays, made differentiable in `params` in
    both modes through a Jacobian computed by forward mode (module docstring). `rest`
    is not differentiated (its tangents are ignored)."""

    @jax.custom_jvp
    def wrapped(params, *rest):
        return fn(params, *rest)

    @wrapped.defjvp
    def _jvp(primals, tangents):
        params, *rest = primals
        dparams = tangents[0]
        value, cols = value_and_columns(
            lambda p: fn(p, *rest), params, leaf_basis(params)
        )
        dp = tangent_vector(dparams)
        dvalue = jtu.tree_map(lambda c: c @ dp.astype(c.dtype), cols)
        return value, dvalue

    return wrapped
