"""The input and output types of `jaxwheel.tune`: a general `Constraint` on an
objective, and the `TuneResult` of every start (the theory is in the notes of
`jaxwheel._tuning.tune`)."""

import math
from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._misc.custom_types import Array, Bool, Float, Int
from .._misc.repr import pretty_repr
from .._misc.user_warning import warn_user
from .._wheelset.params import WheelsetParams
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
        return evaluate_constraint(self.function, params)


def evaluate_constraint(function, params):
    """`(g(params), differentiable)` of a constraint's function (an objective or a
    plain function of the parameters)."""
    if isinstance(function, AbstractObjective):
        return function.evaluate(params)
    return jnp.asarray(function(params), float), jnp.asarray(True)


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
    - `restored`: per start, it stopped (unconverged) with its constraints
        violated and was moved onto them by Gauss-Newton steps on the violated
        constraints (`jaxwheel._tuning.restore`): its point is feasible, not
        optimal, and its multipliers are the solve's last estimates.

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
    restored: Bool[Array, " starts"]

    def as_dict(self) -> dict:
        """A JSON-ready summary.

        **Returns:** `{"maximize", "target", "initial_value", "value", "free",
        "optimum": {FIELD: float}, "converged": bool (the best start), "reason",
        "projected_gradient", "residual", "active_bounds": {FIELD: "lower"|"upper"},
        "constraints": [{"name", "value", "active", "multiplier"}], "differentiable",
        "num_steps", "restored", "starts": [{"optimum", "value", "converged",
        "reason", "projected_gradient", "num_steps", "restored"} per start],
        "history": [[float per step] per start]}`.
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
                    "restored": bool(self.restored[i]),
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
            "restored": bool(self.restored[best]),
            "starts": starts,
            "history": [
                [float(v) for v in row if np.isfinite(v)]
                for row in np.asarray(self.history_values)
            ],
        }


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
