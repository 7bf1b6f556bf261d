"""Run-time numbers as traced values, so that a new value reuses a compiled kernel.

`equinox.filter_jit` traces array leaves and treats everything else, Python floats
included, as static: a kernel given `rtol=1e-9` after `rtol=1e-10` would compile
again (5-30 s). The jit entries of jaxwheel pass their run-time numbers (tolerances,
times, bounds, parameters) through these casts first. Python ints and bools stay
static: they are loop counts, buffer sizes and switches of the program itself.
"""

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np


def traced_float(value):
    """`value` as a float array (a no-op for a traced value)."""
    return jnp.asarray(value, dtype=jnp.result_type(float))


def traced_int(value):
    """`value` as an int32 array (a no-op for a traced value)."""
    return jnp.asarray(value, dtype=jnp.int32)


def traced_numbers(tree):
    """Every Python float leaf of `tree` (not a bool, not an int) as a float array."""
    return jtu.tree_map(
        lambda leaf: traced_float(leaf) if isinstance(leaf, float) else leaf, tree
    )


def as_float_leaves(tree):
    """Every numeric leaf of `tree` (Python numbers and arrays, not bools) as a float
    array: the form parameters are differentiated in."""
    return jtu.tree_map(
        lambda leaf: (
            traced_float(leaf)
            if isinstance(leaf, float | int | np.ndarray | jax.Array)
            and not isinstance(leaf, bool)
            else leaf
        ),
        tree,
    )
