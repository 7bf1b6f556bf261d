r"""`jax.vmap` of the loop as its native batching: a vmapped call runs as more lanes.

The loop batches natively: lanes on a leading axis, one `while_loop` whose stop
condition is "every lane done" and whose body masks finished lanes. `jax.vmap` of it
would instead make the stop condition per lane, and JAX then selects the whole carry
(every buffer of every lane) at every iteration: 2.5-2.8x slower on the Poincare
sweep. Here the loop entry has its own batching rule (`jax.custom_batching.
custom_vmap`): a vmapped axis of size $B$ over $n$ lanes becomes $Bn$ lanes of one
native call, reshaped back. Parameters shared by all lanes (a system without a lane
axis) are broadcast to the lanes when vmapped; run options shared by all lanes (save
times, section, solver, tolerances) cannot differ between lanes, and a vmap over them
falls back to JAX's own rule.

Forward-mode derivatives compose with it through a `jax.custom_jvp` whose rule runs
the loop with a stack of $k$ tangents,

$$K(p, [\dot p_1, \dots, \dot p_k]) = \bigl(\Phi(p), [D\Phi(p)\dot p_1, \dots,
  D\Phi(p)\dot p_k]\bigr),$$

itself with a batching rule: a vmap over the tangents only (as `jax.jacfwd` makes)
joins the tangent stack, $k \to Bk$, so the primal runs once; a vmap over the primal
joins the lanes. Unbatched, $K$ is `jax.vmap` over the stack of `jax.jvp` of the loop,
which keeps the stop condition unbatched. So `vmap`, `jacfwd`, `vmap(jacfwd)`,
`jacfwd(vmap)` and nested vmaps all run as one native batch. The loop run with
tangents rolls its Runge-Kutta stages (`jaxwheel._engine.integrate`, `_run_lanes`).

Reverse mode (`jax.grad`, `jax.vjp`, `jax.jacrev`) linearizes the rule: the primal
must not depend on the tangents and the tangent must be linear in them, which $K$,
one `while_loop` over both, is not. There the loop runs with one tangent $e_j$ per
component $u_j$ of the differentiated leaves instead, in every lane at once (lanes
are independent, so one run gives every lane's column), and the rule returns

$$\dot\Phi = \sum_j \frac{\partial\Phi}{\partial u_j}\,\dot u_j,$$

whose columns depend on the primal only: JAX keeps the loop on the known side and
transposes the contraction. The rule binds both forms as one primitive
(`jaxwheel._misc.joint_jvp`), since JAX traces it once for both modes wherever a jit
lies between the differentiation and the loop (`jax.grad(jax.jit(f))`, and the
library's own jits): forward mode runs $K$, a linearization the columns.
"""

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jax.custom_batching import custom_vmap
from jax.custom_derivatives import SymbolicZero

from .._misc.joint_jvp import joint_jvp


# A JVP of the tangent run is a second derivative through the loop. Differentiating
# the plain run instead (a prototype, 2026-12-25) gave d2/dV2 of a final state 1 %
# off a central difference of the gradient: each switch time's derivative comes from
# one Newton step off the converged root, t* = t0 - g/g', exact to first order only
# (its second derivative lacks g_tt t'^2 / g_t). Without this rule JAX's JVP of the
# `custom_vmap` fails with a bare AssertionError.
_SECOND_ORDER = (
    "Second derivatives through the event-driven loop (jax.jacfwd of jax.jacfwd, "
    "jax.hessian, forward over reverse) are not supported: the switch times' "
    "derivatives are exact to first order only. Differentiate a first derivative by "
    "central differences, or use the analyses' own rules."
)


def _any(tree) -> bool:
    return any(jtu.tree_leaves(tree))


def _all_true(tree):
    return jtu.tree_map(lambda _: True, tree)


def _differentiable(x) -> bool:
    return jnp.issubdtype(x.dtype, jnp.inexact)


def _is_zero(t) -> bool:
    return isinstance(t, SymbolicZero) or (
        hasattr(t, "dtype") and t.dtype == jax.dtypes.float0
    )


def _zero_tangent(like):
    """The tangent JAX expects for `like`: float0 for integers and bools."""
    if _differentiable(like):
        return jnp.zeros(like.shape, like.dtype)
    return np.zeros(like.shape, jax.dtypes.float0)


def _front(leaf, batched, size):
    """`leaf` with the vmapped axis in front (broadcast if it is not batched)."""
    return leaf if batched else jnp.broadcast_to(leaf, (size, *leaf.shape))


def _merge(leaf, axis):
    """Axes `axis` and `axis + 1` of `leaf` as one."""
    shape = leaf.shape
    return leaf.reshape(
        *shape[:axis], shape[axis] * shape[axis + 1], *shape[axis + 2 :]
    )


def _join_lanes(leaf, batched, size, axis=0):
    """`(B, [k,] n, ...)` (or unbatched) to `([k,] B n, ...)`: the vmapped axis joins
    the lane axis, which is `axis` (0, or 1 behind a tangent stack)."""
    return _merge(jnp.moveaxis(_front(leaf, batched, size), 0, axis), axis)


def _spread_to_lanes(leaf, batched, size, n, axis=0):
    """A system leaf shared by the `n` lanes, `(B, [k,] ...)` (or unbatched), to one
    copy per lane, `([k,] B n, ...)`."""
    leaf = jnp.moveaxis(_front(leaf, batched, size), 0, axis)
    leaf = jnp.expand_dims(leaf, axis + 1)
    shape = leaf.shape
    leaf = jnp.broadcast_to(leaf, (*shape[: axis + 1], n, *shape[axis + 2 :]))
    return _merge(leaf, axis)


def _split_lanes(leaf, size, axis=0):
    """`([k,] B n, ...)` back to `(B, [k,] n, ...)`."""
    shape = leaf.shape
    leaf = leaf.reshape(*shape[:axis], size, shape[axis] // size, *shape[axis + 1 :])
    return jnp.moveaxis(leaf, axis, 0)


class _Entry:
    """The loop entry for one static configuration: `primal(per_lane)(dyn)`, and
    `tangents(per_lane, key, mask)((dyn, stack))` with the tangents of the leaves
    `mask` marks (`stack` holds `k` of them, `None` at the others), each built when
    first needed (an eager call uses one; building all costs milliseconds). `dyn` is
    `(system, lanes, shared)`: the array leaves of the system, of the per-lane
    arguments (leading axis the lanes) and of the shared run options."""

    def __init__(self, native: Callable, static: Any):
        self.native = native
        self.static = static
        self._primals = {}
        self._tangents = {}

    def call(self, dyn, per_lane: bool, with_tangents: bool = False):
        system, lanes, shared = eqx.combine(dyn, self.static)
        return self.native(system, *lanes, *shared, per_lane, with_tangents)

    def _joined(self, dyn, batched, size, per_lane):
        """The vmapped axis joined into the lanes: `(dyn, n, per_lane)` after."""
        system, lanes, shared = dyn
        b_system, b_lanes, _ = batched
        x0, b_x0 = lanes[0], b_lanes[0]
        n = x0.shape[1] if b_x0 else x0.shape[0]
        lanes = jtu.tree_map(lambda a, b: _join_lanes(a, b, size), lanes, b_lanes)
        if per_lane:
            system = jtu.tree_map(
                lambda a, b: _join_lanes(a, b, size), system, b_system
            )
        elif _any(b_system):
            system = jtu.tree_map(
                lambda a, b: _spread_to_lanes(a, b, size, n), system, b_system
            )
            per_lane = True
        return (system, lanes, shared), n, per_lane

    def _primal(self, per_lane: bool):
        @jax.custom_jvp
        def primal(dyn):
            return batched_primal(dyn)

        @custom_vmap
        def batched_primal(dyn):
            return self.call(dyn, per_lane)

        @batched_primal.def_vmap
        def primal_rule(size, in_batched, dyn):
            (batched,) = in_batched
            if _any(batched[2]):
                axes = jtu.tree_map(lambda b: 0 if b else None, batched)
                out = jax.vmap(lambda d: self.call(d, per_lane), in_axes=(axes,))(dyn)
                return out, _all_true(out)
            joined, _, joined_per_lane = self._joined(dyn, batched, size, per_lane)
            out = self.primal(joined_per_lane)(joined)
            out = jtu.tree_map(lambda a: _split_lanes(a, size), out)
            return out, _all_true(out)

        def primal_jvp(primals, tangents):
            (dyn,), (tangent,) = primals, tangents
            mask = jtu.tree_map(lambda t: not _is_zero(t), tangent, is_leaf=_is_zero)
            key = tuple(jtu.tree_leaves(mask))
            if not any(key):
                out = primal(dyn)
                return out, jtu.tree_map(_zero_tangent, out)
            return self._jvp(dyn, tangent, per_lane, key, mask)

        primal.defjvp(primal_jvp, symbolic_zeros=True)
        return primal

    def _jvp(self, dyn, tangent, per_lane: bool, key, mask):
        r"""The rule's JVP as `joint_jvp`: forward mode runs $K$ with the tangent;
        a linearization runs it with one tangent per component $u_j$ of the
        differentiated leaves (lanes at once: they are independent) and contracts
        with the tangent's components per lane (module docstring)."""
        flat, treedef = jtu.tree_flatten(dyn)
        flat_tangent = treedef.flatten_up_to(tangent)
        chosen = [i for i, m in enumerate(treedef.flatten_up_to(mask)) if m]
        system, lanes, shared = dyn
        lane_leading = (
            [per_lane] * len(jtu.tree_leaves(system))
            + [True] * len(jtu.tree_leaves(lanes))
            + [False] * len(jtu.tree_leaves(shared))
        )
        n = jtu.tree_leaves(lanes)[0].shape[0]
        events = [flat[i].shape[lane_leading[i] :] for i in chosen]
        sizes = [int(np.prod(e, dtype=int)) for e in events]
        run = self.tangents(per_lane, key, mask)
        outputs = {}

        def split(out, out_stack, pick):
            out_leaves, out_def = jtu.tree_flatten(out)
            stacks = out_def.flatten_up_to(out_stack)
            outputs["def"] = out_def
            tangents = [
                pick(t) for t, o in zip(stacks, out_leaves) if _differentiable(o)
            ]
            return out_leaves, tangents

        def loop(leaves, stack):
            return run(
                (
                    jtu.tree_unflatten(treedef, leaves),
                    jtu.tree_unflatten(treedef, stack),
                )
            )

        def forward(*args):
            stack = [None] * len(flat)
            for i, t in zip(chosen, args[len(flat) :]):
                stack[i] = t[None]
            return split(*loop(args[: len(flat)], stack), lambda t: t[0])

        def columns(*leaves):
            d = sum(sizes)
            stack, start = [None] * len(flat), 0
            for i, event, m in zip(chosen, events, sizes):
                leaf = leaves[i]
                block = jnp.eye(m, dtype=leaf.dtype).reshape(m, *event)
                if lane_leading[i]:
                    block = jnp.broadcast_to(block[:, None], (m, *leaf.shape))
                stack[i] = jnp.zeros((d, *leaf.shape), leaf.dtype)
                stack[i] = stack[i].at[start : start + m].set(block)
                start += m
            return split(*loop(leaves, stack), lambda c: c)

        def contract(cols, tangents):
            coefficients = []
            for i, t, m in zip(chosen, tangents, sizes):
                if lane_leading[i]:
                    coefficients.append(jnp.reshape(t, (n, m)).T)
                else:
                    coefficients.append(
                        jnp.broadcast_to(jnp.reshape(t, (m, 1)), (m, n))
                    )
            coefficients = jnp.concatenate(coefficients, axis=0)
            return [
                jnp.einsum("dn...,dn->n...", c, coefficients.astype(c.dtype))
                for c in cols
            ]

        out_leaves, tangents = joint_jvp(
            forward,
            columns,
            contract,
            flat,
            [flat_tangent[i] for i in chosen],
            _SECOND_ORDER,
        )
        tangents = iter(tangents)
        out_tangent = [
            next(tangents) if _differentiable(o) else _zero_tangent(o)
            for o in out_leaves
        ]
        return (
            jtu.tree_unflatten(outputs["def"], out_leaves),
            jtu.tree_unflatten(outputs["def"], out_tangent),
        )

    def primal(self, per_lane: bool):
        if per_lane not in self._primals:
            self._primals[per_lane] = self._primal(per_lane)
        return self._primals[per_lane]

    def tangents(self, per_lane: bool, key, mask):
        if (per_lane, key) not in self._tangents:
            self._tangents[per_lane, key] = self._with_tangents(per_lane, key, mask)
        return self._tangents[per_lane, key]

    def _with_tangents(self, per_lane: bool, key, mask):
        def body(args):
            dyn, stack = args
            variable, constant = eqx.partition(dyn, mask)

            def one(tangent):
                def run(v):
                    return self.call(eqx.combine(v, constant), per_lane, True)

                return jax.jvp(run, (variable,), (tangent,))

            k = jtu.tree_leaves(stack)[0].shape[0]
            if k == 1:
                # one tangent (`jax.jvp`, and the stack's start under `jax.jacfwd`):
                # no vmap, so no batched copy of the loop is traced for it
                out, out_one = one(jtu.tree_map(lambda t: t[0], stack))
                out_stack = jtu.tree_map(lambda t: t[None], out_one)
            else:
                out, out_stack = jax.vmap(one, out_axes=(None, 0))(stack)
            # integer outputs (modes, counts) have no tangent: zeros of their dtype
            out_stack = jtu.tree_map(
                lambda t, o: (
                    t if _differentiable(o) else jnp.zeros((k, *o.shape), o.dtype)
                ),
                out_stack,
                out,
            )
            return out, out_stack

        with_tangents = custom_vmap(body)

        @with_tangents.def_vmap
        def rule(size, in_batched, args):
            (batched,) = in_batched
            dyn, stack = args
            b_dyn, b_stack = batched
            if _any(b_dyn[2]) or _any(b_stack[2]):
                axes = jtu.tree_map(lambda b: 0 if b else None, batched)
                out = jax.vmap(body, in_axes=(axes,))(args)
                return out, _all_true(out)
            if _any(b_dyn):
                # the primal is vmapped: its axis joins the lanes, in the tangents too
                joined, n, joined_per_lane = self._joined(dyn, b_dyn, size, per_lane)
                s_system, s_lanes, s_shared = stack
                b_system, b_lanes, _ = b_stack
                s_lanes = jtu.tree_map(
                    lambda a, b: _join_lanes(a, b, size, axis=1), s_lanes, b_lanes
                )
                if per_lane:
                    s_system = jtu.tree_map(
                        lambda a, b: _join_lanes(a, b, size, axis=1), s_system, b_system
                    )
                elif joined_per_lane:
                    s_system = jtu.tree_map(
                        lambda a, b: _spread_to_lanes(a, b, size, n, axis=1),
                        s_system,
                        b_system,
                    )
                inner = self.tangents(joined_per_lane, key, mask)
                out, out_stack = inner((joined, (s_system, s_lanes, s_shared)))
                out = jtu.tree_map(lambda a: _split_lanes(a, size), out)
                out_stack = jtu.tree_map(
                    lambda a: _split_lanes(a, size, axis=1), out_stack
                )
                return (out, out_stack), (_all_true(out), _all_true(out_stack))
            # only the tangents are vmapped (jax.jacfwd): they join the stack, and
            # the primal runs once
            merged = jtu.tree_map(lambda a, b: _join_lanes(a, b, size), stack, b_stack)
            out, out_stack = self.tangents(per_lane, key, mask)((dyn, merged))
            out_stack = jtu.tree_map(lambda a: _split_lanes(a, size), out_stack)
            not_batched = jtu.tree_map(lambda _: False, out)
            return (out, out_stack), (not_batched, _all_true(out_stack))

        @jax.custom_jvp
        def first_order_only(args):
            return with_tangents(args)

        @first_order_only.defjvp
        def _second_order(primals, tangents):
            raise NotImplementedError(_SECOND_ORDER)

        return first_order_only


def batched_call(native: Callable, system, lanes: tuple, shared: tuple, per_lane: bool):
    """`native(system, *lanes, *shared, per_lane, with_tangents)` with the batching
    and JVP rules of this module (module docstring). `with_tangents` (static) tells
    `native` whether it is being run by `jax.jvp` (inside the rule for a stack of
    tangents), so that it can compile that loop another way."""
    dyn, static = eqx.partition((system, lanes, shared), eqx.is_array)
    return _Entry(native, static).primal(per_lane)(dyn)
