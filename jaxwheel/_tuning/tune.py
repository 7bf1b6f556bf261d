r"""Gradient-based tuning of the wheelset parameters: bounds, general constraints and
target values.

The free parameters $p_i$ are **scaled**, $p_i = o_i + s_i x_i$, by their bounds
($o_i = \ell_i$, $s_i = h_i - \ell_i$: $x_i \in [0, 1]$) or, where a bound is
infinite, by a typical value ($o_i = 0$, $s_i = |p_i|$ at the start unless
`typical=` says otherwise), and the objective by its size at the first start, so that
one tolerance fits parameters as different as $K_s \sim 10^6$ N/m and
$F_s \sim 10^3$ N.

**Bounds are constraints**, not a change of variables: the projected quasi-Newton
method of `jaxwheel._tuning.optimize` (Bertsekas' projected BFGS with an
$\varepsilon$-active set, an Armijo search along the projection arc) reaches an optimum
on a bound exactly and stops by the first-order (KKT) test on the scaled projected
gradient,

$$\lVert P(x - \nabla_x f) - x\rVert_\infty \le \texttt{gtol}.$$

**General constraints** $g_j(p) \ge b_j$, $\le b_j$ or $= b_j$ on any
[`jaxwheel.AbstractObjective`][] (or a function of the parameters), by the augmented
Lagrangian (PHR, LANCELOT's multiplier and penalty updates) whose bound-constrained
subproblems the same method solves; each constraint is reported with its value,
whether it is active and its multiplier.

**Target solves** $J(p) = J^\star$: with one free parameter, a safeguarded Newton
iteration on $J(p) - J^\star$ with $\mathrm{d}J/\mathrm{d}p$ from autodiff (the implicit
function theorem for the solver-defined objectives), kept inside a bracket once a sign
change is seen and falling back to bisection; with several, the least-squares problem
$\min \tfrac12 (J - J^\star)^2$ within the bounds.

Several starts run as one batch under `jax.vmap`; every start is reported. With
`static_at_least_kinetic=True`, $F_s \ge F_k$ is a bound when one of the two is free
and a constraint when both are.
"""

import math
import time
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from tqdm.auto import tqdm

from .._continuation.lens import lens_fields, Where
from .._misc.custom_types import Array, Bool, Float, Int
from .._misc.repr import pretty_repr
from .._misc.user_warning import warn_user
from .._wheelset.params import check_params, WheelsetParams
from . import optimize as opt
from .objectives import AbstractObjective


@pretty_repr
class Constraint(eqx.Module):
    r"""A constraint of [`jaxwheel.tune`][] on a scalar function of the parameters:
    $\texttt{lower} \le g(p) \le \texttt{upper}$ (either may be omitted; equal values
    make an equality).

    **Arguments:**

    - `function`: an [`jaxwheel.AbstractObjective`][] (its `evaluate` also says
        where the derivative does not exist) or a differentiable function
        `params -> scalar`, e.g. `lambda p: p.static_friction - p.kinetic_friction`.
    - `lower`, `upper`: the bounds on $g$.
    - `scale`: the size of $g$ for the tolerance (default: the bound's magnitude, or
        $|g|$ at the start for a bound 0).
    - `name`: for the report (default: the objective's `name`, else `"c<i>"`).

    **Example:**

    ```python
    jw.Constraint(jw.HopfSpeed(), lower=50.0)  # V_H >= 50 m/s
    jw.Constraint(lambda p: p.static_friction - p.kinetic_friction, lower=100.0)
    ```
    """

    function: AbstractObjective | Callable
    lower: float | None = eqx.field(default=None, static=True)
    upper: float | None = eqx.field(default=None, static=True)
    scale: float | None = eqx.field(default=None, static=True)
    name: str | None = eqx.field(default=None, static=True)

    def __check_init__(self):
        if self.lower is None and self.upper is None:
            raise ValueError("Constraint needs a lower or an upper bound (or both).")
        for what in ("lower", "upper", "scale"):
            v = getattr(self, what)
            if v is not None and not math.isfinite(float(v)):
                raise ValueError(f"Constraint {what} must be finite, got {v}.")
        if (
            self.lower is not None
            and self.upper is not None
            and float(self.lower) > float(self.upper)
        ):
            raise ValueError(
                f"Constraint lower must be <= upper, got {self.lower} > {self.upper}."
            )
        if self.scale is not None and not float(self.scale) > 0:
            raise ValueError(f"Constraint scale must be > 0, got {self.scale}.")
        if not callable(self.function):
            raise TypeError(
                "Constraint function must be an AbstractObjective or a function of "
                f"the parameters, got {self.function!r}."
            )

    def evaluate(self, params):
        """`(g(params), differentiable)`."""
        if isinstance(self.function, AbstractObjective):
            return self.function.evaluate(params)
        return jnp.asarray(self.function(params), float), jnp.asarray(True)


@pretty_repr
class TuneResult(eqx.Module):
    r"""Result of [`jaxwheel.tune`][].

    **Fields:**

    - `params`: the best parameter set found (over all starts).
    - `value`, `initial_value`: the objective there and at the given `params`.
    - `free`: the tuned field names; `optimum`: their values at `params`.
    - `maximize`: the direction; `target`: the target value of a target solve
        (`None` otherwise).
    - `converged`: per start, the KKT test was met (a target solve: the target was
        reached); `reason`: per start, why it stopped (`"converged"`, `"step limit
        reached"`, `"no progress ..."`, `"non-differentiable point ..."`, `"target
        not attained ..."`).
    - `projected_gradient`: per start, the last scaled projected gradient
        $\lVert P(x - \nabla f) - x\rVert_\infty$ (of the Lagrangian with
        constraints; NaN for a one-parameter target solve, which has `residual`).
    - `residual`: per start, objective minus target (NaN without a target).
    - `active_bounds`: the bounds the best optimum lies on, `((name, "lower" |
        "upper"), ...)`.
    - `constraint_names`, `constraint_values` (of $g_j$ at the best optimum),
        `constraint_active` (on its bound, within the tolerance),
        `constraint_multipliers` ($\ge 0$ for an inequality: by how much the optimal
        objective worsens per unit the bound is tightened).
    - `history_values`: the objective after each step, `(starts, steps + 1)` (the
        first column at the starts; NaN after a start stopped); `history_points`:
        the free parameters there, `(starts, steps + 1, len(free))`;
        `history_gradient`: the projected gradient there.
    - `start_values`, `start_optima`: each start's final value and point;
        `best_start`: the index of the best start (feasible and converged ones
        first).
    - `num_steps`: steps taken per start; `num_evaluations`: objective evaluations
        (with derivatives) per start.
    - `differentiable`: the objective's derivative exists at the optimum.

    **Example:**

    ```python
    import jaxwheel.plot
    res = jw.tune(jw.HopfSpeed(), jw.WheelsetParams(), ["static_friction"],
                  bounds={"static_friction": (1000.0, 2000.0)}, maximize=True)
    res.optimum, res.converged, res.active_bounds  # 2000 N, [True], upper bound
    fig = jaxwheel.plot.plot_tune_history(res)
    ```
    """

    params: WheelsetParams
    value: Float[Array, ""]
    initial_value: Float[Array, ""]
    free: tuple[str, ...] = eqx.field(static=True)
    optimum: Float[Array, " nfree"]
    maximize: bool = eqx.field(static=True)
    target: float | None = eqx.field(static=True)
    converged: Bool[Array, " starts"]
    reason: tuple[str, ...] = eqx.field(static=True)
    projected_gradient: Float[Array, " starts"]
    residual: Float[Array, " starts"]
    active_bounds: tuple[tuple[str, str], ...] = eqx.field(static=True)
    constraint_names: tuple[str, ...] = eqx.field(static=True)
    constraint_values: Float[Array, " ncons"]
    constraint_active: Bool[Array, " ncons"]
    constraint_multipliers: Float[Array, " ncons"]
    history_values: Float[Array, "starts steps"]
    history_points: Float[Array, "starts steps nfree"]
    history_gradient: Float[Array, "starts steps"]
    start_values: Float[Array, " starts"]
    start_optima: Float[Array, "starts nfree"]
    best_start: Int[Array, ""]
    num_steps: Int[Array, " starts"]
    num_evaluations: Int[Array, " starts"]
    differentiable: Bool[Array, ""]

    def as_dict(self) -> dict:
        """A JSON-ready summary.

        **Returns:** `{"maximize", "target", "initial_value", "value", "free",
        "optimum": {FIELD: float}, "converged": bool (the best start), "reason",
        "projected_gradient", "residual", "active_bounds": {FIELD: "lower"|"upper"},
        "constraints": [{"name", "value", "active", "multiplier"}], "differentiable",
        "num_steps", "starts": [{"optimum", "value", "converged", "reason",
        "projected_gradient", "num_steps"} per start], "history": [[float per step]
        per start]}`.
        """

        def num(x):
            x = float(x)
            return x if math.isfinite(x) else None

        best = int(self.best_start)
        starts = []
        for i in range(len(self.reason)):
            starts.append(
                {
                    "optimum": {
                        n: float(v)
                        for n, v in zip(self.free, np.asarray(self.start_optima[i]))
                    },
                    "value": num(self.start_values[i]),
                    "converged": bool(self.converged[i]),
                    "reason": self.reason[i],
                    "projected_gradient": num(self.projected_gradient[i]),
                    "residual": num(self.residual[i]),
                    "num_steps": int(self.num_steps[i]),
                }
            )
        return {
            "maximize": self.maximize,
            "target": self.target,
            "initial_value": float(self.initial_value),
            "value": float(self.value),
            "free": list(self.free),
            "optimum": {n: float(v) for n, v in zip(self.free, self.optimum)},
            "converged": bool(self.converged[best]),
            "reason": self.reason[best],
            "projected_gradient": num(self.projected_gradient[best]),
            "residual": num(self.residual[best]),
            "active_bounds": dict(self.active_bounds),
            "constraints": [
                {
                    "name": n,
                    "value": float(v),
                    "active": bool(a),
                    "multiplier": float(m),
                }
                for n, v, a, m in zip(
                    self.constraint_names,
                    np.asarray(self.constraint_values),
                    np.asarray(self.constraint_active),
                    np.asarray(self.constraint_multipliers),
                )
            ],
            "differentiable": bool(self.differentiable),
            "num_steps": int(self.num_steps[best]),
            "starts": starts,
            "history": [
                [float(v) for v in row if np.isfinite(v)]
                for row in np.asarray(self.history_values)
            ],
        }


class _Problem(eqx.Module):
    """The scaled problem `x -> (f, c, ok)` of `optimize` (module docstring)."""

    objective: AbstractObjective
    constraints: tuple[Constraint, ...]
    base: WheelsetParams
    offset: Float[Array, " nfree"]
    scale: Float[Array, " nfree"]
    fscale: Float[Array, ""]
    target: Float[Array, ""]  # used when has_target
    row_of: tuple[int, ...] = eqx.field(static=True)  # constraint of each row
    row_bound: Float[Array, " m"]
    row_sign: Float[Array, " m"]  # +1: g >= bound; -1: g <= bound
    row_scale: Float[Array, " m"]
    free: tuple[str, ...] = eqx.field(static=True)
    sign: float = eqx.field(static=True)
    has_target: bool = eqx.field(static=True)

    def params(self, x):
        values = self.offset + self.scale * x
        return self.base.replace(**{n: values[i] for i, n in enumerate(self.free)})

    def raw(self, x):
        """The objective, the constraint functions and the flag at scaled `x`."""
        p = self.params(x)
        value, ok = self.objective.evaluate(p)
        gs = []
        for con in self.constraints:
            g, okc = con.evaluate(p)
            gs.append(g)
            ok = ok & okc
        g = jnp.stack(gs) if gs else jnp.zeros(0)
        return value, g, ok

    def __call__(self, x):
        value, g, ok = self.raw(x)
        if self.has_target:
            r = (value - self.target) / self.fscale
            f = 0.5 * r * r
        else:
            f = self.sign * value / self.fscale
        rows = (
            g[jnp.asarray(self.row_of, int)] if self.row_of else jnp.zeros(0, f.dtype)
        )
        c = self.row_sign * (rows - self.row_bound) / self.row_scale
        return f, c, ok, (value, g)


@eqx.filter_jit
def _init_batch(problem, x0, lower, upper, equality, options):
    return jax.vmap(
        lambda x: opt.minimize_init(problem, x, lower, upper, equality, options)
    )(x0)


@eqx.filter_jit
def _step_batch(problem, state, lower, upper, equality, options):
    return jax.vmap(
        lambda s: opt.minimize_step(problem, s, lower, upper, equality, options)
    )(state)


@eqx.filter_jit
def _value_and_derivative(problem, x):
    # J, dJ/dx and the flag of a one-parameter target solve (scaled x)
    def fn(xx):
        value, _, ok = problem.raw(xx)
        return value, ok

    (value, ok), (deriv, _) = jax.jvp(fn, (x,), (jnp.ones_like(x),))
    return value, deriv, ok


class _Progress:
    """A progress bar that estimates from the measured time of a step: the first
    step (which compiles) is timed apart, and the time left is an upper bound (steps
    left at the mean step time; a run stops earlier when it converges)."""

    def __init__(self, total, enabled, desc="tune"):
        self.total = total
        self.bar = tqdm(
            total=total,
            disable=not enabled,
            desc=desc,
            leave=False,
            bar_format="{desc}: {n_fmt}/{total_fmt} steps {postfix}",
        )
        self.first = None
        self.rest = []
        self.last = time.perf_counter()

    def update(self, **info):
        now = time.perf_counter()
        dt, self.last = now - self.last, now
        if self.first is None:
            self.first = dt
        else:
            self.rest.append(dt)
        self.bar.update(1)
        text = ", ".join(f"{k}={v:.6g}" for k, v in info.items())
        text += f", first step {self.first:.2g} s"
        estimate = self.estimate()
        if estimate is not None:
            per, left = estimate
            text += f", {per:.2g} s/step, at most {left:.2g} s left"
        self.bar.set_postfix_str(text, refresh=True)

    def estimate(self):
        """`(seconds per step, at most seconds left)` from the steps after the first,
        or None before there are any."""
        if not self.rest:
            return None
        per = float(np.mean(self.rest))
        return per, per * (self.total - 1 - len(self.rest))

    def close(self):
        self.bar.close()


def _check_where(params, where):
    if not isinstance(where, str) and not callable(where) and not len(where):
        raise ValueError("where must name at least one parameter.")
    free = lens_fields(params, where)
    if not free:
        raise ValueError("where must name at least one parameter.")
    if len(set(free)) != len(free):
        raise ValueError(f"where names a parameter twice: {free}.")
    return free


def _scaling(free, lo, hi, p0, typical):
    offset = np.where(np.isfinite(lo) & np.isfinite(hi), lo, 0.0)
    scale = np.where(np.isfinite(lo) & np.isfinite(hi), hi - lo, np.abs(p0))
    for i, n in enumerate(free):
        if n in typical:
            t = float(typical[n])
            if not (math.isfinite(t) and t > 0):
                raise ValueError(f"typical: {n!r} must be a positive number, got {t}.")
            if not (math.isfinite(lo[i]) and math.isfinite(hi[i])):
                scale[i] = t
    return offset, np.where(scale > 0, scale, 1.0)


def _rows(constraints, g0):
    """One row per bound of each constraint: (constraint index, bound, sign, scale,
    equality)."""
    rows = []
    for j, con in enumerate(constraints):

        def size(b, j=j, con=con):
            if con.scale is not None:
                return float(con.scale)
            if b != 0:
                return abs(b)
            g = abs(float(g0[j]))
            return g if math.isfinite(g) and g > 0 else 1.0

        lo, hi = con.lower, con.upper
        if lo is not None and hi is not None and float(lo) == float(hi):
            rows.append((j, float(lo), 1.0, size(float(lo)), True))
            continue
        if lo is not None:
            rows.append((j, float(lo), 1.0, size(float(lo)), False))
        if hi is not None:
            rows.append((j, float(hi), -1.0, size(float(hi)), False))
    return rows


def tune(
    objective: AbstractObjective,
    params: WheelsetParams,
    where: Where | Sequence[Where],
    *,
    bounds: dict[str, tuple[float, float]] | None = None,
    maximize: bool = False,
    target: float | None = None,
    constraints: Sequence[Constraint] = (),
    starts: Float[np.ndarray, "starts nfree"] | None = None,
    typical: dict[str, float] | None = None,
    static_at_least_kinetic: bool = False,
    gtol: float = 1e-6,
    ctol: float = 1e-8,
    target_rtol: float = 1e-10,
    max_steps: int = 100,
    progress: bool = True,
) -> TuneResult:
    r"""Minimise (or maximise) `objective`, or solve `objective = target`, over the
    parameters `where` selects, within `bounds` and subject to `constraints` (module
    docstring).

    **Arguments:**

    - `objective`: an [`jaxwheel.AbstractObjective`][] (built-in or your own).
    - `params`: the starting parameter set; the fields not selected stay fixed.
    - `where`: the tuned `WheelsetParams` fields: a lens (`lambda p:
        (p.static_friction, p.kinetic_friction)`, as for `equinox.tree_at`), a field
        name (`"static_friction"`), or a sequence of names and lenses; the result's
        `free` holds their names, in this order.
    - `bounds`: `{name: (low, high)}` by field name, `high` may be `inf`; default
        `(0, inf)` (every physical parameter is positive). Starts must lie within
        them (on a bound is allowed).
    - `maximize`: maximise instead of minimise.
    - `target`: solve `objective(p) = target` instead (safeguarded Newton for one
        free parameter, bound-constrained least squares for several).
    - `constraints`: [`jaxwheel.Constraint`][]s, e.g.
        `[jw.Constraint(jw.HopfSpeed(), lower=50.0)]`.
    - `starts`: extra starting points, shape `(starts, len(free))`, run with the one
        from `params` as a batch (`jax.vmap`); every start is reported.
    - `typical`: `{name: typical size}` scaling a parameter without two finite
        bounds (default: its start value).
    - `static_at_least_kinetic`: impose $F_s \ge F_k$.
    - `gtol`: the KKT tolerance on the scaled projected gradient (relative to the
        objective's size at the start, per unit of the scaled parameters); `ctol`:
        the scaled constraint violation; `target_rtol`: a target solve's tolerance,
        relative to `max(|target|, 1)`.
    - `max_steps`: quasi-Newton steps at most (each with a line search); `progress`:
        show a progress bar.

    **Returns:** a [`jaxwheel.TuneResult`][]. A start that did not converge gives a
    warning naming the reason and its last projected gradient.

    **Example:**

    ```python
    res = jw.tune(jw.HopfSpeed(), jw.WheelsetParams(), ["static_friction"],
                  bounds={"static_friction": (1000.0, 2000.0)}, maximize=True)
    res.optimum, res.active_bounds  # 2000 N exactly, (("static_friction", "upper"),)
    jw.tune(jw.HopfSpeed(), jw.WheelsetParams(), "conicity", target=50.0).optimum
    ```
    """
    free = _check_where(params, where)
    bounds = dict(bounds or {})
    typical = dict(typical or {})
    for what, d in (("bounds", bounds), ("typical", typical)):
        for n in d:
            if n not in free:
                raise ValueError(f"{what}: {n!r} is not a free parameter {free}.")
    lo = np.array([float(bounds.get(n, (0.0, math.inf))[0]) for n in free])
    hi = np.array([float(bounds.get(n, (0.0, math.inf))[1]) for n in free])
    if np.any(np.isnan(lo) | np.isnan(hi)) or np.any(lo >= hi):
        raise ValueError(f"bounds must have low < high, got {bounds}.")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}.")
    for what, v in (("gtol", gtol), ("ctol", ctol), ("target_rtol", target_rtol)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{what} must be a positive number, got {v}.")
    if target is not None:
        target = float(target)
        if not math.isfinite(target):
            raise ValueError(f"target must be a finite number, got {target}.")
        if maximize:
            raise ValueError("target and maximize exclude each other.")
    constraints = tuple(constraints)
    for c in constraints:
        if not isinstance(c, Constraint):
            raise TypeError(f"constraints must be jw.Constraint, got {c!r}.")
    params = check_params(jtu.tree_map(lambda a: jnp.asarray(a, float), params))
    if params.batch_shape != ():
        raise ValueError("tune takes one parameter set (use starts= for several).")
    if static_at_least_kinetic:
        fs_free, fk_free = "static_friction" in free, "kinetic_friction" in free
        fk, fs = float(params.kinetic_friction), float(params.static_friction)
        if fs_free and not fk_free:
            i = free.index("static_friction")
            lo[i] = max(lo[i], fk)
        elif fk_free and not fs_free:
            i = free.index("kinetic_friction")
            hi[i] = min(hi[i], fs)
        elif fs_free and fk_free:
            constraints = constraints + (
                Constraint(
                    lambda p: p.static_friction - p.kinetic_friction,
                    lower=0.0,
                    scale=max(fs, 1.0),
                    name="static_at_least_kinetic",
                ),
            )
        elif fs < fk:
            raise ValueError(
                f"static_at_least_kinetic: F_s = {fs} < F_k = {fk}, and neither is "
                "free."
            )
        if np.any(lo >= hi):
            raise ValueError(
                "static_at_least_kinetic leaves no room within the bounds "
                f"{dict(zip(free, zip(lo.tolist(), hi.tolist())))}."
            )
    p0 = np.array([float(getattr(params, n)) for n in free])
    points = p0[None] if starts is None else np.vstack([p0[None], np.asarray(starts)])
    if points.ndim != 2 or points.shape[1] != len(free):
        raise ValueError(f"starts must have shape (starts, {len(free)}).")
    if not np.all((points >= lo) & (points <= hi)):
        raise ValueError(
            "every start must lie within the bounds "
            f"{dict(zip(free, zip(lo.tolist(), hi.tolist())))}; got {points.tolist()}."
        )
    offset, scale = _scaling(free, lo, hi, p0, typical)
    names = tuple(
        c.name or getattr(c.function, "name", None) or f"c{j}"
        for j, c in enumerate(constraints)
    )
    x0 = (points - offset) / scale
    xlo, xhi = (lo - offset) / scale, (hi - offset) / scale

    def make(fscale, rows, target_value):
        return _Problem(
            objective=objective,
            constraints=constraints,
            base=params,
            offset=jnp.asarray(offset),
            scale=jnp.asarray(scale),
            fscale=jnp.asarray(fscale, float),
            target=jnp.asarray(target_value, float),
            row_of=tuple(r[0] for r in rows),
            row_bound=jnp.asarray([r[1] for r in rows], float),
            row_sign=jnp.asarray([r[2] for r in rows], float),
            row_scale=jnp.asarray([r[3] for r in rows], float),
            free=free,
            sign=-1.0 if maximize else 1.0,
            has_target=target is not None,
        )

    if target is not None and len(free) == 1 and not constraints:
        problem = make(max(abs(target), 1.0), [], target)
        return _target_1d(
            problem,
            x0,
            xlo,
            xhi,
            target,
            target_rtol * max(abs(target), 1.0),
            max_steps,
            progress,
        )
    options = opt.Options(gtol=float(gtol), ctol=float(ctol))
    rows = _rows(constraints, np.ones(len(constraints)))
    equality = jnp.asarray([r[4] for r in rows], bool)
    args = (jnp.asarray(xlo), jnp.asarray(xhi), equality, options)

    def evaluated_start(problem):
        # the first step evaluates the start (the step's compiled evaluation)
        state = _init_batch(problem, jnp.asarray(x0), *args)
        return _step_batch(problem, state, *args)

    # the bar's first step includes the compilation, timed apart
    bar = _Progress(max_steps, progress)
    # the sizes: the objective and the constraint functions at the first start, from
    # an unscaled problem of the same structure (no new compilation)
    probe = evaluated_start(
        make(1.0, [(r[0], r[1], r[2], 1.0, r[4]) for r in rows], 0.0)
    )
    v0, g0 = float(probe.aux[0][0]), np.asarray(probe.aux[1][0])
    if target is None:
        fscale = abs(v0) if math.isfinite(v0) and v0 != 0 else 1.0
    else:
        fscale = max(abs(target), 1.0)
    rows = _rows(constraints, g0)
    problem = make(fscale, rows, 0.0 if target is None else target)
    state = evaluated_start(problem)
    nstart = points.shape[0]

    def unscaled(x):
        return offset + scale * np.asarray(x)

    def objective_value(st):
        return np.asarray(st.aux[0])

    eq_np = np.asarray(equality)

    def pg(st):
        # the Lagrangian's projected gradient per start (module _optimize), in numpy
        lam, rho, c = np.asarray(st.lam), np.asarray(st.rho)[:, None], np.asarray(st.c)
        shifted = np.where(eq_np, lam - rho * c, np.maximum(lam - rho * c, 0.0))
        grad = np.asarray(st.gf) - np.einsum("sm,smn->sn", shifted, np.asarray(st.jc))
        x = np.asarray(st.x)
        return np.max(np.abs(np.clip(x - grad, xlo, xhi) - x), axis=1, initial=0.0)

    tol_target = target_rtol * fscale

    def target_done(values):
        if target is None:
            return np.zeros(nstart, bool)
        return np.abs(values - target) <= tol_target

    values0 = objective_value(state)
    values = [values0]
    pts = [unscaled(state.x)]
    grads = [pg(state)]
    status = np.asarray(state.status).copy()
    status[(status == opt.RUNNING) & target_done(values0)] = opt.CONVERGED
    for _ in range(max_steps):
        if np.all(status != opt.RUNNING):
            break
        state = eqx.tree_at(
            lambda s: s.status, state, jnp.asarray(status, state.status.dtype)
        )
        state = _step_batch(problem, state, *args)
        new_status = np.asarray(state.status)
        running = status == opt.RUNNING
        v, g = objective_value(state), pg(state)
        values.append(np.where(running, v, np.nan))
        pts.append(unscaled(state.x))
        grads.append(np.where(running, g, np.nan))
        status = np.where(running, new_status, status)
        status[running & (status == opt.RUNNING) & target_done(v)] = opt.CONVERGED
        best_now = np.where(running & np.isfinite(v), problem.sign * v, np.inf)
        bar.update(
            value=float(problem.sign * np.min(best_now)),
            pg=float(np.max(np.where(running, g, 0.0))),
        )
    bar.close()
    status = np.where(status == opt.RUNNING, opt.STEP_LIMIT, status)
    final = objective_value(state)
    gnorm = pg(state)
    reasons = [opt.REASONS[int(s)] for s in status]
    converged = status == opt.CONVERGED
    if target is not None:
        # a KKT point of the least squares that misses the target
        reached = target_done(final)
        for i in range(nstart):
            if converged[i] and not reached[i]:
                converged[i] = False
                reasons[i] = (
                    "target not attained (a least-squares minimum within the bounds, "
                    f"objective {final[i]:.10g})"
                )
    raw_g, raw_ok = np.asarray(state.aux[1]), np.asarray(state.ok)
    c_all, lam_all = np.asarray(state.c), np.asarray(state.lam)
    rho_all = np.asarray(state.rho)[:, None]
    viol = np.max(
        np.where(eq_np, np.abs(c_all), np.abs(np.minimum(c_all, lam_all / rho_all))),
        axis=1,
        initial=0.0,
    )
    feasible = viol <= max(100 * ctol, 1e-6)
    if target is not None:
        score = -np.abs(final - target)
    else:
        score = problem.sign * -final
    score = np.where(np.isfinite(score), score, -np.inf)
    rank = np.lexsort((-score, ~feasible, ~converged))
    best = int(rank[0])
    xb = np.asarray(state.x[best])
    active = []
    for i, n in enumerate(free):
        if xb[i] <= xlo[i]:
            active.append((n, "lower"))
        elif xb[i] >= xhi[i]:
            active.append((n, "upper"))
    lam, rho, cvec = (
        np.asarray(state.lam[best]),
        float(state.rho[best]),
        np.asarray(state.c[best]),
    )
    shifted = np.where(eq_np, lam - rho * cvec, np.maximum(lam - rho * cvec, 0.0))
    ncon = len(constraints)
    cval = raw_g[best] if ncon else np.zeros(0)
    cact = np.zeros(ncon, bool)
    cmul = np.zeros(ncon)
    for k, (j, _, sgn, rscale, eq) in enumerate(rows):
        on = eq or abs(cvec[k]) <= max(100 * ctol, 1e-6) or shifted[k] > 0
        cact[j] |= bool(on)
        # d(optimal objective)/d(bound) in the objective's units (tightening worsens)
        cmul[j] += shifted[k] * fscale / rscale
    best_params = problem.params(state.x[best])
    result = TuneResult(
        params=best_params,
        value=jnp.asarray(final[best]),
        initial_value=jnp.asarray(values0[0]),
        free=free,
        optimum=jnp.asarray([float(getattr(best_params, n)) for n in free]),
        maximize=bool(maximize),
        target=target,
        converged=jnp.asarray(converged),
        reason=tuple(reasons),
        projected_gradient=jnp.asarray(gnorm),
        residual=jnp.asarray(
            final - target if target is not None else np.full(nstart, np.nan)
        ),
        active_bounds=tuple(active),
        constraint_names=names,
        constraint_values=jnp.asarray(cval, float),
        constraint_active=jnp.asarray(cact),
        constraint_multipliers=jnp.asarray(cmul, float),
        # device_put, not jnp.asarray: the shape varies with the steps taken, and
        # jnp.asarray compiles a conversion per shape
        history_values=jax.device_put(np.stack(values, axis=1)),
        history_points=jax.device_put(np.stack(pts, axis=1)),
        history_gradient=jax.device_put(np.stack(grads, axis=1)),
        start_values=jnp.asarray(final),
        start_optima=jnp.asarray(unscaled(state.x)),
        best_start=jnp.asarray(best),
        num_steps=jnp.asarray(state.steps),
        num_evaluations=jnp.asarray(state.evaluations),
        differentiable=jnp.asarray(raw_ok[best]),
    )
    _warn_unconverged(result)
    return result


def _warn_unconverged(result):
    bad = [i for i, c in enumerate(np.asarray(result.converged)) if not c]
    if not bad:
        return
    lines = []
    for i in bad:
        pg = float(result.projected_gradient[i])
        extra = (
            f"last projected gradient {pg:.3g}"
            if math.isfinite(pg)
            else f"residual {float(result.residual[i]):.3g}"
        )
        lines.append(f"start {i}: {result.reason[i]}; {extra}")
    warn_user("tune did not converge: " + "; ".join(lines) + ".")


def _target_1d(problem, x0, xlo, xhi, target, tol, max_steps, progress):
    r"""Safeguarded Newton on $r(x) = J(x) - J^\star$ per start (host loop, one
    compiled value-and-derivative): the Newton step is taken when it stays inside the
    current bracket (or the bounds before a sign change is seen) and shrinks $|r|$ by
    half, else the bracket is bisected; a Newton step out of the bounds is clipped,
    and a bound where $r$ keeps its sign means the target is not attained there."""
    lo, hi = float(xlo[0]), float(xhi[0])
    runs = []
    bar = _Progress(max_steps * len(x0), progress, desc="tune (target)")
    for start in np.asarray(x0)[:, 0]:
        x = float(start)
        history = []
        bracket = [lo, hi] if math.isfinite(lo) and math.isfinite(hi) else None
        known = {}  # x -> r, to find a sign change
        status, reason = None, None
        nevals = 0
        ok_last = True
        for _ in range(max_steps + 1):
            value, deriv, ok = _value_and_derivative(problem, jnp.asarray([x]))
            value, deriv, ok_last = float(value), float(deriv), bool(ok)
            nevals += 1
            r = value - target
            history.append((x, value))
            bar.update(value=value, residual=r)
            if not (ok_last and math.isfinite(value)):
                status, reason = False, opt.REASONS[opt.NOT_DIFFERENTIABLE]
                break
            if abs(r) <= tol:
                status, reason = True, "converged"
                break
            known[x] = r
            lows = [k for k, v in known.items() if v < 0]
            highs = [k for k, v in known.items() if v > 0]
            if lows and highs:
                # the sign change nearest to x bounds the root
                a = max(lows, key=lambda k: -abs(k - x))
                b = min(highs, key=lambda k: abs(k - x))
                bracket = sorted((a, b))
            if len(history) > max_steps:
                status, reason = False, opt.REASONS[opt.STEP_LIMIT]
                break
            newton = x - r / deriv if deriv != 0 and math.isfinite(deriv) else None
            if bracket is not None and lows and highs:
                a, b = bracket
                if newton is None or not (a < newton < b):
                    newton = 0.5 * (a + b)
                elif len(history) >= 2 and abs(r) > 0.5 * abs(
                    known.get(history[-2][0], math.inf)
                ):
                    newton = 0.5 * (a + b)
                if b - a <= 1e-15 * max(abs(a), abs(b), 1.0):
                    status = False
                    reason = (
                        "no progress (the bracket shrank to a point where the "
                        "objective jumps across the target)"
                    )
                    break
            else:
                if newton is None:
                    status, reason = False, opt.REASONS[opt.NO_PROGRESS]
                    break
                clipped = min(max(newton, lo), hi)
                if clipped == x:  # at a bound, the target lies beyond it
                    status = False
                    reason = (
                        "target not attained within the bounds (the objective at "
                        f"the bound is {value:.10g})"
                    )
                    break
                newton = clipped
            x = newton
        runs.append((x, history, status, reason, nevals, ok_last))
    bar.close()
    finals = np.array([h[-1][1] for _, h, *_ in runs])
    converged = np.array([bool(s) for _, _, s, *_ in runs])
    err = np.where(np.isfinite(finals), np.abs(finals - target), np.inf)
    best = int(np.lexsort((err, ~converged))[0])
    steps = max(len(h) for _, h, *_ in runs)
    hv = np.full((len(runs), steps), np.nan)
    hp = np.full((len(runs), steps, 1), np.nan)
    for i, (_, h, *_) in enumerate(runs):
        hv[i, : len(h)] = [v for _, v in h]
        hp[i, : len(h), 0] = [problem.offset[0] + problem.scale[0] * x for x, _ in h]
    xs = np.array([x for x, *_ in runs])
    best_params = problem.params(jnp.asarray([xs[best]]))
    active = ()
    if xs[best] <= lo:
        active = ((problem.free[0], "lower"),)
    elif xs[best] >= hi:
        active = ((problem.free[0], "upper"),)
    result = TuneResult(
        params=best_params,
        value=jnp.asarray(finals[best]),
        initial_value=jnp.asarray(hv[0, 0]),
        free=problem.free,
        optimum=jnp.asarray([float(getattr(best_params, problem.free[0]))]),
        maximize=False,
        target=target,
        converged=jnp.asarray(converged),
        reason=tuple(r for *_, r, _, _ in runs),
        projected_gradient=jnp.full(len(runs), jnp.nan),
        residual=jnp.asarray(finals - target),
        active_bounds=active,
        constraint_names=(),
        constraint_values=jnp.zeros(0),
        constraint_active=jnp.zeros(0, bool),
        constraint_multipliers=jnp.zeros(0),
        history_values=jax.device_put(hv),
        history_points=jax.device_put(hp),
        history_gradient=jax.device_put(np.full_like(hv, np.nan)),
        start_values=jnp.asarray(finals),
        start_optima=jnp.asarray(
            np.asarray(problem.offset) + np.asarray(problem.scale) * xs[:, None]
        ),
        best_start=jnp.asarray(best),
        num_steps=jnp.asarray([len(h) - 1 for _, h, *_ in runs]),
        num_evaluations=jnp.asarray([n for *_, n, _ in runs]),
        differentiable=jnp.asarray(runs[best][5]),
    )
    _warn_unconverged(result)
    return result
