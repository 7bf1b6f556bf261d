"""How jaxwheel's analyses are compiled: `analysis_jit`, an `equinox.filter_jit` that
asks XLA:CPU for its classic (LLVM IR) fusion emitters instead of its MLIR ones.

The analyses (shooting, periodic orbits, the critical speed, continuation, the Hopf
tools, tuning) run one to a few lanes of the event loop with forward-mode tangents,
and on a CPU their first call is mostly XLA compiling. Measured on the 2-core machine,
one core, the same program each way (classic / MLIR emitters): `hunting_cycle`
compiled in 28.3 / 43.9 s and ran in 0.113 / 0.155 s; `critical_speed` 40.0 / 49.5 s
and 0.37 / 0.57 s; a scalar `simulate` 3.1 / 8.1 s. Batched integration is left to
XLA's default (`simulate`, `poincare`, `diagram`): there the MLIR emitters run
faster (8 lanes: 8.7 against 15.2 ms per lane; 64 lanes: 3.1 against 3.5). One
lane of the loop called eagerly, not under a `jax.vmap` of its start or parameters (a
`simulate`, `poincare` or `return_map` of one start, and their `jax.jacfwd`), takes
the classic emitters too (`jaxwheel._engine.integrate`, `unbatched`): its first call
ran in 5.6 against 8.7 s (`poincare`) and 16.1 against 22.8 s (`jax.jacfwd` of
`return_map`), tracing included, and then runs alike.

The two emitters round differently in the last bits (the same program, the same
operations, other instructions), so a result computed both ways agrees to its
tolerance, not bitwise. `JAXWHEEL_FUSION_EMITTERS=1` keeps XLA's default everywhere;
an XLA without the option (a GPU build ignores it, a future one may drop it) gets its
default too.

The same kernels are compiled without XLA's reshape mover. In the loop with tangents
the state components are slices of a stack of tangents, and the mover carries the
slices' reshapes one elementwise operation further through the vector field per
round of XLA's simplification pipeline, so that the pipeline (a fixed point of
algsimp, DCE, the mover and others) runs to its cap of 25 rounds, 40 % of the HLO
pass time of a first `hunting_cycle`. Without the mover it ends after 14 rounds.
Measured side by side (one process per core, cores swapped): the HLO passes of a
first `hunting_cycle` took 5.6 and 5.2 s against 9.8 and 7.2 s with the mover,
`critical_speed`'s 11.5 against 17.4 s; the results of `hunting_cycle`, `jax.jacfwd`
of `return_map`, `periodic_orbit`, `critical_speed`, `boundary_hopf` and `simulate`
were bitwise the same (the mover moves reshapes, not arithmetic).
`JAXWHEEL_RESHAPE_MOVER=1` keeps the mover.

JAX takes no compiler options for a jit it stages into its own linearization, which
is what an eager `jax.grad`, `jax.vjp` or `jax.linearize` does with the kernel. There
`analysis_jit` compiles one top-level kernel with the options instead: the primal and
the columns of its linear map in the (at most 64) components with nonzero tangents,
which the analyses' `jax.custom_jvp` rules compute anyway (`_linearized_call`). Measured
on one core, a fresh process each, one after the other: the first `jax.grad` of the
hunting-cycle amplitude took 22.4 and 26.8 s against 51.2 and 52.5 s through JAX's
linearization, later calls 0.17-0.18 against 0.19-0.33 s; of the Hopf speed 10.3 and
10.8 s against 23.7 and 21.9 s.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .environment import switched_on


_CLASSIC = {"xla_cpu_use_fusion_emitters": False}
_NO_RESHAPE_MOVER = {"xla_disable_hlo_passes": "reshape-mover"}  # module docstring


def _accepted(options: dict) -> bool:
    # whether this XLA compiles a trivial program with `options`
    try:
        jax.jit(lambda x: x + 1, compiler_options=options).lower(
            jnp.zeros(())
        ).compile()
    except Exception:  # an option this XLA does not know
        return False
    return True


@functools.cache
def analysis_compiler_options() -> dict:
    """The XLA options of `analysis_jit`: the classic CPU emitters where this XLA
    knows the option, and no reshape mover (module docstring), unless
    `JAXWHEEL_FUSION_EMITTERS` asks for XLA's defaults; `JAXWHEEL_RESHAPE_MOVER`
    keeps the mover."""
    if switched_on("JAXWHEEL_FUSION_EMITTERS"):
        return {}
    options = dict(_CLASSIC) if _accepted(_CLASSIC) else {}
    if not switched_on("JAXWHEEL_RESHAPE_MOVER"):
        options.update(_NO_RESHAPE_MOVER)
    return options


def _reaches_eval(trace) -> bool:
    # JAX takes compiler options only for a jit it compiles itself: called eagerly,
    # or under eager `jax.vmap`/`jax.jvp` (their rules bind the jit again one level
    # up); staged into an outer jit, a `jax.grad` or anything else, not
    from jax._src import core
    from jax._src.interpreters import ad, batching

    while isinstance(trace, (ad.JVPTrace, batching.BatchTrace)):
        trace = trace.parent_trace
    return isinstance(trace, core.EvalTrace)


def _top_level() -> bool:
    try:
        from jax._src import core

        return _reaches_eval(core.trace_ctx.trace)
    except Exception:  # another JAX's internals: no options
        return False


def _eager_linearize():
    # the trace of an eager `jax.grad`/`jax.vjp`/`jax.linearize` (one whose parent
    # compiles at top level), or None
    try:
        from jax._src import core
        from jax._src.interpreters import ad

        trace = core.trace_ctx.trace
        if (
            isinstance(trace, ad.LinearizeTrace)
            and _reaches_eval(trace.parent_trace)
            and hasattr(trace, "to_primal_tangent_pair")
            and hasattr(trace, "tangent_trace")
            and hasattr(ad, "maybe_linearize_tracer")
        ):
            return trace
    except Exception:  # another JAX's internals: JAX's own linearization
        pass
    return None


def unbatched(tree) -> bool:
    """Whether no array of `tree` carries a batch axis of an enclosing `jax.vmap`,
    looking through forward-mode tangents (`jax.jacfwd` batches only the tangents:
    its primal is not batched)."""
    try:
        from jax._src.interpreters import ad, batching

        for leaf in jax.tree.leaves(tree):
            while isinstance(leaf, ad.JVPTracer):
                leaf = leaf.primal
            if isinstance(leaf, batching.BatchTracer):
                return False
        return True
    except Exception:  # another JAX's internals: treat as batched (the default)
        return False


class _AnalysisJit:
    # two filter_jits, made at first use (so that importing jaxwheel compiles
    # nothing): with the options where JAX compiles the call itself, plain where
    # the call is staged into an outer computation
    def __init__(self, fun, bounded: bool = True):
        functools.update_wrapper(self, fun)
        self._fun = fun
        self._bounded = bounded
        self._jits = {}

    def _get(self, top: bool):
        if top not in self._jits:
            options = analysis_compiler_options() if top else {}
            self._jits[top] = eqx.filter_jit(self._fun, compiler_options=options)
        return self._jits[top]

    def __call__(self, *args, **kwargs):
        trace = _eager_linearize()
        if trace is not None:
            out = _linearized_call(self, trace, args, kwargs)
            if out is not _UNHANDLED:
                return out
        return self._get(_top_level())(*args, **kwargs)

    def __getattr__(self, name):  # `_cached`, `lower`: those of the eager filter_jit
        if name.startswith("__") or name in ("_fun", "_jits"):
            raise AttributeError(name)
        return getattr(self._get(True), name)


_UNHANDLED = object()
_MAX_COLUMNS = 64  # beyond, reverse mode through JAX's own linearization


def _primal_and_columns(fun, mask, args, kwargs):
    # `fun(*args, **kwargs)` and the columns of its linear map in the leaves that
    # `mask` marks (stacked along a leading axis per inexact output leaf)
    leaves, treedef = jax.tree.flatten((args, kwargs))
    where = [i for i, m in enumerate(mask) if m]

    def f(*x):
        new = list(leaves)
        for i, xi in zip(where, x):
            new[i] = xi
        a, k = jax.tree.unflatten(treedef, new)
        return eqx.partition(fun(*a, **k), eqx.is_inexact_array)  # (diff, rest)

    x = [leaves[i] for i in where]
    sizes = [int(jnp.size(xi)) for xi in x]
    offsets = np.cumsum([0] + sizes)
    diff, f_lin, rest = jax.linearize(f, *x, has_aux=True)

    def column(e):
        return f_lin(
            *(
                e[o : o + s].reshape(jnp.shape(xi)).astype(xi.dtype)
                for o, s, xi in zip(offsets, sizes, x)
            )
        )

    basis = jnp.eye(int(offsets[-1]), dtype=jnp.result_type(*x))
    return diff, rest, jax.vmap(column)(basis)


@functools.cache
def _columns_jit():
    return eqx.filter_jit(
        _primal_and_columns, compiler_options=analysis_compiler_options()
    )


def _linearized_call(kernel: _AnalysisJit, trace, args, kwargs):
    r"""`kernel(*args, **kwargs)` under an eager linearization, with the analysis
    options.

    JAX stages a jit met under `jax.grad`/`jax.vjp`/`jax.linearize` into a
    linearization of its own and refuses compiler options there, so an eager
    `jax.grad` of an analysis would compile its kernel with XLA's defaults (the MLIR
    emitters and the reshape mover: 20-30 s of LLVM code generation for the
    hunting-cycle amplitude). Instead the primal $y = f(x)$ and the columns
    $\partial y/\partial x_j$ of its linear map in the $d$ components with nonzero
    tangents are computed in one top-level kernel with the options (the analyses'
    `jax.custom_jvp` rules compute those columns anyway), and JAX is handed
    $\dot y = \sum_j (\partial y/\partial x_j)\,\dot x_j$, linear in the tangents,
    which it transposes for `jax.grad`. With nothing to differentiate, the primal
    kernel; beyond `_MAX_COLUMNS` components, JAX's own linearization, unless the
    kernel is `bounded=False` (`analysis_jit`)."""
    from jax._src import core
    from jax._src.interpreters import ad

    leaves, treedef = jax.tree.flatten((args, kwargs))
    primals, tangents, mask = [], [], []
    for leaf in leaves:
        if eqx.is_array(leaf):
            p, t = trace.to_primal_tangent_pair(leaf)
        else:
            p, t = leaf, None
        nonzero = t is not None and type(t) is not ad.Zero
        primals.append(p)
        tangents.append(t)
        mask.append(nonzero)
    d = sum(int(jnp.size(p)) for p, m in zip(primals, mask) if m)
    if d > _MAX_COLUMNS and kernel._bounded:
        return _UNHANDLED
    a, k = jax.tree.unflatten(treedef, primals)
    with core.set_current_trace(trace.parent_trace):
        if d == 0:  # constants to the linearization
            return kernel._get(True)(*a, **k)
        diff, rest, cols = _columns_jit()(kernel._fun, tuple(mask), a, k)
    out_leaves, out_def = jax.tree.flatten(diff)
    col_leaves = jax.tree.leaves(cols)
    with core.set_current_trace(trace.tangent_trace):
        dx = jnp.concatenate([jnp.ravel(t) for t, m in zip(tangents, mask) if m])
        dy = [
            jnp.tensordot(dx, c, axes=1).astype(y.dtype)
            for y, c in zip(out_leaves, col_leaves)
        ]
    tracers = [
        ad.maybe_linearize_tracer(trace, y, True, t) for y, t in zip(out_leaves, dy)
    ]
    return eqx.combine(jax.tree.unflatten(out_def, tracers), rest)


def analysis_jit(fun=None, *, bounded: bool = True):
    """`equinox.filter_jit(fun)`, compiled with `analysis_compiler_options()` where
    JAX compiles the call itself (eagerly, or under an eager `jax.vmap` or
    `jax.jvp`/`jax.jacfwd`) and, as primal and columns, under an eager `jax.grad`,
    `jax.vjp` or `jax.linearize` (`_linearized_call`); staged into an outer
    `jax.jit`, the outer compile's options apply, as for any nested jit.
    `bounded=False` takes the columns for any number of components: for a kernel
    that JAX's own linearization cannot differentiate (the event loop's)."""
    if fun is None:
        return functools.partial(analysis_jit, bounded=bounded)
    return _AnalysisJit(fun, bounded)
