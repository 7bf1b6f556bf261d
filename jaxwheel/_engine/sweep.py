"""A chunked driver for batched runs too large for memory in one call."""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .simulate import broadcast_lanes
from .system import Parameters


def sweep(
    fn: Callable[[Parameters, Any], Any],
    params: Parameters,
    x0,
    *,
    chunk_size: int = 256,
    progress: bool = True,
    on_chunk: Callable[[int, Any], None] | None = None,
    description: str = "sweep",
):
    r"""Run `fn(params_chunk, x0_chunk)` over a large batch in chunks of lanes.

    `params` and `x0` (shape `(*batch, 4)`) are broadcast to a common batch shape and
    flattened into lanes; each chunk of `chunk_size` lanes is one call of `fn` (e.g.
    `functools.partial(jaxwheel.poincare, transient=300.0, n_points=50,
    throw=False)`), which must return a pytree of arrays with a leading lane axis.
    The last chunk is padded to the same size, so all chunks share one compilation.
    Results are moved to host memory chunk by chunk and concatenated in order.

    **Arguments:**

    - `fn`: `fn(params_chunk, x0_chunk)`, both with one leading lane axis of length
        `chunk_size`.
    - `params`: a [`jaxwheel.WheelsetParams`][] with batch axes.
    - `x0`: initial states, shape `(*batch, 4)` (broadcast against `params`).
    - `chunk_size`: lanes per call; memory grows linearly with it.
    - `progress`: show a `tqdm` progress bar (lanes done).
    - `on_chunk`: called as `on_chunk(index, result)` after each chunk, for example to
        write finished work to disk so that an interruption loses nothing finished.
    - `description`: the progress bar's label.

    **Returns:** the concatenated result with leading axes `batch`, as numpy arrays
    (the pytree structure of `fn`'s output).

    **Example:**

    ```python
    import functools as ft, jax.numpy as jnp, jaxwheel as jw
    run = ft.partial(jw.poincare, transient=100.0, n_points=20, throw=False)
    speeds = jnp.linspace(50.0, 65.0, 4096)
    sec = jw.sweep(run, jw.WheelsetParams(speed=speeds), [0.01, 0, 0, 0])
    ```
    """
    if int(chunk_size) != chunk_size or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size}.")
    batch, n, flat_params, flat_x0 = broadcast_lanes(params, x0)
    chunks = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=description, unit="lane")
    for index, start in enumerate(range(0, n, chunk_size)):
        stop = min(start + chunk_size, n)
        take = jnp.minimum(jnp.arange(start, start + chunk_size), n - 1)
        p_chunk = jax.tree_util.tree_map(lambda leaf: leaf[take], flat_params)
        out = fn(p_chunk, flat_x0[take])
        out = jax.tree_util.tree_map(lambda a: np.asarray(a)[: stop - start], out)
        if on_chunk is not None:
            on_chunk(index, out)
        chunks.append(out)
        if bar is not None:
            bar.update(stop - start)
    if bar is not None:
        bar.close()
    joined = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *chunks)
    return jax.tree_util.tree_map(lambda a: a.reshape(batch + a.shape[1:]), joined)
