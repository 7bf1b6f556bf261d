"""`simulate`: the Filippov system integrated to a fixed time."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._misc.custom_types import ArrayLike, Float
from .integrate import _Options, run_lanes
from .solution import RESULTS, Stats, Trajectory
from .solver import EventDrivenSolver
from .system import (
    AbstractFilippovSystem,
    as_system,
    CHOOSE_MODE,
    Parameters,
    state_size,
)


# Outside these the error estimate means nothing: below, rounding dominates the
# estimate (and the step collapses); above, a diverging run still passes it.
RTOL_RANGE = (1e-14, 1e-3)
ATOL_RANGE = (1e-16, 1e-3)


def _check_tolerances(rtol, atol):
    """Tolerances in their ranges; a ValueError naming the parameter. Traced ones
    (under the caller's `jit`) pass unchecked."""
    for name, value, (low, high) in (
        ("rtol", rtol, RTOL_RANGE),
        ("atol", atol, ATOL_RANGE),
    ):
        if isinstance(value, jax.core.Tracer):
            continue
        value = _check_number(name, value)
        if not (low <= value <= high):
            raise ValueError(f"{name} must be in [{low:g}, {high:g}], got {value!r}.")


def _check_number(name, value):
    """`float(value)` for a real number, else a ValueError naming `name`."""
    if isinstance(value, str | bytes) or np.iscomplexobj(value):
        raise ValueError(f"{name} must be a real number, got {value!r}.")
    try:
        return float(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a real number, got {value!r}.") from error


def _check_time(name, value, *, low=None, allow_equal=False):
    """A finite time, optionally above (or at) `low`; a ValueError naming `name`.
    Traced times (differentiated, or under jit) pass unchecked."""
    if isinstance(value, jax.core.Tracer) or isinstance(low, jax.core.Tracer):
        return value
    value = _check_number(name, value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}.")
    if low is not None and (value < low or (value == low and not allow_equal)):
        relation = ">=" if allow_equal else ">"
        raise ValueError(f"{name} must be {relation} {low!r}, got {value!r}.")
    return value


def _real_array(name, value):
    """`value` as a NumPy array of real numbers, or `None` if it is traced; a
    ValueError naming `name` for anything else (strings, objects)."""
    try:
        array = np.asarray(value)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be an array of numbers: {error}") from error
    if array.dtype.kind not in "biuf":
        raise ValueError(
            f"{name} must be an array of real numbers, got dtype {array.dtype} "
            f"({np.ravel(array)[:4].tolist()}...)."
        )
    return array


def _check_state(x0, name="x0", size=4, *, throw=True):
    """Shape, dtype and finiteness of initial states. With `throw=False` a non-finite
    lane is left to the loop, which marks it `nonfinite_state` (the others run)."""
    value = _real_array(name, x0)
    if value is None:
        if throw:
            x0 = eqx.error_if(x0, ~jnp.all(jnp.isfinite(x0)), f"{name} must be finite.")
        return x0
    if value.shape[-1:] != (size,):
        raise ValueError(
            f"{name} must have a last axis of size {size}, got shape {value.shape}."
        )
    if throw and not np.all(np.isfinite(value)):
        if value.ndim == 1:
            raise ValueError(f"{name} must be finite, got {value}.")
        bad = np.argwhere(~np.all(np.isfinite(value), axis=-1))
        lanes = ", ".join(str(tuple(int(i) for i in b)) for b in bad[:5])
        raise ValueError(
            f"{name} must be finite: {len(bad)} of its {value.shape[:-1]} states are "
            f"not, at index {lanes}{', ...' if len(bad) > 5 else ''} (throw=False "
            "runs the others and marks these nonfinite_state)."
        )
    return x0


def _check_save_times(ts, t0, t1, dtype):
    """Save times as a 1-D array, finite, strictly increasing, inside [t0, t1]."""
    if ts is None:
        return jnp.zeros((0,), dtype)
    if np.ndim(ts) != 1:
        raise ValueError(f"ts must be one-dimensional, got shape {np.shape(ts)}.")
    concrete = _real_array("ts", ts)
    save_ts = jnp.asarray(ts, dtype=dtype)
    if concrete is None:
        return save_ts
    if not np.all(np.isfinite(concrete)):
        raise ValueError(f"ts must be finite, got {concrete}.")
    if concrete.size and (
        np.any(np.diff(concrete) <= 0) or concrete[0] < t0 or concrete[-1] > t1
    ):
        raise ValueError(
            f"ts must be strictly increasing and inside [t0, t1] = [{t0}, {t1}]."
        )
    return save_ts


def _check_positive_int(name, value):
    if isinstance(value, jax.core.Tracer):
        return
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if not (isinstance(value, float | np.floating) and float(value).is_integer()):
            raise ValueError(f"{name} must be a positive integer, got {value!r}.")
    if value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}.")


def as_results(code) -> RESULTS:
    """Wrap an integer result-code array as a `RESULTS` item."""
    return eqx.tree_at(lambda r: r._value, RESULTS.successful, jnp.asarray(code))


def maybe_throw(result: RESULTS, token, throw: bool):
    """Raise (at runtime, inside jit too) the message of the first failed lane."""
    if not throw:
        return token
    code = jnp.ravel(result._value)
    failed = code != 0
    first = code[jnp.argmax(failed)]
    return eqx.branched_error_if(
        token, jnp.any(failed), first, RESULTS._index_to_message
    )


def broadcast_lanes(params: Parameters, x0):
    """Broadcast batched parameters and states to a common batch shape and flatten
    both to lanes (the one place the parameters meet the states' batch).

    **Returns:** `(batch, n, flat_params, flat_x0)`: the common batch shape, the
    number of lanes $n$, the parameters with every leaf of shape `(n,)` and the
    states, shape `(n, d)` (`d = x0.shape[-1]`)."""
    x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
    leaves = jax.tree_util.tree_leaves(params)
    batch = jnp.broadcast_shapes(*(jnp.shape(leaf) for leaf in leaves), x0.shape[:-1])
    n = int(np.prod(batch, dtype=int))
    flat_params = jax.tree_util.tree_map(
        lambda leaf: jnp.broadcast_to(leaf, batch).reshape(n), params
    )
    flat_x0 = jnp.broadcast_to(x0, batch + x0.shape[-1:]).reshape((n,) + x0.shape[-1:])
    return batch, n, flat_params, flat_x0


def broadcast_inputs(params: Parameters, x0, *, check: bool = True):
    """Broadcast parameters and states to a common batch shape, flattened to lanes.

    **Returns:** `(batch, n, system, flat_x0, system_per_lane)`: a wheelset's
    parameters become one `WheelsetSystem` lane each; any other
    `AbstractFilippovSystem` is shared by all lanes (the batch comes from `x0`)."""
    x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
    if isinstance(params, AbstractFilippovSystem):
        batch = x0.shape[:-1]
        n = int(np.prod(batch, dtype=int))
        return batch, n, params, x0.reshape(n, x0.shape[-1]), False
    batch, n, flat_params, flat_x0 = broadcast_lanes(params, x0)
    system = as_system(flat_params, check=check)
    return batch, n, system, flat_x0.reshape(n, x0.shape[-1]), True


def simulate(
    params: Parameters,
    x0: Float[ArrayLike, "*batch 4"],
    t1: float,
    *,
    t0: float = 0.0,
    ts: Float[ArrayLike, " nsave"] | None = None,
    rtol: float = 1e-7,
    atol: float = 1e-7,
    solver: EventDrivenSolver = EventDrivenSolver(),
    dt0: float | None = None,
    max_steps: int = 1_000_000,
    max_events: int = 4096,
    throw: bool = True,
) -> Trajectory:
    r"""Integrate the wheelset's Filippov system from `x0` at `t0` to `t1`.

    Inside each mode the smooth field ($f_+$, $f_-$ or the stick field) is integrated by
    `solver`; every mode change (arrival on $\Sigma = \{\dot y = 0\}$, entry into
    stick when $|R| < F_s$ there, exit from stick when $|R|$ reaches $F_s$) is located
    on the dense output and the run restarts in the new mode (see
    [`jaxwheel.EventDrivenSolver`][]). Starting on $\Sigma$ picks the mode by the same
    rules. The result is differentiable with respect to `params`, `x0` and `t1`,
    including the switch-time sensitivities, in forward mode (`jax.jvp`,
    `jax.jacfwd`) and in reverse mode (`jax.grad`, `jax.vjp`, `jax.jacrev`; these
    run the loop with one tangent per differentiated component, with jits on
    either side, see `jaxwheel._engine.batching`). Second derivatives
    through the loop raise `NotImplementedError` (the switch times' derivatives are
    exact to first order only).

    $$\dot x = f_{s(t)}(x),\qquad s \in \{+1, -1, 0\},$$

    with $f_{\pm 1} = f_\pm$ off $\Sigma$ and $f_0$ the stick field (see
    [`jaxwheel.mode_field`][]), $s$ switching by the Filippov rules of
    [`jaxwheel.classify_on_sigma`][].

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][] (leaves may carry batch axes), or any
        [`jaxwheel.AbstractFilippovSystem`][] (shared by all lanes).
    - `x0`: initial state `[y, ydot, psi, psidot]`, shape `(*batch, 4)`; broadcast
        against the parameters' batch shape. Batched inputs run as lanes of one loop
        (the fast way to sweep: prefer this to wrapping `simulate` in `jax.vmap`).
    - `t1`: end time (> `t0`).
    - `ts`: increasing save times in `[t0, t1]` (default: none, only the final state).
    - `rtol`, `atol`: tolerances of the step-size controller, in (0, 1).
    - `solver`: the algorithm and its knobs.
    - `dt0`: initial step (default: Hairer's estimate).
    - `max_steps`, `max_events`: limits per lane; exhausting one is a failure with a
        message naming the limit. `max_events` is also the size of the event record.
    - `throw`: raise on failure; with `False` failures are reported per lane in
        `result` and the other lanes finish normally.

    **Returns:** a [`jaxwheel.Trajectory`][].

    **Example:**

    ```python
    import jaxwheel as jw
    traj = jw.simulate(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0], 5.0,
                       ts=jnp.linspace(0, 5, 501))
    ```
    """
    _check_tolerances(rtol, atol)
    _check_positive_int("max_steps", max_steps)
    _check_positive_int("max_events", max_events)
    t0 = _check_time("t0", t0)
    t1 = _check_time("t1", t1, low=t0)
    x0 = _check_state(x0, size=state_size(params), throw=throw)
    batch, n, system, flat_x0, per_lane = broadcast_inputs(params, x0)
    save_ts = _check_save_times(ts, t0, t1, flat_x0.dtype)
    opts = _Options(
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        max_events=int(max_events),
        num_saves=int(save_ts.shape[0]),
        record_events=True,
        num_sections=0,
    )
    full = lambda v: jnp.full((n,), v, dtype=flat_x0.dtype)  # noqa: E731
    lanes = run_lanes(
        system,
        flat_x0,
        full(t0),
        full(t1),
        jnp.full((n,), CHOOSE_MODE, jnp.int32),
        full(0.0 if dt0 is None else dt0),
        full(jnp.inf),
        jnp.zeros((n,), jnp.int32),
        save_ts,
        None,
        solver,
        opts,
        per_lane,
    )
    return _trajectory(lanes, save_ts, batch, throw)


@eqx.filter_jit
def _trajectory(lanes, save_ts, batch: tuple, throw: bool) -> Trajectory:
    # one small kernel for the lanes' reshapes and the error check (eagerly, each of
    # their dozen operations compiled a kernel of its own)
    shape = lambda a: a.reshape(batch + a.shape[1:])  # noqa: E731
    result = as_results(shape(lanes.result))
    traj = Trajectory(
        ts=jnp.broadcast_to(save_ts, batch + save_ts.shape),
        ys=shape(lanes.save_ys),
        t_final=shape(lanes.t),
        x_final=shape(lanes.x),
        mode_final=shape(lanes.mode),
        event_times=shape(lanes.event_times),
        event_states=shape(lanes.event_states),
        event_kinds=shape(lanes.event_kinds),
        event_modes=shape(lanes.event_modes),
        num_events=shape(lanes.num_events),
        stats=lane_stats(lanes, shape),
        result=result,
    )
    return maybe_throw(result, traj, throw)


def lane_stats(lanes, shape) -> Stats:
    """The step counts of finished lanes, reshaped to the batch."""
    return Stats(
        num_steps=shape(lanes.num_steps),
        num_accepted=shape(lanes.num_accepted),
        num_rejected=shape(lanes.num_rejected),
        num_events=shape(lanes.num_events),
    )
