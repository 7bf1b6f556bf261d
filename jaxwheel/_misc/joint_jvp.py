r"""A JVP computed jointly with its primal, which a linearization takes in columns.

A `jax.custom_jvp` rule that runs a `while_loop` over the primal and the tangents
together,

$$(p, \dot p) \mapsto \bigl(\Phi(p),\ D\Phi(p)\,\dot p\bigr),$$

is forward mode at its cheapest (one loop, as many tangents as directions), but a
linearization (`jax.grad`, `jax.vjp`, `jax.linearize`) cannot use it: partial
evaluation keeps the primal apart from the tangents, and the loop mixes them. The
linearizable form runs the loop with one tangent $e_j$ per component of the
differentiated inputs and contracts,

$$\dot\Phi = \sum_j \frac{\partial\Phi}{\partial u_j}\,\dot u_j,$$

whose columns depend on the primal only. Which form is wanted is known only where the
rule is used, not where it is traced: JAX traces a rule once into a jaxpr for both
modes whenever a jit lies between the differentiation and the rule (`jax.grad(
jax.jit(f))`, and every jit inside the library). So the rule binds `joint_jvp`, one
primitive that carries both: forward mode, batching and lowering see the joint form
(a jaxpr, lowered as a call, so the compiled program is the joint loop's); partial
evaluation with unknown tangents computes the columns on the known side and stages
only the contraction. JAX internals (the primitive's rules) are guarded: without them
the joint form is called directly, as before.
"""

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp


def _closed(fun: Callable, args: Sequence):
    # `fun`'s jaxpr at the shapes of `args` (its constants as leading inputs), and
    # the shapes of its outputs
    from jax._src import core
    from jax._src.interpreters import partial_eval as pe

    avals = [jax.ShapeDtypeStruct(jnp.shape(a), jnp.result_type(a)) for a in args]
    closed, shapes = jax.make_jaxpr(fun, return_shape=True)(*avals)
    jaxpr = core.ClosedJaxpr(pe.convert_constvars_jaxpr(closed.jaxpr), ())
    return jaxpr, list(closed.consts), shapes


def _primitive():
    from jax._src import core, dispatch
    from jax._src.interpreters import ad, batching, mlir, partial_eval as pe
    from jax.extend.core import Primitive

    prim = Primitive("jaxwheel_joint_jvp")
    prim.multiple_results = True
    prim.def_impl(
        lambda *args, **params: dispatch.apply_primitive(prim, *args, **params)
    )
    prim.def_effectful_abstract_eval(
        lambda *avals, jaxpr, **_: (jaxpr.out_avals, jaxpr.effects)
    )

    def lower(ctx, *args, jaxpr, **_):
        # a call of the joint jaxpr, which XLA inlines: the joint loop's program
        return mlir.core_call_lowering(ctx, *args, name="joint_jvp", call_jaxpr=jaxpr)

    mlir.register_lowering(prim, lower)

    def jvp(primals, tangents, *, second_order, **_):
        raise NotImplementedError(second_order)

    ad.primitive_jvps[prim] = jvp

    def batch(axis_data, args, dims, *, jaxpr, columns, contract, **params):
        n_const, n_primal, n_out = (
            params["n_const"],
            params["n_primal"],
            params["n_out"],
        )
        primal_axes = dims[n_const : n_const + n_primal]
        tangent_axes = dims[n_const + n_primal :]
        size = axis_data.size
        # The layout a linearization's columns and contraction will give: a batched
        # primal batches every output (columns' vmap), batched tangents alone every
        # output tangent (the contraction's vmap), nothing batched nothing (a while
        # loop's first pass): what is not forced must come out unbatched.
        primal_batched = any(d is not None for d in primal_axes)
        tangent_batched = any(d is not None for d in tangent_axes)
        n_tangent = len(jaxpr.out_avals) - n_out
        natural = batching.zero_if_mapped
        column_axis = None
        if primal_batched:
            out_axes = [0] * (n_out + n_tangent)
            columns = jax.vmap(columns, in_axes=list(primal_axes), axis_size=size)
            column_axis = 0
        elif tangent_batched:
            out_axes = [natural] * n_out + [0] * n_tangent
        else:
            out_axes = [natural] * (n_out + n_tangent)
        if primal_batched or tangent_batched:
            contract = jax.vmap(
                contract, in_axes=(column_axis, list(tangent_axes)), axis_size=size
            )
        closed, batched = batching.batch_jaxpr_axes(jaxpr, axis_data, dims, out_axes)
        unforced = [a is natural for a in out_axes]
        if any(b and u for b, u in zip(batched, unforced)):
            # not met: the joint run's own batching rules give this layout
            raise NotImplementedError(params["second_order"])
        new_jaxpr = core.ClosedJaxpr(pe.convert_constvars_jaxpr(closed.jaxpr), ())
        params.update(n_const=len(closed.consts) + n_const)
        outs = prim.bind(
            *closed.consts,
            *args,
            jaxpr=new_jaxpr,
            columns=columns,
            contract=contract,
            **params,
        )
        return outs, [0 if b else None for b in batched]

    batching.fancy_primitive_batchers[prim] = batch

    def partial_eval(trace, *tracers, **params):
        known = [t.pval.get_known() for t in tracers]
        if all(k is not None for k in known):
            return [trace.new_const(o) for o in prim.bind(*known, **params)]
        columns, contract = params["columns"], params["contract"]
        n_const, n_primal = params["n_const"], params["n_primal"]
        primals = known[n_const : n_const + n_primal]
        if any(p is None for p in primals):  # not a linearization: no known primal
            raise NotImplementedError(params["second_order"])
        out, cols = columns(*primals)
        with core.set_current_trace(trace):
            tangents = contract(cols, list(tracers[n_const + n_primal :]))
        return [trace.new_const(o) for o in out] + [
            trace.to_jaxpr_tracer(t) for t in tangents
        ]

    pe.custom_partial_eval_rules[prim] = partial_eval
    return prim


try:
    _JOINT_JVP = _primitive()
except Exception:  # another JAX's internals: the joint form, called directly
    _JOINT_JVP = None


def joint_jvp(
    forward: Callable,
    columns: Callable,
    contract: Callable,
    primals: Sequence[jax.Array],
    tangents: Sequence[jax.Array],
    second_order: str,
) -> tuple[list, list]:
    r"""`forward(*primals, *tangents)`, a pair of lists (the outputs, and the
    tangents of the differentiable ones), as one primitive that a linearization
    evaluates as `out, contract(cols, tangents)` with `out, cols =
    columns(*primals)` (module docstring): `columns` and `contract` must give
    `forward`'s values, `contract` linear in the tangents. A JVP of it (a second
    derivative) raises `NotImplementedError(second_order)`."""
    args = [*primals, *tangents]
    if _JOINT_JVP is None:
        return forward(*args)
    jaxpr, consts, (out, _) = _closed(forward, args)
    flat = _JOINT_JVP.bind(
        *consts,
        *args,
        jaxpr=jaxpr,
        columns=columns,
        contract=contract,
        n_const=len(consts),
        n_primal=len(primals),
        n_out=len(out),
        second_order=second_order,
    )
    return flat[: len(out)], flat[len(out) :]
