r"""The trade-off between two objectives: the Pareto front by the
$\varepsilon$-constraint method on [`jaxwheel.tune`][].

For each target $t_k$ of the second objective $g$, the first $f$ is optimised
subject to $g(p) \ge t_k$ (or $\le$),

$$f^*(t_k) = \min_p f(p) \quad\text{s.t.}\quad g(p) \ge t_k,\ p \in [\ell, h],$$

each solve starting from the previous target's optimum (a continuation along the
front). Where the constraint is active, the front's slope is its multiplier
(the envelope theorem): $\mathrm{d}f^*/\mathrm{d}t_k = \mu_k$ for a minimum; where
it is not, the unconstrained optimum already meets the target and the front is
flat.
"""

import math
import os
from collections.abc import Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._continuation.lens import Where
from .._misc.custom_types import Array, Bool, Float
from .._misc.repr import pretty_repr
from .._wheelset.params import WheelsetParams
from .objectives import AbstractObjective
from .pareto_checkpoint import _FrontCheckpoint, front_config
from .tune import tune
from .tune_problem import _check_where
from .tune_types import Constraint, TuneResult


@pretty_repr
class ParetoFront(eqx.Module):
    r"""Result of [`jaxwheel.pareto_front`][]: one constrained optimum per target.

    **Fields:**

    - `targets`: the bounds $t_k$ on the constraint objective, in the order solved.
    - `values`: the objective $f$ at each optimum; `constraint_values`: $g$ there.
    - `optima`: the free parameters at each optimum, `(targets, len(free))`.
    - `multipliers`: the constraint's multiplier $\mu_k \ge 0$: by how much the
        optimal objective worsens per unit the target is raised (0 where the
        constraint is not active).
    - `active`: whether the constraint is on its bound at the optimum.
    - `converged`: whether each solve met its KKT test.
    - `restored`: whether each solve stopped with the constraint violated and its
        point was moved onto it ([`jaxwheel.TuneResult`][]'s `restored`): the
        point meets its target and is not claimed optimal.
    - `free`, `objective`, `constraint` (names), `maximize`, `at_least` (static).
    - `results`: the [`jaxwheel.TuneResult`][] of each target.
    """

    targets: Float[Array, " k"]
    values: Float[Array, " k"]
    constraint_values: Float[Array, " k"]
    optima: Float[Array, "k nfree"]
    multipliers: Float[Array, " k"]
    active: Bool[Array, " k"]
    converged: Bool[Array, " k"]
    restored: Bool[Array, " k"]
    free: tuple[str, ...] = eqx.field(static=True)
    objective: str = eqx.field(static=True)
    constraint: str = eqx.field(static=True)
    maximize: bool = eqx.field(static=True)
    at_least: bool = eqx.field(static=True)
    results: tuple[TuneResult, ...]

    def table(self) -> str:
        """The front as a text table, one row per target."""
        head = (
            f"{'target':>12} {self.constraint:>12} {self.objective:>12} "
            f"{'multiplier':>11} active conv restored  "
            + " ".join(f"{n:>16}" for n in self.free)
        )
        rows = [head]
        yes = lambda flag: "yes" if flag else "no"  # noqa: E731
        for k in range(len(self.targets)):
            rows.append(
                f"{float(self.targets[k]):12.6g} "
                f"{float(self.constraint_values[k]):12.6g} "
                f"{float(self.values[k]):12.6g} "
                f"{float(self.multipliers[k]):11.4g} "
                f"{yes(self.active[k]):>6} "
                f"{yes(self.converged[k]):>4} "
                f"{yes(self.restored[k]):>8}  "
                + " ".join(f"{float(v):16.8g}" for v in np.asarray(self.optima[k]))
            )
        return "\n".join(rows)

    def as_dict(self) -> dict:
        """A JSON-ready summary: `{"objective", "constraint", "maximize", "at_least",
        "free", "points": [{"target", "value", "constraint_value", "multiplier",
        "active", "converged", "restored", "optimum": {FIELD: float}}]}`."""
        points = []
        for k in range(len(self.targets)):
            points.append(
                {
                    "target": float(self.targets[k]),
                    "value": float(self.values[k]),
                    "constraint_value": float(self.constraint_values[k]),
                    "multiplier": float(self.multipliers[k]),
                    "active": bool(self.active[k]),
                    "converged": bool(self.converged[k]),
                    "restored": bool(self.restored[k]),
                    "optimum": {
                        n: float(v)
                        for n, v in zip(self.free, np.asarray(self.optima[k]))
                    },
                }
            )
        return {
            "objective": self.objective,
            "constraint": self.constraint,
            "maximize": self.maximize,
            "at_least": self.at_least,
            "free": list(self.free),
            "points": points,
        }


def pareto_front(
    objective: AbstractObjective,
    constraint: AbstractObjective,
    params: WheelsetParams,
    where: Where | Sequence[Where],
    targets: Sequence[float],
    *,
    maximize: bool = False,
    at_least: bool = True,
    constraint_scale: float | None = None,
    bounds: dict[str, tuple[float, float]] | None = None,
    typical: dict[str, float] | None = None,
    static_at_least_kinetic: bool = False,
    gtol: float = 1e-6,
    ctol: float = 1e-8,
    max_steps: int = 100,
    progress: bool = True,
    checkpoint: str | os.PathLike | None = None,
) -> ParetoFront:
    r"""The Pareto front of `objective` against `constraint` over the parameters
    `where` selects: for each of `targets`, `objective` optimised subject to
    `constraint >= target` (`at_least`, else `<=`) by [`jaxwheel.tune`][], from the
    previous target's optimum (module docstring).

    Order `targets` from the loosest to the tightest (ascending for `at_least`):
    each solve starts from the last optimum, which the tighter target then pushes.

    **Arguments:**

    - `objective`: the [`jaxwheel.AbstractObjective`][] optimised (e.g. a
        [`jaxwheel.ComfortMeasure`][]).
    - `constraint`: the objective bounded (e.g. a
        [`jaxwheel.NonlinearCriticalSpeed`][]).
    - `params`, `where`, `bounds`, `typical`, `static_at_least_kinetic`, `gtol`,
        `ctol`, `max_steps`, `progress`: as [`jaxwheel.tune`][]; every solve
        scales the objective by its magnitude at `params`.
    - `targets`: the bounds on `constraint`.
    - `maximize`: maximise `objective` instead of minimising it.
    - `at_least`: the constraint is `constraint >= target` (else `<=`).
    - `constraint_scale`: the constraint's size for its tolerance (default: each
        target's magnitude).
    - `checkpoint`: a directory. Each target's result is written there when its
        solve ends; a later call with the same arguments (the same targets, or more
        after them) reads the finished ones back and goes on from the first target
        not finished, with the same results as an uninterrupted run. A directory
        written by other arguments is refused, naming what differs.

    **Returns:** a [`jaxwheel.ParetoFront`][]. A solve that did not converge is
    reported (`converged`) and warned about by `tune`; the next one still starts
    from where it ended. One that ended with the constraint violated is reported at
    its point moved onto the constraint (`restored`).

    **Example:**

    ```python
    track = jw.track_irregularity(jw.ERRISpectrum(level="low"), 0)
    p = jw.WheelsetParams()
    cs = jw.critical_speed(jw.systems.Vehicle(p), start_speed=75.0, hopf=False)
    front = jw.pareto_front(
        jw.ComfortMeasure("weighted_rms", jw.systems.Vehicle(p, track=track),
                          speed=50.0, duration=4.0, transient=1.0),
        jw.NonlinearCriticalSpeed(system=jw.systems.Vehicle(p), start=cs),
        p, ["kinetic_friction", "spring_stiffness"], targets=[60.0, 65.0, 70.0],
        bounds={"kinetic_friction": (200.0, 1200.0),
                "spring_stiffness": (0.6e6, 1.5e6)},
    )
    print(front.table())
    ```
    """
    targets = [float(t) for t in targets]
    if not targets or not all(math.isfinite(t) for t in targets):
        raise ValueError(f"targets must be finite numbers, got {targets}.")
    if not isinstance(objective, AbstractObjective) or not isinstance(
        constraint, AbstractObjective
    ):
        raise TypeError("objective and constraint must be jw.AbstractObjective.")
    config = None
    if checkpoint is not None:
        config = front_config(
            objective,
            constraint,
            params,
            _check_where(params, where),
            maximize=maximize,
            at_least=at_least,
            constraint_scale=constraint_scale,
            bounds=bounds or {},
            typical=typical or {},
            static_at_least_kinetic=static_at_least_kinetic,
            gtol=gtol,
            ctol=ctol,
            max_steps=max_steps,
        )
    store = _FrontCheckpoint(checkpoint, config)
    start = params
    results = []
    scale = None
    for k, t in enumerate(targets):
        con = Constraint(
            constraint,
            lower=t if at_least else None,
            upper=None if at_least else t,
            scale=constraint_scale,
            name=constraint.name,
        )
        res = store.load(k, t)
        if res is None:
            res = tune(
                objective,
                start,
                where,
                bounds=bounds,
                maximize=maximize,
                constraints=[con],
                typical=typical,
                objective_scale=scale,
                static_at_least_kinetic=static_at_least_kinetic,
                gtol=gtol,
                ctol=ctol,
                max_steps=max_steps,
                progress=progress,
            )
            store.save(k, t, res)
        results.append(res)
        # the next solve starts where this one ended, before any restoration of
        # feasibility: the solves stay the same whether a point is restored or not
        b = int(res.best_start)
        end = np.asarray(res.history_points[b])[-1]
        start = res.params.replace(**dict(zip(res.free, (float(v) for v in end))))
        if scale is None:
            # one size for every solve: the objective at the given start (a later
            # start may sit where it nearly vanishes)
            v0 = abs(float(res.initial_value))
            scale = v0 if math.isfinite(v0) and v0 > 0 else 1.0
    best = [int(r.best_start) for r in results]
    return ParetoFront(
        targets=jnp.asarray(targets),
        values=jnp.stack([r.value for r in results]),
        constraint_values=jnp.stack([r.constraint_values[0] for r in results]),
        optima=jnp.stack([r.optimum for r in results]),
        multipliers=jnp.stack([r.constraint_multipliers[0] for r in results]),
        active=jnp.stack([r.constraint_active[0] for r in results]),
        converged=jnp.asarray([bool(r.converged[b]) for r, b in zip(results, best)]),
        restored=jnp.asarray([bool(r.restored[b]) for r, b in zip(results, best)]),
        free=results[0].free,
        objective=objective.name,
        constraint=constraint.name,
        maximize=bool(maximize),
        at_least=bool(at_least),
        results=tuple(results),
    )
