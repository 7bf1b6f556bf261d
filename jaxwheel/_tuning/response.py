r"""Time-averaged responses of the wheelset, differentiable through the event-driven
flow.

The RMS of a quantity $q$ over a window $[t_a, t_b]$,

$$J = \sqrt{\frac{1}{t_b - t_a}\int_{t_a}^{t_b} q(x(t))^2\,\mathrm{d}t},$$

is computed exactly (to the integrator's tolerance) by integrating the running
integral $Q' = q^2$ as a fifth state component alongside the wheelset, under the same
step-size control. The lateral acceleration $\ddot y$ jumps at every switch of the
damper; integrating $Q$ in each mode makes the integral, and its derivative, exact
across the jumps (a sampled mean would miss the jumps' contribution
$\sum_e [q^2]_e\,\partial t_e/\partial p$ to the derivative). The derivative in the
parameters comes from forward mode through the flow, switch-time sensitivities
included, and supports `jax.grad` (see `_misc.autodiff`). It exists while no event of
the window is grazing (an arrival on $\Sigma$ with $\ddot y = 0$): the smallest
$|\ddot y|$ at an arrival is reported.
"""

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._engine.integrate import _Options, run_lanes
from .._engine.simulate import (
    _check_positive_int,
    _check_state,
    _check_tolerances,
    as_results,
)
from .._engine.solution import RESULTS
from .._engine.solver import EventDrivenSolver
from .._engine.system import AbstractFilippovSystem, CHOOSE_MODE, start_mode
from .._misc.autodiff import forward_gradient_rule
from .._misc.compile import analysis_jit
from .._misc.custom_types import Array, ArrayLike, Bool, Float, Int
from .._misc.repr import pretty_repr
from .._misc.traced import traced_float
from .._wheelset.params import check_params, WheelsetParams
from .._wheelset.system import WheelsetSystem


Quantity = Literal[
    "lateral_displacement",
    "lateral_velocity",
    "lateral_acceleration",
    "yaw",
    "yaw_rate",
    "yaw_acceleration",
]
_QUANTITIES = {
    "lateral_displacement": lambda x, f: x[0],
    "lateral_velocity": lambda x, f: x[1],
    "lateral_acceleration": lambda x, f: f[1],
    "yaw": lambda x, f: x[2],
    "yaw_rate": lambda x, f: x[3],
    "yaw_acceleration": lambda x, f: f[3],
}
_GRAZING = 1e-6  # m/s^2: below this the event sequence may change


class _Accumulating(AbstractFilippovSystem):
    """A system with one more component, accumulating q^2 of its state and field."""

    base: AbstractFilippovSystem
    quantity: str = eqx.field(static=True)

    @property
    def stick_bound(self):
        return self.base.stick_bound

    def _with_cost(self, x, f):
        q = _QUANTITIES[self.quantity](x, f)
        return f + (q * q,)

    def field(self, x, mode):
        return self._with_cost(x[:4], self.base.field(x[:4], mode))

    def switching_force(self, x):
        return self.base.switching_force(x[:4])

    def after_event(self, x, mode):
        new, kind, f = self.base.after_event(x[:4], mode)
        return new, kind, self._with_cost(x[:4], f)


@pretty_repr
class Response(eqx.Module):
    r"""Result of [`jaxwheel.rms_response`][] (leading `*batch` axes under `vmap`).

    **Fields:**

    - `rms`: $J$ (module docstring), in the quantity's unit; differentiable.
    - `mean_square`: $J^2$; differentiable.
    - `num_events`: mode changes in the window and before it.
    - `min_arrival_acceleration`: the smallest $|\ddot y|$ just before an arrival on
        $\Sigma$ [m/s^2] (0: a grazing event, where the derivative does not exist).
    - `result`: the integrator's [`jaxwheel.RESULTS`][] (as `Trajectory.result`).
    - `differentiable`: successful and no grazing arrival.

    **Example:**

    ```python
    r = jw.rms_response(jw.WheelsetParams(speed=40.0), quantity="yaw_rate")
    r.rms, r.mean_square, bool(r.differentiable)
    ```
    """

    rms: Float[Array, "*batch"]
    mean_square: Float[Array, "*batch"]
    num_events: Int[Array, "*batch"]
    min_arrival_acceleration: Float[Array, "*batch"]
    result: RESULTS
    differentiable: Bool[Array, "*batch"]


class _ResponseOptions(eqx.Module):
    quantity: str = eqx.field(static=True)
    start: Float[Array, ""]
    end: Float[Array, ""]
    opts: _Options
    solver: EventDrivenSolver = EventDrivenSolver()


def _measure(params, x0, o: _ResponseOptions):
    """One integration: the mean square (differentiable) and, as floats, the
    smallest |yddot| at an arrival on Sigma, the event count and the result code."""
    batched = jax.tree_util.tree_map(lambda a: jnp.reshape(a, (1,)), params)
    system = _Accumulating(WheelsetSystem(batched), o.quantity)
    dtype = x0.dtype
    x05 = jnp.concatenate([x0, jnp.zeros((1,), dtype)])[None]
    one = lambda v: jnp.full((1,), v, dtype)  # noqa: E731
    lanes = run_lanes(
        system,
        x05,
        one(0.0),
        one(o.end),
        jnp.full((1,), CHOOSE_MODE, jnp.int32),
        one(0.0),
        one(jnp.inf),
        jnp.zeros((1,), jnp.int32),
        jnp.asarray([o.start, o.end], dtype),
        None,
        o.solver,
        o.opts,
        True,
    )
    lane = jax.tree_util.tree_map(lambda a: a[0], lanes)
    q = lane.save_ys[:, 4]
    ok = lane.result == 0
    ms = jnp.where(ok, (q[1] - q[0]) / (o.end - o.start), 0.0)

    # arrivals: events entered from a sliding mode; |yddot| there, on that side
    wheelset = WheelsetSystem(jax.lax.stop_gradient(params))
    x4 = tuple(x0[i] for i in range(4))
    previous = jnp.concatenate([start_mode(wheelset, x4)[None], lane.event_modes[:-1]])
    valid = jnp.arange(lane.event_times.shape[0]) < lane.num_events
    states = jnp.where(valid[:, None], jax.lax.stop_gradient(lane.event_states), 0.0)

    def arrival_acceleration(x, before):
        f = wheelset.field(tuple(x[i] for i in range(4)), before.astype(x.dtype))
        return jnp.abs(f[1])

    acc = jax.vmap(arrival_acceleration)(states, previous)
    min_acc = jnp.min(jnp.where(valid & (previous != 0), acc, jnp.inf))
    return ms, min_acc, lane.num_events.astype(dtype), lane.result.astype(dtype)


_measure_differentiable = forward_gradient_rule(_measure)


@analysis_jit
def _response(params, x0, o: _ResponseOptions):
    ms, min_acc, num_events, result = _measure_differentiable(params, x0, o)
    min_acc = jax.lax.stop_gradient(min_acc)
    ok = result == 0
    ms_pos = jnp.maximum(ms, 0.0)
    # sqrt has an infinite derivative at 0 (a stuck, motionless window)
    safe = jnp.where(ms_pos > 0, ms_pos, 1.0)
    rms = jnp.where(ms_pos > 0, jnp.sqrt(safe), 0.0)
    return Response(
        rms=rms,
        mean_square=ms,
        num_events=jax.lax.stop_gradient(num_events).astype(jnp.int32),
        min_arrival_acceleration=min_acc,
        result=as_results(jax.lax.stop_gradient(result).astype(jnp.int32)),
        differentiable=ok & (min_acc > _GRAZING),
    )


def rms_response(
    params: WheelsetParams,
    x0: Float[ArrayLike, " 4"] = (0.01, 0.0, 0.0, 0.0),
    *,
    window: tuple[float, float] = (5.0, 10.0),
    quantity: Quantity = "lateral_acceleration",
    rtol: float = 1e-9,
    atol: float = 1e-9,
    solver: EventDrivenSolver = EventDrivenSolver(),
    max_steps: int = 1_000_000,
    max_events: int = 100_000,
) -> Response:
    r"""RMS of `quantity` over `window` of the motion from `x0` (module docstring).

    $$J = \sqrt{\frac{1}{t_b - t_a}\int_{t_a}^{t_b} q(x(t))^2\,\mathrm{d}t}$$

    Simulates from `x0` at $t = 0$ to the end of the window; the integral of $q^2$ is
    part of the integrated state. `jax.jit`, `jax.vmap` over parameters, `jax.grad`
    and `jax.jacfwd` in the parameters all work (`x0` is not differentiated).

    **Arguments:**

    - `params`: the wheelset parameters (speed included).
    - `x0`: the initial state $(y, \dot y, \psi, \dot\psi)$.
    - `window`: $(t_a, t_b)$, $0 \le t_a < t_b$ [s].
    - `quantity`: one of `"lateral_displacement"` [m], `"lateral_velocity"` [m/s],
        `"lateral_acceleration"` [m/s^2], `"yaw"` [rad], `"yaw_rate"` [rad/s],
        `"yaw_acceleration"` [rad/s^2].
    - `rtol`, `atol`, `solver`, `max_steps`, `max_events`: as in
        [`jaxwheel.simulate`][] (tight by default: the derivative is as accurate as
        the flow).

    **Returns:** a [`jaxwheel.Response`][]; `result != jw.RESULTS.successful` means
    the integration failed (the RMS is then 0 and meaningless).

    **Example:**

    ```python
    p = jw.WheelsetParams(speed=50.0)
    jw.rms_response(p).rms  # RMS lateral acceleration over 5-10 s, m/s^2
    jax.grad(lambda k: jw.rms_response(p.replace(spring_stiffness=k)).rms)(1.823e5)
    ```
    """
    if quantity not in _QUANTITIES:
        raise ValueError(
            f"quantity must be one of {sorted(_QUANTITIES)}, got {quantity!r}."
        )
    start, end = (float(w) for w in window)
    if not (np.isfinite(start) and np.isfinite(end) and 0 <= start < end):
        raise ValueError(
            f"window must be (start, end) with 0 <= start < end, got {window}."
        )
    _check_tolerances(rtol, atol)
    _check_positive_int("max_steps", max_steps)
    _check_positive_int("max_events", max_events)
    x0 = jnp.asarray(_check_state(x0), dtype=float)
    if x0.shape != (4,):
        raise ValueError(
            f"x0 must have shape (4,) (use jax.vmap to batch), got {x0.shape}."
        )
    params = check_params(
        jax.tree_util.tree_map(lambda a: jnp.asarray(a, dtype=float), params)
    )
    opts = _Options(
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
        max_events=int(max_events),
        num_saves=2,
        record_events=True,
        num_sections=0,
    )
    window = _ResponseOptions(
        quantity, traced_float(start), traced_float(end), opts, solver
    )
    return _response(params, x0, window)
