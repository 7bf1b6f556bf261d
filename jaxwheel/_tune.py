r"""Gradient-based tuning of the wheelset parameters within bounds.

The free parameters $p_i$ are mapped to unconstrained variables $u_i$ so that any $u$
is admissible:

$$p_i = \ell_i + (h_i - \ell_i)\,\sigma(u_i) \text{ (two finite bounds)},\quad
  p_i = \ell_i + e^{u_i} \text{ (a lower bound only)},\quad p_i = u_i \text{ (none)},$$

with $\sigma$ the logistic function; every physical parameter is positive, so the
default bound is $(0, \infty)$. The objective, maximised or minimised, is then
minimised in $u$ by quasi-Newton BFGS (`optimistix.BFGS`, driven step by step so that
its history is recorded), divided by its gradient norm at the start (BFGS starts
from the identity Hessian, so its first step then has unit length in $u$). Several
starts run as a batch with `jax.vmap` when the objective is `jit`-able. With
`static_at_least_kinetic=True`, $F_s \leftarrow \max(F_s, F_k)$ is imposed on every
evaluated parameter set.
"""

import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import optimistix as optx
from tqdm.auto import tqdm

from ._custom_types import Array, Bool, Float, Int
from ._lens import lens_fields, Where
from ._objectives import AbstractObjective
from ._params import check_params, WheelsetParams
from ._repr import pretty_repr


@pretty_repr
class TuneResult(eqx.Module):
    r"""Result of [`jaxwheel.tune`][].

    **Fields:**

    - `params`: the best parameter set found (over all starts).
    - `value`, `initial_value`: the objective there and at the given `params`.
    - `free`: the tuned field names; `optimum`: their values at `params`.
    - `maximize`: the direction.
    - `history_values`: the objective after each BFGS step, shape
        `(starts, steps + 1)` (the first column at the starts; NaN after a start
        terminated); `history_points`: the free parameters there,
        `(starts, steps + 1, len(free))`.
    - `start_values`, `start_optima`: each start's final value and point.
    - `best_start`: the index of the best start.
    - `converged`: per start, BFGS's termination criterion was met.
    - `num_steps`: steps taken.
    - `differentiable`: the objective's derivative exists at the optimum.

    **Example:**

    ```python
    import jaxwheel.plot
    res = jw.tune(jw.HopfSpeed(), jw.WheelsetParams(), ["static_friction"],
                  bounds={"static_friction": (1000.0, 2000.0)}, maximize=True)
    res.params.static_friction, res.value, res.as_dict()["history"]
    fig = jaxwheel.plot.plot_tune_history(res)
    ```
    """

    params: WheelsetParams
    value: Float[Array, ""]
    initial_value: Float[Array, ""]
    free: tuple[str, ...] = eqx.field(static=True)
    optimum: Float[Array, " nfree"]
    maximize: bool = eqx.field(static=True)
    history_values: Float[Array, "starts steps"]
    history_points: Float[Array, "starts steps nfree"]
    start_values: Float[Array, " starts"]
    start_optima: Float[Array, "starts nfree"]
    best_start: Int[Array, ""]
    converged: Bool[Array, " starts"]
    num_steps: Int[Array, ""]
    differentiable: Bool[Array, ""]

    def as_dict(self) -> dict:
        """A JSON-ready summary.

        **Returns:** `{"maximize", "initial_value", "value", "free", "optimum":
        {FIELD: float}, "differentiable", "num_steps", "converged": [bool per start],
        "history": [[float per step] per start]}`.
        """
        return {
            "maximize": self.maximize,
            "initial_value": float(self.initial_value),
            "value": float(self.value),
            "free": list(self.free),
            "optimum": {n: float(v) for n, v in zip(self.free, self.optimum)},
            "differentiable": bool(self.differentiable),
            "num_steps": int(self.num_steps),
            "converged": [bool(c) for c in np.asarray(self.converged)],
            "history": [
                [float(v) for v in row if np.isfinite(v)]
                for row in np.asarray(self.history_values)
            ],
        }


class _Transform(eqx.Module):
    """The map u -> p of the free parameters (module docstring)."""

    lower: Float[Array, " nfree"]
    upper: Float[Array, " nfree"]

    def _kinds(self):
        """Masks of two finite bounds and of a lower bound only, the lower bound
        (0 where infinite) and the span (1 unless two bounds)."""
        lo, hi = self.lower, self.upper
        two = jnp.isfinite(lo) & jnp.isfinite(hi)
        one = jnp.isfinite(lo) & ~two
        lo0 = jnp.where(jnp.isfinite(lo), lo, 0.0)
        return two, one, lo0, jnp.where(two, hi - lo0, 1.0)

    def to_params(self, u):
        two, one, lo0, span = self._kinds()
        return jnp.where(
            two,
            lo0 + span * jax.nn.sigmoid(u),
            jnp.where(one, lo0 + jnp.exp(jnp.where(one, u, 0.0)), u),
        )

    def to_free(self, p):
        two, one, lo0, span = self._kinds()
        s = jnp.clip((p - lo0) / span, 1e-12, 1 - 1e-12)
        gap = jnp.maximum(p - lo0, 1e-300)
        return jnp.where(
            two, jnp.log(s) - jnp.log1p(-s), jnp.where(one, jnp.log(gap), p)
        )


class _Problem(eqx.Module):
    """f(u) = sign * J(p(u)): the function BFGS minimises."""

    objective: AbstractObjective
    base: WheelsetParams
    transform: _Transform
    free: tuple[str, ...] = eqx.field(static=True)
    sign: float = eqx.field(static=True)
    static_at_least_kinetic: bool = eqx.field(static=True)

    def params(self, u):
        values = self.transform.to_params(u)
        p = self.base.replace(**{n: values[i] for i, n in enumerate(self.free)})
        if self.static_at_least_kinetic:
            p = p.replace(
                static_friction=jnp.maximum(p.static_friction, p.kinetic_friction)
            )
        return p

    def __call__(self, u, scale):
        value, ok = self.objective.evaluate(self.params(u))
        return self.sign * value / scale, ok


def _step(solver, problem, u, state, scale):
    u, state, aux = solver.step(problem, u, scale, {}, state, frozenset())
    done, result = solver.terminate(problem, u, scale, {}, state, frozenset())
    return u, state, aux, done, result


def _init(solver, problem, u, scale):
    f_struct = jax.ShapeDtypeStruct((), u.dtype)
    aux_struct = jax.ShapeDtypeStruct((), jnp.bool_)
    return solver.init(problem, u, scale, {}, f_struct, aux_struct, frozenset())


def _start_scale(problem, u):
    # BFGS starts from the identity Hessian: divide the objective by its gradient
    # norm in u at the start so that the first step has unit length
    (value, _), grad = jax.value_and_grad(problem, has_aux=True)(u, 1.0)
    norm = jnp.sqrt(jnp.sum(grad * grad))
    return value, jnp.where(jnp.isfinite(norm) & (norm > 0), norm, 1.0)


@eqx.filter_jit
def _init_batch(solver, problem, u, scale):
    return jax.vmap(lambda uu, c: _init(solver, problem, uu, c))(u, scale)


@eqx.filter_jit
def _step_batch(solver, problem, u, state, scale):
    return jax.vmap(lambda uu, ss, c: _step(solver, problem, uu, ss, c))(
        u, state, scale
    )


@eqx.filter_jit
def _value_batch(problem, u):
    return jax.vmap(lambda uu: problem(uu, 1.0))(u)


@eqx.filter_jit
def _scale_batch(problem, u):
    return jax.vmap(lambda uu: _start_scale(problem, uu))(u)


def tune(
    objective: AbstractObjective,
    params: WheelsetParams,
    where: Where | Sequence[Where],
    *,
    bounds: dict[str, tuple[float, float]] | None = None,
    maximize: bool = False,
    starts: Float[np.ndarray, "starts nfree"] | None = None,
    static_at_least_kinetic: bool = False,
    solver: optx.AbstractMinimiser | None = None,
    max_steps: int = 50,
    progress: bool = True,
) -> TuneResult:
    r"""Minimise (or maximise) `objective` over the parameters `where` selects,
    within `bounds` (module docstring).

    **Arguments:**

    - `objective`: an [`jaxwheel.AbstractObjective`][] (built-in or your own).
    - `params`: the starting parameter set; the fields not selected stay fixed.
    - `where`: the tuned `WheelsetParams` fields: a lens (`lambda p:
        (p.static_friction, p.kinetic_friction)`, as for `equinox.tree_at`), a field
        name (`"static_friction"`), or a sequence of names and lenses
        (`["static_friction", "kinetic_friction"]`); the result's `free` holds their
        names, in this order.
    - `bounds`: `{name: (low, high)}` by field name, `high` may be `inf`; default
        `(0, inf)` (every physical parameter is positive). Starts must lie strictly
        inside.
    - `maximize`: maximise instead of minimise.
    - `starts`: extra starting points, shape `(starts, len(free))`, run with the one
        from `params` as a batch (`jax.vmap` for `jit`-able objectives).
    - `static_at_least_kinetic`: impose $F_s \ge F_k$.
    - `solver`: an `optimistix` minimiser with the `init/step/terminate` interface
        (default `optimistix.BFGS(rtol=1e-8, atol=1e-8)`).
    - `max_steps`: BFGS steps at most; `progress`: show a progress bar.

    **Returns:** a [`jaxwheel.TuneResult`][].

    **Example:**

    ```python
    res = jw.tune(jw.HopfSpeed(), jw.WheelsetParams(), ["static_friction"],
                  bounds={"static_friction": (1000.0, 2000.0)}, maximize=True)
    res.optimum, res.value  # ~2000 N at the upper bound, V_H raised
    ```
    """
    if not isinstance(where, str) and not callable(where) and not len(where):
        raise ValueError("where must name at least one parameter.")
    free = lens_fields(params, where)
    if not free:
        raise ValueError("where must name at least one parameter.")
    if len(set(free)) != len(free):
        raise ValueError(f"where names a parameter twice: {free}.")
    bounds = dict(bounds or {})
    for n in bounds:
        if n not in free:
            raise ValueError(f"bounds: {n!r} is not a free parameter {free}.")
    lo = np.array([float(bounds.get(n, (0.0, math.inf))[0]) for n in free])
    hi = np.array([float(bounds.get(n, (0.0, math.inf))[1]) for n in free])
    if np.any(np.isnan(lo) | np.isnan(hi)) or np.any(lo >= hi):
        raise ValueError(f"bounds must have low < high, got {bounds}.")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}.")
    params = check_params(jtu.tree_map(lambda a: jnp.asarray(a, float), params))
    if params.batch_shape != ():
        raise ValueError("tune takes one parameter set (use starts= for several).")
    p0 = np.array([float(getattr(params, n)) for n in free])
    points = p0[None] if starts is None else np.vstack([p0[None], np.asarray(starts)])
    if points.shape[1] != len(free):
        raise ValueError(f"starts must have shape (starts, {len(free)}).")
    inside = (points > lo) & (points < hi)
    if not np.all(inside):
        raise ValueError(
            "every start must lie strictly inside the bounds "
            f"{dict(zip(free, zip(lo.tolist(), hi.tolist())))}; got {points.tolist()}."
        )
    transform = _Transform(jnp.asarray(lo), jnp.asarray(hi))
    problem = _Problem(
        objective,
        params,
        transform,
        free,
        -1.0 if maximize else 1.0,
        bool(static_at_least_kinetic),
    )
    if solver is None:
        solver = optx.BFGS(rtol=1e-8, atol=1e-8)
    u = transform.to_free(jnp.asarray(points))

    if objective.jittable:
        # module-level compiled functions taking the problem as an argument: its
        # arrays (the parameters, the bounds) are traced, so a second call with new
        # values reuses the compiled kernels (a closure would be a new function,
        # with the values baked in, on every call)

        def init(uu, c):
            return _init_batch(solver, problem, uu, c)

        def step(uu, ss, c):
            return _step_batch(solver, problem, uu, ss, c)

        def value_at(uu):
            return _value_batch(problem, uu)

        def scale_at(uu):
            return _scale_batch(problem, uu)

    else:

        def batched(fn):
            def run(*args):
                outs = [
                    fn(*jtu.tree_map(lambda a, i=i: a[i], args))
                    for i in range(points.shape[0])
                ]
                return jtu.tree_map(lambda *a: jnp.stack(a), *outs)

            return run

        init = batched(lambda uu, c: _init(solver, problem, uu, c))
        step = batched(lambda uu, ss, c: _step(solver, problem, uu, ss, c))
        value_at = batched(lambda uu: problem(uu, 1.0))
        scale_at = batched(lambda uu: _start_scale(problem, uu))

    f0, scale = scale_at(u)
    values = [np.asarray(f0) * problem.sign]
    pts = [np.asarray(transform.to_params(u))]
    state = init(u, scale)
    done = np.zeros(points.shape[0], bool)
    n_steps = 0
    bar = tqdm(total=max_steps, disable=not progress, desc="tune", leave=False)
    for _ in range(max_steps):
        u_new, state, _, d, _ = step(u, state, scale)
        u = jnp.where(jnp.asarray(done)[:, None], u, u_new)
        f_now = np.asarray(state.f_info.f * scale) * problem.sign
        values.append(np.where(done, np.nan, f_now))
        pts.append(np.asarray(transform.to_params(u)))
        done = done | np.asarray(d)
        n_steps += 1
        bar.update(1)
        bar.set_postfix(value=float(np.nanmin(f_now * problem.sign) * problem.sign))
        if np.all(done):
            break
    bar.close()
    final, ok = value_at(u)
    final = np.asarray(final) * problem.sign
    best = int(np.argmax(final) if maximize else np.argmin(final))
    optimum = np.asarray(transform.to_params(u))
    best_params = problem.params(u[best])
    return TuneResult(
        params=best_params,
        value=jnp.asarray(final[best]),
        initial_value=jnp.asarray(values[0][0]),
        free=free,
        optimum=jnp.asarray([float(getattr(best_params, n)) for n in free]),
        maximize=bool(maximize),
        # device_put, not jnp.asarray: the shape varies with the steps taken, and
        # jnp.asarray compiles a conversion per shape
        history_values=jax.device_put(np.stack(values, axis=1)),
        history_points=jax.device_put(np.stack(pts, axis=1)),
        start_values=jnp.asarray(final),
        start_optima=jnp.asarray(optimum),
        best_start=jnp.asarray(best),
        converged=jnp.asarray(done),
        num_steps=jnp.asarray(n_steps),
        differentiable=jnp.asarray(ok)[best],
    )
