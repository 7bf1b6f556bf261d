r"""Poincare sections, the return map and its period-k iterates.

The paper's section is $\{\dot y = 0,\ y \ge 0\}$ reached from $\dot y > 0$: it is
part of the switching surface, so its points are exactly the arrivals on $\Sigma$ from
the + side that the event-driven integrator locates anyway. A point of it is given by
the section coordinates $z = (y, \psi, \dot\psi)$.
"""

import equinox as eqx
import jax.numpy as jnp

from .._misc.custom_types import Array, ArrayLike, Float, Scalar
from .integrate import _Options, run_lanes
from .sections import AbstractSection, SystemSection
from .simulate import (
    _check_positive_int,
    _check_state,
    _check_time,
    _check_tolerances,
    as_results,
    broadcast_inputs,
    lane_stats,
    maybe_throw,
)
from .solution import RESULTS, Section
from .solver import EventDrivenSolver
from .system import (
    AbstractFilippovSystem,
    check_params_first,
    CHOOSE_MODE,
    Parameters,
    state_size,
)


_MAX_TIME = RESULTS.max_time_reached._value


def section_state(z: Float[ArrayLike, "*batch 3"]) -> Float[Array, "*batch 4"]:
    r"""The state on $\Sigma$ of section coordinates $z = (y, \psi, \dot\psi)$.

    $$x = (z_1, 0, z_2, z_3)$$

    **Arguments:**

    - `z`: section coordinates, shape `(*batch, 3)`.

    **Returns:** the states, shape `(*batch, 4)`; the inverse of
    [`jaxwheel.section_coordinates`][].

    **Example:**

    ```python
    jw.section_state([0.02, 0.003, -0.46])  # [0.02, 0.0, 0.003, -0.46]
    ```
    """
    z = jnp.asarray(z, dtype=jnp.result_type(float))
    return jnp.stack([z[..., 0], jnp.zeros_like(z[..., 0]), z[..., 1], z[..., 2]], -1)


def section_coordinates(x: Float[ArrayLike, "*batch 4"]) -> Float[Array, "*batch 3"]:
    r"""The section coordinates of a state on the section.

    $$z = (x_1, x_3, x_4) = (y, \psi, \dot\psi)$$

    **Arguments:**

    - `x`: states, shape `(*batch, 4)` (`x[..., 1]` is dropped).

    **Returns:** `z`, shape `(*batch, 3)`.

    **Example:**

    ```python
    sec = jw.poincare(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0],
                      transient=20.0, n_points=5)
    z = jw.section_coordinates(sec.points)  # shape (5, 3)
    ```
    """
    x = jnp.asarray(x)
    return jnp.stack([x[..., 0], x[..., 2], x[..., 3]], -1)


def _run_section(
    params,
    x0,
    *,
    transient,
    n_points,
    t_max,
    rtol,
    atol,
    solver,
    section,
    max_steps,
    max_events,
    throw,
    t0=0.0,
    check=True,
):
    """The paper's (or a general) section run of `poincare` and `return_map`.
    `check=False` (inside a library kernel whose entry checked its inputs) adds no
    runtime checks, so the kernel holds no host callback and can be cached."""
    _check_tolerances(rtol, atol)
    _check_positive_int("n_points", n_points)
    _check_positive_int("max_steps", max_steps)
    _check_positive_int("max_events", max_events)
    transient = _check_time("transient", transient, low=0.0, allow_equal=True)
    t_max = _check_time("t_max", t_max, low=t0)
    if check:
        x0 = _check_state(x0, size=state_size(params), throw=throw)
    batch, n, system, flat_x0, per_lane = broadcast_inputs(params, x0, check=check)
    if not isinstance(section, AbstractSection):
        raise TypeError(
            "section must be a jw.SystemSection or a jw.GeneralSection, got "
            f"{type(section).__name__}."
        )
    opts = _Options(
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        max_events=int(max_events),
        num_saves=0,
        record_events=False,
        num_sections=int(n_points),
    )
    full = lambda v: jnp.full((n,), v, dtype=flat_x0.dtype)  # noqa: E731
    lanes = run_lanes(
        system,
        flat_x0,
        full(t0),
        full(t_max),
        jnp.full((n,), CHOOSE_MODE, jnp.int32),
        full(0.0),
        full(transient),
        jnp.full((n,), n_points, jnp.int32),
        jnp.zeros((0,)),
        section,
        solver,
        opts,
        per_lane,
    )
    return batch, lanes


def poincare(
    params: Parameters,
    x0: Float[ArrayLike, "*batch 4"],
    *,
    transient: float = 0.0,
    n_points: int = 100,
    t_max: float | None = None,
    rtol: float = 1e-7,
    atol: float = 1e-7,
    solver: EventDrivenSolver = EventDrivenSolver(),
    section: AbstractSection = SystemSection(),
    max_steps: int = 10_000_000,
    max_events: int = 10_000_000,
    throw: bool = True,
) -> Section:
    r"""Collect `n_points` successive Poincare-section points after a transient.

    Integrates the Filippov system from `x0` (see [`jaxwheel.simulate`][]) and
    records every crossing of the section at times $t \ge$ `transient`, until
    `n_points` are collected or `t_max` is reached (the result then says
    `max_time_reached`: a stationary orbit has no more section points).

    **Arguments:**

    - `params`, `x0`: as in [`jaxwheel.simulate`][]; batch axes broadcast and run as
        lanes of one compiled loop.
    - `transient`: time to integrate before recording.
    - `n_points`: number of section points to collect.
    - `t_max`: give up at this time (default `transient + 50 + 2 * n_points` seconds,
        generous for hunting periods of ~0.2 s).
    - `section`: the system's own section ([`jaxwheel.SystemSection`][], the
        default: for the wheelset the paper's $\{\dot y = 0, y \ge 0\}$ reached from
        $\dot y > 0$), or a [`jaxwheel.GeneralSection`][] $c\cdot x = d$.
    - `rtol`, `atol`, `solver`, `max_steps`, `max_events`, `throw`: as in `simulate`.

    **Returns:** a [`jaxwheel.Section`][].

    **Example:**

    ```python
    import jaxwheel.plot
    p = jw.WheelsetParams(speed=jnp.linspace(50.0, 60.0, 64))  # 64 lanes
    sec = jw.poincare(p, [0.01, 0, 0, 0], transient=100.0, n_points=50)
    sec.points.shape  # (64, 50, 4)
    fig = jaxwheel.plot.plot_section(sec.points[-1])
    ```
    """
    transient = _check_time("transient", transient, low=0.0, allow_equal=True)
    if t_max is None:
        t_max = transient + 50.0 + 2.0 * n_points
    batch, lanes = _run_section(
        params,
        x0,
        transient=transient,
        n_points=n_points,
        t_max=t_max,
        rtol=rtol,
        atol=atol,
        solver=solver,
        section=section,
        max_steps=max_steps,
        max_events=max_events,
        throw=throw,
    )
    return _section_result(lanes, batch, int(n_points), throw)


def _section_codes(lanes, batch: tuple, needed: int):
    """The reshape of the lanes to the batch, and the results: a lane that ended
    without `needed` section points reached `t_max`."""
    shape = lambda a: a.reshape(batch + a.shape[1:])  # noqa: E731
    code = jnp.where(
        (lanes.result == 0) & (lanes.section_count < needed), _MAX_TIME, lanes.result
    )
    return shape, as_results(shape(code))


@eqx.filter_jit
def _section_result(lanes, batch: tuple, n_points: int, throw: bool) -> Section:
    # one small kernel for the lanes' reshapes, result codes and the error check
    # (eagerly, each of their dozen operations compiled a kernel of its own)
    shape, result = _section_codes(lanes, batch, n_points)
    out = Section(
        points=shape(lanes.section_points),
        times=shape(lanes.section_times),
        return_times=shape(lanes.section_returns),
        num_points=shape(lanes.section_count),
        x_final=shape(lanes.x),
        t_final=shape(lanes.t),
        mode_final=shape(lanes.mode),
        stats=lane_stats(lanes, shape),
        result=result,
    )
    return maybe_throw(result, out, throw)


def return_map(
    params: Parameters,
    z: Float[ArrayLike, "*batch 3"],
    *,
    k: int = 1,
    t_max: float = 100.0,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    solver: EventDrivenSolver = EventDrivenSolver(),
    max_steps: int = 1_000_000,
    throw: bool = True,
) -> tuple[Float[Array, "*batch 3"], Scalar]:
    r"""The $k$-th iterate of the paper's return map, $P^k(z)$, and its return time.

    From the section point $x = (z_1, 0, z_2, z_3)$ on $\Sigma$ (whose mode follows
    the Filippov rules), integrate until the $k$-th next arrival on
    $\{\dot y = 0, y \ge 0\}$ from $\dot y > 0$. Differentiable in both modes, as
    [`jaxwheel.simulate`][]: `jax.jacfwd(lambda z: return_map(p, z)[0])(z)` is the
    Jacobian of the map, switch-time sensitivities included. Its accuracy follows
    the tolerance: about 1e-3 relative at rtol = 1e-7, 1e-6 at 1e-10 (the default
    here).

    $$P^k(z) = z\bigl(\varphi_T(x)\bigr),\qquad x = (z_1, 0, z_2, z_3),$$

    $T$ the time of the $k$-th arrival and $\varphi$ the Filippov flow.

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][] (broadcast against `z`'s batch),
        or any [`jaxwheel.AbstractFilippovSystem`][].
    - `z`: section coordinates $(y, \psi, \dot\psi)$, shape `(*batch, 3)`.
    - `k`: the iterate.
    - `t_max`: give up (a `max_time_reached` failure) at this time of flight [s].
    - `rtol`, `atol`: tolerances (tight by default: the map is differentiated).
    - `solver`, `max_steps`, `throw`: as in [`jaxwheel.simulate`][].

    **Returns:** `(z_next, T)` with $T$ the time of flight of the $k$ returns.

    **Example:**

    ```python
    p = jw.WheelsetParams(speed=50.0)
    z = jnp.array([0.02, 0.003, -0.46])
    z1, T = jw.return_map(p, z)
    jac = jax.jacfwd(lambda z: jw.return_map(p, z)[0])(z)  # D_z P, 3 x 3
    ```
    """
    check_params_first("return_map", params, z, "z")
    _check_positive_int("k", k)
    _check_state(z, "z", size=state_size(params) - 1, throw=throw)
    own = isinstance(params, AbstractFilippovSystem)
    x0 = params.section_state(z) if own else section_state(z)
    batch, lanes = _run_section(
        params,
        x0,
        transient=0.0,
        n_points=k,
        t_max=t_max,
        rtol=rtol,
        atol=atol,
        solver=solver,
        section=SystemSection(),
        max_steps=max_steps,
        max_events=10 * max_steps,
        throw=throw,
    )
    x_last, t_last = _return_result(lanes, batch, int(k), throw, own)
    # a system's own coordinates outside the kernel: its fields need not be hashable
    return (params.section_coordinates(x_last) if own else x_last), t_last


@eqx.filter_jit
def _return_result(lanes, batch: tuple, k: int, throw: bool, own: bool):
    # as `_section_result`: one kernel for the k-th point, the paper's coordinates
    # of it (the section state itself when `own`) and the error check
    shape, result = _section_codes(lanes, batch, k)
    x_last = shape(lanes.section_points[:, k - 1])
    t_last = shape(lanes.section_times[:, k - 1])
    point = x_last if own else section_coordinates(x_last)
    return maybe_throw(result, (point, t_last), throw)
